"""Condition leaves alone on a fake blackboard: SUCCESS/FAILURE, never RUNNING."""

from __future__ import annotations

import pytest
from py_trees.common import Status

from behaviors.conditions import (
    BatteryBelow,
    ExplorationComplete,
    ExplorationStuck,
    IsHome,
    MissionTimeExceeded,
    PathHomeConsistent,
    TurnBackDue,
)
from behaviors.context import ConsistencyRecord
from behaviors.registry import behaviours
from behaviors.testing import FakeKeyframe, FakeRobot, FakeWorld, install_blackboard
from perception.geometry import Pose2


@pytest.fixture
def setup():
    robot = FakeRobot()
    world = FakeWorld(robot)
    mission = install_blackboard(robot, world)
    return robot, world, mission


def _tick(node) -> Status:
    node.tick_once()
    assert node.status != Status.RUNNING
    assert node.feedback_message
    return node.status


def test_is_home_uses_tolerance_and_rewind_pose(setup) -> None:
    robot, _, mission = setup
    leaf = IsHome(tolerance_m=0.5)
    robot.pose = Pose2(0.3, 0.3, 1.0)
    assert _tick(leaf) == Status.SUCCESS  # 0.42 m
    robot.pose = Pose2(0.5, 0.3, 0.0)
    assert _tick(leaf) == Status.FAILURE  # 0.58 m
    # while rewinding the ICP-corrected pose counts, not the (broken) SLAM pose
    mission.homing_mode = "rewind"
    mission.rewind_pose = Pose2(0.1, 0.0, 0.0)
    assert _tick(leaf) == Status.SUCCESS
    assert _tick(IsHome()) == Status.SUCCESS  # default executive.home_tolerance_m = 0.3


def test_mission_time_budgets(setup) -> None:
    robot, _, mission = setup
    mission.start_time_s = 10.0
    robot.clock.t = 10.0 + 299.9
    explore = MissionTimeExceeded(budget="explore")  # executive.explore_time_s = 300
    total = MissionTimeExceeded(budget="mission")
    explicit = MissionTimeExceeded(limit_s=100.0)
    assert _tick(explore) == Status.FAILURE
    assert _tick(total) == Status.FAILURE
    assert _tick(explicit) == Status.SUCCESS
    robot.clock.t = 10.0 + 300.0
    assert _tick(explore) == Status.SUCCESS


def test_turn_back_when_a_rewind_no_longer_fits(setup) -> None:
    robot, world, mission = setup
    # a 100 m straight out (a keyframe every 0.25 m) and a turn on the spot at its end: 101
    # waypoints 1 m apart, then 9 turns of 0.2 rad: 100 m / 0.4 m/s + 1.8 rad x 3.2 s/rad
    for i in range(401):
        p = Pose2(0.25 * i, 0.0, 0.0)
        world.keyframes.append(FakeKeyframe(i, 0.1 * i, p, p, None, None))
    for k in range(1, 10):
        p = Pose2(100.0, 0.0, 0.2 * k)
        world.keyframes.append(FakeKeyframe(400 + k, 40.0 + k, p, p, None, None))
    leaf = TurnBackDue(margin=1.2, reserve_s=20.0, period_s=5.0)  # needs 326.912 s
    seen: list[tuple[str, dict]] = []
    mission.events = lambda event, fields: seen.append((event, fields))
    robot.clock.t = 1800.0 - 328.0  # executive.mission_time_limit_s = 1800
    assert _tick(leaf) == Status.FAILURE
    assert leaf.feedback_message == (
        "1 s of exploration left before turning back (by the mission's time limit)"
    )
    robot.clock.t = 1800.0 - 326.0
    assert _tick(leaf) == Status.SUCCESS
    assert "110 waypoints (100 m, 2 rad of turns on the spot) needs 327 s, 326 s left by the" in (
        leaf.feedback_message
    )
    (ev,) = [e for e in seen if e[0] == "turn_back"]  # logged once
    assert ev[1]["rewind"] == {
        "duration_s": 255.8,
        "waypoints": 110,
        "distance_m": 100.0,
        "turn_in_place_rad": 1.8,
    }
    assert _tick(leaf) == Status.SUCCESS
    assert len([e for e in seen if e[0] == "turn_back"]) == 1


def test_turn_back_reestimates_only_every_period(setup) -> None:
    robot, world, _ = setup
    p0 = Pose2()
    world.keyframes.append(FakeKeyframe(0, 0.0, p0, p0, None, None))
    leaf = TurnBackDue(margin=1.0, reserve_s=0.0, period_s=5.0)
    robot.clock.t = 100.0
    assert _tick(leaf) == Status.FAILURE  # nothing to rewind: 1700 s left
    far = Pose2(340.0, 0.0, 0.0)  # 850 s of rewind (340 m at 0.4 m/s) appear at once
    world.keyframes.append(FakeKeyframe(1, 101.0, far, far, None, None))
    robot.clock.t = 104.9
    assert _tick(leaf) == Status.FAILURE  # the cached estimate (0 s)
    robot.clock.t = 105.0
    assert _tick(leaf) == Status.FAILURE  # re-estimated: 850 s needed, 1695 s left
    robot.clock.t = 1000.0
    assert _tick(leaf) == Status.SUCCESS  # 850 s needed, 800 s left


