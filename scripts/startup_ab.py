#!/usr/bin/env python
"""Start-up of two checkouts side by side: the start-up benchmark's mission in each, interleaved.

Runs ``python -m mission.cli run --world office --seed 1 --tree explore_only`` with a 0.1 s
time limit (one tick: `tests/benchmarks/test_bench_startup.py`'s command) in each checkout
(the working directory decides which code runs), alternating checkouts for ``--rounds``
rounds, and prints per checkout the mission's ``startup_s`` (wall, process start to the end
of the first tick) and the process's CPU time, min and median. On a shared machine the CPU
time is the figure; interleaving gives both checkouts the same load.

    .venv/bin/python scripts/startup_ab.py /work/peer . --rounds 4
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkouts", nargs="+", type=Path, help="repository roots to compare")
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args()
    startup: dict[Path, list[float]] = {c: [] for c in args.checkouts}
    cpu: dict[Path, list[float]] = {c: [] for c in args.checkouts}
    with tempfile.TemporaryDirectory(prefix="ariadne-startup-") as tmp:
        cfg = Path(tmp) / "c.yaml"
        cfg.write_text("executive:\n  mission_time_limit_s: 0.1\n  explore_time_s: 0.1\n")
        for r in range(args.rounds):
            for i, root in enumerate(args.checkouts):
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                out = subprocess.run(
                    [sys.executable, "-m", "mission.cli", "run", "--world", "office",
                     "--seed", "1", "--tree", "explore_only", "--config", str(cfg),
                     "--record", str(Path(tmp) / f"r{r}-{i}"), "--json"],
                    capture_output=True, text=True, cwd=root, timeout=600, check=False,
                )  # fmt: skip
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                if out.returncode not in (0, 1):  # 1: the time limit ends the mission
                    sys.exit(f"{root}: the mission failed: {out.stderr.strip()[-500:]}")
                startup[root].append(float(json.loads(out.stdout)["startup_s"]))
                cpu[root].append(
                    after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
                )
    for root in args.checkouts:
        s, c = startup[root], cpu[root]
        print(
            f"{root}: startup_s min {min(s):.2f} median {statistics.median(s):.2f} s;"
            f" process CPU min {min(c):.2f} median {statistics.median(c):.2f} s"
            f" (startup_s {', '.join(f'{v:.2f}' for v in s)})"
        )


if __name__ == "__main__":
    main()
