"""Statistical map consistency test (Mazuran et al. 2014, "Consist"), full and path-local.

Homing paper III-A (the test) and III-B (restricted to the scans along the way home);
DESIGN.md "Map consistency test". Steps, each citing where it comes from:

1. Free-space polygon per scan (Consist's rule): viewpoint + beam endpoints in bearing order;
   beams without a return (invalid in ``LaserScan.valid_mask()``: CARMEN's 81.9 m / saturation
   marker / 0 / NaN) are skipped so the polygon cuts straight across them; real readings
   longer than ``max_range_m`` are clamped to it (and then do not count as occluding points).
2. Inconsistency distance d(p) of an endpoint p of scan A inside B's polygon: distance from p
   to B's boundary (the two viewpoint rays count as edges); pooled over A-in-B and B-in-A.
3. Pairs: bounding boxes overlap and >= ``min_occluding_points`` occluding points; the
   ``outliers_dropped`` largest d are dropped; the pair statistic is the mean of the rest.
4. Per-scan noise (mu, sigma^2) from the "incremental" map (scans at their odometry poses),
   over the neighbours in the window [i - W, i + W): sigma^2 = max of the pairs' sample
   variances, mu = max over pairs of (mean - z_{1-noise_alpha} * sqrt(sigma^2 / n)), both
   floored by the half-normal prior with s^2 = ``prior_variance_m2`` (Consist's
   HypothesisTester, incremental parameters).
5. Pairwise z-test (homing III-A): z = (mean d - mu) / sqrt(sigma^2 / n) with (mu, sigma^2)
   of whichever scan of the pair has the larger mu + 3 sigma; the pair fails if
   z > Phi^-1(1 - alpha).
6. Cascaded binomial test per scan (homing paper eq. 1): r tested pairs, k failed; the scan
   is inconsistent if k > xi_hat(r), xi_hat = min{xi : P(Binom(r, p) > xi) <= alpha'}.

Scans are first subsampled (``subsample_distance_m`` / ``subsample_angle_rad`` on the map
poses). With ``path_xy`` only the scans whose viewpoint lies within
``path_margin_factor * max_range_m`` of the path are tested (homing paper III-B); their noise
parameters still come from their trajectory neighbours.

The heavy loops are numba kernels: the noise estimate's window pairs in
:mod:`perception._consistency_kernels` (pair by pair), the pairwise stage's bounds in
:mod:`perception._consistency_sweep` (polygon by polygon over one grid of all points), the
pairs that stay undecided back in the pair kernel. Pairs that clearly pass (or, in the noise
estimate, clearly stay under the prior) are decided from upper bounds of d(p) without the
exact distances; every figure of the result is the same as with the exact statistics of all
pairs (see the kernel modules).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from perception.config import ConsistencyConfig
from perception.errors import InputError
from perception.geometry import FloatArray
from perception.observation import LaserScan

log = logging.getLogger(__name__)

#: Occluding points must lie this much inside max range (Consist: maxRange - 1e-5).
_RANGE_EPS_M = 1e-5
#: Consecutive kept beams further apart than this get two virtual vertices next to the
#: viewpoint so every wedge stays convex (the polygon has no free space in such a gap).
_MAX_WEDGE_RAD = math.pi / 2
#: Cells of the per-scan candidate raster (see perception/_consistency_kernels.py).
_RASTER_CELLS = 2048


# --------------------------------------------------------------------------------------------
# Statistical pieces (each unit-tested against hand-computed values)
# --------------------------------------------------------------------------------------------
def half_normal_moments(s2: float) -> tuple[float, float]:
    """Mean and variance of |X|, X ~ N(0, s2): (sqrt(2 s2 / pi), s2 (1 - 2 / pi))."""
    return math.sqrt(2.0 * s2 / math.pi), s2 * (1.0 - 2.0 / math.pi)


def z_threshold(alpha: float) -> float:
    """One-sided critical value Phi^-1(1 - alpha) of the pairwise test."""
    return NormalDist().inv_cdf(1.0 - alpha)


def z_statistic(mean_d: float, n: int, mu: float, var: float) -> float:
    """z = (mean d - mu) / sqrt(var / n) (homing paper III-A; -inf for n = 0)."""
    if n <= 0:
        return -math.inf
    return (mean_d - mu) / math.sqrt(var / n)


def binomial_cutoff(r: int, p: float, alpha_prime: float) -> int:
    """Homing paper eq. 1: the smallest xi in [0, r] with P(Binom(r, p) > xi) <= alpha'.

    A scan with r tested pairs of which k failed is inconsistent if k > xi.
    """
    if r <= 0:
        return 0
    log_p, log_q = math.log(p), math.log1p(-p)
    lg_r = math.lgamma(r + 1)
    tail = 0.0  # P(X > xi), accumulated from the top
    for xi in range(r, -1, -1):
        # tail currently holds P(X > xi); if it already exceeds alpha', xi + 1 is the answer
        if tail > alpha_prime:
            return xi + 1
        pmf = math.exp(
            lg_r - math.lgamma(xi + 1) - math.lgamma(r - xi + 1) + xi * log_p + (r - xi) * log_q
        )
        tail += pmf
    return 0


def binomial_cutoffs(r: np.ndarray, p: float, alpha_prime: float) -> np.ndarray:
    """Vectorised :func:`binomial_cutoff` (via scipy's ``binom.isf``, the same definition)."""
    from scipy.stats import binom

    r = np.asarray(r, dtype=np.int64)
    out = np.zeros(r.shape, dtype=np.int64)
    pos = r > 0
    if pos.any():
        out[pos] = np.asarray(binom.isf(alpha_prime, r[pos], p), dtype=np.int64)
    return out


def subsample_indices(poses: FloatArray, distance_m: float, angle_rad: float) -> list[int]:
    """Indices of poses kept when each is >= distance_m or >= angle_rad from the last kept.

    The first pose is always kept. :param poses: (N, 3) ``[x, y, theta]``.
    """
    n = len(poses)
    if n == 0:
        return []
    keep = [0]
    lx, ly, lt = poses[0]
    for i in range(1, n):
        x, y, t = poses[i]
        dt = abs(math.remainder(t - lt, 2.0 * math.pi))
        if math.hypot(x - lx, y - ly) >= distance_m or dt >= angle_rad:
            keep.append(i)
            lx, ly, lt = x, y, t
    return keep


def distance_to_path(xy: FloatArray, path_xy: FloatArray) -> FloatArray:
    """Euclidean distance (m) of each point (N, 2) to the polyline ``path_xy`` (M, 2)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0:
        return np.full(len(xy), np.inf)
    if len(path) == 1:
        return np.hypot(*(xy - path[0]).T)
    a, b = path[:-1], path[1:]
    ab = b - a
    l2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    best = np.full(len(xy), np.inf)
    chunk = max(1, 2_000_000 // max(1, len(a)))
    for s in range(0, len(xy), chunk):
        p = xy[s : s + chunk, None, :]
        t = np.clip(np.einsum("nmk,mk->nm", p - a[None], ab) / l2, 0.0, 1.0)
        d = p - (a[None] + t[..., None] * ab[None])
        best[s : s + chunk] = np.sqrt(np.einsum("nmk,nmk->nm", d, d).min(axis=1))
    return best


# --------------------------------------------------------------------------------------------
# Polygons
# --------------------------------------------------------------------------------------------
def _pseudo_angles(x: FloatArray, y: FloatArray) -> FloatArray:
    """Numpy twin of ``_consistency_kernels.pseudo_angle`` (monotone bearing in [0, 4))."""
    out = np.empty_like(x)
    q0 = (y >= 0) & (x >= 0)
    q1 = (y >= 0) & (x < 0)
    q2 = (y < 0) & (x < 0)
    q3 = (y < 0) & (x >= 0)
    s0 = x[q0] + y[q0]
    out[q0] = np.where(s0 > 0, y[q0] / np.where(s0 > 0, s0, 1.0), 0.0)
    out[q1] = 1.0 - x[q1] / (y[q1] - x[q1])
    out[q2] = 2.0 - y[q2] / (-x[q2] - y[q2])
    out[q3] = 3.0 + x[q3] / (x[q3] - y[q3])
    return out


@dataclass(slots=True)
class LocalPolygon:
    """Free-space polygon of one scan in its sensor frame.

    :param x, y: (m,) vertices in bearing order (m >= 2), metres.
    :param pa: (m,) pseudo-angles of the vertices measured from ``ref_rad``.
    :param occluding: (m,) True for real endpoints within max range (the points tested).
    :param ref_rad: reference bearing (just before the first vertex), radians.
    :param seam: the polygon spans more than pi.
    :param ux, uy, rho: (m,) unit bearing and range of each vertex.
    :param il2: (m,) 1 / squared length of the edge to the next vertex (0 for the last).
    :param lut: wedge lookup table over the pseudo-angle, ``lscale`` bins per unit from pa[0].
    """

    x: FloatArray
    y: FloatArray
    pa: FloatArray
    occluding: np.ndarray
    ref_rad: float
    seam: bool
    ux: FloatArray
    uy: FloatArray
    rho: FloatArray
    il2: FloatArray
    lut: np.ndarray
    lscale: float


def scan_polygon(scan: LaserScan, max_range_m: float) -> LocalPolygon | None:
    """Consist's polygon rule (module docstring, step 1); None if fewer than 2 valid beams."""
    a = np.asarray(scan.angles_rad, dtype=np.float64)
    r = np.asarray(scan.ranges_m, dtype=np.float64)
    if a.shape != r.shape:
        raise InputError(f"scan has {len(a)} angles but {len(r)} ranges")
    with np.errstate(invalid="ignore"):
        valid = scan.valid_mask() & np.isfinite(a)
    a, r = a[valid], r[valid]
    if len(a) < 2:
        return None
    from perception import _consistency_kernels as kern

    # one compiled call (sorting, clamping, virtual vertices next to the viewpoint across
    # gaps wider than _MAX_WEDGE_RAD, pseudo-angles, the wedge lookup table)
    x, y, pa, occ, ref, seam, ux, uy, rc, il2, lut, lscale = kern.local_polygon(
        a, r, float(max_range_m), _RANGE_EPS_M, _MAX_WEDGE_RAD
    )
    if len(x) < 2:
        return None
    return LocalPolygon(x, y, pa, occ, float(ref), bool(seam), ux, uy, rc, il2, lut, lscale)


@dataclass(slots=True)
class PlacedPolygons:
    """Polygons of a set of scans placed in one frame: the kernels' flat arrays.

    See :mod:`perception._consistency_kernels` for the layout of ``V``, ``S``, ``lut``, ``P``.
    """

    V: FloatArray
    S: FloatArray
    voff: np.ndarray
    loff: np.ndarray
    lut: np.ndarray
    P: FloatArray
    poff: np.ndarray
    R: np.ndarray
    roff: np.ndarray
    rdim: np.ndarray
    rcell: FloatArray
    BB: FloatArray

    @property
    def bbox(self) -> FloatArray:
        """(n, 4) xmin, ymin, xmax, ymax."""
        return self.S[:, 5:9]

    def kernel_args(self) -> tuple[Any, ...]:
        return (
            self.P, self.poff, self.V, self.S, self.voff, self.loff, self.lut,
            self.R, self.roff, self.rdim, self.rcell, self.BB,
        )  # fmt: skip


LocalArrays = tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, FloatArray,
                    FloatArray, np.ndarray]  # fmt: skip


