"""Consistency test speed (issue 10): full test of ~1,100 scans, path-local of ~150 scans.

Targets on one core: 1.0 s and 0.05 s (the homing paper's C++ needed 2.93 s for 1,101 scans
and 0.14 s for 137). ``time_s`` of the result is the test itself (noise estimate, pairwise
stage, cascade); parsing is excluded. numba kernels are warmed up (compiled or loaded from
the cache) before timing. Run with
``NUMBA_NUM_THREADS=1 .venv/bin/pytest tests/benchmarks/test_bench_consistency.py
--benchmark-enable --benchmark-timer=time.process_time -p no:xdist`` (CPU time: the machine
is shared, wall time is not meaningful); in the normal suite each runs once on a smaller
input. ``extra_info`` records the result's own ``time_s`` / ``cpu_s`` (the test itself).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.config import ConsistencyConfig
from perception.consistency import NoiseCache, check_consistency, subsample_indices
from perception.logs import ScanDataset, load_scan_dataset

pytestmark = pytest.mark.data


def _warm_up(d: ScanDataset, cfg: ConsistencyConfig) -> None:
    check_consistency(d.poses_map[:60], d.scans[:60], d.poses_odom[:60], cfg)


def _subset(d: ScanDataset, n: int) -> tuple[np.ndarray, list, np.ndarray]:
    seq = subsample_indices(d.poses_map, 0.5, np.radians(10.0))[:n]
    return d.poses_map[seq], [d.scans[i] for i in seq], d.poses_odom[seq]


def test_bench_full_fr079_1100_scans(benchmark, data_dir: Path) -> None:
    """FR079 corrected: 1,100 of its 1,254 subsampled scans (360 beams, 8 m max range)."""
    d = load_scan_dataset(data_dir / "carmen" / "freiburg-079-corrected.log.gz")
    cfg = ConsistencyConfig(max_range_m=8.0)
    _warm_up(d, cfg)
    n = 300 if benchmark.disabled else 1100
    pm, scans, po = _subset(d, n)
    res = benchmark.pedantic(
        check_consistency, args=(pm, scans, po, cfg), rounds=1 if benchmark.disabled else 7
    )
    assert res.consistent and res.scans == n
    benchmark.extra_info.update(
        scans=res.scans, pairs=res.pairs_tested, time_s=res.time_s, cpu_s=res.cpu_time_s
    )


def test_bench_full_aces_raw(benchmark, data_dir: Path) -> None:
    """ACES raw odometry: 930 subsampled 180-beam scans, inconsistent (8 m max range)."""
    d = load_scan_dataset(data_dir / "carmen" / "aces.clf.bz2")
    cfg = ConsistencyConfig(max_range_m=8.0)
    _warm_up(d, cfg)
    n = 200 if benchmark.disabled else 930
    pm, scans, po = _subset(d, n)
    res = benchmark.pedantic(
        check_consistency, args=(pm, scans, po, cfg), rounds=1 if benchmark.disabled else 7
    )
    assert res.scans == n
    benchmark.extra_info.update(
        scans=res.scans, pairs=res.pairs_tested, time_s=res.time_s, cpu_s=res.cpu_time_s
    )


@pytest.mark.parametrize("cached", [False, True], ids=["cold", "noise-cached"])
def test_bench_path_local_aces_150_scans(benchmark, data_dir: Path, cached: bool) -> None:
    """ACES corrected, 4.5 m max range (the robot's virtual scans, margin 9 m): a path down
    the middle corridor selects ~150 scans. ``noise-cached`` re-uses the per-scan noise
    parameters of an earlier check, as a mission does between periodic checks."""
    d = load_scan_dataset(data_dir / "carmen" / "aces-corrected.log.gz")
    cfg = ConsistencyConfig()
    _warm_up(d, cfg)
    path = np.array([[-0.5, -8.0], [-0.5, -27.0]])
    cache = NoiseCache() if cached else None
    if cache is not None:
        check_consistency(d.poses_map, d.scans, d.poses_odom, cfg, path_xy=path, noise_cache=cache)
    res = benchmark.pedantic(
        check_consistency,
        args=(d.poses_map, d.scans, d.poses_odom, cfg),
        kwargs={"path_xy": path, "noise_cache": cache},
        rounds=1 if benchmark.disabled else 5,
    )
    assert res.consistent and 120 <= res.scans <= 180
    benchmark.extra_info.update(
        scans=res.scans, pairs=res.pairs_tested, time_s=res.time_s, cpu_s=res.cpu_time_s
    )
