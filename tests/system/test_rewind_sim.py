"""Rewind acceptance in the simulator (issue 5), a small deterministic subset of
scripts/rewind_sweep.py: one seed per world with and without ICP, and the faults.

Thresholds are the issue's: home within d_max (0.3 m) without a collision; mean deviation
of the rewind's true path from the forward true path <= 0.07 m; odometry-only clearly
worse. The forward route is steered on ground truth (the operator); the rewind only sees
observations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mission.trials.rewind import drive_forward
from mission.trials.rewind import rewind as run_rewind

pytestmark = pytest.mark.slow

ROUTE = {"min_length_m": 25.0, "max_length_m": 35.0}  # short routes keep the suite fast


_FORWARD: dict[tuple[str, int], Any] = {}


_REWIND: dict[tuple[str, int, bool, tuple[str, ...]], Any] = {}


def forward(world: str, seed: int) -> Any:
    """The forward run of (world, seed), driven once per test session."""
    if (world, seed) not in _FORWARD:
        _FORWARD[world, seed] = drive_forward(world, seed, **ROUTE)
    return _FORWARD[world, seed]


def rewind(world: str, seed: int, use_icp: bool, faults: tuple[str, ...] = (), **kw: Any) -> Any:
    """The rewind of that forward run (cached: tests share runs to stay within budget)."""
    key = (world, seed, use_icp, faults)
    if key not in _REWIND:
        _REWIND[key] = run_rewind(forward(world, seed), use_icp=use_icp, faults=faults, **kw)
    return _REWIND[key]


@pytest.mark.parametrize("world", ["office", "catacomb", "cave"])
def test_rewind_comes_home_and_odometry_alone_does_not(world: str, tmp_path: Path) -> None:
    fwd = forward(world, 1)
    assert fwd.collisions == 0 and len(fwd.keyframes) > 40
    icp = rewind(world, 1, True, plot_path=tmp_path / f"{world}.png")
    assert icp.success, (icp.failed, icp.final_error_m, icp.collisions)
    assert icp.final_error_m <= 0.3
    assert icp.collisions == 0
    assert icp.deviation_m <= 0.07
    assert icp.accepted >= 0.5 * icp.steps
    assert (tmp_path / f"{world}.png").stat().st_size > 10_000
    odo = rewind(world, 1, False)
    # clearly worse: not home (or pinned against a wall), much farther off the path
    assert not odo.success
    assert odo.final_error_m > 3 * icp.final_error_m
    assert odo.deviation_m > 3 * icp.deviation_m


def test_office_corridor_alignments_correct_across_the_corridor_only() -> None:
    """Featureless office corridors leave ICP's along-axis translation unconstrained when
    the cameras alone are aligned (the paper's robot, RGB-D only): those alignments are
    applied in the two constrained directions (lateral offset, heading). With the lidar's
    360 degree scan in the alignment the same corridors are constrained in all 3 DOF."""
    fwd = forward("office", 1)
    cameras = fwd.config.model_copy(deep=True)
    cameras.rewind.align_scan = False
    res = run_rewind(fwd, use_icp=True, config=cameras)
    partial = [s for s in res.report if s.get("partial")]
    assert partial, res.reasons
    assert all(s["accepted"] and s["constrained_dofs"] == 2 for s in partial)
    assert all(s["reason"].startswith("ok (partial") for s in partial)
    assert not any(s["reason"].startswith("degenerate") and s["accepted"] for s in res.report)
    assert res.success and res.deviation_m <= 0.07
    lidar = rewind("office", 1, True)
    assert lidar.success and lidar.deviation_m <= res.deviation_m + 0.005
    full = [s for s in lidar.report if s["accepted"] and not s.get("partial")]
    assert len(full) > len([s for s in res.report if s["accepted"] and not s.get("partial")])


def test_sensor_dropout_during_rewind_is_survived_and_reported() -> None:
    fwd = forward("catacomb", 1)
    # 15 s: on stale sensor data the safety layer creeps (SafetyConfig.stale_speed_mps),
    # so the dropout has to last longer to span a few waypoints
    res = rewind("catacomb", 1, True, ("sensor-dropout@10:15",))
    assert res.success, (res.failed, res.final_error_m)
    assert res.deviation_m <= 0.07
    t0 = fwd.time_s
    missed = [s for s in res.report if s["reason"].startswith("no cloud")]
    in_window = [s for s in missed if t0 + 10 <= s["stamp_s"] <= t0 + 26]
    assert len(in_window) >= 2, [(s["stamp_s"] - t0, s["reason"]) for s in missed]
    # after the dropout the alignments resume
    assert any(s["accepted"] and s["stamp_s"] > t0 + 25 for s in res.report)


def test_slip_burst_during_rewind_is_corrected_by_next_alignment() -> None:
    fwd = forward("cave", 1)
    quiet = rewind("cave", 1, True)
    res = rewind("cave", 1, True, ("slip-burst@8:4",))
    assert res.success, (res.failed, res.final_error_m)
    assert res.deviation_m <= 0.07
    t0 = fwd.time_s

    def corr(s: dict[str, Any]) -> float:
        return float((s["correction"][0] ** 2 + s["correction"][1] ** 2) ** 0.5)

    after = [s for s in res.report if s["accepted"] and s["stamp_s"] > t0 + 8]
    assert after
    # the first corrections after the burst are larger than the same run without it
    burst_max = max(corr(s) for s in after[:4])
    quiet_after = [s for s in quiet.report if s["accepted"] and s["stamp_s"] > t0 + 8]
    assert burst_max > max(corr(s) for s in quiet_after[:4])


def test_a_rewind_skips_a_retraced_loop_it_verified_and_comes_home_sooner() -> None:
    """The office route, then 10 m back along it and out again (an exploration's
    back-and-forth): the rewind aligns a cloud with a waypoint near the route's end, aligns the same
    cloud with the first pass's keyframe at that place (the shortcut: from five starts, full
    and unambiguous), and rewinds the first pass home. The loop's 20 m are not driven."""
    from mission.config import AriadneConfig

    fwd = drive_forward("office", 1, retrace_m=10.0, **ROUTE)
    assert fwd.collisions == 0
    res = run_rewind(fwd, use_icp=True)
    assert res.success, (res.failed, res.final_error_m, res.collisions)
    assert res.final_error_m <= 0.3 and res.collisions == 0
    assert res.deviation_m <= 0.07  # on the first pass's path all the way
    [cut] = res.shortcuts
    # near the route's end (its first waypoints: the first gets no cloud before the next)
    assert cut["from_waypoint"] <= 5 and 15.0 <= cut["loop_m"] <= 22.0
    assert cut["skipped"] >= 15 and cut["fitness"] >= 0.8 and cut["drift_m"] <= 0.6
    step = next(s for s in res.report if s["kind"] == "shortcut")
    assert step["accepted"] and not step["partial"]
    # the loop driven instead: home as well, but later
    cfg = AriadneConfig()
    cfg.rewind.shortcuts = False
    full = run_rewind(fwd, use_icp=True, config=cfg)
    assert full.success and not full.shortcuts
    assert full.steps >= res.steps + cut["skipped"]
    assert res.rewind_time_s <= full.rewind_time_s - 30.0  # 20 m at 0.4 m/s + two turns
