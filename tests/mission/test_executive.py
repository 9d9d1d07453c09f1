"""Executive with a fake robot and world: tick loop, recording, stop on every exit path."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from py_trees.common import Status

from behaviors.loader import tree_from_text
from behaviors.testing import FakeRobot, FakeWorld, StubLeaf
from mission.config import AriadneConfig
from mission.executive import Executive
from mission.faults import FaultSpec
from mission.recording import Recorder, read_events, read_state
from perception.geometry import Pose2

TREE = """
sequence:
  name: mission
  children:
    - Wait: {name: pause, duration_s: 1.0}
    - Spin: {name: turn, angle_rad: 1.0, speed_radps: 1.0}
    - Stop: {}
"""


def _executive(tmp_path: Path, text: str = TREE, **kw) -> tuple[Executive, FakeRobot, FakeWorld]:
    robot = FakeRobot()
    world = FakeWorld(robot)
    config = kw.pop("config", AriadneConfig())
    ex = Executive(
        config,
        tree_from_text(text),
        robot,
        world,
        Recorder(tmp_path / "rec"),
        meta={"tree": "test", "world": "fake", "seed": 0},
        **kw,
    )
    return ex, robot, world


def test_runs_tree_to_success_and_records_everything(tmp_path: Path) -> None:
    ex, robot, world = _executive(tmp_path)
    result = ex.run()
    assert result.outcome == "home" and result.reason == "tree succeeded"
    # 1 s wait + 1 rad at 1 rad/s, at 10 Hz (one tick of latency each)
    assert 2.0 <= result.mission_time_s <= 2.5
    assert world.updates == result.ticks  # world.update before every tick
    assert robot.stops >= 2 and robot.v == 0.0 and robot.w == 0.0
    rec = tmp_path / "rec"
    events = list(read_events(rec))
    kinds = [e["event"] for e in events]
    assert kinds[0] == "mission_started" and kinds[-1] == "mission_ended"
    changes = [(e["node"], e["status"]) for e in events if e["event"] == "status"]
    assert ("pause", "RUNNING") in changes and ("pause", "SUCCESS") in changes
    assert ("mission", "SUCCESS") == changes[-1]
    odo = (rec / "odometry.tum").read_text().splitlines()
    assert len(odo) == result.ticks and len(odo[0].split()) == 8
    assert len((rec / "ground_truth.tum").read_text().splitlines()) == result.ticks
    state = read_state(rec)
    assert state["outcome"] == "home" and state["tick"] == result.ticks


def _raising_factory(exc: BaseException, at_tick: int):
    class Boom(StubLeaf):
        def update(self) -> Status:
            if self.ticks >= at_tick:
                raise exc
            self.ticks += 1
            return Status.RUNNING

    def factory(spec):
        return Boom(spec.name, [Status.RUNNING])

    return factory


def test_ctrl_c_stops_the_robot_and_flushes(tmp_path: Path) -> None:
    ex, robot, _ = _executive(
        tmp_path, "Explore: {}", leaf_factory=_raising_factory(KeyboardInterrupt(), 5)
    )
    robot.command(0.3, 0.0)
    result = ex.run()
    assert result.outcome == "aborted" and "Ctrl-C" in result.reason
    assert robot.v == 0.0 and robot.w == 0.0 and robot.stops >= 1
    ended = [e for e in read_events(tmp_path / "rec") if e["event"] == "mission_ended"]
    assert ended and ended[0]["outcome"] == "aborted"


def test_a_bug_stops_the_robot_and_propagates(tmp_path: Path) -> None:
    ex, robot, _ = _executive(
        tmp_path, "Explore: {}", leaf_factory=_raising_factory(RuntimeError("bug"), 3)
    )
    robot.command(0.3, 0.2)
    with pytest.raises(RuntimeError, match="bug"):
        ex.run()
    assert robot.v == 0.0 and robot.w == 0.0
    assert read_state(tmp_path / "rec")["outcome"] == "aborted"


def test_false_loop_closure_is_applied_at_its_time(tmp_path: Path) -> None:
    cfg = AriadneConfig()
    text = "Wait: {duration_s: 3.0}"
    ex, _, world = _executive(
        tmp_path,
        text,
        config=cfg,
        faults=[FaultSpec("false-loop-closure", 1.5, 0.8), FaultSpec("slip-burst", 1.0, 2.0)],
    )
    result = ex.run()
    assert world.false_loop_closures == [0.8]  # only the SLAM fault is the executive's
    (f,) = result.faults
    assert f["applied_at_s"] == pytest.approx(1.5, abs=0.1)
    ev = [e for e in read_events(tmp_path / "rec") if e["event"] == "fault_injected"]
    assert len(ev) == 1 and ev[0]["value"] == 0.8


def test_mission_time_limit_fails_the_mission(tmp_path: Path) -> None:
    cfg = AriadneConfig()
    cfg.executive.mission_time_limit_s = 2.0
    ex, robot, _ = _executive(tmp_path, "Wait: {duration_s: 100.0}", config=cfg)
    result = ex.run()
    assert result.outcome == "failed" and "time limit" in result.reason
    assert result.mission_time_s == pytest.approx(2.0, abs=0.15)
    assert robot.v == 0.0


def test_tree_failure_names_the_failing_leaf(tmp_path: Path) -> None:
    ex, _, _ = _executive(tmp_path, "sequence:\n  children:\n    - IsHome: {}\n    - Stop\n")
    ex.robot.pose = ex.robot.pose.__class__(5.0, 0.0, 0.0)
    result = ex.run()
    assert result.outcome == "failed" and result.reason.startswith("IsHome: not home")


def test_tree_failure_without_a_leaf_that_says_why(tmp_path: Path) -> None:
    class Mute(StubLeaf):
        def update(self) -> Status:
            self.feedback_message = ""
            return Status.FAILURE

    ex, _, _ = _executive(tmp_path, "Explore: {}", leaf_factory=lambda spec: Mute(spec.name))
    result = ex.run()
    assert result.outcome == "failed" and result.reason == "tree failed"


def test_result_is_json_serialisable(tmp_path: Path) -> None:
    ex, _, _ = _executive(tmp_path)
    result = ex.run()
    from mission.commands.common import to_jsonable

    data = json.loads(json.dumps(to_jsonable(result.to_dict())))
    for key in (
        "outcome",
        "homing_mode",
        "final_distance_to_start_m",
        "mission_time_s",
        "wall_time_s",
        "collisions",
        "distance_travelled_m",
        "keyframes",
        "consistency_checks",
        "rewind",
        "recording",
    ):
        assert key in data


def test_collisions_are_recorded_where_the_robot_stopped(tmp_path: Path) -> None:
    # A wall at x = 0.5 m: the robot, spinning on the spot, is moved there and counts one
    # contact at t = 1.0 s; the event must carry that ground-truth position.
    ex, robot, _ = _executive(tmp_path)
    plain_step = robot.step

    def step(dt_s: float) -> None:
        plain_step(dt_s)
        if robot.clock.t >= 1.0 and robot.collisions == 0:
            robot.pose = Pose2(0.5, 0.2, 0.0)
            robot.collisions = 1

    robot.step = step  # type: ignore[method-assign]
    result = ex.run()
    hits = [e for e in read_events(tmp_path / "rec") if e["event"] == "collision"]
    assert result.collisions == 1 and len(hits) == 1
    assert hits[0]["count"] == 1 and (hits[0]["x"], hits[0]["y"]) == (0.5, 0.2)
    assert hits[0]["t"] == pytest.approx(1.0, abs=0.11)  # seen at the tick after the step


def test_leaves_warm_up_after_the_first_tick_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A leaf's background load begun in ``setup()`` (`perception.warmup.Warmup.start`) is
    held until the first tick is done (the executive's `perception.warmup.hold`), runs once
    per leaf, and one that raises does not stop the mission."""
    from behaviors.base import AriadneBehaviour
    from perception.warmup import Warmup

    calls: list[tuple[str, int]] = []
    loads: list[Warmup] = []
    ex, _, _ = _executive(tmp_path)

    def setup(self: AriadneBehaviour, **kwargs: object) -> None:
        def load(name: str = self.name) -> None:
            calls.append((name, ex.ticks))
            if name == "turn":
                raise RuntimeError("no such library")

        w = Warmup(load)
        loads.append(w)
        w.start()

    monkeypatch.setattr(AriadneBehaviour, "setup", setup)
    result = ex.run()
    assert result.outcome == "home"
    for w in loads:  # wait for the background loads (the one that raised re-raises)
        try:
            w()
        except RuntimeError:
            pass
    # every leaf of the tree (Wait, Spin, Stop), once, with the first tick done
    assert len(calls) == 3 and all(ticks >= 1 for _, ticks in calls)
    assert sorted(name for name, _ in calls) == ["Stop", "pause", "turn"]