def local_arrays(polys: Sequence[LocalPolygon]) -> LocalArrays:
    """The pose-independent flat arrays of a set of local polygons (for :func:`place_polygons`;
    the noise and the pairwise stage of a full test place the same set twice)."""
    n = len(polys)
    voff = np.zeros(n + 1, dtype=np.int64)
    np.cumsum([len(p.x) for p in polys], out=voff[1:])
    loff = np.zeros(n + 1, dtype=np.int64)
    np.cumsum([len(p.lut) for p in polys], out=loff[1:])
    cat = np.concatenate
    L = np.empty((int(voff[-1]), 7))
    for c, name in enumerate(("x", "y", "pa", "ux", "uy", "rho", "il2")):
        L[:, c] = cat([getattr(p, name) for p in polys])
    occ = cat([p.occluding for p in polys])
    lut = cat([p.lut for p in polys])
    ref = np.array([p.ref_rad for p in polys])
    lscale = np.array([p.lscale for p in polys])
    seam = np.array([p.seam for p in polys], dtype=np.bool_)
    return L, occ, voff, loff, lut, ref, lscale, seam


def place_polygons(
    polys: Sequence[LocalPolygon] | None,
    poses: FloatArray,
    local: LocalArrays | None = None,
    prefilters: bool = True,
) -> PlacedPolygons:
    """Transform local polygons to the frame of ``poses`` (n, 3) (laser poses).

    :param polys: the polygons (None when ``local`` is given).
    :param local: ``local_arrays(polys)`` when already at hand.
    :param prefilters: build the pair kernel's candidate rasters; without (for few pairs) each
        scan gets a one-cell raster.
    """
    from perception import _consistency_kernels as kern

    if local is None:
        if polys is None:
            raise TypeError("place_polygons: give the polygons, or their local arrays")
        local = local_arrays(polys)
    L, occ, voff, loff, lut, ref, lscale, seam = local
    n = len(voff) - 1
    poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(n, 3))
    V, S, P, poff = kern.place(L, occ, voff, ref, lscale, seam, poses)
    if prefilters:
        R, roff, rdim, rcell = kern.build_rasters(V, S, voff, loff, lut, _RASTER_CELLS)
    else:
        R, roff = np.ones(n, dtype=np.uint8), np.arange(n + 1, dtype=np.int64)
        rdim, rcell = np.ones((n, 2), dtype=np.int64), np.full(n, np.inf)
    BB = kern.block_boxes(V)
    return PlacedPolygons(V, S, voff, loff, lut, P, poff, R, roff, rdim, rcell, BB)


