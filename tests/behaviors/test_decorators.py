"""RateLimit and MissionTimeout run on the mission clock, not the wall clock."""

from __future__ import annotations

from py_trees.common import Status

from behaviors.decorators import MissionTimeout, RateLimit, RateLimitParams, TimeoutParams
from behaviors.testing import FakeRobot, FakeWorld, StubLeaf, install_blackboard

S, F, R = Status.SUCCESS, Status.FAILURE, Status.RUNNING


def _setup():
    robot = FakeRobot()
    install_blackboard(robot, FakeWorld(robot))
    return robot


def test_rate_limit_ticks_child_once_per_period() -> None:
    robot = _setup()
    child = StubLeaf("check", [S, F, S])
    rl = RateLimit("every_10s", child, RateLimitParams(period_s=10.0))
    seen = []
    for _ in range(250):  # 25 s at 10 Hz
        rl.tick_once()
        seen.append(rl.status)
        robot.clock.t += 0.1
    assert child.ticks == 3  # t = 0, 10, 20
    assert seen[0] == S and seen[1] == S  # skipped ticks report the last result
    assert seen[100] == F and seen[150] == F and seen[200] == S


def test_rate_limit_keeps_ticking_a_running_child_and_counts_from_completion() -> None:
    robot = _setup()
    child = StubLeaf("slow", [R, R, S, R, S])
    rl = RateLimit("rl", child, RateLimitParams(hz=1.0, when_skipped="running"))
    statuses = []
    for _ in range(30):
        rl.tick_once()
        statuses.append((round(robot.clock.t, 1), rl.status, child.ticks))
        robot.clock.t += 0.1
    assert statuses[0][1:] == (R, 1) and statuses[2][1:] == (S, 3)
    assert statuses[3][1:] == (R, 3)  # skipped -> when_skipped
    # next tick of the child 1 s after its completion at t = 0.2
    first_again = next(t for t, _, n in statuses if n == 4)
    assert first_again == 1.2


def test_rate_limit_restarts_when_re_entered() -> None:
    robot = _setup()
    child = StubLeaf("c", [S])
    rl = RateLimit("rl", child, RateLimitParams(period_s=100.0))
    rl.tick_once()
    robot.clock.t += 1.0
    rl.tick_once()
    assert child.ticks == 1
    rl.stop(Status.INVALID)  # e.g. its parallel was restarted
    rl.tick_once()
    assert child.ticks == 2


def test_rate_limit_params_need_exactly_one_rate() -> None:
    import pytest
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        RateLimitParams()
    with pytest.raises(ValidationError):
        RateLimitParams(period_s=1.0, hz=2.0)


def test_mission_timeout_uses_the_mission_clock() -> None:
    robot = _setup()
    child = StubLeaf("forever", [R])
    to = MissionTimeout("to", child, TimeoutParams(duration_s=5.0))
    for _ in range(50):  # 5.0 s
        to.tick_once()
        assert to.status == R
        robot.clock.t += 0.1
    robot.clock.t += 0.1
    to.tick_once()
    assert to.status == F and child.status == Status.INVALID
    assert child.terminated[-1] == Status.INVALID
