"""Explore, PlanPathHome, CheckPathConsistency, FollowPath, RewindTrajectory alone.

The planners are the real ones (`planning`); robot and world are the harness fakes: a
perfect unicycle and a static 6 m x 6 m room (plus unknown space for exploration).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from py_trees.common import Status

from behaviors.context import PlanHome
from behaviors.exploration import Explore
from behaviors.homing import CheckPathConsistency, FollowPath, PlanPathHome
from behaviors.rewind import RewindTrajectory
from behaviors.testing import (
    FakeKeyframe,
    FakeRobot,
    FakeWorld,
    install_blackboard,
    room_grid,
    tick_once,
    tick_until,
)
from perception.geometry import Pose2
from perception.grid import GridMap


def _setup(pose: Pose2, grid: GridMap | None = None):
    robot = FakeRobot(pose)
    world = FakeWorld(robot) if grid is None else FakeWorld(robot, map=grid)
    mission = install_blackboard(robot, world)
    return robot, world, mission


def test_plan_path_home_in_a_room() -> None:
    _, world, mission = _setup(Pose2(2.0, 1.5, 0.0))
    leaf = PlanPathHome()
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS
    plan = mission.plan_home
    assert plan is not None and plan.map_version == world.map_version
    assert np.allclose(plan.path_xy[0], [2.0, 1.5], atol=0.05)
    assert np.allclose(plan.path_xy[-1], [0.0, 0.0], atol=0.05)
    # straight-line distance 2.5 m; 8-connected A* with clearance cost: at most 10 % longer
    assert 2.5 - 0.05 <= plan.length_m <= 2.5 * 1.1


def test_plan_path_home_fails_when_home_is_walled_off() -> None:
    grid = room_grid()
    r0, c0 = 60, 60  # the cell of (0, 0) in the 6 m room at 5 cm
    data = grid.data.copy()
    data[int(r0) - 12 : int(r0) + 13, int(c0) - 12] = 100
    data[int(r0) - 12 : int(r0) + 13, int(c0) + 12] = 100
    data[int(r0) - 12, int(c0) - 12 : int(c0) + 13] = 100
    data[int(r0) + 12, int(c0) - 12 : int(c0) + 13] = 100
    _, _, mission = _setup(Pose2(2.0, 2.0, 0.0), GridMap(data, grid.resolution_m, grid.origin_xy))
    leaf = PlanPathHome()
    leaf.tick_once()
    assert leaf.status == Status.FAILURE and "no path home" in leaf.feedback_message
    assert mission.plan_home is None


def test_check_path_consistency_records_and_decides(monkeypatch) -> None:
    import perception.consistency as consistency

    calls = []

    class Result:
        def __init__(self, ok: bool) -> None:
            self.consistent, self.scans, self.pairs_tested = ok, 7, 12
            self.pairs_failed, self.inconsistent_scans, self.time_s = (
                (0 if ok else 5),
                ([] if ok else [3]),
                0.02,
            )

    verdicts = iter([True, False])

    def fake(
        poses_map, scans, poses_odom, config, path_xy=None, ids=None, cancel=None, heights_m=None
    ):
        calls.append(path_xy)
        return Result(next(verdicts))

    monkeypatch.setattr(consistency, "check_consistency", fake)
    _, _, mission = _setup(Pose2(1.0, 0.0, 0.0))
    leaf = CheckPathConsistency()
    leaf.tick_once()
    assert leaf.status == Status.FAILURE and "no path home" in leaf.feedback_message
    path = np.array([[1.0, 0.0], [0.0, 0.0]])
    mission.plan_home = PlanHome(path, 1.0, 0.0, 0)
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS
    leaf.tick_once()
    assert leaf.status == Status.FAILURE and "INCONSISTENT" in leaf.feedback_message
    assert calls[0] is path  # the check is restricted to the planned path (III-B)
    assert [c.consistent for c in mission.consistency_checks] == [True, False]
    assert mission.consistency_checks[1].inconsistent_scans == [3]


def test_check_path_consistency_finds_walls_where_the_robot_drove(monkeypatch) -> None:
    """The pairwise test passes, but the map has an obstacle inside the footprint of a
    keyframe the robot recorded (a bent map closing the way it came): inconsistent."""
    import perception.consistency as consistency
    from behaviors.testing import default_config

    class Passed:
        consistent, scans, pairs_tested, pairs_failed = True, 4, 6, 0
        inconsistent_scans = ()
        time_s = 0.01

    monkeypatch.setattr(consistency, "check_consistency", lambda *a, **k: Passed())
    grid = room_grid()
    data = grid.data.copy()
    r, c = grid.world_to_cell(np.array([[1.0, 0.05]]))[0]  # 0.05 m beside keyframe 2
    data[r, c] = 100
    bent = GridMap(data, grid.resolution_m, grid.origin_xy)
    robot, world, mission = _setup(Pose2(1.5, 0.0, 0.0), bent)
    for i, x in enumerate([0.0, 0.5, 1.0, 1.5]):
        p = Pose2(x, 0.0, 0.0)
        world.keyframes.append(FakeKeyframe(i, float(i), p, p))
    mission.plan_home = PlanHome(np.array([[1.5, 0.0], [0.0, 0.0]]), 1.5, 0.0, 0)
    leaf = CheckPathConsistency()
    leaf.tick_once()
    assert leaf.status == Status.FAILURE, leaf.feedback_message
    assert "walls where the robot drove" in leaf.feedback_message
    assert "keyframe 2 at (1.00, 0.00)" in leaf.feedback_message
    record = mission.consistency_checks[-1]
    assert not record.consistent and record.footprint_violations == [2]
    assert record.to_dict()["footprint_violations"] == [2]
    # the pairwise verdict alone when the footprint test is off
    config = default_config()
    config.consistency.footprint_fraction = 0.0
    install_blackboard(robot, world, config=config, mission=mission)
    leaf = CheckPathConsistency()
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS
    assert mission.consistency_checks[-1].footprint_violations == []


def _plan_then_follow(robot, world, mission, **params):
    PlanPathHome().tick_once()
    leaf = FollowPath(**params)
    ticks = tick_until(leaf, robot, mission, max_ticks=600)
    return leaf, ticks


def test_follow_path_drives_home() -> None:
    robot, world, mission = _setup(Pose2(2.0, 1.5, math.pi))
    leaf, ticks = _plan_then_follow(robot, world, mission)
    assert leaf.status == Status.SUCCESS
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.3
    assert mission.homing_mode == "map" and mission.phase == "homing"
    # at most 0.4 m/s over ~2.6 m plus turning: well under a minute of mission time
    assert ticks * mission.dt_s < 30.0
    assert robot.v == 0.0


def test_follow_path_replans_around_a_new_obstacle() -> None:
    events = []
    robot, world, mission = _setup(Pose2(2.2, 0.0, math.pi))
    mission.events = lambda e, f: events.append(e)
    PlanPathHome().tick_once()
    leaf = FollowPath()
    for _ in range(5):
        tick_once(leaf, robot, mission)
    # a box appears on the straight path between robot and home
    data = world.map.data.copy()
    res, (ox, oy) = world.map.resolution_m, world.map.origin_xy
    c0, c1 = int((0.9 - ox) / res), int((1.2 - ox) / res)
    r0, r1 = int((-0.6 - oy) / res), int((0.6 - oy) / res)
    data[r0:r1, c0:c1] = 100
    world.map = GridMap(data, res, (ox, oy))
    world.map_version += 1
    tick_until(leaf, robot, mission, max_ticks=800)
    assert leaf.status == Status.SUCCESS
    assert "replanned" in events
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.3


def test_explore_until_no_frontier_is_left() -> None:
    # known free 3 m x 3 m square in the middle of unknown space, walls on three sides:
    # the open side is a frontier; once the robot reached it (static fake map) it is
    # blacklisted and exploration is complete
    n, res = 120, 0.05
    data = np.full((n, n), -1, dtype=np.int8)
    data[30:90, 30:90] = 0
    data[30, 30:90] = data[89, 30:90] = data[30:90, 30] = 100
    grid = GridMap(data, res, (-3.0, -3.0))
    robot, _world, mission = _setup(Pose2(0.0, 0.0, 0.0), grid)
    leaf = Explore()
    leaf.setup()
    tick_until(leaf, robot, mission, max_ticks=1500)
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    assert mission.exploration_complete
    assert robot.pose.x > 0.8  # it drove towards the open (east) side
    assert robot.v == 0.0


def test_rewind_without_icp_retraces_the_keyframes() -> None:
    robot, world, mission = _setup(Pose2(0.0, 0.0, 0.0))
    # forward trajectory: 3 m east, then 2 m north (keyframes every 0.25 m)
    poses = [Pose2(0.25 * i, 0.0, 0.0) for i in range(13)]
    poses += [Pose2(3.0, 0.25 * i, math.pi / 2) for i in range(1, 9)]
    world.keyframes = [FakeKeyframe(i, 0.1 * i, p, p) for i, p in enumerate(poses)]
    robot.pose = poses[-1]
    leaf = RewindTrajectory(use_icp=False)
    events: list[tuple[str, dict]] = []
    mission.events = lambda name, fields: events.append((name, fields))
    trail = []
    tick_until(
        leaf,
        robot,
        mission,
        until=lambda: trail.append((robot.pose.x, robot.pose.y)) or leaf.status != Status.RUNNING,
        max_ticks=3000,
    )
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    assert mission.homing_mode == "rewind"
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.35  # rewind.d_max_m = 0.3 (+ a tick)
    # it went back along the L, not diagonally: every point near the forward path
    fwd = np.array([[p.x, p.y] for p in poses])
    d = [np.min(np.hypot(*(fwd - np.array(q)).T)) for q in trail]
    assert max(d) < 0.3
    assert mission.rewind_summary is not None and mission.rewind_summary["steps"] >= 4
    assert robot.v == 0.0
    # one event per waypoint, in order, with the reason of each
    steps = [f for name, f in events if name == "rewind_step"]
    assert len(steps) == mission.rewind_summary["steps"]
    assert [f["waypoint"] for f in steps] == sorted(f["waypoint"] for f in steps)
    assert all(f["reason"] == "icp disabled" and not f["accepted"] for f in steps)


def test_rewind_fails_without_keyframes() -> None:
    from planning.errors import PlanningInputError

    robot, _, _mission = _setup(Pose2())
    leaf = RewindTrajectory()
    with pytest.raises(PlanningInputError):
        leaf.tick_once()
    robot.stop()


def test_follow_path_with_monte_carlo_localization() -> None:
    robot, world, mission = _setup(Pose2(2.0, 1.5, math.pi))
    leaf, _ = _plan_then_follow(robot, world, mission, localization="mcl")
    assert leaf.status == Status.SUCCESS
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.45  # MCL estimate within ~0.15 m


def test_rewind_reports_stuck_and_continues_from_progress_when_re_entered() -> None:
    robot, world, mission = _setup(Pose2(0.0, 0.0, 0.0))
    poses = [Pose2(0.25 * i, 0.0, 0.0) for i in range(17)]  # 4 m east
    world.keyframes = [FakeKeyframe(i, 0.1 * i, p, p) for i, p in enumerate(poses)]
    robot.pose = poses[-1]
    leaf = RewindTrajectory(use_icp=False, stuck_timeout_s=3.0)
    tick_until(leaf, robot, mission, until=lambda: robot.pose.x < 2.2, max_ticks=600)
    reached = mission.rewind_progress.last_keyframe_id
    assert reached < 16
    free_step = robot.step
    robot.step = lambda dt: setattr(robot.clock, "t", robot.clock.t + dt)  # blocked
    tick_until(leaf, robot, mission, max_ticks=100)
    assert leaf.status == Status.FAILURE and "stuck" in leaf.feedback_message
    robot.step = free_step
    # a retry rewinds only what is left, from the last waypoint reached
    world.keyframes.append(FakeKeyframe(17, 9.9, robot.pose, robot.pose))  # new, not rewound
    leaf2 = RewindTrajectory(use_icp=False)
    tick_until(leaf2, robot, mission, max_ticks=1500)
    assert leaf2.status == Status.SUCCESS
    assert math.hypot(robot.pose.x, robot.pose.y) <= 0.35


def test_follow_path_around_a_wall_is_progress_even_when_moving_away_from_home() -> None:
    grid = room_grid()
    data = grid.data.copy()
    res, (ox, oy) = grid.resolution_m, grid.origin_xy
    c = int((0.75 - ox) / res)
    data[: int((1.5 - oy) / res), c : c + 3] = 100  # wall from the south side up to y = 1.5
    robot, _, mission = _setup(Pose2(1.5, -2.0, math.pi / 2), GridMap(data, res, (ox, oy)))
    PlanPathHome().tick_once()
    assert mission.plan_home is not None and mission.plan_home.length_m > 5.0
    # the first ~4 m lead away from the start: still progress along the path
    leaf = FollowPath(stuck_timeout_s=3.0)
    tick_until(leaf, robot, mission, max_ticks=1500)
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
