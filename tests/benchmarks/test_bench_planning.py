"""Planning and localization speed (pytest-benchmark; one run each in the normal suite).

Numbers for the report: ``scripts/planning_bench.py`` (medians and the A* / MCP ratio).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import LocalizationConfig
from perception.geometry import Pose2
from perception.localization import Beams, MonteCarloLocalizer, expected_ranges
from planning.astar import plan, warmup
from planning.config import PlanningConfig
from planning.costmap import Costmap
from tests.planning.grids import maze_endpoints, maze_grid

MAZE_RADIUS_M = 0.2


@pytest.fixture(scope="module")
def maze():
    grid = maze_grid(2000, 20, 2, 0.05, seed=0)
    cm = Costmap.from_grid(grid, MAZE_RADIUS_M, PlanningConfig())
    warmup()
    return grid, cm


def test_bench_astar_maze_2000(benchmark, maze) -> None:
    _, cm = maze
    start, goal = maze_endpoints(cm.grid)
    res = benchmark(plan, cm, start, goal)
    assert res.length_m > 100.0  # a path across the whole maze


def test_bench_skimage_mcp_maze_2000(benchmark, maze) -> None:
    from skimage.graph import MCP_Geometric

    _, cm = maze
    start, goal = maze_endpoints(cm.grid)
    (s,), (g,) = cm.grid.world_to_cell(np.array([start])), cm.grid.world_to_cell(np.array([goal]))

    def run() -> float:
        mcp = MCP_Geometric(cm.cost, fully_connected=True)
        costs, _ = mcp.find_costs([tuple(s)], [tuple(g)])
        return float(costs[g[0], g[1]])

    assert math.isfinite(benchmark(run))


def test_bench_distance_transform_2000(benchmark, maze) -> None:
    grid, _ = maze
    cm = benchmark(Costmap.from_grid, grid, MAZE_RADIUS_M, PlanningConfig())
    assert cm.traversable.any()


def office_like_grid():
    from tests.perception.test_localization import room

    return room()


def test_bench_mcl_update_500x100(benchmark) -> None:
    grid = office_like_grid()
    cfg = LocalizationConfig(particles=500, beams=100)
    mcl = MonteCarloLocalizer(cfg, np.random.default_rng(0))
    true = Pose2(5.0, 2.5, 0.4)
    mcl.reset(grid, true, (0.1, 0.1, 0.05))
    rng = np.random.default_rng(1)
    ang = rng.uniform(-math.pi / 4, math.pi / 4, 100)
    r = expected_ranges(grid, true, ang, 4.5)
    hit = np.isfinite(r)
    beams = Beams(
        ang,
        np.where(hit, r, rng.uniform(1.0, 4.5, 100)),
        np.where(hit & (np.arange(100) % 2 == 0), 0, 1),
    )
    mcl.correct_beams(beams)  # compile / warm
    assert benchmark(mcl.correct_beams, beams)
    assert mcl.estimate().distance_to(true) < 0.1