def bbox_overlap_pairs(bbox: FloatArray) -> tuple[np.ndarray, np.ndarray]:
    """All pairs i < j whose bounding boxes overlap (closed intervals, as Consist)."""
    n = len(bbox)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ii, jj = [], []
    chunk = max(1, 4_000_000 // n)
    for s in range(0, n, chunk):
        b = bbox[s : s + chunk]
        ok = (
            (b[:, None, 0] <= bbox[None, :, 2])
            & (bbox[None, :, 0] <= b[:, None, 2])
            & (b[:, None, 1] <= bbox[None, :, 3])
            & (bbox[None, :, 1] <= b[:, None, 3])
        )
        ok &= np.arange(s, s + len(b))[:, None] < np.arange(n)[None, :]
        a, c = np.nonzero(ok)
        ii.append(a + s)
        jj.append(c)
    return np.concatenate(ii).astype(np.int64), np.concatenate(jj).astype(np.int64)


def pair_statistics(
    placed: PlacedPolygons, pi: np.ndarray, pj: np.ndarray, min_count: int, drop: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(count, mean_drop, n_drop, mean_all, var_all) per pair, all exact; see the kernel."""
    return _pair_kernel(placed, pi, pj, min_count, drop, 0, None, None, ())[:5]


def _pair_kernel(
    placed: PlacedPolygons,
    pi: np.ndarray,
    pj: np.ndarray,
    min_count: int,
    drop: int,
    mode: int,
    pa: np.ndarray | None,
    pb: np.ndarray | None,
    prm: Sequence[float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``_consistency_kernels.pair_statistics`` (modes and outputs: its docstring)."""
    from perception import _consistency_kernels as kern

    empty = np.zeros(0)
    return kern.pair_statistics(  # type: ignore[no-any-return, call-arg]
        np.ascontiguousarray(pi, dtype=np.int64),
        np.ascontiguousarray(pj, dtype=np.int64),
        *placed.kernel_args(),
        int(min_count),
        int(drop),
        int(mode),
        empty if pa is None else np.ascontiguousarray(pa, dtype=np.float64),
        empty if pb is None else np.ascontiguousarray(pb, dtype=np.float64),
        np.array([*prm, 0.0, 0.0, 0.0][:3], dtype=np.float64),
    )


#: Pairs per call of the sweep (~110 MB of per-pair accumulators).
_SWEEP_PAIRS = 1_000_000


def _bounded_test_stats(
    placed: PlacedPolygons,
    pi: np.ndarray,
    pj: np.ndarray,
    mu_p: FloatArray,
    var_p: FloatArray,
    zth: float,
    config: ConsistencyConfig,
) -> tuple[np.ndarray, FloatArray, np.ndarray, np.ndarray]:
    """(count, mean_drop, n_drop, exact) of the test's pairs: every pair's count; the pairs
    whose upper-bound mean does not already clear the z-test cut-off (``_consistency_sweep``;
    the others pass whatever their exact mean) go to the pair kernel's ``MODE_TEST``, which
    decides them with tighter bounds or computes their exact statistics (``exact`` 1)."""
    from perception import _consistency_sweep as sweep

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
        _, mean_drop[u], n_drop[u], _, _, exact[u] = _pair_kernel(
            placed, pi[u], pj[u], config.min_occluding_points, config.outliers_dropped, 1,
            mu_p[u], var_p[u], (zth,),
        )  # fmt: skip
    return count, mean_drop, n_drop, exact


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------
@dataclass(slots=True)
class ScanStatistics:
    """Per tested scan: id, noise (mu m, sigma^2 m^2), pairs tested r, failed k, cut-off xi."""

    ids: list[int]
    noise_mean_m: FloatArray
    noise_var_m2: FloatArray
    pairs: np.ndarray
    failed: np.ndarray
    cutoff: np.ndarray


@dataclass(slots=True)
class ConsistencyResult:
    """Outcome of :func:`check_consistency`.

    :param consistent: no tested scan failed the cascaded test.
    :param scans: number of scans tested (after subsampling and path selection).
    :param pairs_tested: pairs with enough occluding points.
    :param pairs_failed: of those, pairs failing the z-test.
    :param inconsistent_scans: ids of the scans failing the cascaded test.
    :param path_xy: (M, 2) the path the test was restricted to, or None (full test).
    :param time_s: wall time of the test itself (polygons, noise estimate, pairwise stage,
        cascade), excluding parsing and subsampling.
    :param cpu_time_s: process CPU time of the same (robust to a loaded machine).
    :param tested_ids: ids of the tested scans.
    :param unusable_scans: ids of scans skipped as unusable (non-finite pose, fewer than two
        valid beams: all no-return, all NaN ...).
    :param candidate_pairs: pairs whose bounding boxes overlap.
    :param failed_pairs: (F, 2) ids of the failed pairs.
    :param scan_stats: per-scan statistics of the tested scans.
    """

    consistent: bool
    scans: int
    pairs_tested: int
    pairs_failed: int
    inconsistent_scans: list[int]
    path_xy: FloatArray | None
    time_s: float
    tested_ids: list[int] = field(default_factory=list)
    unusable_scans: list[int] = field(default_factory=list)
    candidate_pairs: int = 0
    failed_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    scan_stats: ScanStatistics | None = None
    cpu_time_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-pair arrays)."""
        return {
            "consistent": self.consistent,
            "scans": self.scans,
            "pairs_tested": self.pairs_tested,
            "pairs_failed": self.pairs_failed,
            "inconsistent_scans": list(self.inconsistent_scans),
            "time_s": self.time_s,
            "cpu_time_s": self.cpu_time_s,
            "candidate_pairs": self.candidate_pairs,
            "unusable_scans": list(self.unusable_scans),
            "path_xy": None if self.path_xy is None else np.asarray(self.path_xy).tolist(),
        }


# --------------------------------------------------------------------------------------------
# The test
# --------------------------------------------------------------------------------------------
def _window_pairs(targets: np.ndarray, n: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Unordered pairs (a < b) of sequence positions inside the targets' windows [i-w, i+w)."""
    off = np.r_[np.arange(-w, 0), np.arange(1, w)]
    ti = np.repeat(targets, len(off))
    tj = ti + np.tile(off, len(targets))
    ok = (tj >= 0) & (tj < n)
    a, b = np.minimum(ti[ok], tj[ok]), np.maximum(ti[ok], tj[ok])
    key = np.unique(a * n + b)
    return key // n, key % n


def estimate_noise(
    polys: _PolygonCache,
    poses_odom: FloatArray,
    targets: np.ndarray,
    config: ConsistencyConfig,
) -> tuple[FloatArray, FloatArray]:
    """Per-scan (mu, sigma^2) from the incremental map (module docstring, step 4).

    :param polys: local polygons of the whole (subsampled) sequence, in trajectory order.
    :param poses_odom: (n, 3) their odometry poses.
    :param targets: positions in the sequence to estimate for.
    :returns: (mu (T,), sigma^2 (T,)) for ``targets``.
    """
    n, w = len(poses_odom), config.noise_window
    prior_mu, prior_var = half_normal_moments(config.prior_variance_m2)
    mu = np.full(len(targets), prior_mu)
    var = np.full(len(targets), prior_var)
    if n < 2 or len(targets) == 0:
        return mu, var
    ua, ub = _window_pairs(targets, n, w)
    idx = np.unique(np.concatenate([ua, ub, targets]))
    placed = polys.placed(idx, poses_odom[idx])
    pos = np.full(n, -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    pa_, pb_ = pos[ua], pos[ub]
    bb = placed.bbox
    overlap = (
        (bb[pa_, 0] <= bb[pb_, 2])
        & (bb[pb_, 0] <= bb[pa_, 2])
        & (bb[pa_, 1] <= bb[pb_, 3])
        & (bb[pb_, 1] <= bb[pa_, 3])
    )
    sel = np.flatnonzero(overlap)
    zq = z_threshold(config.noise_alpha)
    # pairs whose bounds keep them under the prior floor cannot change any (mu, sigma^2):
    # only the others need exact statistics (MODE_NOISE; needs zq >= 0)
    mode = 2 if zq >= 0.0 else 0
    c, _, _, m_all, v_all, exact = _pair_kernel(
        placed, pa_[sel], pb_[sel], config.min_occluding_points, 0, mode, None, None,
        (zq, prior_var, prior_mu),
    )  # fmt: skip
    good = (c >= config.min_occluding_points) & (exact != 0)
    ua, ub, c, m_all, v_all = ua[sel][good], ub[sel][good], c[good], m_all[good], v_all[good]
    # pair (a, b) serves target i if the other scan is in i's window [i - w, i + w)
    tpos = np.full(n, -1, dtype=np.int64)
    tpos[targets] = np.arange(len(targets))
    rows_t, rows_p = [], []
    for me, other in ((ua, ub), (ub, ua)):
        d = other - me
        ok = (tpos[me] >= 0) & (d >= -w) & (d < w)
        rows_t.append(tpos[me][ok])
        rows_p.append(np.flatnonzero(ok))
    rt = np.concatenate(rows_t)
    rp = np.concatenate(rows_p)
    if len(rt) == 0:
        return mu, var
    np.maximum.at(var, rt, v_all[rp])  # sigma^2: the largest sample variance, >= prior
    np.maximum.at(mu, rt, m_all[rp] - np.sqrt(var[rt] / c[rp]) * zq)  # mu, >= prior
    return mu, var


class NoiseCache:
    """Per-scan noise parameters (mu, sigma^2) kept between checks of a growing map.

    They come from the incremental map (odometry poses and scans of the window), which SLAM
    re-optimisation does not change, so a mission re-uses them (homing paper IV: "most of
    the computations can be cached"). Keyed by the scan id, the ids of its window and the
    parameters that matter; a scan whose window changed (new keyframes) is recomputed. The
    scans' local polygons are kept too.
    """

    def __init__(self) -> None:
        self._values: dict[tuple[int, int, tuple[float, ...]], tuple[float, float]] = {}
        #: local free-space polygons by (scan id, max range), pose independent
        self.polygons: dict[tuple[int, float], LocalPolygon] = {}

    def __len__(self) -> int:
        return len(self._values)

    def get(self, key: tuple[int, int, tuple[float, ...]]) -> tuple[float, float] | None:
        return self._values.get(key)

    def put(self, key: tuple[int, int, tuple[float, ...]], value: tuple[float, float]) -> None:
        self._values[key] = value


class _PolygonCache:
    """Builds the local polygons of the sequence lazily (path-local tests need few); with a
    :class:`NoiseCache` they are kept across calls, keyed by scan id and max range."""

    def __init__(
        self,
        scans: Sequence[LaserScan],
        seq: np.ndarray,
        max_range_m: float,
        ids: list[int] | None = None,
        keep: NoiseCache | None = None,
    ) -> None:
        self._scans, self._seq, self._r = scans, seq, max_range_m
        self._cache: dict[int, LocalPolygon] = {}
        self._ids, self._keep = ids, keep
        self._local: tuple[bytes, LocalArrays] | None = None

    def placed(
        self, positions: np.ndarray, poses: FloatArray, prefilters: bool = True
    ) -> PlacedPolygons:
        """The polygons at sequence ``positions`` placed at ``poses`` (the flat local arrays
        of the last set are kept: a full test places the same set at two poses)."""
        key = np.asarray(positions, dtype=np.int64).tobytes()
        if self._local is None or self._local[0] != key:
            if self._keep is None:  # nothing to keep between calls: one compiled call
                self._local = (key, self._batch(positions))
            else:
                self._local = (key, local_arrays([self[int(k)] for k in positions]))
        return place_polygons(None, poses, self._local[1], prefilters)

    def _batch(self, positions: np.ndarray) -> LocalArrays:
        from perception import _consistency_kernels as kern

        rows = [int(self._seq[int(k)]) for k in positions]
        scans = [self._scans[k] for k in rows]
        for k, sc in zip(rows, scans, strict=True):
            if np.shape(sc.angles_rad) != np.shape(sc.ranges_m):
                raise InputError(
                    f"scan {k} has {len(sc.angles_rad)} angles but {len(sc.ranges_m)} ranges"
                )
        aoff = np.zeros(len(scans) + 1, dtype=np.int64)
        np.cumsum([len(sc.ranges_m) for sc in scans], out=aoff[1:])
        cat = np.concatenate
        *local, ok = kern.local_arrays_batch(
            cat([np.asarray(sc.angles_rad, dtype=np.float64) for sc in scans]),
            cat([np.asarray(sc.ranges_m, dtype=np.float64) for sc in scans]),
            aoff,
            np.array([sc.range_min_m for sc in scans], dtype=np.float64),
            np.array([sc.range_max_m for sc in scans], dtype=np.float64),
            float(self._r), _RANGE_EPS_M, _MAX_WEDGE_RAD,
        )  # fmt: skip
        if not ok.all():  # cannot happen for usable scans
            raise InputError(f"scan {rows[int(np.argmin(ok))]} has fewer than 2 valid beams")
        return tuple(local)  # type: ignore[return-value]

    def __getitem__(self, k: int) -> LocalPolygon:
        p = self._cache.get(k)
        if p is not None:
            return p
        key = None
        if self._keep is not None and self._ids is not None:
            key = (self._ids[int(self._seq[k])], self._r)
            p = self._keep.polygons.get(key)
        if p is None:
            p = scan_polygon(self._scans[int(self._seq[k])], self._r)
            if p is None:  # cannot happen for usable scans
                raise InputError(f"scan {int(self._seq[k])} has fewer than 2 valid beams")
            if key is not None and self._keep is not None:
                self._keep.polygons[key] = p
        self._cache[k] = p
        return p


def _cached_noise(
    cache: NoiseCache,
    polys: _PolygonCache,
    poses_odom: FloatArray,
    seq: np.ndarray,
    targets: np.ndarray,
    id_list: list[int],
    config: ConsistencyConfig,
) -> tuple[FloatArray, FloatArray]:
    n, w = len(seq), config.noise_window
    params = (
        config.max_range_m, float(w), config.noise_alpha, config.prior_variance_m2,
        float(config.min_occluding_points),
    )  # fmt: skip
    seq_ids = [id_list[int(k)] for k in seq]
    keys = [
        (seq_ids[int(t)], hash(tuple(seq_ids[max(0, int(t) - w) : min(n, int(t) + w)])), params)
        for t in targets
    ]
    mu = np.empty(len(targets))
    var = np.empty(len(targets))
    missing = []
    for u, key in enumerate(keys):
        hit = cache.get(key)
        if hit is None:
            missing.append(u)
        else:
            mu[u], var[u] = hit
    if missing:
        m = np.asarray(missing)
        mu[m], var[m] = estimate_noise(polys, poses_odom, targets[m], config)
        for u in missing:
            cache.put(keys[u], (float(mu[u]), float(var[u])))
    return mu, var


_WARM = False


def warmup() -> None:
    """Load the compiled kernels (numba cache) and scipy.stats once, outside any timing."""
    global _WARM
    if _WARM:
        return
    from scipy.stats import binom  # noqa: F401  (import cost, first use)

    scan = LaserScan(np.array([-0.5, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), 0.01, 10.0)
    poly = scan_polygon(scan, 5.0)
    assert poly is not None
    placed = place_polygons([poly, poly], np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    _PolygonCache([scan, scan], np.arange(2), 5.0).placed(np.arange(2), np.zeros((2, 3)))
    pair_statistics(placed, np.array([0]), np.array([1]), 1, 1)
    _pair_kernel(placed, np.array([0]), np.array([1]), 1, 1, 1, np.ones(1), np.ones(1), (2.0,))
    _bounded_test_stats(
        placed, np.array([0]), np.array([1]), np.ones(1), np.ones(1), 2.0, ConsistencyConfig()
    )
    binomial_cutoffs(np.array([3]), 0.015, 0.01)
    _WARM = True


def check_consistency(
    poses_map: FloatArray,
    scans: Sequence[LaserScan],
    poses_odom: FloatArray | None,
    config: ConsistencyConfig,
    path_xy: FloatArray | None = None,
    ids: Sequence[int] | None = None,
    noise_cache: NoiseCache | None = None,
) -> ConsistencyResult:
    """Test the map made of ``scans`` at ``poses_map`` for consistency (module docstring).

    :param poses_map: (N, 3) laser poses ``[x, y, theta]`` in the map frame, trajectory order.
    :param scans: N scans in the laser frame.
    :param poses_odom: (N, 3) the same scans' laser poses by odometry alone (the incremental
        map for the noise estimate); None uses ``poses_map`` (weaker: the noise estimate
        then absorbs map errors).
    :param config: parameters (defaults are Consist's).
    :param path_xy: (M, 2) path in the map frame; only scans within
        ``path_margin_factor * max_range_m`` of it are tested (homing paper III-B).
    :param ids: N ids reported in the result (default: indices 0..N-1).
    :param noise_cache: re-use per-scan noise parameters between calls (ids must then
        identify scans for good, e.g. keyframe ids).
    :raises InputError: inconsistent lengths or shapes.
    """
    n = len(scans)
    pm = np.asarray(poses_map, dtype=np.float64)
    if pm.shape != (n, 3):
        raise InputError(f"poses_map has shape {pm.shape}, expected ({n}, 3) for {n} scans")
    po = pm if poses_odom is None else np.asarray(poses_odom, dtype=np.float64)
    if po.shape != (n, 3):
        raise InputError(f"poses_odom has shape {po.shape}, expected ({n}, 3) for {n} scans")
    id_list = list(range(n)) if ids is None else [int(i) for i in ids]
    if len(id_list) != n:
        raise InputError(f"{len(id_list)} ids for {n} scans")
    path = None if path_xy is None else np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)

    warmup()  # first call of a process: kernels loaded here, not inside time_s
    # usable scans (finite poses, >= 2 valid beams), then the subsampled sequence
    finite = np.asarray(np.isfinite(pm).all(axis=1) & np.isfinite(po).all(axis=1))
    usable = [
        k
        for k in range(n)
        if finite[k]
        and np.count_nonzero(scans[k].valid_mask() & np.isfinite(scans[k].angles_rad)) >= 2
    ]
    usable_set = set(usable)
    unusable = [id_list[k] for k in range(n) if k not in usable_set]
    if unusable:
        log.warning("consistency: %d unusable scans skipped", len(unusable))
    if usable:
        keep = subsample_indices(
            pm[usable], config.subsample_distance_m, config.subsample_angle_rad
        )
        seq = np.asarray(usable, dtype=np.int64)[keep]
    else:
        seq = np.zeros(0, dtype=np.int64)

    t1 = time.perf_counter()
    c1 = time.process_time()
    if path is not None and len(seq):
        margin = config.path_margin_factor * config.max_range_m
        targets = np.flatnonzero(distance_to_path(pm[seq, :2], path) <= margin)
    else:
        targets = np.arange(len(seq))
    tested_ids = [id_list[int(seq[t])] for t in targets]
    if len(targets) == 0:
        return ConsistencyResult(
            True, 0, 0, 0, [], path, time.perf_counter() - t1, tested_ids, unusable
        )
    polys = _PolygonCache(scans, seq, config.max_range_m, id_list, noise_cache)

    if noise_cache is None:
        mu, var = estimate_noise(polys, po[seq], targets, config)
    else:
        mu, var = _cached_noise(noise_cache, polys, po[seq], seq, targets, id_list, config)

    # the sweep needs no raster; the few pairs it leaves undecided do without
    placed = polys.placed(targets, pm[seq[targets]], prefilters=False)
    pi, pj = bbox_overlap_pairs(placed.bbox)
    # the scan with the larger mu + 3 sigma sets the pair's null distribution (Consist)
    score = mu + 3.0 * np.sqrt(var)
    use_j = score[pj] > score[pi]
    mu_p = np.where(use_j, mu[pj], mu[pi])
    var_p = np.where(use_j, var[pj], var[pi])
    zth = z_threshold(config.alpha)
    # MODE_TEST: pairs whose upper-bound mean stays clearly under the cut-off pass without
    # the exact distances; the others get them and the z-test below
    count, mean_drop, n_drop, exact = _bounded_test_stats(placed, pi, pj, mu_p, var_p, zth, config)
    tested = count >= config.min_occluding_points
    pi, pj, mean_drop, n_drop = pi[tested], pj[tested], mean_drop[tested], n_drop[tested]
    mu_p, var_p, exact = mu_p[tested], var_p[tested], exact[tested]
    z = np.full(len(pi), -np.inf)
    has = (n_drop > 0) & (exact != 0)
    z[has] = (mean_drop[has] - mu_p[has]) / np.sqrt(var_p[has] / n_drop[has])  # homing III-A
    failed = z > zth
    m = len(targets)
    r = np.bincount(pi, minlength=m) + np.bincount(pj, minlength=m)
    k = np.bincount(pi[failed], minlength=m) + np.bincount(pj[failed], minlength=m)
    xi = binomial_cutoffs(r, config.binomial_p, config.alpha_prime)
    bad = (r > 0) & (k > xi)  # homing paper eq. 1: more failures than xi_hat
    elapsed = time.perf_counter() - t1
    cpu = time.process_time() - c1
    bad_ids = [tested_ids[t] for t in np.flatnonzero(bad)]
    tid = np.asarray(tested_ids, dtype=np.int64)
    fp = np.column_stack([tid[pi[failed]], tid[pj[failed]]]).reshape(-1, 2)
    return ConsistencyResult(
        consistent=not bad_ids,
        scans=m,
        pairs_tested=int(tested.sum()),
        pairs_failed=int(failed.sum()),
        inconsistent_scans=bad_ids,
        path_xy=path,
        time_s=elapsed,
        cpu_time_s=cpu,
        tested_ids=tested_ids,
        unusable_scans=unusable,
        candidate_pairs=len(count),
        failed_pairs=fp,
        scan_stats=ScanStatistics(tested_ids, mu, var, r, k, xi),
    )
