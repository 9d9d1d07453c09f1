"""Structural tests of every shipped tree with stub leaves (py_trees style).

Each leaf is replaced by a `StubLeaf` with a scripted status sequence; after each tick the
status of EVERY node is asserted, INVALID for the ones not ticked or preempted.
"""

from __future__ import annotations

from py_trees.common import Status

from behaviors.loader import build, load_tree_spec
from behaviors.testing import FakeRobot, FakeWorld, install_blackboard, statuses, stub_factory

S, F, R, I = Status.SUCCESS, Status.FAILURE, Status.RUNNING, Status.INVALID  # noqa: E741

EXPLORE_LEAVES = ("exploration_budget_spent", "ExplorationComplete", "battery_low", "Explore")


def _tree(name: str, script: dict[str, list[Status]]):
    robot = FakeRobot()
    mission = install_blackboard(robot, FakeWorld(robot))
    factory, stubs = stub_factory(script)
    root = build(load_tree_spec(name), factory)
    root.setup_with_descendants()
    return root, stubs, robot, mission


def _tick(root, robot, dt: float = 0.1) -> dict[str, Status]:
    root.tick_once()
    robot.clock.t += dt
    return statuses(root)


def _expect(got: dict[str, Status], expected: dict[str, Status]) -> None:
    assert set(got) == set(expected), sorted(set(got) ^ set(expected))
    wrong = {k: (got[k], v) for k, v in expected.items() if got[k] != v}
    assert not wrong, wrong


DEFAULT_INVALID = {
    n: I
    for n in (
        "go_home",
        "already_home",
        "home_by_map",
        "PlanPathHome",
        "CheckPathConsistency",
        "FollowPath",
        "follow_and_monitor",
        "monitor_way_home",
        "every_10s",
        "recheck_path_if_planned",
        "no_path_home_now",
        "plan_home_homing",
        "check_path_homing",
        "VerifyArrival",
        "home_by_rewind",
        "diagnose_map",
        "recheck_map",
        "replan_if_possible",
        "plan_home_diagnose",
        "check_path_diagnose",
        "RewindTrajectory",
        "Stop",
    )
}
DIAGNOSED = {  # the map is re-checked (along the last plan when no new one) before rewinding
    "home_by_rewind": R,
    "diagnose_map": S,
    "recheck_map": F,
    "replan_if_possible": S,
    "plan_home_diagnose": F,
    "check_path_diagnose": F,
}
HOMING_MONITOR_OK = {
    "monitor_way_home": R,
    "every_10s": S,
    "recheck_path_if_planned": S,
    "no_path_home_now": F,
    "plan_home_homing": S,
    "check_path_homing": S,
}


def _default_exploring(monitor: dict[str, Status]) -> dict[str, Status]:
    return {
        "mission": R,
        "exploration_phase": R,
        "explore_and_monitor": R,
        "explore_until_done": R,
        "exploration_budget_spent": F,
        "turn_back": F,
        "ExplorationComplete": F,
        "battery_low": F,
        "Explore": R,
        "monitor_map": R,
        **monitor,
        **DEFAULT_INVALID,
    }


MONITOR_OK = {
    "every_20s": S,
    "check_path_if_planned": S,
    "no_path_home_yet": F,
    "plan_home_periodic": S,
    "check_path_periodic": S,
}
MONITOR_INVALID = {k: I for k in MONITOR_OK} | {"monitor_map": I}


def test_default_consistent_map_goes_home_by_map() -> None:
    root, stubs, robot, _ = _tree(
        "default",
        {
            "exploration_budget_spent": [F, F, S],
            "Explore": [R],
            "plan_home_periodic": [S],
            "check_path_periodic": [S],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [S],
            "FollowPath": [R, S],
            "plan_home_homing": [S],
            "check_path_homing": [S],
            "VerifyArrival": [S],
            "Stop": [S],
        },
    )
    _expect(_tick(root, robot), _default_exploring(MONITOR_OK))
    # within the 20 s period: the check is not ticked again, the monitor keeps running
    _expect(_tick(root, robot), _default_exploring(MONITOR_OK))
    assert stubs["check_path_periodic"].ticks == 1
    # budget spent: Explore preempted (INVALID), monitor stopped, homing starts at once
    got = _tick(root, robot)
    _expect(
        got,
        {
            "mission": R,
            "exploration_phase": S,
            "explore_and_monitor": S,
            "explore_until_done": S,
            "exploration_budget_spent": S,
            "turn_back": I,
            "ExplorationComplete": I,
            "battery_low": I,
            "Explore": I,
            **MONITOR_INVALID,
            "go_home": R,
            "already_home": F,
            "home_by_map": R,
            "PlanPathHome": S,
            "CheckPathConsistency": S,
            "FollowPath": R,
            "follow_and_monitor": R,
            **HOMING_MONITOR_OK,
            "VerifyArrival": I,
            **{k: I for k in DIAGNOSED},
            "RewindTrajectory": I,
            "Stop": I,
        },
    )
    assert stubs["Explore"].terminated[-1] == I
    got = _tick(root, robot)
    assert got["mission"] == S and got["go_home"] == S and got["home_by_map"] == S
    assert got["RewindTrajectory"] == I and got["Stop"] == S and got["FollowPath"] == S
    assert got["VerifyArrival"] == S  # the map's "home" checked with the first keyframe


