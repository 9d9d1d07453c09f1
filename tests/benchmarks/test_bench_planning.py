"""Planning and localization speed (pytest-benchmark; one run each in the normal suite).

The hard maze (issue 19): 2,000 x 2,000 cells of 5 cm, a recursive-backtracker maze of
2 m corridors (one path between any two points, so the heuristic helps little), from one
corner to the opposite one. A* and scikit-image's ``MCP_Geometric`` (a Cython Dijkstra)
search the same step-cost array, on equal terms (point robot, no margin, clearance weight
0: pure path length) and with the default clearance cost. Measure with CPU time::

    .venv/bin/pytest tests/benchmarks/test_bench_planning.py --benchmark-enable \
        --benchmark-timer=time.process_time -p no:xdist

``scripts/planning_bench.py`` runs the two interleaved and reports the ratio of medians.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.trials.grids import PEER_CONFIGS, hard_maze, mcp_cost_and_length, room
from perception.config import LocalizationConfig
from perception.geometry import Pose2
from perception.localization import Beams, MonteCarloLocalizer, expected_ranges
from planning.astar import plan, warmup
from planning.config import PlanningConfig
from planning.costmap import Costmap

CONFIGS = PEER_CONFIGS


@pytest.fixture(scope="module")
def maze():
    grid, start, goal = hard_maze()
    warmup()
    return grid, start, goal


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def maze_costmap(request, maze):
    grid, start, goal = maze
    cm = Costmap.from_grid(grid, 0.0, CONFIGS[request.param])
    plan(cm, start, goal)  # the padded cost array and the work arrays, as in a second query
    return cm, start, goal


def test_bench_astar_hard_maze(benchmark, maze_costmap) -> None:
    cm, start, goal = maze_costmap
    res = benchmark(plan, cm, start, goal)
    mcp_cost, mcp_length = mcp_cost_and_length(cm, start, goal)
    # MCP may cut corners (a diagonal past a wall's corner); A* may not: slightly longer
    assert res.length_m == pytest.approx(mcp_length, rel=0.01)
    assert mcp_cost <= res.cost_m <= mcp_cost * 1.01
    assert res.length_m > 500.0  # the maze's one path winds across the whole map


def test_bench_skimage_mcp_hard_maze(benchmark, maze_costmap) -> None:
    cm, start, goal = maze_costmap
    cost, _ = benchmark(mcp_cost_and_length, cm, start, goal)
    assert math.isfinite(cost)


def test_bench_distance_transform_2000(benchmark, maze) -> None:
    grid, _, _ = maze
    cm = benchmark(Costmap.from_grid, grid, 0.2, PlanningConfig())
    assert cm.traversable.any()


def office_like_grid():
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
