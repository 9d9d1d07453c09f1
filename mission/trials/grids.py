"""Small worlds and generated grids for trials, tests and benchmarks: a mini office for
exploration runs of seconds, mazes and a pillar hall for the planners, a room for MCL, and
the planners' reference peer (scikit-image's MCP_Geometric)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perception.geometry import Pose2
from perception.grid import GridMap
from planning.config import PlanningConfig
from planning.costmap import Costmap

if TYPE_CHECKING:
    from mission.hardware.sim.world import World


def mini_office() -> World:
    """A small office (16 x 10 m at 0.1 m): a corridor, three rooms with doors, one of them
    through another, for exploration tests that must finish in seconds."""
    from mission.hardware.sim.world import World

    free = np.zeros((100, 160), dtype=bool)

    def rect(x0: float, y0: float, x1: float, y1: float) -> None:
        free[round(y0 * 10) : round(y1 * 10), round(x0 * 10) : round(x1 * 10)] = True

    rect(1.0, 1.0, 15.0, 3.2)  # corridor
    for x0 in (1.0, 5.7, 10.4):  # rooms north of the corridor, 0.2 m walls
        rect(x0, 3.4, x0 + 4.5, 8.6)
        rect(x0 + 1.5, 3.1, x0 + 2.7, 3.5)  # 1.2 m door
    rect(5.4, 6.0, 5.8, 7.2)  # inner door between the first two rooms
    data = np.where(free, 0, 100).astype(np.int8)
    return World("mini_office", GridMap(data, 0.1), 2.0, Pose2(2.0, 2.1, 0.0), 0, "test")


def maze_grid(
    size_cells: int = 2000,
    pitch_cells: int = 20,
    wall_cells: int = 2,
    resolution_m: float = 0.05,
    seed: int = 0,
    loops: float = 0.0,
) -> GridMap:
    """A perfect maze (iterative recursive backtracker), rasterised to an occupancy grid.

    Maze cells are ``pitch_cells`` wide with walls ``wall_cells`` thick; the outer border is
    walled. ``loops`` is the fraction of extra walls removed (0 = one path between any two
    points). Free = 0, wall = 100.
    """
    rng = np.random.default_rng(seed)
    m = size_cells // pitch_cells
    # open_e[i, j]: passage from (i, j) to (i, j+1); open_n[i, j]: to (i+1, j)
    open_e = np.zeros((m, m), dtype=bool)
    open_n = np.zeros((m, m), dtype=bool)
    seen = np.zeros((m, m), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [
            (i + di, j + dj)
            for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0))
            if 0 <= i + di < m and 0 <= j + dj < m and not seen[i + di, j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        ni, nj = nbrs[int(rng.integers(len(nbrs)))]
        if ni == i:
            open_e[i, min(j, nj)] = True
        else:
            open_n[min(i, ni), j] = True
        seen[ni, nj] = True
        stack.append((ni, nj))
    if loops > 0:
        open_e |= rng.random((m, m)) < loops
        open_n |= rng.random((m, m)) < loops
    data = np.zeros((size_cells, size_cells), dtype=np.int8)
    p, w = pitch_cells, wall_cells
    for k in range(m + 1):  # full wall lines, then carve the passages
        data[min(k * p, size_cells - w) : min(k * p, size_cells - w) + w, :] = 100
        data[:, min(k * p, size_cells - w) : min(k * p, size_cells - w) + w] = 100
    for i in range(m):
        for j in range(m):
            if open_e[i, j] and j + 1 < m:
                data[i * p + w : (i + 1) * p, (j + 1) * p : (j + 1) * p + w] = 0
            if open_n[i, j] and i + 1 < m:
                data[(i + 1) * p : (i + 1) * p + w, j * p + w : (j + 1) * p] = 0
    return GridMap(data, resolution_m, (0.0, 0.0))


def maze_endpoints(grid: GridMap, pitch_cells: int = 20, wall_cells: int = 2) -> tuple:
    """Centres of the lower-left and upper-right maze cells (x, y), m."""
    res = grid.resolution_m
    half = (pitch_cells + wall_cells) / 2 * res
    m = grid.shape[0] // pitch_cells
    far = (m - 1) * pitch_cells * res + half
    return (half, half), (far, far)


def hard_maze(
    size_cells: int = 2000, resolution_m: float = 0.05, corridor_m: float = 2.0, seed: int = 0
) -> tuple[GridMap, tuple[float, float], tuple[float, float]]:
    """Issue 19's hard maze: a recursive-backtracker maze of ``corridor_m`` pitch (walls
    two cells thick) and the centres of two opposite corner cells as (start, goal), m."""
    pitch = round(corridor_m / resolution_m)
    grid = maze_grid(size_cells, pitch, 2, resolution_m, seed=seed)
    start, goal = maze_endpoints(grid, pitch, 2)
    return grid, start, goal


def pillar_hall(
    size_cells: int = 2000, resolution_m: float = 0.05, n_pillars: int = 1500, seed: int = 0
) -> GridMap:
    """A walled hall strewn with rectangular pillars and crates (0.3-2 m sides, seeded):
    open space with many ways around every obstacle, like a warehouse or a cave hall."""
    rng = np.random.default_rng(seed)
    data = np.zeros((size_cells, size_cells), dtype=np.int8)
    data[:2, :] = data[-2:, :] = data[:, :2] = data[:, -2:] = 100
    lo, hi = round(0.3 / resolution_m), round(2.0 / resolution_m)
    for _ in range(n_pillars):
        h, w = rng.integers(lo, hi + 1, 2)
        r, c = rng.integers(0, size_cells - h), rng.integers(0, size_cells - w)
        data[r : r + h, c : c + w] = 100
    return GridMap(data, resolution_m, (0.0, 0.0))


def room(resolution_m: float = 0.05) -> GridMap:
    """10 m x 8 m room with pillars and an inner wall (so every pose is well constrained),
    for localization tests and benchmarks (cells of 5 cm)."""
    data = np.zeros((160, 200), dtype=np.int8)
    data[:2, :] = data[-2:, :] = data[:, :2] = data[:, -2:] = 100
    data[60:70, 40:50] = 100
    data[100:104, 90:160] = 100
    data[30:40, 140:150] = 100
    data[120:150, 30:34] = 100
    return GridMap(data, resolution_m)


def mcp_cost_and_length(
    cm: Costmap, start: tuple[float, float], goal: tuple[float, float]
) -> tuple[float, float]:
    """scikit-image's MCP_Geometric (a Cython Dijkstra, the benchmarks' reference peer) on
    the same step costs as A*: (cost, path length), m."""
    from skimage.graph import MCP_Geometric

    (s,), (g,) = cm.grid.world_to_cell(np.array([start])), cm.grid.world_to_cell(np.array([goal]))
    mcp = MCP_Geometric(cm.cost, fully_connected=True)
    costs, _ = mcp.find_costs([tuple(s)], [tuple(g)])
    path = np.asarray(mcp.traceback(tuple(g)), dtype=np.float64)
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    res = cm.resolution_m
    return float(costs[g[0], g[1]]) * res, length * res


#: A* against the peer: on equal terms (point robot, no margin, no clearance cost: pure
#: path length) and with the default clearance cost.
PEER_CONFIGS = {
    "equal_terms": PlanningConfig(safety_margin_m=0.0, clearance_weight=0.0),
    "clearance_cost": PlanningConfig(safety_margin_m=0.0),
}
