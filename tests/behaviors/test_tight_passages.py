"""Issue 15's failure modes, one behaviour at a time (fake robot and world, real planners).

The map: a 1.0 m corridor along y = 0 from x = -1.5 to 6 m (home at its west end, unknown
space beyond its east end: a frontier) and a dead-end pocket 0.8 m wide and 2 m deep
going north at x = 3. The 0.3 m robot fits the pocket physically (clearance 0.375 m) but
not with its 0.1 m safety margin (0.4 m): exactly the pocket where planning, exploring and
following used to disagree.
"""

from __future__ import annotations

import math

import numpy as np
from py_trees.common import Status

from behaviors.exploration import Explore
from behaviors.homing import FollowPath, PlanPathHome
from behaviors.testing import FakeKeyframe, FakeRobot, FakeWorld, install_blackboard, tick_until
from perception.geometry import Pose2
from perception.grid import GridMap

RES = 0.05
ORIGIN = (-2.0, -2.0)
POCKET_END = Pose2(3.01, 2.1, math.pi / 2)  # 0.4 m from the pocket's dead end, facing it


def _row(y: float) -> int:  # the row whose lower edge is at y
    return round((y - ORIGIN[1]) / RES)


def _col(x: float) -> int:  # the column whose left edge is at x
    return round((x - ORIGIN[0]) / RES)


def tight_map(
    east_unknown: bool = True, mouth_m: float | None = None, squeeze_at_end: bool = False
) -> GridMap:
    """The corridor and pocket above; ``mouth_m`` narrows the pocket's first 0.2 m (the map
    closing the pocket after the robot drove in); ``squeeze_at_end`` narrows its last
    0.6 m to 0.4 m around the robot (the map moved under it: the robot is in collision)."""
    data = np.full((100, 200), 100, dtype=np.int8)
    data[_row(-0.5) : _row(0.5), _col(-1.5) : _col(6.0)] = 0
    if east_unknown:
        data[_row(-0.5) : _row(0.5), _col(6.0) :] = -1
    c0, c1 = _col(2.6), _col(3.4)  # 16 cells = 0.8 m
    data[_row(0.5) : _row(2.5), c0:c1] = 0
    if mouth_m is not None:
        k = round((0.8 - mouth_m) / 2 / RES)
        data[_row(0.5) : _row(0.7), c0 : c0 + k] = 100
        data[_row(0.5) : _row(0.7), c1 - k : c1] = 100
    if squeeze_at_end:
        data[_row(1.9) : _row(2.5), c0 : c0 + 4] = 100
        data[_row(1.9) : _row(2.5), c1 - 4 : c1] = 100
    return GridMap(data, RES, ORIGIN)


def trajectory_into_pocket() -> list[Pose2]:
    """Keyframes every 0.25 m: home -> east along the corridor -> north into the pocket."""
    poses = [Pose2(0.25 * i, 0.0, 0.0) for i in range(13)]
    poses += [Pose2(3.01, 0.25 * i, math.pi / 2) for i in range(1, 9)]
    poses.append(POCKET_END)
    return poses


def _setup(grid: GridMap, keyframes: bool = True):
    robot = FakeRobot(POCKET_END)
    world = FakeWorld(robot, map=grid)
    if keyframes:
        world.keyframes = [
            FakeKeyframe(i, 0.5 * i, p, p) for i, p in enumerate(trajectory_into_pocket())
        ]
    mission = install_blackboard(robot, world)
    events: list[tuple[str, dict]] = []
    mission.events = lambda name, fields: events.append((name, fields))
    return robot, world, mission, events


def _clearance(grid: GridMap, x: float, y: float) -> float:
    occ = np.argwhere(grid.data >= 50)
    centres = grid.cell_to_world(occ)
    return float(np.min(np.hypot(centres[:, 0] - x, centres[:, 1] - y))) - 0.5 * RES


