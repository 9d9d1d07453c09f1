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
