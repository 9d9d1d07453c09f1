"""The executive's telemetry stream: one snapshot per tick, typed events, observer rules."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from py_trees.common import Access, Status

from behaviors.context import ConsistencyRecord, PlanHome
from behaviors.loader import tree_from_text
from behaviors.testing import FakeRobot, FakeWorld, StubLeaf
from mission.config import AriadneConfig
from mission.executive import Executive
from mission.recording import Recorder, read_events
from mission.telemetry import (
    BaseObserver,
    ConsistencyChecked,
    KeyframeAdded,
    LogEntry,
    MapUpdated,
    MissionEnd,
    MissionStart,
    Observer,
    RewindStepped,
    StatusChanged,
    TelemetryEvent,
    TickSnapshot,
    downsample_cloud,
    event_from_log,
)
from perception.geometry import Pose2
from perception.observation import LaserScan, Observation

TREE = """
sequence:
  name: mission
  memory: true
  children:
    - Wait: {name: pause, duration_s: 1.0}
    - selector:
        name: choose
        children:
          - Spin: {name: turn, angle_rad: 1.0, speed_radps: 1.0}
          - Stop: {name: never}
    - Stop: {}
"""


class Collect(BaseObserver):
    def __init__(self) -> None:
        self.start: MissionStart | None = None
        self.events: list[TelemetryEvent] = []
        self.ticks: list[TickSnapshot] = []
        self.end: MissionEnd | None = None
        self.calls: list[str] = []

    def on_start(self, start: MissionStart) -> None:
        self.calls.append("start")
        self.start = start

    def on_event(self, event: TelemetryEvent) -> None:
        self.events.append(event)

    def on_tick(self, snapshot: TickSnapshot) -> None:
        self.calls.append("tick")
        self.ticks.append(snapshot)

    def on_end(self, end: MissionEnd) -> None:
        self.calls.append("end")
        self.end = end


def _run(
    tmp_path: Path, *observers: Any, text: str = TREE, record: bool = True, **kw: Any
) -> tuple[Executive, Any]:
    robot = FakeRobot()
    world = FakeWorld(robot)
    ex = Executive(
        AriadneConfig(),
        tree_from_text(text),
        robot,
        world,
        Recorder(tmp_path / "rec") if record else None,
        observers=list(observers),
        **kw,
    )
    return ex, ex.run()


def test_one_snapshot_per_tick_with_every_node(tmp_path: Path) -> None:
    obs = Collect()
    _, result = _run(tmp_path, obs)
    assert isinstance(obs, Observer)
    assert obs.calls[0] == "start" and obs.calls[-1] == "end"
    assert obs.calls.count("tick") == result.ticks == len(obs.ticks)
    assert [s.tick for s in obs.ticks] == list(range(1, result.ticks + 1))
    # the tree in pre-order, uid = position; the structure is the file's
    start = obs.start
    assert start is not None
    names = [n.name for n in start.tree]
    assert names == ["mission", "pause", "choose", "turn", "never", "Stop"]
    assert [n.uid for n in start.tree] == list(range(6))
    assert start.tree[0].parent is None and start.tree[0].children == (1, 2, 5)
    assert start.tree[2].kind == "selector" and start.tree[2].children == (3, 4)
    assert start.tree[3].kind == "Spin" and start.tree[3].params["angle_rad"] == 1.0
    assert start.tree[1].category == "behaviour" and start.tree[0].category == "composite"
    # every snapshot has every node; the last one is the tree's final state
    last = obs.ticks[-1]
    assert [n.uid for n in last.nodes] == list(range(6))
    final = {start.tree[n.uid].name: n.status for n in last.nodes}
    assert final == {
        "mission": "SUCCESS",
        "pause": "SUCCESS",
        "choose": "SUCCESS",
        "turn": "SUCCESS",
        "never": "INVALID",
        "Stop": "SUCCESS",
    }
    # while the Wait runs it is the tip and its feedback is in the snapshot
    first = obs.ticks[0]
    assert first.tip == 1 and first.nodes[1].status == "RUNNING"
    assert first.t == pytest.approx(0.0, abs=1e-9) and first.phase == "explore"
    # poses: fake SLAM is perfect, so slam == odometry == the robot's pose
    for s in obs.ticks:
        assert s.slam.is_close(s.T_map_odom @ s.odometry, 1e-9, 1e-9)
        assert s.ground_truth is not None and s.ground_truth.is_close(s.odometry)
    assert obs.ticks[-1].odometry.theta == pytest.approx(1.0, abs=0.15)
    assert obs.end is not None and obs.end.outcome == "home" and obs.end.ticks == result.ticks


def test_status_events_match_the_snapshots_and_the_event_log(tmp_path: Path) -> None:
    obs = Collect()
    _, result = _run(tmp_path, obs)
    changes = [e for e in obs.events if isinstance(e, StatusChanged)]
    assert changes and all(e.uid >= 0 for e in changes)
    # replaying the changes onto INVALID gives each snapshot's statuses
    state = ["INVALID"] * 6
    by_t: dict[float, list[StatusChanged]] = {}
    for e in changes:
        by_t.setdefault(e.t, []).append(e)
    for s in obs.ticks:
        for e in by_t.get(s.t, []):
            assert state[e.uid] == e.previous
            state[e.uid] = e.status
        assert [n.status for n in s.nodes] == state
    # events.jsonl is this stream: the same status lines, children before parents
    logged = [
        (e["node"], e["status"], e["previous"])
        for e in read_events(tmp_path / "rec")
        if e["event"] == "status"
    ]
    assert logged == [(e.name, e.status, e.previous) for e in changes]
    assert logged[-1][:2] == ("mission", "SUCCESS")
    kinds = [e["event"] for e in read_events(tmp_path / "rec")]
    typed = [r[0] for r in (e.log_record() for e in obs.events) if r is not None]
    assert kinds == typed and kinds[0] == "mission_started" and kinds[-1] == "mission_ended"
    odo = (tmp_path / "rec" / "odometry.tum").read_text().splitlines()
    assert len(odo) == result.ticks


class _DriveLeaf(StubLeaf):
    """Drives forward at 0.5 m/s for 3 s (keyframes every 0.25 m in the fake world)."""

    def update(self) -> Status:
        bb = self.attach_blackboard_client()
        bb.register_key("robot", access=Access.READ)
        bb.register_key("mission", access=Access.READ)
        if bb.mission.elapsed_s() >= 3.0:
            bb.robot.stop()
            return Status.SUCCESS
        bb.robot.command(0.5, 0.0)
        return Status.RUNNING


def test_keyframes_and_maps_reach_the_observers(tmp_path: Path) -> None:
    obs = Collect()
    _run(
        tmp_path,
        obs,
        text="Wait: {name: drive, duration_s: 1.0}",
        leaf_factory=lambda spec: _DriveLeaf(spec.name, [Status.RUNNING]),
    )
    kfs = [e for e in obs.events if isinstance(e, KeyframeAdded)]
    # the fake world makes one every 0.25 m: ~1.5 m driven
    assert len(kfs) >= 5 and [k.id for k in kfs] == list(range(len(kfs)))
    assert np.all(np.diff([k.T_odom_base.x for k in kfs]) >= 0.25 - 1e-9)
    maps = [e for e in obs.events if isinstance(e, MapUpdated)]
    # one when the first flush renders it, then at most one per telemetry.map_period_s
    # while the map changes, and the final flush's
    period = AriadneConfig().telemetry.map_period_s
    t = [m.t for m in maps]
    assert t[0] == 0.0 and len(maps) >= 3
    assert np.all(np.diff(t[:-1]) >= period - 1e-9)
    assert maps[-1].map_version == len(kfs) and len({m.map_version for m in maps}) == len(maps)


class Raises(BaseObserver):
    def __init__(self, critical: bool) -> None:
        self.critical = critical  # type: ignore[misc]
        self.calls = 0

    def on_tick(self, snapshot: TickSnapshot) -> None:
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("observer bug")


def test_a_failing_observer_is_detached_and_the_mission_goes_on(tmp_path: Path) -> None:
    bad, good = Raises(critical=False), Collect()
    ex, result = _run(tmp_path, bad, good)
    assert result.outcome == "home"
    assert bad.calls == 3 and len(good.ticks) == result.ticks
    assert bad not in ex.telemetry.observers


def test_a_failing_critical_observer_aborts_with_the_robot_stopped(tmp_path: Path) -> None:
    robot = FakeRobot()
    ex = Executive(
        AriadneConfig(),
        tree_from_text(TREE),
        robot,
        FakeWorld(robot),
        Recorder(tmp_path / "rec"),
        observers=[Raises(critical=True)],
    )
    with pytest.raises(RuntimeError, match="observer bug"):
        ex.run()
    assert robot.v == 0.0 and robot.w == 0.0 and robot.stops >= 1
    assert any(e["event"] == "mission_ended" for e in read_events(tmp_path / "rec"))


def test_without_observers_no_snapshot_is_built(tmp_path: Path, monkeypatch) -> None:
    def boom(*a: Any, **k: Any) -> None:
        raise AssertionError("snapshot built without observers")

    monkeypatch.setattr(Executive, "_snapshot", boom)
    _, result = _run(tmp_path, record=False)
    assert result.outcome == "home"


class _CheckLeaf(StubLeaf):
    """Plans and checks like PlanPathHome + CheckPathConsistency, flagging keyframe 1."""

    def update(self) -> Status:
        bb = self.attach_blackboard_client()
        bb.register_key("mission", access=Access.WRITE)
        m = bb.mission
        m.plan_home = PlanHome(np.array([[1.0, 0.0], [0.0, 0.0]]), 1.0, m.now(), 0)
        rec = ConsistencyRecord(m.now(), False, 3, 0.01, 4, 2, [1], 1.0)
        m.consistency_checks.append(rec)
        m.log("consistency_check", **rec.to_dict())
        return Status.SUCCESS


def test_a_check_event_carries_its_plan_and_flagged_scans(tmp_path: Path) -> None:
    robot = FakeRobot()
    world = FakeWorld(robot)
    scan = LaserScan(np.array([0.0, 0.5]), np.array([2.0, 3.0]), 0.1, 10.0)
    for i in range(3):
        kf = world.update(
            Observation(0.0, Pose2(i * 0.3, 0.0, 0.0), cloud_base=np.zeros((1, 3)), scan=scan)
        )
        assert kf is not None and kf.scan is scan
    obs = Collect()
    ex = Executive(
        AriadneConfig(),
        tree_from_text("Wait: {name: check, duration_s: 0.1}"),
        robot,
        world,
        None,
        observers=[obs],
        leaf_factory=lambda spec: _CheckLeaf(spec.name, [Status.SUCCESS]),
    )
    ex.run()
    (check,) = [e for e in obs.events if isinstance(e, ConsistencyChecked)]
    assert check.record.inconsistent_scans == [1] and not check.record.consistent
    assert check.path_xy is not None and check.path_xy.shape == (2, 2)
    (flag,) = check.flagged
    assert flag.id == 1 and flag.T_map_base.is_close(Pose2(0.3, 0.0, 0.0))
    np.testing.assert_allclose(
        flag.points_map, [[2.3, 0.0], [0.3 + 3 * np.cos(0.5), 3 * np.sin(0.5)]], atol=1e-12
    )
    assert check.log_record() == ("consistency_check", check.record.to_dict())
    snap = obs.ticks[-1]
    assert snap.consistency is check.record and snap.checks == 1 and snap.inconsistent == 1
    assert snap.plan is not None and snap.plan.length_m == 1.0


def test_a_cloud_already_at_the_display_voxel_is_not_downsampled_again() -> None:
    rng = np.random.default_rng(3)
    cloud = rng.uniform(-0.5, 0.5, (20000, 3))
    once = downsample_cloud(cloud, 0.1)
    assert 0 < len(once) < len(cloud)
    np.testing.assert_array_equal(downsample_cloud(once, 0.1, at_voxel_m=0.1), once)
    np.testing.assert_array_equal(downsample_cloud(once, 0.05, at_voxel_m=0.1), once)
    # a finer stored voxel is downsampled to the display's
    fine = downsample_cloud(cloud, 0.05)
    coarse = downsample_cloud(fine, 0.2, at_voxel_m=0.05)
    assert len(coarse) < len(fine)
    np.testing.assert_array_equal(coarse, downsample_cloud(fine, 0.2))


def test_event_log_lines_become_typed_events() -> None:
    step = event_from_log(
        5.0,
        "rewind_step",
        {
            "waypoint": 2,
            "keyframe": 17,
            "accepted": True,
            "partial": False,
            "reason": "ok",
            "fitness": 0.9,
            "rmse_m": 0.02,
            "correction": [0.01, -0.02, 0.003],
            "expected": [1.0, 2.0, 0.5],
            "corrected": [1.01, 1.98, 0.503],
        },
    )
    assert isinstance(step, RewindStepped)
    assert step.keyframe_id == 17 and step.correction.is_close(Pose2(0.01, -0.02, 0.003))
    assert step.expected is not None and step.expected.is_close(Pose2(1.0, 2.0, 0.5))
    assert step.log_record()[1]["keyframe"] == 17
    old = event_from_log(5.0, "rewind_step", {"waypoint": 0, "keyframe": 3, "rmse_m": None})
    assert isinstance(old, RewindStepped) and old.expected is None and np.isnan(old.rmse_m)
    other = event_from_log(1.0, "homing_decision", {"mode": "map", "reason": "x"})
    assert isinstance(other, LogEntry) and other.log_record() == (
        "homing_decision",
        {"mode": "map", "reason": "x"},
    )
