"""Issue 10 acceptance figures: the consistency test on the shared CARMEN logs.

Prints, per log: scans tested, pairs tested/failed, inconsistent scans, wall and CPU time
of the test (parsing excluded), plus the injected-error and path-local (Fig. 2) cases on
ACES and the speed benchmark's input (FR079 corrected, its first 1,100 subsampled scans; the
target is 1.0 s on one core). Usage (single-threaded CPU figures):
``NUMBA_NUM_THREADS=1 .venv/bin/python scripts/consistency_acceptance.py [DATA_DIR]``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from perception.config import ConsistencyConfig
from perception.consistency import check_consistency, subsample_indices, warmup
from perception.logs import load_scan_dataset


def _row(name: str, res) -> None:  # type: ignore[no-untyped-def]
    print(
        f"{name:34s} {'consistent' if res.consistent else 'INCONSISTENT':12s} "
        f"scans {res.scans:5d}  pairs {res.pairs_tested:7d}  failed {res.pairs_failed:6d}  "
        f"inconsistent scans {len(res.inconsistent_scans):4d}  "
        f"time {res.time_s:6.3f} s  cpu {res.cpu_time_s:6.3f} s"
    )


def main() -> None:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("../shared/data")
    carmen = data / "carmen"
    cfg = ConsistencyConfig(max_range_m=8.0)  # Consist's default for laser logs
    warmup()
    for name in (
        "aces-corrected.log.gz",
        "aces.clf.bz2",
        "freiburg-079-corrected.log.gz",
        "fr079.clf.bz2",
    ):
        d = load_scan_dataset(carmen / name)
        _row(f"{name} ({d.kind})", check_consistency(d.poses_map, d.scans, d.poses_odom, cfg))
        if name.startswith("freiburg"):  # the benchmark's input; best CPU time of 3
            seq = subsample_indices(d.poses_map, 0.5, math.radians(10.0))[:1100]
            args = (d.poses_map[seq], [d.scans[i] for i in seq], d.poses_odom[seq], cfg)
            runs = [check_consistency(*args) for _ in range(3)]
            _row("FR079 corrected, 1,100 scans", min(runs, key=lambda r: r.cpu_time_s))
    aces = load_scan_dataset(carmen / "aces-corrected.log.gz")
    k = len(aces.poses_map) // 2
    for label, dx, rot_deg in (
        ("ACES + 0.5 m shift", 0.5, 0.0),
        ("ACES + 0.25 m shift", 0.25, 0.0),
        ("ACES + 2 deg rotation", 0.0, 2.0),
        ("ACES + 1 deg rotation", 0.0, 1.0),
    ):
        pm = aces.poses_map.copy()
        pm[k:, 0] += dx
        a = math.radians(rot_deg)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        pm[k:, :2] = (pm[k:, :2] - pm[k, :2]) @ rot.T + pm[k, :2]
        pm[k:, 2] += a
        _row(label, check_consistency(pm, aces.scans, aces.poses_odom, cfg))
    robot = ConsistencyConfig()  # 4.5 m, margin 9 m
    pm = aces.poses_map.copy()
    pm[255:, :2] += (0.5, 0.3)
    for label, path in (
        ("Fig.2 ACES full (corrupted)", None),
        ("Fig.2 ACES A->B top corridor", np.array([[12.0, 0.0], [22.0, 0.0]])),
        ("Fig.2 ACES C->D middle corridor", np.array([[-0.5, -5.0], [-0.5, -30.0]])),
    ):
        _row(label, check_consistency(pm, aces.scans, aces.poses_odom, robot, path_xy=path))


if __name__ == "__main__":
    main()
