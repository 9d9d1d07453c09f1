"""The pairwise stage of the consistency test (module docstring of
:mod:`perception.consistency`, steps 2, 3 and 5): the inconsistency distances of candidate
pairs, exact or decided from bounds.

The compiled work is in :mod:`._pair_kernel` (pair by pair) and :mod:`._sweep` (polygon by
polygon over one grid of all points, for the bounds of a whole test).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.config import ConsistencyConfig
from perception.consistency.polygons import PlacedPolygons
from perception.geometry import FloatArray

#: Modes of the pair kernel (:func:`pair_statistics`; its docstring in :mod:`._pair_kernel`).
#: ``MODE_EXACT``: exact statistics of every tested pair. ``MODE_TEST``: pairs that provably
#: pass the z-test are decided from upper bounds. ``MODE_NOISE``: pairs that provably stay
#: under the half-normal prior of the noise estimate are decided from upper bounds.
MODE_EXACT, MODE_TEST, MODE_NOISE = 0, 1, 2

#: Pairs per call of the sweep (~110 MB of per-pair accumulators).
_SWEEP_PAIRS = 1_000_000


@dataclass(slots=True)
class PairStatistics:
    """Per candidate pair (P,), pooled both ways (scan i's points in j's polygon and back).

    :param count: occluding points (before the drop).
    :param mean_drop: mean of d (m) after dropping the ``drop`` largest.
    :param n_drop: how many distances remain after the drop.
    :param mean_all: mean of all d (m) (the noise estimate: no drop).
    :param var_all: sample variance (n - 1) of all d (m^2).
    :param exact: 1 where the means and variance are exact, 0 where the pair was decided
        from bounds (the values are then bounds). Entries of untested pairs
        (count < min_count) are 0.
    """

    count: np.ndarray
    mean_drop: FloatArray
    n_drop: np.ndarray
    mean_all: FloatArray
    var_all: FloatArray
    exact: np.ndarray


def pair_statistics(
    placed: PlacedPolygons,
    pi: np.ndarray,
    pj: np.ndarray,
    min_count: int,
    drop: int,
    mode: int = MODE_EXACT,
    mu: FloatArray | None = None,
    var: FloatArray | None = None,
    prm: Sequence[float] = (),
) -> PairStatistics:
    """Inconsistency-distance statistics of the pairs (``pi[p]``, ``pj[p]``) of ``placed``.

    :param min_count: a pair is tested only with at least this many occluding points.
    :param drop: the ``drop`` largest distances are discarded as outliers for ``mean_drop``.
    :param mode: ``MODE_EXACT``, ``MODE_TEST`` or ``MODE_NOISE``.
    :param mu, var: (P,) each pair's mu (m) and sigma^2 (m^2) (``MODE_TEST``).
    :param prm: ``MODE_TEST``: (Phi^-1(1 - alpha),); ``MODE_NOISE``: (z_{1-noise_alpha},
        prior sigma^2, prior mu).
    """
    from perception.consistency import _pair_kernel as kern

    empty = np.zeros(0)
    out = kern.pair_kernel(  # type: ignore[call-arg]
        np.ascontiguousarray(pi, dtype=np.int64),
        np.ascontiguousarray(pj, dtype=np.int64),
        *placed.kernel_args(),
        int(min_count),
        int(drop),
        int(mode),
        empty if mu is None else np.ascontiguousarray(mu, dtype=np.float64),
        empty if var is None else np.ascontiguousarray(var, dtype=np.float64),
        np.array([*prm, 0.0, 0.0, 0.0][:3], dtype=np.float64),
    )
    return PairStatistics(*out)


def bounded_test_statistics(
    placed: PlacedPolygons,
    pi: np.ndarray,
    pj: np.ndarray,
    mu_p: FloatArray,
    var_p: FloatArray,
    zth: float,
    config: ConsistencyConfig,
) -> tuple[np.ndarray, FloatArray, np.ndarray, np.ndarray]:
    """(count, mean_drop, n_drop, exact) of the test's pairs: every pair's count; the pairs
    whose upper-bound mean does not already clear the z-test cut-off (:mod:`._sweep`; the
    others pass whatever their exact mean) go to the pair kernel's ``MODE_TEST``, which
    decides them with tighter bounds or computes their exact statistics (``exact`` 1)."""
    from perception.consistency import _sweep as sweep

    cell = sweep.grid_cell(placed.P)
    org, dim, cstart, G, GS = sweep.point_grid(placed.P, placed.poff, cell)
    pi = np.ascontiguousarray(pi, dtype=np.int64)
    pj = np.ascontiguousarray(pj, dtype=np.int64)
    mu_p = np.ascontiguousarray(mu_p, dtype=np.float64)
    var_p = np.ascontiguousarray(var_p, dtype=np.float64)
    count = np.zeros(len(pi), dtype=np.int64)
    undecided = np.zeros(len(pi), dtype=np.uint8)
    # the sweep keeps ~14 numbers per pair: chunks of pairs bound its memory on huge maps
    for a in range(0, len(pi), _SWEEP_PAIRS):
        b = a + _SWEEP_PAIRS
        count[a:b], undecided[a:b] = sweep.sweep_bounds(
            pi[a:b], pj[a:b], placed.V, placed.S, placed.voff, placed.loff, placed.lut,
            org, dim, cstart, G, GS, cell, mu_p[a:b], var_p[a:b], float(zth),
            int(config.min_occluding_points), int(config.outliers_dropped),
        )  # fmt: skip
    mean_drop = np.zeros(len(pi))
    n_drop = np.zeros(len(pi), dtype=np.int64)
    exact = np.zeros(len(pi), dtype=np.uint8)
    u = np.flatnonzero(undecided)
    if len(u):
        st = pair_statistics(
            placed, pi[u], pj[u], config.min_occluding_points, config.outliers_dropped,
            MODE_TEST, mu_p[u], var_p[u], (zth,),
        )  # fmt: skip
        mean_drop[u], n_drop[u], exact[u] = st.mean_drop, st.n_drop, st.exact
    return count, mean_drop, n_drop, exact
