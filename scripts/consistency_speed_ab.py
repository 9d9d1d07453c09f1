"""Compare the consistency test's speed of two checkouts, alternating within one minute.

The shared machine's speed varies by up to 2x from minute to minute, so a benchmark of one
version now against a figure of the other from earlier says little. This runs the issue-10
benchmark input (FR079 corrected, its first 1,100 subsampled scans, 8 m max range) in a fresh
process per checkout, alternating A, B, A, B ..., and prints each run's minimum and median
CPU time of the test itself (``cpu_time_s``) over ``--rounds`` calls, plus the results so a
changed answer shows. Usage (one core, as the target is stated):

``git worktree add -f /tmp/old <rev> --detach``
``NUMBA_NUM_THREADS=1 .venv/bin/python scripts/consistency_speed_ab.py /tmp/old . [--pairs 2]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

_CHILD = """
import sys, numpy as np
sys.path.insert(0, {repo!r})
from pathlib import Path
from perception.config import ConsistencyConfig
from perception.consistency import check_consistency, subsample_indices
from perception.logs import load_scan_dataset
d = load_scan_dataset(Path({log!r}))
cfg = ConsistencyConfig(max_range_m=8.0)
seq = subsample_indices(d.poses_map, 0.5, np.radians(10.0))[:{scans}]
pm, scans, po = d.poses_map[seq], [d.scans[i] for i in seq], d.poses_odom[seq]
check_consistency(pm[:60], scans[:60], po[:60], cfg)  # kernels compiled / loaded
t = []
for _ in range({rounds}):
    r = check_consistency(pm, scans, po, cfg)
    t.append(r.cpu_time_s)
print(f"min {{min(t):.3f}} s  median {{float(np.median(t)):.3f}} s  "
      f"pairs {{r.pairs_tested}} failed {{r.pairs_failed}} inconsistent {{len(r.inconsistent_scans)}}")
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="first checkout (repository root)")
    ap.add_argument("b", type=Path, help="second checkout (repository root)")
    ap.add_argument("--pairs", type=int, default=2, help="A/B alternations")
    ap.add_argument("--rounds", type=int, default=7, help="timed calls per run")
    ap.add_argument("--scans", type=int, default=1100)
    ap.add_argument("--data", type=Path, default=Path("../shared/data"))
    args = ap.parse_args()
    log = (args.data / "carmen" / "freiburg-079-corrected.log.gz").resolve()
    for _ in range(args.pairs):
        for repo in (args.a, args.b):
            code = _CHILD.format(
                repo=str(repo.resolve()), log=str(log), scans=args.scans, rounds=args.rounds
            )
            out = subprocess.run(
                [sys.executable, "-c", code], cwd=repo, capture_output=True, text=True
            )
            line = out.stdout.strip() or out.stderr.strip().splitlines()[-1]
            print(f"{repo!s:30s} {line}", flush=True)


if __name__ == "__main__":
    main()
