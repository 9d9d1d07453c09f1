"""Hand-made and generated grids for the planning tests and benchmarks."""

from __future__ import annotations

import numpy as np

from perception.grid import GridMap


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
