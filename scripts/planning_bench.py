"""Planning/localization speed: A* vs scikit-image MCP_Geometric side by side, EDT, MCL.

Usage: .venv/bin/python scripts/planning_bench.py [--rounds 7]

The hard maze of issue 19 (2,000 x 2,000 cells of 5 cm, recursive backtracker, 2 m
corridors, corner to corner): A* (`planning.astar.plan`) and MCP (a Cython Dijkstra) search
the same step-cost array, interleaved round by round so the shared machine's load hits both
alike, timed in CPU time (``time.process_time``), on equal terms (point robot, no margin,
clearance weight 0) and with the default clearance cost. Reports medians and the ratio of
medians, path lengths and costs, the costmap (distance transform) time, and MCL updates.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.trials.grids import PEER_CONFIGS as CONFIGS
from mission.trials.grids import hard_maze, mcp_cost_and_length, room
from perception.config import LocalizationConfig
from perception.geometry import Pose2
from perception.localization import Beams, MonteCarloLocalizer, expected_ranges
from planning.astar import plan, warmup
from planning.costmap import Costmap


def _median(xs: list[float]) -> float:
    return float(np.median(xs))


def maze_rounds(rounds: int) -> dict[str, object]:
    grid, start, goal = hard_maze()
    warmup()
    out: dict[str, object] = {}
    t_edt = []
    for name, cfg in sorted(CONFIGS.items()):
        t0 = time.process_time()
        cm = Costmap.from_grid(grid, 0.0, cfg)
        t_edt.append(time.process_time() - t0)
        plan(cm, start, goal)  # padded cost array and work arrays, as in a second query
        t_a, t_m = [], []
        res = None
        mcp = (math.nan, math.nan)
        for _ in range(rounds):
            t0 = time.process_time()
            res = plan(cm, start, goal)
            t_a.append(time.process_time() - t0)
            t0 = time.process_time()
            mcp = mcp_cost_and_length(cm, start, goal)
            t_m.append(time.process_time() - t0)
        assert res is not None
        out[name] = {
            "astar_median_ms": 1e3 * _median(t_a),
            "astar_min_ms": 1e3 * min(t_a),
            "mcp_median_ms": 1e3 * _median(t_m),
            "ratio_astar_over_mcp": _median(t_a) / _median(t_m),
            "astar_length_m": res.length_m,
            "mcp_length_m": mcp[1],
            "length_ratio": res.length_m / mcp[1],
            "astar_cost_m": res.cost_m,
            "mcp_cost_m": mcp[0],
            "astar_expanded_cells": res.expanded_cells,
        }
    out["costmap_edt_median_ms"] = 1e3 * _median(t_edt)
    return out


def mcl_rounds() -> dict[str, float]:
    """MCL: 500 particles x 100 beams (half hit, half floor) in a 10 x 8 m room."""
    mgrid = room()
    mcl = MonteCarloLocalizer(
        LocalizationConfig(particles=500, beams=100), np.random.default_rng(0)
    )
    true = Pose2(5.0, 2.5, 0.4)
    mcl.reset(mgrid, true, (0.1, 0.1, 0.05))
    rng = np.random.default_rng(1)
    ang = rng.uniform(-math.pi / 4, math.pi / 4, 100)
    r = expected_ranges(mgrid, true, ang, 4.5)
    hit = np.isfinite(r)
    kinds = np.where(hit & (np.arange(100) % 2 == 0), 0, 1)
    beams = Beams(ang, np.where(hit, r, rng.uniform(1.0, 4.5, 100)), kinds)
    t_mcl = {}
    for model in ("raycast", "likelihood_field"):
        mcl.config = LocalizationConfig(particles=500, beams=100, model=model)
        mcl.correct_beams(beams)
        ts = []
        for _ in range(50):
            t0 = time.process_time()
            mcl.correct_beams(beams)
            ts.append(time.process_time() - t0)
        t_mcl[model] = 1e3 * _median(ts)
    return t_mcl


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    out: dict[str, object] = {"load_average_1min": os.getloadavg()[0], "timer": "process_time"}
    out["hard_maze_2000"] = maze_rounds(args.rounds)
    out["mcl_update_500x100_median_ms"] = mcl_rounds()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