def test_default_arrival_check_finding_the_start_elsewhere_hands_over_to_rewind() -> None:
    root, stubs, robot, _ = _tree(
        "default",
        {
            "exploration_budget_spent": [S],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [S],
            "FollowPath": [R, S],
            "plan_home_homing": [S],
            "check_path_homing": [S],
            "VerifyArrival": [F],  # the start is not where the map says
            "RewindTrajectory": [R, S],
            "Stop": [S],
        },
    )
    got = _tick(root, robot)
    assert got["FollowPath"] == R and got["VerifyArrival"] == I
    got = _tick(root, robot)
    assert got["FollowPath"] == S and got["VerifyArrival"] == F and got["home_by_map"] == F
    assert got["RewindTrajectory"] == R and got["go_home"] == R
    got = _tick(root, robot)
    assert got["mission"] == S and got["RewindTrajectory"] == S and got["Stop"] == S
    assert stubs["VerifyArrival"].ticks == 1


def test_default_monitor_detects_inconsistency_and_rewinds() -> None:
    root, stubs, robot, _ = _tree(
        "default",
        {
            "Explore": [R],
            "plan_home_periodic": [S],
            "check_path_periodic": [S, F],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [F],
            "RewindTrajectory": [R, S],
            "Stop": [S],
        },
    )
    _expect(_tick(root, robot, dt=25.0), _default_exploring(MONITOR_OK))
    got = _tick(root, robot)  # period elapsed: the second check fails
    _expect(
        got,
        {
            "mission": R,
            "exploration_phase": S,
            "explore_and_monitor": F,
            "explore_until_done": I,
            "exploration_budget_spent": I,
            "turn_back": I,
            "ExplorationComplete": I,
            "battery_low": I,
            "Explore": I,
            "monitor_map": F,
            "every_20s": F,
            "check_path_if_planned": F,
            "no_path_home_yet": F,
            "plan_home_periodic": S,
            "check_path_periodic": F,
            "go_home": R,
            "already_home": F,
            "home_by_map": F,
            "PlanPathHome": S,
            "CheckPathConsistency": F,
            "FollowPath": I,
            "follow_and_monitor": I,
            **{k: I for k in HOMING_MONITOR_OK},
            "VerifyArrival": I,
            **DIAGNOSED,
            "RewindTrajectory": R,
            "Stop": I,
        },
    )
    assert stubs["check_path_periodic"].ticks == 2
    got = _tick(root, robot)
    assert got["mission"] == S and got["RewindTrajectory"] == S and got["FollowPath"] == I


def test_default_rewind_is_the_fallback_when_the_map_return_fails() -> None:
    root, _, robot, _ = _tree(
        "default",
        {
            "ExplorationComplete": [S],
            "plan_home_periodic": [F],  # no path home on the map yet: the check is skipped
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [S],
            "FollowPath": [R, F],
            "RewindTrajectory": [R, S],
            "Stop": [S],
        },
    )
    got = _tick(root, robot)
    assert got["ExplorationComplete"] == S and got["Explore"] == I
    assert got["no_path_home_yet"] == I and got["check_path_periodic"] == I  # stopped
    assert got["FollowPath"] == R and got["RewindTrajectory"] == I
    got = _tick(root, robot)
    assert got["FollowPath"] == F and got["home_by_map"] == F and got["RewindTrajectory"] == R
    got = _tick(root, robot)
    assert got["mission"] == S and got["go_home"] == S and got["Stop"] == S


def test_default_map_turning_inconsistent_on_the_way_home_hands_over_to_rewind() -> None:
    root, stubs, robot, _ = _tree(
        "default",
        {
            "exploration_budget_spent": [S],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [S],
            "FollowPath": [R],
            "plan_home_homing": [S],
            "check_path_homing": [S, F],
            "RewindTrajectory": [R, S],
            "Stop": [S],
        },
    )
    got = _tick(root, robot)
    assert got["FollowPath"] == R and got["check_path_homing"] == S
    for _ in range(99):  # 9.9 s: the homing monitor waits for its period
        got = _tick(root, robot)
        assert got["FollowPath"] == R and got["RewindTrajectory"] == I
    assert stubs["check_path_homing"].ticks == 1
    got = _tick(root, robot)  # 10 s: the re-check finds the way home inconsistent
    assert got["check_path_homing"] == F and got["monitor_way_home"] == F
    assert got["follow_and_monitor"] == F and got["home_by_map"] == F
    assert got["FollowPath"] == I and stubs["FollowPath"].terminated[-1] == I  # preempted
    assert got["RewindTrajectory"] == R
    got = _tick(root, robot)
    assert got["mission"] == S and got["RewindTrajectory"] == S


