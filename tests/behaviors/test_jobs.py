"""Long leaf work off the tick thread (behaviors.jobs): the runner, and the leaves that use
it (CheckPathConsistency, PlanPathHome) pre-empted, failing and in lock-step."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from behaviors.context import PlanHome
from behaviors.homing import CheckPathConsistency, PlanPathHome
from behaviors.jobs import CancelToken, JobCancelled, JobRunner, JobState
from behaviors.testing import FakeRobot, FakeWorld, StubLeaf, install_blackboard
from perception.geometry import Pose2

WAIT_S = 10.0  # generous bound on thread hand-overs (never reached when things work)


def _wait(cond, timeout_s: float = WAIT_S) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout_s, "timed out"
        time.sleep(0.001)


# --- the runner -------------------------------------------------------------------------------
def test_lockstep_jobs_run_at_submission_and_come_due_at_a_fixed_tick() -> None:
    runner = JobRunner("lockstep", delay_ticks=2)
    ran: list[int] = []
    job = runner.submit("x", lambda token: ran.append(runner.tick) or 42)
    assert ran == [0]  # computed at once, from the inputs of the submitting tick
    assert not job.done() and job.state is JobState.PENDING
    runner.advance()
    assert not job.done()
    runner.advance()
    assert job.done() and job.result() == 42
    now = JobRunner("lockstep").submit("y", lambda token: "same tick")
    assert now.done() and now.result() == "same tick"


def test_threaded_job_delivers_its_result_and_its_exception() -> None:
    runner = JobRunner("threads")
    go = threading.Event()
    job = runner.submit("slow", lambda token: go.wait(WAIT_S) and 7)
    assert not job.done()
    go.set()
    _wait(job.done)
    assert job.result() == 7 and job.state is JobState.DONE

    def boom(token: CancelToken) -> None:
        raise ValueError("kernel exploded")

    bad = runner.submit("bad", boom)
    _wait(bad.done)
    assert bad.state is JobState.FAILED
    with pytest.raises(ValueError, match="kernel exploded"):
        bad.result()
    runner.shutdown()


def test_cancelled_job_stops_cooperatively_and_its_late_result_is_dropped() -> None:
    runner = JobRunner("threads")
    started, release = threading.Event(), threading.Event()
    stages: list[str] = []

    def work(token: CancelToken) -> str:
        started.set()
        release.wait(WAIT_S)
        stages.append("stage 1")
        token.check()  # between stages: stops here once cancelled
        stages.append("stage 2")
        return "result"

    job = runner.submit("two stages", work)
    started.wait(WAIT_S)
    runner.cancel(job)
    release.set()
    _wait(lambda: job.finished_s is not None)
    assert stages == ["stage 1"] and job.state is JobState.CANCELLED
    with pytest.raises(JobCancelled):
        job.result()
    # a job that finishes after its cancellation: the result is never delivered
    started2, release2 = threading.Event(), threading.Event()

    def late_value(token: CancelToken) -> str:
        started2.set()
        release2.wait(WAIT_S)
        return "late value"  # never looks at the token

    late = runner.submit("late", late_value)
    started2.wait(WAIT_S)
    runner.cancel(late)
    release2.set()
    _wait(lambda: late.finished_s is not None)
    assert late.state is JobState.CANCELLED and runner.cancelled == 2
    with pytest.raises(JobCancelled):
        late.result()
    runner.shutdown()


# --- leaves ------------------------------------------------------------------------------------
class _Gate:
    """A stand-in for check_consistency that blocks until released (then returns or raises)."""

    def __init__(self, error: Exception | None = None) -> None:
        self.entered, self.release = threading.Event(), threading.Event()
        self.error = error
        self.finished = threading.Event()

    def __call__(self, *args: Any, cancel=None, **kw: Any) -> Any:
        self.entered.set()
        self.release.wait(WAIT_S)
        try:
            if self.error is not None:
                raise self.error
            if cancel is not None:
                cancel()  # the real test checks between its stages
            return _Result()
        finally:
            self.finished.set()


class _Result:
    consistent, scans, pairs_tested, pairs_failed, inconsistent_scans, time_s = (
        True, 7, 12, 0, [], 0.6,
    )  # fmt: skip


def _threaded_mission(monkeypatch, gate: _Gate):
    import perception.consistency as consistency

    monkeypatch.setattr(consistency, "check_consistency", gate)
    robot = FakeRobot(Pose2(1.0, 0.0, 0.0))
    mission = install_blackboard(robot, FakeWorld(robot))
    mission.jobs = JobRunner("threads")
    mission.plan_home = PlanHome(np.array([[1.0, 0.0], [0.0, 0.0]]), 1.0, 0.0, 0)
    return mission


def test_preempted_check_returns_invalid_its_job_is_cancelled_and_the_result_not_applied(
    monkeypatch,
) -> None:
    gate = _Gate()
    mission = _threaded_mission(monkeypatch, gate)
    check = CheckPathConsistency(name="check")
    urgent = StubLeaf("urgent", [Status.FAILURE, Status.SUCCESS])
    root = py_trees.composites.Selector("root", memory=False, children=[urgent, check])
    root.tick_once()  # urgent fails: the check starts its job and keeps the tree running
    assert (root.status, urgent.status, check.status) == (
        Status.RUNNING, Status.FAILURE, Status.RUNNING,
    )  # fmt: skip
    gate.entered.wait(WAIT_S)
    job = mission.jobs.active()[0]
    assert "check" in check.feedback_message
    root.tick_once()  # urgent succeeds: the check is pre-empted while its test runs
    assert (root.status, urgent.status, check.status) == (
        Status.SUCCESS, Status.SUCCESS, Status.INVALID,
    )  # fmt: skip
    assert job.token.cancelled and check.job is None
    gate.release.set()
    gate.finished.wait(WAIT_S)
    _wait(lambda: job.finished_s is not None)
    assert job.state is JobState.CANCELLED
    assert mission.consistency_checks == []  # the late result was not applied
    mission.jobs.shutdown()


def test_a_check_whose_job_raises_fails_with_the_reason(monkeypatch) -> None:
    gate = _Gate(error=RuntimeError("out of memory in the pair kernel"))
    mission = _threaded_mission(monkeypatch, gate)
    events: list[tuple[str, dict]] = []
    mission.events = lambda name, fields: events.append((name, fields))
    check = CheckPathConsistency()
    check.tick_once()
    assert check.status == Status.RUNNING
    gate.release.set()
    _wait(lambda: not mission.jobs.active())
    check.tick_once()
    assert check.status == Status.FAILURE
    assert check.feedback_message == (
        "consistency check failed: RuntimeError: out of memory in the pair kernel"
    )
    assert events[-1] == (
        "consistency_check_error",
        {"reason": "RuntimeError: out of memory in the pair kernel"},
    )
    assert mission.consistency_checks == []


def test_a_check_delivers_in_a_later_tick_when_threaded(monkeypatch) -> None:
    gate = _Gate()
    mission = _threaded_mission(monkeypatch, gate)
    check = CheckPathConsistency()
    ticks = 0
    while check.status != Status.SUCCESS:
        check.tick_once()
        ticks += 1
        if ticks == 3:
            gate.release.set()  # the test takes three ticks
        assert ticks < 10_000
        time.sleep(0.001)
    assert ticks >= 4 and [c.scans for c in mission.consistency_checks] == [7]
    assert mission.consistency_checks[0].t == 0.0  # the time the check was made


def test_plan_path_home_threaded_and_lockstep_give_the_same_plan() -> None:
    plans = []
    for runner in (JobRunner("lockstep"), JobRunner("threads"), JobRunner("lockstep", 3)):
        robot = FakeRobot(Pose2(2.0, 1.5, 0.0))
        world = FakeWorld(robot)
        mission = install_blackboard(robot, world)
        mission.jobs = runner
        leaf = PlanPathHome()
        ticks = 0
        while True:
            runner.advance()
            leaf.tick_once()
            ticks += 1
            if leaf.status != Status.RUNNING:
                break
            time.sleep(0.001)
        assert leaf.status == Status.SUCCESS and mission.plan_home is not None
        assert mission.cache["costmap"][0] == world.map_version  # kept for the others
        plans.append((ticks, mission.plan_home.path_xy))
        runner.shutdown()
    assert plans[0][0] == 1 and plans[2][0] == 4  # lock-step: due at a fixed tick
    for _, path in plans[1:]:
        assert np.array_equal(path, plans[0][1])
