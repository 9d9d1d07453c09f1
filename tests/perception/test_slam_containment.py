"""SLAM numerical failures are contained inside `PoseGraphSlam.add_keyframe` (issue 22).

A failed update never escapes: the offending factor is dropped (a new loop closure) or
replaced by odometry (a degenerate scan match), the estimate rolls back to the last good
one, an event names what was done, and later keyframes are optimised as before.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from perception.config import MappingConfig, SlamConfig
from perception.geometry import Pose2
from perception.slam import PoseGraphSlam
from perception.world_model import WorldModel
from tests.perception.synthetic_world import drive, ring_keyframes

INDETERMINATE = (
    "\nIndeterminate linear system detected while working near variable\n20 (Symbol: 20).\n\n"
    "Thrown when a linear system is ill-posed."
)


@pytest.fixture(scope="module")
def keyframes() -> list[tuple[Pose2, np.ndarray]]:
    """(odometry, scan points) of the keyframes of one noisy lap of the ring world."""
    out = ring_keyframes(laps=1.1)
    assert len(out) > 80
    return out


def _feed(slam: PoseGraphSlam, kfs: list[tuple[Pose2, np.ndarray]]) -> None:
    for odom, pts in kfs:
        slam.add_keyframe(odom, pts)


class FailingOnce:
    """An iSAM2 whose next update with new factors raises like GTSAM does, then works."""

    def __init__(self, real: Any) -> None:
        self.real, self.armed = real, True

    def update(self, *args: Any) -> Any:
        if self.armed and args:
            self.armed = False
            raise RuntimeError(INDETERMINATE)
        return self.real.update(*args)

    def calculateEstimate(self) -> Any:
        return self.real.calculateEstimate()


def test_a_raising_update_rolls_back_to_the_last_good_estimate_plus_odometry(keyframes) -> None:
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    _feed(slam, keyframes[:20])
    good = slam.poses()
    assert slam.edges[-1].kind == "scan_match"
    slam._isam = FailingOnce(slam._isam)
    odom, pts = keyframes[20]
    k = slam.add_keyframe(odom, pts)  # returns: the failure does not escape
    assert k == 20 and len(slam) == 21
    P = slam.poses()
    # the old nodes at the last good estimate (the rebuilt solver re-solves the same graph)
    assert np.abs(P[:20] - good).max() < 1e-6
    expected = Pose2.from_array(good[19]) @ keyframes[19][0].between(odom)
    assert Pose2.from_array(P[20]).distance_to(expected) < 1e-6
    assert abs(P[20, 2] - expected.theta) < 1e-6
    [event] = slam.pop_events()
    assert event["event"] == "slam_solver_failure" and event["keyframe"] == 20
    assert "Indeterminate linear system" in str(event["error"])
    assert event["factors"] == [
        {"kind": "scan_match", "i": 19, "j": 20, "action": "replaced by odometry"}
    ]
    assert event["recovered"] is True
    assert slam.edges[-1].kind == "odometry" and slam.stats.solver_failures == 1
    assert slam.pop_events() == []
    # the solver was rebuilt: the next keyframes are matched and optimised as before
    _feed(slam, keyframes[21:30])
    assert len(slam) == 30 and slam.edges[-1].kind == "scan_match"
    assert np.isfinite(slam.poses()).all()


def test_ill_posed_factors_are_identified_loop_closure_first(keyframes) -> None:
    """The fault of ``--fault solver-failure@T``: a real GTSAM failure, not a stub."""
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    _feed(slam, keyframes[:60])
    good = slam.poses()
    slam.inject_solver_failure()
    odom, pts = keyframes[60]
    slam.add_keyframe(odom, pts)
    [event] = slam.pop_events()
    assert "Indeterminate linear system" in str(event["error"])
    kinds = [(f["kind"], f["action"]) for f in event["factors"]]  # type: ignore[union-attr]
    # the new loop closure is dropped first; the degenerate match is still ill-posed alone,
    # so it is replaced by odometry
    assert kinds == [("loop_closure", "dropped"), ("scan_match", "replaced by odometry")]
    assert event["recovered"] is True
    P = slam.poses()
    assert np.abs(P[:60] - good).max() < 1e-6
    expected = Pose2.from_array(good[59]) @ keyframes[59][0].between(odom)
    assert Pose2.from_array(P[60]).distance_to(expected) < 1e-6
    assert not any("loop_closure" in e.kind for e in slam.edges)
    assert slam.stats.loop_closures_dropped == 1 and slam.stats.scan_matches_replaced == 1


def test_a_solver_that_keeps_failing_dead_reckons_then_recovers(keyframes) -> None:
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    _feed(slam, keyframes[:20])
    good = slam.poses()
    real_new_isam = slam._new_isam

    class Broken:
        def update(self, *args: Any) -> Any:
            raise RuntimeError("Indeterminate linear system detected")

    slam._isam = Broken()
    slam._new_isam = Broken  # type: ignore[method-assign]
    for odom, pts in keyframes[20:23]:
        slam.add_keyframe(odom, pts)
    P = slam.poses()
    assert np.abs(P[:20] - good).max() == 0.0
    # dead reckoning on the last good estimate: node 20 by odometry from node 19, the next
    # ones scan-matched (or by odometry) from there while the solver is down
    chain = Pose2.from_array(good[19]) @ keyframes[19][0].between(keyframes[20][0])
    assert Pose2.from_array(P[20]).distance_to(chain) < 1e-9
    for n in range(21, 23):
        chain = chain @ keyframes[n - 1][0].between(keyframes[n][0])
    assert Pose2.from_array(P[22]).distance_to(chain) < 0.1
    events = slam.pop_events()
    assert events and all(e["recovered"] is False for e in events)
    assert events[0]["estimate"] == "dead reckoning"
    # the solver works again: a later keyframe rebuilds it from the whole graph
    slam._new_isam = real_new_isam  # type: ignore[method-assign]
    _feed(slam, keyframes[23:40])
    assert len(slam) == 40 and np.isfinite(slam.poses()).all()
    assert not slam._isam_stale
    d = np.hypot(*(slam.poses()[:20, :2] - good[:, :2]).T)
    assert d.max() < 0.05  # the rebuilt solution agrees with the old one


def test_a_nan_estimate_is_rejected(keyframes, monkeypatch) -> None:
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    _feed(slam, keyframes[:10])
    good = slam.poses()
    real = slam._isam

    class NanOnce(FailingOnce):
        def update(self, *args: Any) -> Any:
            return self.real.update(*args)

        def calculateEstimate(self) -> Any:
            import gtsam

            if self.armed:
                self.armed = False
                v = gtsam.Values()
                for i in range(11):
                    v.insert(i, gtsam.Pose2(float("nan"), 0.0, 0.0))
                return v
            return self.real.calculateEstimate()

        def calculateEstimatePose2(self, key: int) -> Any:  # a leaf update reads one pose
            import gtsam

            if self.armed:
                self.armed = False
                return gtsam.Pose2(float("nan"), 0.0, 0.0)
            return self.real.calculateEstimatePose2(key)

    slam._isam = NanOnce(real)
    slam.add_keyframe(*keyframes[10])
    [event] = slam.pop_events()
    assert "NaN" in str(event["error"]) and event["recovered"] is True
    assert np.abs(slam.poses()[:10] - good).max() < 1e-6


def test_world_model_reports_the_event_and_goes_on(keyframes) -> None:
    from perception.observation import Observation

    _, obs = drive(np.random.default_rng(5), laps=0.5)
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    events: list[dict[str, object]] = []
    for n, o in enumerate(obs):
        if n == len(obs) // 2:
            wm.inject_solver_failure()
        wm.update(Observation(o.stamp_s, o.T_odom_base, scan=o.scan))
        events += wm.pop_events()
    assert [e["event"] for e in events] == ["slam_solver_failure"]
    assert wm.keyframes.map_poses().shape[0] == len(wm.slam) > 30
    assert np.isfinite(wm.slam.poses()).all()
    assert wm.grid().occupied().sum() > 100
