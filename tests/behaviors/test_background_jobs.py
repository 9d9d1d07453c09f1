"""Background jobs: off the tick thread on a robot, settled per tick in lock-step."""

from __future__ import annotations

import threading

import pytest

from behaviors.context import BackgroundJobs, MissionContext


def test_lockstep_jobs_are_done_by_the_next_tick() -> None:
    jobs = BackgroundJobs(lockstep=True)
    try:
        jobs.submit("sum", sum, [1, 2, 3])
        assert jobs.pending("sum")
        with pytest.raises(ValueError, match="already submitted"):
            jobs.submit("sum", sum, [1])
        jobs.settle()  # what the executive does after every tree tick
        assert jobs.result("sum") == (True, 6)
        assert not jobs.pending("sum")
        jobs.submit("boom", lambda: 1 / 0)
        jobs.settle()  # never raises; the behaviour sees the error when it collects
        with pytest.raises(ZeroDivisionError):
            jobs.result("boom")
    finally:
        jobs.shutdown()


def test_on_a_robot_the_tick_does_not_wait_for_a_job() -> None:
    jobs = BackgroundJobs(lockstep=False)
    release = threading.Event()
    try:
        jobs.submit("slow", lambda: release.wait(10.0) and "checked")
        jobs.settle()  # no-op off lock-step: the tick goes on
        assert jobs.result("slow") == (False, None)
        release.set()
        while not (out := jobs.result("slow"))[0]:
            release.wait(0.01)
        assert out == (True, "checked")
        jobs.submit("again", release.wait, 10.0)
        jobs.cancel("again")
        assert not jobs.pending("again")
    finally:
        release.set()
        jobs.shutdown()


def test_mission_context_has_jobs_and_the_executive_sets_lockstep() -> None:
    from behaviors.loader import load_tree_spec
    from behaviors.testing import FakeRobot, FakeWorld
    from mission.config import AriadneConfig
    from mission.executive import Executive

    assert isinstance(MissionContext().jobs, BackgroundJobs)
    robot = FakeRobot()
    sim = Executive(AriadneConfig(), load_tree_spec("explore_only"), robot, FakeWorld(robot))
    assert sim.mission.jobs.lockstep
    robot = FakeRobot()
    real = Executive(
        AriadneConfig(),
        load_tree_spec("explore_only"),
        robot,
        FakeWorld(robot),
        robot_kind="ros2",
    )
    assert not real.mission.jobs.lockstep
