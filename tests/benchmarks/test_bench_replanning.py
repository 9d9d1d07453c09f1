"""Replanning home on a 2,000 x 2,000 map after a local change (issue 19).

A 100 m x 100 m hall of 5 cm cells strewn with pillars and crates (`pillar_hall`), home
near one corner, the robot about 140 m of path away; a 1 m crate appears on the path 3 m
ahead of the robot (the costmap changes in ~2,500 cells: the crate, its clearance cost and
inflation). Each round alternates the map with and without the crate, so every replan
repairs a real change; `HomeField.plan` is timed (the costmaps are built beforehand: the
distance transform of a whole 2,000 x 2,000 map is `test_bench_distance_transform_2000`).
The same replan by a fresh A* is timed alongside. Measure with CPU time::

    .venv/bin/pytest tests/benchmarks/test_bench_replanning.py --benchmark-enable \\
        --benchmark-timer=time.process_time -p no:xdist
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mission.trials.grids import pillar_hall
from perception.grid import GridMap
from planning.astar import plan, snap_to_free, warmup
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.replanning import HomeField

ROBOT_RADIUS_M = 0.2


def _free_centre(cm: Costmap, xy: tuple[float, float]) -> tuple[float, float]:
    (r, c), _ = snap_to_free(cm, xy, radius_m=5.0)
    x, y = cm.grid.cell_to_world(np.array([[r, c]]))[0]
    return float(x), float(y)


@pytest.fixture(scope="module")
def scene():
    grid = pillar_hall()
    cfg = PlanningConfig()
    before = Costmap.from_grid(grid, ROBOT_RADIUS_M, cfg)
    home = _free_centre(before, (3.0, 3.0))
    robot = _free_centre(before, (90.0, 85.0))
    warmup()
    path = plan(before, robot, home).path_xy
    along = np.r_[0.0, np.cumsum(np.hypot(*np.diff(path, axis=0).T))]
    x, y = path[int(np.searchsorted(along, 3.0))]
    data = grid.data.copy()
    r, c = grid.world_to_cell(np.array([[x, y]]))[0]
    data[r - 10 : r + 10, c - 10 : c + 10] = 100  # a 1 m crate on the path
    after = Costmap.from_grid(GridMap(data, grid.resolution_m, grid.origin_xy), ROBOT_RADIUS_M, cfg)
    field = HomeField(home)
    field.plan(before, robot)  # the whole field, once
    field.plan(after, robot)  # kernels loaded, arrays warm
    return field, before, after, home, robot


def test_bench_replan_home_after_local_change(benchmark, scene) -> None:
    field, before, after, home, robot = scene
    maps = itertools.cycle([before, after])
    results = []

    def replan():
        cm = next(maps)
        results.append((cm, field.plan(cm, robot)))

    benchmark(replan)
    replan()  # with --benchmark-disable (the suite) the benchmark ran once: one of each map
    assert field.builds == 1 and 1000 < field.last_changed_cells < 10000
    for cm, res in results[-2:]:  # one of each map: the cost of a fresh A*
        assert res.cost_m == pytest.approx(plan(cm, robot, home).cost_m, rel=1e-9)
    assert results[-1][1].cost_m != results[-2][1].cost_m  # the crate made a detour


def test_bench_replan_home_unchanged_map(benchmark, scene) -> None:
    field, before, _, home, robot = scene
    off_path = _free_centre(before, (robot[0] - 1.5, robot[1] + 1.0))
    res = benchmark(field.plan, before, off_path)
    assert res.cost_m == pytest.approx(plan(before, off_path, home).cost_m, rel=1e-9)


def test_bench_replan_home_fresh_astar(benchmark, scene) -> None:
    _, _, after, home, robot = scene
    res = benchmark(plan, after, robot, home)
    assert res.length_m > 100.0