def test_default_already_home_skips_homing() -> None:
    root, _, robot, _ = _tree(
        "default",
        {
            "ExplorationComplete": [S],
            "plan_home_periodic": [S],
            "check_path_periodic": [S],
            "already_home": [S],
            "Stop": [S],
        },
    )
    got = _tick(root, robot)
    assert got["mission"] == S and got["go_home"] == S and got["already_home"] == S
    assert got["home_by_map"] == I and got["RewindTrajectory"] == I


def _paper_expected(**override: Status) -> dict[str, Status]:
    base = {
        "mission": R,
        "exploration_phase": S,
        "explore_until_done": S,
        "exploration_budget_spent": S,
        "ExplorationComplete": I,
        "battery_low": I,
        "Explore": I,
        "go_home": R,
        "already_home": F,
        "home_by_map": I,
        "PlanPathHome": I,
        "CheckPathConsistency": I,
        "FollowPath": I,
        "home_by_rewind": I,
        "map_inconsistent": I,
        "PathHomeConsistent": I,
        "RewindTrajectory": I,
        "Stop": I,
    }
    base.update(override)
    return base


def test_paper_inconsistent_map_rewinds() -> None:
    root, _, robot, _ = _tree(
        "paper",
        {
            "exploration_budget_spent": [S],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [F],
            "PathHomeConsistent": [F],
            "RewindTrajectory": [R, S],
            "Stop": [S],
        },
    )
    _expect(
        _tick(root, robot),
        _paper_expected(
            home_by_map=F,
            PlanPathHome=S,
            CheckPathConsistency=F,
            home_by_rewind=R,
            map_inconsistent=S,
            PathHomeConsistent=F,
            RewindTrajectory=R,
        ),
    )
    got = _tick(root, robot)
    assert got["mission"] == S and got["home_by_rewind"] == S and got["Stop"] == S


def test_paper_has_no_fallback_after_a_consistent_check() -> None:
    root, _, robot, _ = _tree(
        "paper",
        {
            "exploration_budget_spent": [S],
            "already_home": [F],
            "PlanPathHome": [S],
            "CheckPathConsistency": [S],
            "FollowPath": [R, F],
            "PathHomeConsistent": [S],
            "RewindTrajectory": [S],
        },
    )
    _expect(
        _tick(root, robot),
        _paper_expected(home_by_map=R, PlanPathHome=S, CheckPathConsistency=S, FollowPath=R),
    )
    got = _tick(root, robot)
    _expect(
        got,
        _paper_expected(
            mission=F,
            go_home=F,
            home_by_map=F,
            PlanPathHome=S,
            CheckPathConsistency=S,
            FollowPath=F,
            home_by_rewind=F,
            map_inconsistent=F,
            PathHomeConsistent=S,
            already_home=I,  # reset by py_trees when the memory selector fails
            Stop=I,
        ),
    )
    assert root.children[1].children[2].children[1].status == I  # rewind never ran


def test_map_only_never_checks_nor_rewinds() -> None:
    root, _, robot, _ = _tree(
        "map_only",
        {
            "Explore": [R, S],
            "already_home": [F],
            "PlanPathHome": [S],
            "FollowPath": [S],
            "Stop": [S],
        },
    )
    got = _tick(root, robot)
    assert got["Explore"] == R and got["go_home"] == I
    got = _tick(root, robot)  # Explore reports exploration complete
    _expect(
        got,
        {
            "mission": S,
            "exploration_phase": S,
            "explore_until_done": S,
            "exploration_budget_spent": F,
            "ExplorationComplete": F,
            "battery_low": F,
            "Explore": S,
            "go_home": S,
            "already_home": F,
            "home_by_map": S,
            "PlanPathHome": S,
            "FollowPath": S,
            "Stop": S,
        },
    )


def test_rewind_only_rewinds_after_a_failed_exploration() -> None:
    root, _, robot, _ = _tree(
        "rewind_only",
        {"Explore": [F], "already_home": [F], "RewindTrajectory": [R, R, S], "Stop": [S]},
    )
    got = _tick(root, robot)
    _expect(
        got,
        {
            "mission": R,
            "exploration_phase": S,  # failure_is_success: a failed exploration still homes
            "explore_until_done": F,
            "exploration_budget_spent": F,
            "ExplorationComplete": F,
            "battery_low": F,
            "Explore": F,
            "go_home": R,
            "already_home": F,
            "RewindTrajectory": R,
            "Stop": I,
        },
    )
    _tick(root, robot)
    got = _tick(root, robot)
    assert got["mission"] == S and got["RewindTrajectory"] == S and got["Stop"] == S


def test_real_leaves_of_every_tree_are_registered_behaviours() -> None:
    from behaviors.base import AriadneBehaviour
    from behaviors.loader import shipped_trees

    for name in shipped_trees():
        for node in build(load_tree_spec(name)).iterate():
            if not node.children:
                assert isinstance(node, AriadneBehaviour), (name, node.name)
