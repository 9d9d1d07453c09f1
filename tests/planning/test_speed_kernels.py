"""Kernels rewritten for speed (#19) give their reference computation's values exactly,
on random inputs of many shapes: `cost_range` the numpy reduction, `large_open_components`
scipy's labels kept by size."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from planning import _astar_kernel as akernel
from planning import _frontier_kernel as fkernel


def test_cost_range_equals_the_numpy_reduction() -> None:
    rng = np.random.default_rng(3)
    for k in range(300):
        n = int(rng.integers(0, 2000))
        dtype = np.float32 if k % 3 else np.float64
        c = (1.0 + 5.0 * rng.random(n)).astype(dtype)
        c[rng.random(n) < rng.random()] = np.inf
        if k % 7 == 0 and n:
            c[rng.integers(0, n)] = np.nan  # ignored, as by the comparisons
        lo, hi = akernel.cost_range(c)
        ok = c[~np.isnan(c)]
        fin = ok[np.isfinite(ok)]
        assert lo == (ok.min() if ok.size else np.inf)
        assert hi == (fin.max() if fin.size else 0.0)
        assert type(lo) is float and type(hi) is float


def test_large_components_on_random_grids_of_any_shape() -> None:
    """Random grids (one row / column up to 60 x 80), the outside set or not at [0, 0]'s
    component, thresholds from 0 to the largest pocket: scipy's 4-connected labels kept by
    their bincount size, the component at [0, 0] always."""
    rng = np.random.default_rng(11)
    for k in range(400):
        h, w = (int(v) for v in rng.integers(1, (60, 80)))
        unk = rng.random((h, w)) < rng.random()
        unk[0, 0] = True
        labels, _ = ndimage.label(unk)
        sizes = np.bincount(labels.ravel())
        for min_cells in (0.0, 1.0, float(rng.integers(2, 12)), float(sizes[1:].max()) + k % 2):
            big = sizes >= min_cells
            big[0] = False
            big[labels[0, 0]] = True
            got = fkernel.large_open_components(unk, min_cells)
            assert got.shape == unk.shape and got.flags.c_contiguous
            assert np.array_equal(got, big[labels])


def _reachable_reference(cost: np.ndarray, width: int, start: int) -> np.ndarray:
    """The component of ``start`` among the cells whose cost is not inf (4-connected,
    scipy's labels; NaN counts as finite, as the kernel's ``!= inf`` test has it)."""
    grid = (cost != np.inf).reshape(-1, width)
    labels, _ = ndimage.label(grid)
    flat = labels.ravel()
    if cost[start] == np.inf:
        return np.zeros(cost.shape[0], dtype=bool)
    return np.asarray(flat == flat[start])


def test_reachable_padded_is_the_start_cells_component() -> None:
    """Random padded grids (an inf border: the kernel's convention) from one cell to
    80 x 90, open to mazy, starts on free and blocked cells."""
    rng = np.random.default_rng(13)
    for k in range(400):
        h, w = (int(v) for v in rng.integers(1, (80, 90)))
        c = (1.0 + rng.random((h + 2, w + 2))).astype(np.float32)
        c[rng.random(c.shape) < rng.random() * 0.7] = np.inf
        if k % 9 == 0:
            c[rng.random(c.shape) < 0.05] = np.nan
        c[0, :] = c[-1, :] = c[:, 0] = c[:, -1] = np.inf
        flat = c.ravel()
        start = (int(rng.integers(0, h)) + 1) * (w + 2) + int(rng.integers(0, w)) + 1
        got = fkernel.reachable_padded(flat, w + 2, start)
        assert np.array_equal(got, _reachable_reference(flat, w + 2, start))


def test_transform_repaired_in_place_equals_the_full_one() -> None:
    """`edt_sq_with_columns(..., inplace=True)` on grids of the same cells, edited in
    patches (obstacles appearing and vanishing, only cleared, a grid emptied to one far
    cell, an unchanged grid), chained: each repaired transform and column pass is the
    full one (rows whose raised columns never touched them kept, the others redone)."""
    from planning._edt import edt_sq_with_columns

    rng = np.random.default_rng(17)
    for trial in range(60):
        h, w = (int(v) for v in rng.integers(1, (50, 60)))
        feature = rng.random((h, w)) < 0.03 * (trial % 4)
        feature[int(rng.integers(0, h)), int(rng.integers(0, w))] = True
        sq, col = edt_sq_with_columns(feature)
        for step in range(10):
            new = feature.copy()
            ph, pw = min(h, int(rng.integers(1, 9))), min(w, int(rng.integers(1, 9)))
            r, c = int(rng.integers(0, h - ph + 1)), int(rng.integers(0, w - pw + 1))
            new[r : r + ph, c : c + pw] = rng.random((ph, pw)) < rng.random()
            if step % 3 == 1:  # obstacles only cleared (passes raised, rows kept or redone)
                new = feature.copy()
                new[r : r + ph, c : c + pw] = False
            if step == 4:
                new[:] = False
                new[-1, -1] = True
            if step == 7:
                new = feature.copy()  # nothing changed
            if not new.any():
                new[0, 0] = True
            before = (sq, col)
            sq, col = edt_sq_with_columns(new, (feature, sq, col), (0, 0), inplace=True)
            assert sq is before[0] and col is before[1]  # repaired over the old arrays
            full_sq, full_col = edt_sq_with_columns(new)
            assert np.array_equal(sq, full_sq) and np.array_equal(col, full_col)
            feature = new


def test_costmaps_repaired_over_their_sources_equal_fresh_ones() -> None:
    """A chain of map versions of the same cells (and one grown), each costmap from the
    previous one: every layer equals a fresh costmap's; a source gives its transform up
    (a second costmap from it computes its own, equal too)."""
    from perception.grid import GridMap
    from planning.config import PlanningConfig
    from planning.costmap import Costmap

    rng = np.random.default_rng(19)
    cfg = PlanningConfig()
    data = np.full((60, 80), -1, dtype=np.int8)
    data[5:55, 5:75] = 0
    data[rng.random(data.shape) < 0.02] = 100
    grid = GridMap(data, 0.05, (-1.0, 2.0))
    cm = Costmap.from_grid(grid, 0.2, cfg)
    for step in range(8):
        d = grid.data.copy()
        r, c = int(rng.integers(0, d.shape[0] - 6)), int(rng.integers(0, d.shape[1] - 6))
        d[r : r + 6, c : c + 6] = rng.choice(np.array([-1, 0, 100], dtype=np.int8), (6, 6))
        origin = grid.origin_xy
        if step == 5:  # grown by two rows below
            d = np.vstack([np.full((2, d.shape[1]), -1, dtype=np.int8), d])
            origin = (origin[0], origin[1] - 2 * 0.05)
        grid = GridMap(d, 0.05, origin)
        nxt = Costmap.from_grid(grid, 0.2, cfg, previous=cm)
        assert cm._edt_sq is None and cm._edt_col is None  # taken over
        again = Costmap.from_grid(grid, 0.2, cfg, previous=cm)  # nothing to repair from
        fresh = Costmap.from_grid(grid, 0.2, cfg)
        for name in ("obstacle", "distance_m", "traversable", "cost", "_padded_cost"):
            assert np.array_equal(getattr(nxt, name), getattr(fresh, name)), name
            assert np.array_equal(getattr(again, name), getattr(fresh, name)), name
        cm = nxt


def test_costmap_free_space_in_the_cost_pass_equals_the_numpy_masks() -> None:
    """The common path of `Costmap.from_grid` takes its free space from the grid's values
    in the cost pass: every layer equals the one from the numpy masks (known free, or
    unknown where traversable) through the space-taking pass, on random grids of every
    value (-1, 0..100) and both settings of ``unknown_traversable``."""
    from perception.grid import GridMap
    from planning._edt import _edt_sq, clearance_and_cost_of
    from planning.config import PlanningConfig
    from planning.costmap import Costmap
    from planning.footprint import Footprint

    rng = np.random.default_rng(23)
    for k in range(40):
        h, w = (int(v) for v in rng.integers(1, (40, 50)))
        data = rng.integers(-1, 101, size=(h, w)).astype(np.int8)
        data[rng.random((h, w)) < 0.5] = -1
        data[0, 0] = 100  # an obstacle: the common path
        cfg = PlanningConfig(unknown_traversable=bool(k % 2), unknown_cost_factor=1.0)
        cm = Costmap.from_grid(GridMap(data, 0.05, (0.3, -0.2)), 0.2, cfg)
        obstacle = data >= cfg.occupied_threshold
        known_free = (data >= 0) & ~obstacle
        space = known_free | ((data < 0) & ~obstacle) if cfg.unknown_traversable else known_free
        sq, _, _ = _edt_sq(obstacle, False)
        want = clearance_and_cost_of(sq, 0.05, Footprint.from_config(0.2, cfg), space)
        for name, a in zip(
            ("distance_m", "traversable", "cost", "_padded_cost"), want, strict=True
        ):
            assert np.array_equal(getattr(cm, name), np.asarray(a)), name