def test_a_start_inside_the_margin_plans_out_and_drives_home() -> None:
    grid = tight_map(east_unknown=False)
    robot, _world, mission, _ = _setup(grid)
    assert 0.3 <= _clearance(grid, POCKET_END.x, POCKET_END.y) < 0.4  # in the margin
    leaf = PlanPathHome()
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    plan = mission.plan_home
    assert plan is not None and plan.result.retreat_m == 0.0  # planned, not recovered
    assert np.allclose(plan.path_xy[0], [POCKET_END.x, POCKET_END.y])
    assert np.allclose(plan.path_xy[-1], [0.0, 0.0], atol=0.05)
    # out of the pocket (2 m), along the corridor (3 m): A* length within 10 % of that
    assert 4.8 <= plan.length_m <= 5.6
    # every point of the path keeps the physical footprint clear of the walls
    pts = plan.path_xy[:: max(1, len(plan.path_xy) // 60)]
    assert min(_clearance(grid, x, y) for x, y in pts) >= 0.3
    follow = FollowPath()
    trail: list[tuple[float, float]] = []
    tick_until(
        follow,
        robot,
        mission,
        until=lambda: trail.append((robot.pose.x, robot.pose.y)) or follow.status != Status.RUNNING,
        max_ticks=1500,
    )
    assert follow.status == Status.SUCCESS, follow.feedback_message
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.3
    # the drive never touched a wall (the fake robot's pose is the truth here)
    assert min(_clearance(grid, x, y) for x, y in trail[::5]) >= 0.3
    # and it slowed down inside the margin: the pocket was driven below full speed
    in_pocket = [abs(v) for (v, _), (x, y) in zip(robot.commands, trail, strict=False) if y > 1.0]
    assert in_pocket and max(in_pocket) < 0.9 * follow._follower.v_max


def test_pocket_exploration_does_not_end_as_complete() -> None:
    grid = tight_map()
    robot, world, mission, events = _setup(grid)
    leaf = Explore()
    leaf.setup()
    tick_until(
        leaf,
        robot,
        mission,
        until=lambda: robot.pose.x > 5.0 or leaf.status != Status.RUNNING,
        max_ticks=1500,
        world=world,
    )
    # the frontier at the corridor's east end is reachable from the pocket: it drives there
    assert leaf.status == Status.RUNNING, leaf.feedback_message
    assert robot.pose.x > 5.0 and abs(robot.pose.y) < 0.2
    assert not mission.exploration_complete and mission.exploration_outcome is None
    goals = [f for e, f in events if e == "explore_goal"]
    assert goals and goals[0]["x"] > 5.0
    assert not any(e in ("exploration_complete", "exploration_stuck") for e, _ in events)


def test_a_pocket_the_map_closed_is_left_by_backing_out() -> None:
    # the map narrowed the pocket's mouth to 0.5 m after the robot drove in: on the map the
    # robot's free space no longer connects to home or to the frontier; backing out along
    # the trajectory it drove recovers, and exploring goes on (not "complete")
    grid = tight_map(mouth_m=0.5)
    robot, world, mission, events = _setup(grid)
    leaf = Explore()
    leaf.setup()
    tick_until(
        leaf,
        robot,
        mission,
        until=lambda: robot.pose.x > 5.0 or leaf.status != Status.RUNNING,
        max_ticks=2000,
        world=world,
    )
    assert leaf.status == Status.RUNNING, leaf.feedback_message
    names = [e for e, _ in events]
    assert "explore_recovery" in names and "exploration_complete" not in names
    recovery = next(f for e, f in events if e == "explore_recovery")
    assert recovery["kind"] == "back out towards home" and 1.5 < recovery["length_m"] < 2.5
    assert robot.pose.x > 5.0  # then on to the frontier


def test_cut_off_without_a_way_back_is_stuck_not_complete() -> None:
    grid = tight_map(mouth_m=0.5)
    robot, _world, mission, events = _setup(grid, keyframes=False)  # nothing recorded
    leaf = Explore(min_time_s=0.0)
    leaf.setup()
    tick_until(leaf, robot, mission, max_ticks=200)
    assert leaf.status == Status.FAILURE
    assert "stuck" in leaf.feedback_message and "does not connect to home" in leaf.feedback_message
    assert mission.exploration_outcome == "stuck" and not mission.exploration_complete
    stuck = [f for e, f in events if e == "exploration_stuck"]
    assert len(stuck) == 1 and "cannot back out" in stuck[0]["reason"]
    assert robot.v == 0.0


def test_exploration_complete_when_the_robot_can_reach_home() -> None:
    grid = tight_map(east_unknown=False)
    robot, _world, mission, events = _setup(grid)
    leaf = Explore(min_time_s=0.0)
    leaf.setup()
    tick_until(leaf, robot, mission, max_ticks=50)
    assert leaf.status == Status.SUCCESS and mission.exploration_outcome == "complete"
    assert [e for e, _ in events if e.startswith("exploration_")] == ["exploration_complete"]
    assert robot.distance_travelled_m == 0.0


def test_a_start_in_collision_backs_out_along_the_trajectory() -> None:
    # the map now says the pocket's end is 0.4 m wide: the robot there is "in collision";
    # the answer is to back out the way it came, not "unreachable"
    grid = tight_map(east_unknown=False, squeeze_at_end=True)
    robot, world, mission, _ = _setup(grid)
    assert _clearance(grid, POCKET_END.x, POCKET_END.y) < 0.3
    leaf = PlanPathHome()
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    assert "backing out" in leaf.feedback_message
    result = mission.plan_home.result
    assert result.start_in_collision and 0.3 < result.retreat_m < 1.5
    prefix = result.path_xy[: result.retreat_vertices + 1]
    assert np.allclose(prefix[:, 0], 3.01, atol=1e-6)  # straight back down the pocket
    assert np.all(np.diff(prefix[:, 1]) < 0)
    follow = FollowPath()
    tick_until(follow, robot, mission, max_ticks=1500, world=world)
    assert follow.status == Status.SUCCESS, follow.feedback_message
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.3


def _corridor_walls(crate: bool) -> list:
    """The tight map's corridor as sensed walls (y = +-0.5 from x = -1.5 to 6 m), and a crate
    the map does not show: 0.5 m deep at x = 1.5-2.0 m from the south wall to y = 0.1, so
    a 0.4 m gap that the 0.6 m robot cannot pass (a box left in a tunnel)."""
    walls = [((-1.5, 0.5), (2.6, 0.5)), ((3.4, 0.5), (6.0, 0.5)), ((-1.5, -0.5), (6.0, -0.5))]
    if crate:
        walls += [((1.5, -0.5), (1.5, 0.1)), ((1.5, 0.1), (2.0, 0.1)), ((2.0, 0.1), (2.0, -0.5))]
    return walls


def test_exploration_never_drives_into_what_the_sensors_see_but_the_map_lacks() -> None:
    # The follower steers by the map; the map does not have the crate yet. Every command
    # passes the live safety layer (behaviors.drive): the robot stops short of the crate
    # instead of driving into it (without the layer: a collision within 5 s).
    grid = tight_map()
    robot = FakeRobot(Pose2(0.0, 0.0, 0.0), walls=_corridor_walls(crate=True))
    world = FakeWorld(robot, map=grid)
    mission = install_blackboard(robot, world)
    mission.events = lambda name, fields: None
    explore = Explore("explore")
    explore.setup()
    ticks = 0
    while ticks < 200 and robot.pose.x < 2.5:
        tick_until(explore, robot, mission, max_ticks=1, until=lambda: True)
        ticks += 1
    assert robot.collisions == 0
    assert robot.min_clearance_m >= 0.3  # the physical radius, to the crate's face
    assert robot.pose.x < 1.5 - 0.3 + 0.01  # held short of it
    guard = mission.cache["drive_guard"]
    assert guard.actions["blocked"] + guard.actions["steered"] + guard.actions["slowed"] > 0
