"""Planning/localization speed: A* vs scikit-image MCP_Geometric side by side, EDT, MCL.

Usage: .venv/bin/python scripts/planning_bench.py [--rounds 7]

A* and MCP run interleaved on the same 2,000 x 2,000 maze (5 cm cells, corridors 0.9 m,
robot radius 0.2 m, a path across the whole map), so machine load hits both alike; the
ratio of medians is reported with the load average.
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

from perception.config import LocalizationConfig
from perception.geometry import Pose2
from perception.localization import Beams, MonteCarloLocalizer, expected_ranges
from planning.astar import plan, warmup
from planning.config import PlanningConfig
from planning.costmap import Costmap
from tests.perception.test_localization import room
from tests.planning.grids import maze_endpoints, maze_grid


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    from skimage.graph import MCP_Geometric

    grid = maze_grid(2000, 20, 2, 0.05, seed=0)
    t_edt = []
    for _ in range(3):
        t0 = time.perf_counter()
        cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
        t_edt.append(time.perf_counter() - t0)
    warmup()
    start, goal = maze_endpoints(grid)
    s = tuple(grid.world_to_cell(np.array([start]))[0])
    g = tuple(grid.world_to_cell(np.array([goal]))[0])
    t_a, t_m = [], []
    res = None
    mcp_cost = math.nan
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        res = plan(cm, start, goal)
        t_a.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        mcp = MCP_Geometric(cm.cost, fully_connected=True)
        costs, _ = mcp.find_costs([s], [g])
        t_m.append(time.perf_counter() - t0)
        mcp_cost = float(costs[g]) * grid.resolution_m
    assert res is not None
    # MCL: 500 particles x 100 beams (half hit, half floor) in a 10 x 8 m room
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
            t0 = time.perf_counter()
            mcl.correct_beams(beams)
            ts.append(time.perf_counter() - t0)
        t_mcl[model] = float(np.median(ts))
    out = {
        "load_average_1min": os.getloadavg()[0],
        "astar_median_s": float(np.median(t_a)),
        "astar_min_s": float(np.min(t_a)),
        "mcp_median_s": float(np.median(t_m)),
        "ratio_astar_over_mcp": float(np.median(t_a) / np.median(t_m)),
        "astar_length_m": res.length_m,
        "astar_cost_m": res.cost_m,
        "mcp_cost_m": mcp_cost,
        "astar_expanded_cells": res.expanded_cells,
        "costmap_edt_median_s": float(np.median(t_edt)),
        "mcl_update_500x100_median_s": t_mcl,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
