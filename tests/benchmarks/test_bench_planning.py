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

from mission.trials.grids import PEER_CONFIGS, hard_maze, mcp_cost_and_length, pillar_hall, room
from perception.config import LocalizationConfig
from perception.geometry import Pose2
from perception.grid import GridMap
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


def _explored(truth: GridMap, views: list[tuple[float, float]], range_m: float) -> GridMap:
    """``truth`` as a lidar at ``views`` has seen it (1,440 rays each, ``range_m``): cells
    along a ray up to its first obstacle known (free, or the obstacle), the rest unknown.
    A mid-exploration map: frontiers at the range limit and in the obstacles' shadows."""
    res = truth.resolution_m
    seen = np.full(truth.shape, -1, dtype=np.int8)
    ang = np.linspace(-math.pi, math.pi, 1440, endpoint=False)
    steps = np.arange(0.0, range_m, res / 2)
    for vx, vy in views:
        xs = vx + np.cos(ang)[:, None] * steps
        ys = vy + np.sin(ang)[:, None] * steps
        rc = truth.world_to_cell(np.column_stack([xs.ravel(), ys.ravel()]))
        r = rc[:, 0].reshape(xs.shape).clip(0, truth.shape[0] - 1)
        c = rc[:, 1].reshape(xs.shape).clip(0, truth.shape[1] - 1)
        hit = truth.data[r, c] >= 50
        before = np.cumsum(hit, axis=1) - hit == 0  # up to and including the first hit
        seen[r[before], c[before]] = truth.data[r[before], c[before]]
    return GridMap(seen, res, truth.origin_xy)


@pytest.fixture(scope="module")
def exploration_map():
    """A 30 x 30 m pillar hall (5 cm) explored from 8 points along a 16 m drive, at 8 m
    range: 600 x 600 cells like the office mission's map at its end (484 x 856), 19 frontiers."""
    truth = pillar_hall(size_cells=600, n_pillars=60, seed=3)
    views = [(4.0 + 2.0 * i, 15.0 + (1.0 if i % 2 else -1.0)) for i in range(8)]
    grid = _explored(truth, views, 8.0)
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
    warmup()
    return grid, cm, views[-1]


def test_bench_frontier_goals(benchmark, exploration_map) -> None:
    """Frontier selection's map part (issue 19: ~290 per 10-minute mission): the frontier
    mask, its groups, and each group's goal (the reachable cell nearest to its middle)."""
    from planning.frontiers import frontier_goals

    grid, cm, robot = exploration_map
    fs = benchmark(frontier_goals, grid, cm, robot, cm.config)
    reachable = [f for f in fs if f.reachable]
    assert len(fs) >= 10 and len(reachable) >= 5
    for f in reachable:  # a goal is traversable and within reach of its frontier
        assert f.goal_cell is not None and bool(cm.traversable[f.goal_cell])
        d = float(np.min(np.hypot(*(f.cells_xy - np.asarray(f.goal_xy)).T)))
        assert d <= cm.inflated_radius_m + cm.config.frontier_goal_reach_m + 1e-9
