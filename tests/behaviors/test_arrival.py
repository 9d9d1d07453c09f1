"""The arrival check (`VerifyArrival`, `planning.arrival`) on `FakeRobot`'s walls with real
scan matching and Open3D ICP: a map that says "home" while the start is elsewhere (issue
15's catacomb mission: a false loop closure bent the map along a tunnel, the map return
ended 1.23 m off and was reported home).
"""

from __future__ import annotations

import math

import pytest
from py_trees.common import Status

from behaviors.arrival import VerifyArrival
from behaviors.loader import tree_from_text
from behaviors.testing import (
    FakeRobot,
    FakeWorld,
    Segment,
    box_walls,
    default_config,
    install_blackboard,
    tick_until,
)
from mission.config import AriadneConfig
from mission.executive import Executive
from perception.geometry import Pose2
from planning.arrival import ArrivalVerdict
from planning.rewind import PATH_KEYFRAME_ID0


def junction() -> list[Segment]:
    """Start at (0, 0) facing +x at a T-junction: a 1.4 m gallery along x (y = -0.7..0.7)
    from x = -1.2 to 5, a side gallery going -y from x = 1.0..2.4, a crate and a pillar."""
    return [
        ((-1.2, 0.7), (5.0, 0.7)),
        ((-1.2, -0.7), (1.0, -0.7)),
        ((1.0, -0.7), (1.0, -4.0)),
        ((2.4, -0.7), (5.0, -0.7)),
        ((2.4, -0.7), (2.4, -4.0)),
        ((1.0, -4.0), (2.4, -4.0)),
        ((-1.2, -0.7), (-1.2, 0.7)),
        ((5.0, -0.7), (5.0, 0.7)),
        *box_walls(3.5, 0.45, 0.2),
        *box_walls(1.9, -2.5, 0.15),
    ]


def robot_at_start(walls: list[Segment]) -> tuple[FakeRobot, FakeWorld]:
    """The first keyframe (cloud and scan) recorded at the start, then the robot elsewhere."""
    robot = FakeRobot(Pose2(), walls=walls)
    world = FakeWorld(robot)
    world.update(robot.read())
    assert len(world.keyframes) == 1 and world.keyframes[0].cloud is not None
    return robot, world


def check(robot: FakeRobot, world: FakeWorld) -> tuple[VerifyArrival, object]:
    mission = install_blackboard(robot, world, default_config())
    leaf = VerifyArrival()
    leaf.setup()
    tick_until(leaf, robot, mission, max_ticks=300)
    return leaf, mission


def test_a_start_where_the_map_says_is_confirmed() -> None:
    robot, world = robot_at_start(junction())
    robot.pose = Pose2(0.12, -0.08, 0.6)  # 0.14 m off, facing elsewhere
    leaf, mission = check(robot, world)
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    c = mission.arrival_checks[-1]  # type: ignore[attr-defined]
    assert c.verdict == ArrivalVerdict.CONFIRMED and c.accepted and not c.partial
    assert c.offset_m == pytest.approx(0.144, abs=0.03)
    assert c.discrepancy_m <= 0.03  # the map is right here
    # it turned to the start's heading first, so the cameras saw what the first keyframe saw
    assert abs(robot.pose.theta) <= math.radians(6.0)
    assert c.fitness >= 0.8
    # the clouds' ICP (point-to-plane, Open3D) and the scans' agree: both were accepted
    by_method = {d["method"]: d for d in c.candidates if d["accepted"]}
    assert set(by_method) == {"scan", "cloud"}
    assert Pose2(*by_method["cloud"]["delta"]).distance_to(c.measured_pose) <= 0.03


def test_an_offset_start_is_measured_and_handed_to_the_rewind() -> None:
    robot, world = robot_at_start(junction())
    # a false loop closure moved the map: it says 0.1 m from home, truly 1.3 m down the
    # side gallery, facing back up it
    robot.pose = Pose2(1.7, -1.3, 1.5)
    truth = Pose2(1.7, -1.3, 0.0)  # after the turn to the start's heading
    world.T_map_odom = Pose2(0.1 - 1.7, 0.0 + 1.3, 0.0)  # the map: (0.1, 0.0)
    leaf, mission = check(robot, world)
    assert leaf.status == Status.FAILURE
    assert "not where the map says" in leaf.feedback_message
    c = mission.arrival_checks[-1]  # type: ignore[attr-defined]
    assert c.verdict == ArrivalVerdict.OFFSET and c.accepted
    assert c.measured_pose.distance_to(truth) <= 0.05
    assert abs(c.measured_pose.theta - robot.pose.theta) <= math.radians(2.0)
    assert c.offset_m == pytest.approx(math.hypot(1.7, 1.3), abs=0.05)
    assert c.map_offset_m <= 0.15 and c.discrepancy_m >= 1.5
    # the rewind that follows starts from the measured pose, not the map's
    assert mission.rewind_progress.correction is not None
    corr = Pose2(*mission.rewind_progress.correction)
    assert (corr @ robot.pose).distance_to(c.measured_pose) <= 1e-9
    d = c.to_dict()
    assert d["verdict"] == "offset" and d["offset_m"] == pytest.approx(c.offset_m)
    assert {"fitness", "accepted", "discrepancy_m", "measured_pose"} <= set(d)


