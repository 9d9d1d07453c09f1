#!/usr/bin/env python
"""Frontier selection's map part (`planning.frontiers.frontier_goals`) on the benchmark's map
(`tests/benchmarks/test_bench_planning.py`'s ``exploration_map``), timed in CPU with the code
of the checkout it is run from: a peer's figure for the same map.

    .venv/bin/python scripts/frontier_bench.py                      # this checkout
    cd PEER && /path/to/.venv/bin/python /path/to/scripts/frontier_bench.py   # the peer's code
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=30)
    args = ap.parse_args()
    sys.path.insert(0, os.getcwd())  # the code measured: the checkout run from
    spec = importlib.util.spec_from_file_location(
        "bench_planning", HERE / "tests" / "benchmarks" / "test_bench_planning.py"
    )
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from planning.frontiers import frontier_goals

    make = getattr(bench.exploration_map, "__wrapped__", bench.exploration_map)
    grid, cm, robot = make()
    fs = frontier_goals(grid, cm, robot, cm.config)
    times = []
    for _ in range(args.calls):
        c0 = time.process_time()
        frontier_goals(grid, cm, robot, cm.config)
        times.append(time.process_time() - c0)
    print(
        f"{os.getcwd()}: {grid.shape[0]} x {grid.shape[1]} cells, {len(fs)} frontiers "
        f"({sum(f.reachable for f in fs)} reachable): median {1e3 * statistics.median(times):.2f} ms"
        f" CPU, min {1e3 * min(times):.2f} ms ({args.calls} calls)"
    )


if __name__ == "__main__":
    main()