def test_turn_back_by_the_battery_drain_measured(setup) -> None:
    robot, world, mission = setup
    p0, far = Pose2(), Pose2(40.0, 0.0, 0.0)  # 100 s of rewind (40 m at 0.4 m/s)
    world.keyframes += [FakeKeyframe(0, 0.0, p0, p0, None, None)]
    world.keyframes += [FakeKeyframe(1, 1.0, far, far, None, None)]
    leaf = TurnBackDue(margin=1.0, reserve_s=0.0, battery_reserve=0.2, battery_min_s=60.0)

    def at(t: float, charge: float) -> Status:
        robot.clock.t = t
        mission.observation = robot.read()
        mission.observation.extras["battery_fraction"] = charge
        return _tick(leaf)

    assert at(0.0, 1.0) == Status.FAILURE  # the first reading: no rate yet
    assert at(59.0, 0.9) == Status.FAILURE and "(by the mission's time limit)" in (
        leaf.feedback_message
    )
    # 0.3 of the charge in 180 s: (0.7 - 0.2) / (0.3 / 180) = 300 s of battery left, then 0
    assert at(180.0, 0.7) == Status.FAILURE
    assert leaf.feedback_message == (
        "200 s of exploration left before turning back (by the battery)"
    )
    assert at(240.0, 0.5) == Status.FAILURE  # 0.3 / (0.5 / 240) = 144 s left
    assert at(300.0, 0.35) == Status.SUCCESS  # 0.15 / (0.65 / 300) = 69 s < the 100 s
    assert "left by the battery" in leaf.feedback_message


def test_battery_below(setup) -> None:
    robot, _, mission = setup
    leaf = BatteryBelow(fraction=0.25)
    robot.battery_fraction = 0.2
    mission.observation = robot.read()
    assert _tick(leaf) == Status.SUCCESS
    robot.battery_fraction = 0.3
    mission.observation = robot.read()
    assert _tick(leaf) == Status.FAILURE
    robot.battery_fraction = None
    mission.observation = robot.read()
    assert _tick(leaf) == Status.FAILURE and "no battery" in leaf.feedback_message


def test_exploration_complete_and_resumed(setup) -> None:
    _, _, mission = setup
    leaf = ExplorationComplete()
    assert _tick(leaf) == Status.FAILURE
    mission.exploration_complete = True
    assert _tick(leaf) == Status.SUCCESS
    mission.exploration_complete = False
    mission.exploration_ended = True
    assert _tick(leaf) == Status.SUCCESS


def test_exploration_stuck_is_not_complete(setup) -> None:
    _, _, mission = setup
    stuck, complete = ExplorationStuck(), ExplorationComplete()
    assert _tick(stuck) == Status.FAILURE and "no outcome" in stuck.feedback_message
    mission.exploration_outcome = "stuck"
    assert _tick(stuck) == Status.SUCCESS
    assert _tick(complete) == Status.FAILURE  # stuck is not "nothing left to explore"
    mission.exploration_outcome, mission.exploration_complete = "complete", True
    assert _tick(stuck) == Status.FAILURE and _tick(complete) == Status.SUCCESS


def test_path_home_consistent(setup) -> None:
    robot, _, mission = setup
    leaf = PathHomeConsistent(max_age_s=5.0)
    assert _tick(leaf) == Status.FAILURE  # no check yet
    mission.consistency_checks.append(
        ConsistencyRecord(t=0.0, consistent=True, scans=12, time_s=0.01)
    )
    assert _tick(leaf) == Status.SUCCESS
    robot.clock.t = 6.0
    assert _tick(leaf) == Status.FAILURE and "old" in leaf.feedback_message
    mission.consistency_checks.append(
        ConsistencyRecord(t=6.0, consistent=False, scans=30, time_s=0.02)
    )
    assert _tick(leaf) == Status.FAILURE and "INCONSISTENT" in leaf.feedback_message


def test_every_behaviour_documents_its_contract() -> None:
    for name, cls in behaviours().items():
        doc = cls.__doc__ or ""
        assert "SUCCESS" in doc and "FAILURE" in doc, name
        assert "Reads" in doc or "reads" in doc, name
        assert cls.Params.model_config.get("extra") == "forbid", name
        # nothing heavy in __init__: constructing with defaults needs no blackboard entries
        cls()


def test_unknown_parameter_rejected_by_constructor() -> None:
    with pytest.raises(ValueError):
        IsHome(tolerance=1.0)