def test_a_featureless_corridor_cannot_confirm_the_position_along_it() -> None:
    walls: list[Segment] = [((-2.0, 0.7), (12.0, 0.7)), ((-2.0, -0.7), (12.0, -0.7))]
    robot, world = robot_at_start(walls)
    robot.pose = Pose2(1.0, 0.0, 0.0)  # 1 m along the corridor; the map says home
    world.T_map_odom = Pose2(-1.0, 0.0, 0.0)
    leaf, mission = check(robot, world)
    c = mission.arrival_checks[-1]  # type: ignore[attr-defined]
    # neither "home" nor "1 m off": the corridor does not tell
    assert c.verdict == ArrivalVerdict.UNVERIFIED
    assert leaf.status == Status.SUCCESS and "unverified" in leaf.feedback_message


def test_the_mission_result_carries_the_check_and_the_rewind_finishes_home() -> None:
    """Executive + a tree that checks the arrival and rewinds when the start is elsewhere."""
    robot, world = robot_at_start(junction())
    # the way out (recorded keyframes), then the map return that ends beside the start
    for x in (0.5, 1.0, 1.7):
        robot.pose = Pose2(x, 0.0, 0.0)
        robot._next_cloud = 0.0
        world.update(robot.read())
    robot.pose = Pose2(1.7, -1.3, 1.5)  # down the side gallery: off the way out
    robot.clock.t = 10.0  # the map return took until now
    world.T_map_odom = Pose2(0.1 - 1.7, 1.3, 0.0)
    tree = tree_from_text(
        """
sequence:
  name: mission
  memory: true
  children:
    - selector:
        name: go_home
        memory: true
        children:
          - VerifyArrival: {}
          - RewindTrajectory: {}
    - Stop: {}
"""
    )
    cfg = AriadneConfig()  # the executive reads the whole configuration
    executive = Executive(cfg, tree, robot, world)
    executive.mission.start_homing("map", reason="test: the map return just ended")
    executive.mission.homing_started_s = 5.0
    result = executive.run()
    assert result.outcome == "home", result.reason
    assert result.homing_mode == "rewind"
    [a] = result.arrival
    assert a["verdict"] == "offset" and a["accepted"] is True
    assert a["offset_m"] == pytest.approx(math.hypot(1.7, 1.3), abs=0.05)
    assert a["fitness"] >= 0.4 and a["measured_pose"] is not None
    assert any(d["method"] == "cloud" and d["accepted"] for d in a["candidates"])
    # no recorded keyframe leads from there: the rewind drove the way the arrival check
    # planned on its local map of the two scans, round the corner of the junction (a
    # straight line home would cut it), and finished the last part: truly home, though the
    # map still says otherwise
    assert len(executive.mission.rewind_progress.finish_path or []) >= 10
    rewinder = next(n for n in executive.root.iterate() if n.name == "RewindTrajectory")
    ids = [row.keyframe_id for row in rewinder._rewinder.report]  # type: ignore[attr-defined]
    assert ids[-1] == 0 and any(i >= PATH_KEYFRAME_ID0 for i in ids)
    assert math.hypot(robot.pose.x, robot.pose.y) <= cfg.rewind.d_max_m
    assert robot.collisions == 0 and robot.min_clearance_m >= robot.radius_m + 0.05


def test_an_icp_that_slid_along_a_corridor_loses_to_the_pose_both_sensors_fit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Seen in the office demo: the clouds' ICP, started at the right pose, converged 0.3 m
    along the corridor to a worse fit and still passed its guards. Every accepted pose is
    scored by how well both sensors fit there; the slid one loses."""
    import planning.arrival as arrival
    from perception.geometry import se3_to_se2

    real = arrival.register

    def sliding(src, tgt, T_init, cfg):  # type: ignore[no-untyped-def]
        res = real(src, tgt, T_init, cfg)
        res.delta = se3_to_se2(T_init) @ Pose2(0.3, 0.0, 0.0)  # slid, "accepted"
        res.accepted = True
        return res

    monkeypatch.setattr(arrival, "register", sliding)
    robot, world = robot_at_start(junction())
    robot.pose = Pose2(0.12, -0.08, 0.0)
    _, mission = check(robot, world)
    c = mission.arrival_checks[-1]  # type: ignore[attr-defined]
    assert c.verdict == ArrivalVerdict.CONFIRMED, c.reason
    assert c.measured_pose.distance_to(robot.pose) <= 0.03
    scored = {d["method"]: d["score"] for d in c.candidates if d["accepted"] and d["from"] == "map"}
    assert scored["scan"] > scored["cloud"] + 0.15
