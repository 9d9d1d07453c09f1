"""2D scan matching for the SLAM front end: point-to-line ICP and a correlative search.

- :func:`icp_2d` aligns 2D points to a target with surface normals by Gauss-Newton on the
  point-to-line error (Censi's PL-ICP metric; the 2D case of point-to-plane ICP), with
  Huber weights and an optional Gaussian prior on the pose (odometry), which keeps the
  estimate where the geometry is degenerate (a featureless corridor constrains only the
  cross-corridor direction). It returns fitness, RMSE and the information matrix
  ``H = sum J^T J / sigma^2`` (so a caller can verify a match by covariance, as loop-closure
  verification in the issue requires).
- :func:`correlative_search` brute-forces ``(dx, dy, dtheta)`` in a window on a likelihood
  field of the target (Olson 2009, "Real-time correlative scan matching") to give ICP a
  start point when the current estimate is off by more than its convergence basin.

Poses: ``T_target_source`` maps source points into the target frame.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from perception.config import SlamConfig
from perception.geometry import FloatArray, Pose2
from perception.observation import LaserScan

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: the rotation step of the fine pass of `correlative_search_peaks`, rad
FINE_THETA_STEP_RAD = math.radians(0.5)


def scan_points(scan: LaserScan, max_range_m: float | None = None) -> FloatArray:
    """Valid endpoints of ``scan`` as (M, 2) in the sensor frame; NaN/inf dropped."""
    m = scan.valid_mask()
    if max_range_m is not None:
        m &= scan.ranges_m <= max_range_m
    a, r = scan.angles_rad[m], scan.ranges_m[m]
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def voxel_thin(points: FloatArray, voxel_m: float) -> FloatArray:
    """Keep one point (the mean) per ``voxel_m`` cell; (N, 2) -> (M, 2), cells in the order
    of their (row-major) keys."""
    if points.shape[0] == 0:
        return points.reshape(0, 2)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    keys = np.floor(pts / voxel_m).astype(np.int64)
    # one int64 key per cell (1D sort is much faster than sorting rows)
    flat = (keys[:, 0] - keys[:, 0].min()) * (int(keys[:, 1].max() - keys[:, 1].min()) + 1) + (
        keys[:, 1] - keys[:, 1].min()
    )
    return cell_means(pts, flat, _stable_argsort(flat))


#: bits of a digit of `_stable_argsort`'s radix sort (2,048 counters: a pass costs about
#: as much as the points of a scan, and a local map's keys take two or three passes)
_RADIX_BITS = 11


@njit(cache=True)
def _stable_argsort(keys: np.ndarray) -> np.ndarray:
    """``np.argsort(keys, kind="stable")`` of non-negative int64 ``keys`` by a least
    significant digit radix sort (each pass a stable counting sort, so the permutation is
    the one stable order, the same as NumPy's). NumPy sorts int64 stably by timsort: the
    voxel keys of a local map (a revisit's 60 nodes, ~18,000 points) took ~0.9 ms there,
    ~0.2 ms here."""
    n = keys.size
    order = np.arange(n)
    if n < 2:
        return order
    top = keys.max()
    tmp = np.empty(n, dtype=np.int64)
    mask = (1 << _RADIX_BITS) - 1
    shift = 0
    while True:
        count = np.zeros(mask + 2, dtype=np.int64)
        for i in range(n):
            count[((keys[order[i]] >> shift) & mask) + 1] += 1
        for d in range(mask + 1):
            count[d + 1] += count[d]
        for i in range(n):
            o = order[i]
            d = (keys[o] >> shift) & mask
            tmp[count[d]] = o
            count[d] += 1
        order, tmp = tmp, order
        shift += _RADIX_BITS
        if shift >= 63 or (top >> shift) == 0:
            break
    return order


@njit(cache=True)
def cell_means(points: np.ndarray, flat: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Mean of the points of each cell, cells in ``flat`` key order (``order`` a stable
    argsort of ``flat``), each mean summed in point order."""
    n = order.size
    out = np.empty((n, 2))
    m = 0
    i = 0
    while i < n:
        key = flat[order[i]]
        sx = 0.0
        sy = 0.0
        c = 0
        while i < n and flat[order[i]] == key:
            sx += points[order[i], 0]
            sy += points[order[i], 1]
            c += 1
            i += 1
        out[m, 0] = sx / c
        out[m, 1] = sy / c
        m += 1
    return out[:m].copy()


@njit(cache=True)
def _bucket(
    points: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int
) -> tuple[np.ndarray, np.ndarray]:
    """Counting sort of (N, 2) points into an ``nx * ny`` grid of ``cell`` m from
    ``origin``: ``start`` (nx * ny + 1,) offsets into ``order`` (N,) point indices."""
    n = points.shape[0]
    key = np.empty(n, dtype=np.int64)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        cx = min(max(int((points[i, 0] - origin[0]) / cell), 0), nx - 1)
        cy = min(max(int((points[i, 1] - origin[1]) / cell), 0), ny - 1)
        key[i] = cx * ny + cy
        count[key[i] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return start, order


#: at most this many bucket-grid cells per target point (memory bound of `_BucketGrid`)
_MAX_CELLS_PER_POINT = 64.0


@dataclass(slots=True)
class _BucketGrid:
    """A target's points in square cells of ``cell_m`` (>= the search radius): the nearest
    point within the radius is in the 3 x 3 cells around a query (exact, like the KD-tree's
    bounded query, and cheap enough to run inside the numba ICP loop)."""

    origin: FloatArray  # (2,) m, the lower corner of cell (0, 0)
    cell_m: float
    nx: int
    ny: int
    start: np.ndarray  # (nx * ny + 1,) int64
    order: np.ndarray  # (N,) int64

    @classmethod
    def build(cls, points: FloatArray, cell_m: float) -> _BucketGrid:
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        lo = pts.min(axis=0) if pts.shape[0] else np.zeros(2)
        hi = pts.max(axis=0) if pts.shape[0] else np.zeros(2)
        # cells no smaller than asked, and not many more cells than points (a sparse target
        # over a large area: larger cells, still exact, since the search covers 3 x 3 cells)
        span = hi - lo
        cell = max(
            float(cell_m),
            1e-3,
            math.sqrt(float(span[0] * span[1]) / _MAX_CELLS_PER_POINT / max(pts.shape[0], 1)),
        )
        nx, ny = (int(v) + 1 for v in np.floor(span / cell))
        start, order = _bucket(pts, lo, cell, nx, ny)
        return cls(lo, cell, nx, ny, start, order)


@njit(cache=True, inline="always")
def _nearest(
    px: float, py: float, pts: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int,
    start: np.ndarray, order: np.ndarray, gate2: float,
) -> int:  # fmt: skip
    """Index of the target point nearest to ``(px, py)`` closer than ``sqrt(gate2)``
    (<= ``cell``), or -1.

    Only the cells the gate's square ``(px, py) +- sqrt(gate2)`` overlaps are read (1-2 per
    axis, of the 3 x 3 around the query): a point in any other cell is farther than the
    gate along one axis. The gate shrinks below the cell during ICP (`_gates`: 0.3 to 0.2
    m in 0.3 m cells, inliers at 0.1 m), so most queries read 4 cells or fewer; the cells
    read are in the same order, so the same point wins (the same result to the bit)."""
    fx = (px - origin[0]) / cell
    fy = (py - origin[1]) / cell
    if fx < -1.0 or fy < -1.0 or fx >= nx + 1.0 or fy >= ny + 1.0:
        return -1
    # the gate in cells, widened by a relative 1e-9 so that rounding never drops a cell
    # holding a point within the gate
    r = math.sqrt(gate2) / cell * (1.0 + 1e-9) + 1e-12
    best = -1
    bd = gate2
    for ix in range(max(math.floor(fx - r), 0), min(math.floor(fx + r) + 1, nx)):
        for iy in range(max(math.floor(fy - r), 0), min(math.floor(fy + r) + 1, ny)):
            c = ix * ny + iy
            for m in range(start[c], start[c + 1]):
                j = order[m]
                dx = pts[j, 0] - px
                dy = pts[j, 1] - py
                d2 = dx * dx + dy * dy
                if d2 < bd:
                    bd = d2
                    best = j
    return best


@njit(cache=True)
def _icp_kernel(
    src: np.ndarray, tpts: np.ndarray, tnrm: np.ndarray, origin: np.ndarray, cell: float,
    nx: int, ny: int, start: np.ndarray, order: np.ndarray, x0: np.ndarray,
    gates: np.ndarray, iterations: int, huber: float, prior_at: np.ndarray, Hp: np.ndarray,
    has_prior: bool, stop_gate: float,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """The Gauss-Newton iterations of :func:`icp_2d` (point-to-line residuals, Huber
    weights, the optional prior): returns the pose ``[x, y, theta]`` and iterations run."""
    x = x0.copy()
    H = np.empty((3, 3))
    g = np.empty(3)
    J = np.empty(3)
    it = 0
    for it in range(1, iterations + 1):
        gate = gates[min(it - 1, gates.size - 1)]
        gate2 = gate * gate
        c, s = math.cos(x[2]), math.sin(x[2])
        H[:] = 0.0
        g[:] = 0.0
        n_ok = 0
        for i in range(src.shape[0]):
            px = c * src[i, 0] - s * src[i, 1] + x[0]
            py = s * src[i, 0] + c * src[i, 1] + x[1]
            j = _nearest(px, py, tpts, origin, cell, nx, ny, start, order, gate2)
            if j < 0:
                continue
            n_ok += 1
            nxj, nyj = tnrm[j, 0], tnrm[j, 1]
            r = (px - tpts[j, 0]) * nxj + (py - tpts[j, 1]) * nyj
            # d(Rp)/dtheta = perp(Rp - t); Jacobian row [nx, ny, n . perp]
            J[0] = nxj
            J[1] = nyj
            J[2] = -nxj * (py - x[1]) + nyj * (px - x[0])
            ar = abs(r)
            w = 1.0 if ar <= huber else huber / max(ar, 1e-12)
            for a in range(3):
                g[a] += w * J[a] * r
                for b in range(3):
                    H[a, b] += w * J[a] * J[b]
        if n_ok < 3:
            break
        if has_prior:
            e0, e1 = x[0] - prior_at[0], x[1] - prior_at[1]
            e2 = x[2] - prior_at[2]
            e2 -= 2.0 * math.pi * np.round(e2 / (2.0 * math.pi))
            for a in range(3):
                g[a] += Hp[a, 0] * e0 + Hp[a, 1] * e1 + Hp[a, 2] * e2
                for b in range(3):
                    H[a, b] += Hp[a, b]
        for a in range(3):
            H[a, a] += 1e-9
        dx = _solve3(H, -g)
        if not np.isfinite(dx).all():
            break
        x += dx
        if math.hypot(dx[0], dx[1]) < 1e-4 and abs(dx[2]) < 1e-4 and gate <= stop_gate:
            break
    return x, it


@njit(cache=True)
def _solve3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A x = b`` for a 3 x 3 system by Gaussian elimination with partial pivoting (NaN
    for a singular one)."""
    M = np.empty((3, 4))
    M[:, :3] = A
    M[:, 3] = b
    for col in range(3):
        piv = col
        for r in range(col + 1, 3):
            if abs(M[r, col]) > abs(M[piv, col]):
                piv = r
        if M[piv, col] == 0.0:
            return np.full(3, np.nan)
        if piv != col:
            for k in range(4):
                M[col, k], M[piv, k] = M[piv, k], M[col, k]
        for r in range(col + 1, 3):
            f = M[r, col] / M[col, col]
            for k in range(col, 4):
                M[r, k] -= f * M[col, k]
    out = np.empty(3)
    for r in range(2, -1, -1):
        acc = M[r, 3]
        for k in range(r + 1, 3):
            acc -= M[r, k] * out[k]
        out[r] = acc / M[r, r]
    return out


@njit(cache=True)
def _icp_statistics(
    src: np.ndarray, tpts: np.ndarray, tnrm: np.ndarray, origin: np.ndarray, cell: float,
    nx: int, ny: int, start: np.ndarray, order: np.ndarray, x: np.ndarray, inlier: float,
) -> tuple[int, float, np.ndarray]:  # fmt: skip
    """At pose ``x``: inliers (a target point within ``inlier`` m), their summed squared
    point-to-line residual and ``sum J^T J`` (3 x 3)."""
    c, s = math.cos(x[2]), math.sin(x[2])
    info = np.zeros((3, 3))
    J = np.empty(3)
    n_in = 0
    r2 = 0.0
    for i in range(src.shape[0]):
        px = c * src[i, 0] - s * src[i, 1] + x[0]
        py = s * src[i, 0] + c * src[i, 1] + x[1]
        j = _nearest(px, py, tpts, origin, cell, nx, ny, start, order, inlier * inlier)
        if j < 0:
            continue
        n_in += 1
        nxj, nyj = tnrm[j, 0], tnrm[j, 1]
        r = (px - tpts[j, 0]) * nxj + (py - tpts[j, 1]) * nyj
        r2 += r * r
        J[0] = nxj
        J[1] = nyj
        J[2] = -nxj * (py - x[1]) + nyj * (px - x[0])
        for a in range(3):
            for b in range(3):
                info[a, b] += J[a] * J[b]
    return n_in, r2, info


@njit(cache=True)
def _overlap_count(
    src: np.ndarray, tpts: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int,
    start: np.ndarray, order: np.ndarray, x: np.ndarray, gate: float,
) -> int:  # fmt: skip
    """How many ``src`` points, moved by the pose ``x = [x, y, theta]``, have a target
    point within ``gate`` m (<= the grid's cell)."""
    c, s = math.cos(x[2]), math.sin(x[2])
    n = 0
    for i in range(src.shape[0]):
        px = c * src[i, 0] - s * src[i, 1] + x[0]
        py = s * src[i, 0] + c * src[i, 1] + x[1]
        if _nearest(px, py, tpts, origin, cell, nx, ny, start, order, gate * gate) >= 0:
            n += 1
    return n


@dataclass(slots=True)
class MatchTarget:
    """Target points (N, 2) with unit normals (N, 2) and their neighbour structures.

    The normals (PCA of the ``k`` nearest neighbours, `build`) are computed on first use of
    :attr:`normals`: a loop-closure candidate that :meth:`overlap` already rules out
    (`perception.slam`) never needs them."""

    points: FloatArray
    _normals: FloatArray | None = None
    #: bucket grid for :func:`icp_2d`'s nearest-neighbour search (`_BucketGrid`), built on
    #: first use with cells as large as the widest correspondence gate asked for
    grid: _BucketGrid | None = None
    _tree: cKDTree | None = None
    #: neighbours of a point's normal (PCA)
    _k: int = 6
    #: bucket grid of :meth:`overlap` for gates wider than ``grid``'s cells
    _wide: _BucketGrid | None = None

    @property
    def normals(self) -> FloatArray:
        """(N, 2) unit normals: the smallest eigenvector of the scatter of each point's
        ``k`` nearest neighbours (itself included)."""
        if self._normals is None:
            pts = self.points
            n = pts.shape[0]
            if n < 3:
                self._normals = np.tile([1.0, 0.0], (n, 1))
                return self._normals
            grid = self.grid
            if grid is None or grid.cell_m != _KNN_CELL_M:
                grid = _BucketGrid.build(pts, _KNN_CELL_M)
            cov = _knn_covariances(
                pts, grid.origin, grid.cell_m, grid.nx, grid.ny, grid.start, grid.order,
                min(self._k, n),
            )  # fmt: skip
            cxx, cyy, cxy = cov[:, 0], cov[:, 1], cov[:, 2]
            # angle of the principal axis; the normal is perpendicular to it (NumPy's arctan2,
            # sin and cos, as before the neighbours were found in the grid: the same bits)
            phi = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
            self._normals = np.column_stack([-np.sin(phi), np.cos(phi)])
        return self._normals

    @property
    def tree(self) -> cKDTree:
        """A KD-tree of the points, built on first use: ICP reads the bucket grid, only
        the rewind's 2D registration (`perception.registration`) queries the tree, so the
        SLAM's loop-closure targets (one per candidate, most used once) do not build one
        (~20 % of `build`)."""
        if self._tree is None:
            # imported here: scipy.spatial costs ~0.2 s of every process's start-up, and
            # only the rewind's registration (after the exploration) builds the tree
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)
        return self._tree

    def bucket_grid(self, gate_m: float) -> _BucketGrid:
        """The target's points bucketed in cells of at least ``gate_m`` (built once, rebuilt
        only when a wider gate is asked for)."""
        if self.grid is None or self.grid.cell_m < gate_m:
            self.grid = _BucketGrid.build(self.points, gate_m)
        return self.grid

    def overlap(self, source: FloatArray, pose: Pose2, gate_m: float) -> float:
        """Fraction of ``source`` (M, 2, source frame, m) that ``pose`` (``T_target_source``)
        puts within ``gate_m`` m of a target point (0 for an empty source): one
        nearest-neighbour pass on the bucket grid, the cost of one ICP iteration without
        its normal equations."""
        src = np.ascontiguousarray(source, dtype=np.float64).reshape(-1, 2)
        if src.shape[0] == 0 or self.points.shape[0] == 0:
            return 0.0
        g = self.grid
        if g is None or g.cell_m < gate_m:
            # a wider gate than ICP's: its own grid, ICP's is left as it is
            if self._wide is None or self._wide.cell_m < gate_m:
                self._wide = _BucketGrid.build(self.points, gate_m)
            g = self._wide
        tpts = np.ascontiguousarray(self.points, dtype=np.float64)
        n = _overlap_count(
            src, tpts, g.origin, g.cell_m, g.nx, g.ny, g.start, g.order, pose.as_array(), gate_m
        )
        return n / src.shape[0]

    @classmethod
    def build(cls, points: FloatArray, k: int = 6, lazy: bool = False) -> MatchTarget:
        """Normals by PCA of the ``k`` nearest neighbours (smallest eigenvector); with
        ``lazy``, on first use of :attr:`normals` (the same values).

        The neighbours come from the bucket grid ICP uses (`_knn_covariances`, cells of
        the default correspondence gate), which is kept for it."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        grid = _BucketGrid.build(pts, _KNN_CELL_M) if pts.shape[0] >= 3 else None
        target = cls(pts, None, grid, None, k)
        if not lazy:
            target.normals  # noqa: B018 (computed now)
        return target


#: cell of the bucket grid `MatchTarget.build` finds neighbours in and leaves for ICP, m (the
#: default correspondence gate, ``slam.scan_match_max_correspondence_m``)
_KNN_CELL_M = 0.3


@njit(cache=True)
def _knn_covariances(
    pts: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int, start: np.ndarray,
    order: np.ndarray, k: int,
) -> np.ndarray:  # fmt: skip
    """(N, 3) ``[sxx, syy, sxy]``: the scatter of each point's ``k`` nearest neighbours in
    ``pts`` (N, 2) (itself included) about their mean, the neighbours found exactly on the
    bucket grid by growing square rings of cells until none nearer can remain outside,
    nearest first, each sum in that order (as NumPy sums the KD-tree's answer)."""
    n = pts.shape[0]
    out = np.empty((n, 3))
    bd = np.empty(k)
    bj = np.empty(k, dtype=np.int64)
    for i in range(n):
        px, py = pts[i, 0], pts[i, 1]
        cx = min(max(int((px - origin[0]) / cell), 0), nx - 1)
        cy = min(max(int((py - origin[1]) / cell), 0), ny - 1)
        m = 0
        r = 0
        while True:
            for ix in range(cx - r, cx + r + 1):
                if ix < 0 or ix >= nx:
                    continue
                edge_x = ix == cx - r or ix == cx + r
                step = 1 if edge_x else 2 * r
                for iy in range(cy - r, cy + r + 1, max(step, 1)):
                    if iy < 0 or iy >= ny:
                        continue
                    c = ix * ny + iy
                    for q in range(start[c], start[c + 1]):
                        j = order[q]
                        dx = pts[j, 0] - px
                        dy = pts[j, 1] - py
                        d2 = dx * dx + dy * dy
                        if m == k and d2 >= bd[k - 1]:
                            continue
                        # insertion into the sorted k best (ties: the lower index first)
                        p = m if m < k else k - 1
                        while p > 0 and (bd[p - 1] > d2 or (bd[p - 1] == d2 and bj[p - 1] > j)):
                            if p < k:
                                bd[p] = bd[p - 1]
                                bj[p] = bj[p - 1]
                            p -= 1
                        bd[p] = d2
                        bj[p] = j
                        if m < k:
                            m += 1
            # every point outside the rings searched is at least this far
            lo_x = px - (origin[0] + (cx - r) * cell)
            hi_x = origin[0] + (cx + r + 1) * cell - px
            lo_y = py - (origin[1] + (cy - r) * cell)
            hi_y = origin[1] + (cy + r + 1) * cell - py
            reach = min(min(lo_x, hi_x), min(lo_y, hi_y))
            covered = cx - r <= 0 and cy - r <= 0 and cx + r >= nx - 1 and cy + r >= ny - 1
            if covered or (m == k and reach > 0 and bd[k - 1] <= reach * reach):
                break
            r += 1
        mx = 0.0
        my = 0.0
        for a in range(m):
            mx += pts[bj[a], 0]
            my += pts[bj[a], 1]
        mx /= m
        my /= m
        cxx = 0.0
        cyy = 0.0
        cxy = 0.0
        for a in range(m):
            dx = pts[bj[a], 0] - mx
            dy = pts[bj[a], 1] - my
            cxx += dx * dx
            cyy += dy * dy
            cxy += dx * dy
        out[i, 0] = cxx
        out[i, 1] = cyy
        out[i, 2] = cxy
    return out


@dataclass(slots=True)
class MatchResult:
    """Outcome of a 2D registration.

    :param T_target_source: the estimated transform.
    :param fitness: fraction of source points with a target neighbour within the inlier
        distance after alignment, in [0, 1].
    :param rmse_m: RMS point-to-line residual of those inliers, metres.
    :param information: (3, 3) information of ``(x, y, theta)`` from the point-to-line
        Hessian, ``sum J^T J / sigma^2`` (the prior excluded).
    :param min_eigenvalue: smallest eigenvalue of the translational 2x2 block, 1/m^2.
    """

    T_target_source: Pose2
    fitness: float
    rmse_m: float
    information: FloatArray
    min_eigenvalue: float
    iterations: int
    inliers: int


@functools.lru_cache(maxsize=64)
def _gates(start_m: float, end_m: float, num: int) -> tuple[float, ...]:
    """The ICP correspondence gates, m: ``num`` steps from ``start_m`` to ``end_m``
    (geometric); the same few settings every call, so computed once."""
    return tuple(float(g) for g in np.geomspace(start_m, end_m, num=num))


def icp_2d(
    source: FloatArray,
    target: MatchTarget,
    init: Pose2,
    max_correspondence_m: float = 0.3,
    iterations: int = 30,
    inlier_m: float = 0.1,
    point_sigma_m: float = 0.05,
    prior: tuple[Pose2, FloatArray] | None = None,
    huber_m: float = 0.05,
    gate_steps: int = 8,
) -> MatchResult:
    """Point-to-line ICP of ``source`` (M, 2) onto ``target`` from ``init``.

    :param prior: ``(pose, information (3, 3))``: a Gaussian prior on ``(x, y, theta)``
        (e.g. odometry), added to the normal equations.
    :param huber_m: Huber threshold on the point-to-line residual.
    :param gate_steps: iterations over which the correspondence gate shrinks from
        ``max_correspondence_m`` to ``2 * inlier_m`` (more = wider basin, slower).
    """
    src = np.ascontiguousarray(source, dtype=np.float64).reshape(-1, 2)
    zero_info = np.zeros((3, 3))
    if src.shape[0] < 3 or target.points.shape[0] < 3:
        return MatchResult(init, 0.0, math.inf, zero_info, 0.0, 0, 0)
    # shrink the correspondence gate from max_correspondence_m to 2*inlier_m
    gates = _gates(
        max_correspondence_m, max(2 * inlier_m, 1e-3), max(min(iterations, gate_steps), 2)
    )
    # one bucket grid serves every gate of this call and the final inlier count
    grid = target.bucket_grid(max(max(gates), inlier_m))
    tpts = np.ascontiguousarray(target.points, dtype=np.float64)
    tnrm = np.ascontiguousarray(target.normals, dtype=np.float64)
    gr = (grid.origin, grid.cell_m, grid.nx, grid.ny, grid.start, grid.order)
    if prior is not None:
        # prior weight in the same units: H/sigma^2 vs info -> scale info by sigma^2
        prior_at = prior[0].as_array()
        Hp = np.ascontiguousarray(prior[1], dtype=np.float64) * point_sigma_m**2
    else:
        prior_at, Hp = np.zeros(3), zero_info
    x, it = _icp_kernel(
        src, tpts, tnrm, *gr, init.as_array(), np.asarray(gates), iterations, huber_m,
        prior_at, Hp, prior is not None, 2 * inlier_m + 1e-9,
    )  # fmt: skip
    T = Pose2.from_array(x)
    # final statistics at the solution
    n_in, r2, jtj = _icp_statistics(src, tpts, tnrm, *gr, x, inlier_m)
    if n_in < 3:
        return MatchResult(T, n_in / src.shape[0], math.inf, zero_info, 0.0, it, n_in)
    info = jtj / point_sigma_m**2
    min_eig = float(np.linalg.eigvalsh(info[:2, :2])[0])
    return MatchResult(
        T_target_source=T,
        fitness=n_in / src.shape[0],
        rmse_m=float(np.sqrt(r2 / n_in)),
        information=info,
        min_eigenvalue=min_eig,
        iterations=it,
        inliers=n_in,
    )


def loop_closure_icp(
    source: FloatArray, target: MatchTarget, init: Pose2, config: SlamConfig
) -> MatchResult:
    """:func:`icp_2d` as a loop closure is verified (`perception.slam`, and the arrival
    check against the first keyframe): it starts farther from the solution than a scan
    match between neighbours, so at least 30 iterations and a slower-shrinking gate."""
    return icp_2d(
        source,
        target,
        init,
        config.scan_match_max_correspondence_m,
        max(config.scan_match_iterations, 30),
        config.scan_match_inlier_m,
        config.scan_match_point_sigma_m,
        gate_steps=10,
    )


@njit(cache=True)
def _correlative_scores(field: np.ndarray, cells: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """``scores[t, a * O + b] = sum_i field[cells[t, i] + (offs[a], offs[b])]``: (T, N, 2)
    cells of the rotated source points, (O,) offsets per axis -> (T, O * O), the offsets in
    ``meshgrid(offs, offs, indexing="ij")`` order. The offset loop is innermost, so each
    point reads a contiguous run of the field (vectorised: consecutive offsets, as the
    search's are, are read and added as slices); each score still sums its points in
    source order (the same sums as one offset at a time)."""
    n_t, n_p, n_o = cells.shape[0], cells.shape[1], offs.size
    out = np.zeros((n_t, n_o * n_o))
    if n_o == 0:
        return out
    consecutive = offs[n_o - 1] - offs[0] == n_o - 1
    for a in range(1, n_o):
        consecutive = consecutive and offs[a] == offs[a - 1] + 1
    o0 = offs[0]
    for t in range(n_t):
        row = out[t]
        for i in range(n_p):
            cx, cy = cells[t, i, 0], cells[t, i, 1]
            for a in range(n_o):
                if consecutive:
                    col = field[cx + offs[a], cy + o0 : cy + o0 + n_o]
                    dst = row[a * n_o : (a + 1) * n_o]
                    for b in range(n_o):
                        dst[b] += col[b]
                else:
                    full = field[cx + offs[a]]
                    base = a * n_o
                    for b in range(n_o):
                        row[base + b] += full[cy + offs[b]]
    return out


#: the likelihood field is evaluated out to this many sigmas from a target cell (beyond,
#: exp(-0.5 * 6^2) ~ 1.5e-8: zero in the scores' float32 sums)
_FIELD_SIGMAS = 6.0


@njit(cache=True)
def _likelihood_field(
    cells: np.ndarray, nx: int, ny: int, resolution_m: float, sigma_m: float
) -> np.ndarray:
    """(nx, ny) float32 ``exp(-0.5 (d / sigma)^2)``, ``d`` the distance from a cell's centre
    to the nearest of the target cells ``cells`` (K, 2), m: the values of a Euclidean
    distance transform of the target cells, written only within `_FIELD_SIGMAS` sigmas of
    each target cell (Olson 2009's lookup table, rasterised: its cost is the target's
    points times a small kernel, not the search area's cells -- a local map with 30 m
    returns spans ~500,000 cells at 0.1 m)."""
    reach = math.ceil(_FIELD_SIGMAS * sigma_m / resolution_m)
    w = 2 * reach + 1
    kern = np.empty((w, w))
    for a in range(w):
        for b in range(w):
            d2 = (a - reach) * (a - reach) + (b - reach) * (b - reach)
            dist = math.sqrt(d2) * resolution_m
            kern[a, b] = math.exp(-0.5 * (dist / sigma_m) ** 2)
    field = np.zeros((nx, ny), dtype=np.float32)
    for i in range(cells.shape[0]):
        cx, cy = cells[i, 0], cells[i, 1]
        for a in range(max(cx - reach, 0), min(cx + reach + 1, nx)):
            for b in range(max(cy - reach, 0), min(cy + reach + 1, ny)):
                v = np.float32(kern[a - cx + reach, b - cy + reach])
                if v > field[a, b]:
                    field[a, b] = v
    return field


@njit(cache=True)
def _correlative_kernel(
    src: np.ndarray, tgt: np.ndarray, x0: float, y0: float, th0: float, n_th: int,
    theta_step: float, n_xy: int, res: float, sigma: float, margin: float, far_m: float,
) -> tuple[int, int, int, float, float, int, int, int]:  # fmt: skip
    """The search of :func:`correlative_search` in one pass: the source ``src`` (N, 2)
    rotated by each of the ``2 n_th + 1`` headings about ``th0`` and moved to ``(x0, y0)``,
    the likelihood field of the target points ``tgt`` (M, 2) on a grid of ``res`` m over
    the rotated points' box grown by ``margin`` (those within ``3 sigma`` of it), the
    score of every offset of ``-n_xy..n_xy`` cells. Returns ``(heading index, x offset
    cells, y offset cells, best score, second score, and the second's heading index, x
    and y offset cells)`` -- the best in the order ``np.argmax`` takes over (heading, x
    offset, y offset), the second the best of the offsets at least ``far_m`` from it in
    that order (heading index -1: none, or not asked for with ``far_m < 0``) -- or
    heading index -1 when no target cell falls in the grid. The same operations, in the same order, as the NumPy
    formulation it replaces (the same bits)."""
    n = src.shape[0]
    n_t = 2 * n_th + 1
    rot = np.empty((n_t, n, 2))
    lo_x = math.inf
    lo_y = math.inf
    hi_x = -math.inf
    hi_y = -math.inf
    for t in range(n_t):
        th = th0 + theta_step * float(t - n_th)
        c, s = math.cos(th), math.sin(th)
        for i in range(n):
            # src @ [[c, s], [-s, c]] + (x0, y0)
            px = src[i, 0] * c + src[i, 1] * -s + x0
            py = src[i, 0] * s + src[i, 1] * c + y0
            rot[t, i, 0] = px
            rot[t, i, 1] = py
            lo_x = min(lo_x, px)
            lo_y = min(lo_y, py)
            hi_x = max(hi_x, px)
            hi_y = max(hi_y, py)
    lo_x -= margin
    lo_y -= margin
    hi_x += margin
    hi_y += margin
    nx = math.ceil((hi_x - lo_x) / res) + 1
    ny = math.ceil((hi_y - lo_y) / res) + 1
    cells = np.empty((tgt.shape[0], 2), dtype=np.int64)
    m = 0
    for j in range(tgt.shape[0]):
        tx, ty = tgt[j, 0], tgt[j, 1]
        if not (
            tx >= lo_x - 3 * sigma and ty >= lo_y - 3 * sigma
            and tx <= hi_x + 3 * sigma and ty <= hi_y + 3 * sigma
        ):  # fmt: skip
            continue
        cx = math.floor((tx - lo_x) / res)
        cy = math.floor((ty - lo_y) / res)
        if 0 <= cx < nx and 0 <= cy < ny:
            cells[m, 0] = cx
            cells[m, 1] = cy
            m += 1
    if m == 0:
        return -1, 0, 0, 0.0, 0.0, -1, 0, 0
    field = _likelihood_field(cells[:m], nx, ny, res, sigma)
    cells_src = np.empty((n_t, n, 2), dtype=np.int64)
    for t in range(n_t):
        for i in range(n):
            cells_src[t, i, 0] = math.floor((rot[t, i, 0] - lo_x) / res)
            cells_src[t, i, 1] = math.floor((rot[t, i, 1] - lo_y) / res)
    offs = np.arange(-n_xy, n_xy + 1)
    scores = _correlative_scores(field, cells_src, offs)
    n_o = offs.size
    best_t = 0
    best_b = 0
    best = scores[0, 0]
    for t in range(n_t):
        for b in range(n_o * n_o):
            if scores[t, b] > best:
                best = scores[t, b]
                best_t = t
                best_b = b
    ax = offs[best_b // n_o]
    ay = offs[best_b % n_o]
    second = 0.0
    t2 = -1
    b2 = 0
    if far_m >= 0.0:
        far = np.zeros(n_o * n_o, dtype=np.bool_)
        for b in range(n_o * n_o):
            ox = offs[b // n_o]
            oy = offs[b % n_o]
            far[b] = math.hypot(float(ox - ax), float(oy - ay)) * res >= far_m
        for t in range(n_t):
            for b in range(n_o * n_o):
                if far[b] and (t2 < 0 or scores[t, b] > second):
                    second = scores[t, b]
                    t2 = t
                    b2 = b
    return best_t, ax, ay, best, second, t2, offs[b2 // n_o], offs[b2 % n_o]


def correlative_search(
    source: FloatArray,
    target_points: FloatArray,
    init: Pose2,
    search_xy_m: float,
    search_theta_rad: float,
    resolution_m: float = 0.1,
    theta_step_rad: float = math.radians(2.0),
    sigma_m: float = 0.1,
    max_range_m: float = 30.0,
    second_peak_m: float | None = None,
) -> tuple[Pose2, float] | tuple[Pose2, float, float]:
    """Best ``T_target_source`` within ``init`` +- the window, by likelihood-field score.

    :param second_peak_m: when given, also return the best score of the poses at least
        this far (in x, y) from the best one: ``(pose, score, second_score)``.

    :param max_range_m: source points farther than this from the source origin are ignored
        (far points are sparse and their rotation lever is long).
    :returns: the pose and its mean score in [0, 1] (1 = every point on a target point).
    """
    pose, score, second, _ = _correlative_search(
        source, target_points, init, search_xy_m, search_theta_rad, resolution_m,
        theta_step_rad, sigma_m, max_range_m, second_peak_m,
    )  # fmt: skip
    if second_peak_m is not None:
        return pose, score, second
    return pose, score


def _correlative_search(
    source: FloatArray,
    target_points: FloatArray,
    init: Pose2,
    search_xy_m: float,
    search_theta_rad: float,
    resolution_m: float,
    theta_step_rad: float,
    sigma_m: float,
    max_range_m: float,
    second_peak_m: float | None,
) -> tuple[Pose2, float, float, Pose2 | None]:
    """`correlative_search`'s body: ``(pose, score, second_score, second_pose)``, the last
    two 0 / None without ``second_peak_m`` (the search itself: `_correlative_kernel`)."""
    src = np.asarray(source, dtype=np.float64).reshape(-1, 2)
    src = np.ascontiguousarray(src[np.hypot(src[:, 0], src[:, 1]) <= max_range_m])
    tgt = np.ascontiguousarray(target_points, dtype=np.float64).reshape(-1, 2)
    if src.shape[0] == 0 or tgt.shape[0] == 0:
        return init, 0.0, 0.0, None
    n_th = round(search_theta_rad / theta_step_rad)
    n_xy = round(search_xy_m / resolution_m)
    # the field covers every rotated point shifted anywhere in the window (no index clipping)
    margin = search_xy_m + 2 * resolution_m
    far = -1.0 if second_peak_m is None else float(second_peak_m)
    t, ax, ay, sc, second, t2, ax2, ay2 = _correlative_kernel(
        src, tgt, init.x, init.y, init.theta, n_th, theta_step_rad, n_xy, resolution_m,
        sigma_m, margin, far,
    )  # fmt: skip
    if t < 0:
        return init, 0.0, 0.0, None
    th = init.theta + theta_step_rad * float(t - n_th)
    pose = Pose2(init.x + ax * resolution_m, init.y + ay * resolution_m, th)
    if t2 < 0:  # no pose far enough from the best, or not asked for
        return pose, sc / src.shape[0], 0.0, None
    # best score of a pose at least second_peak_m away from the best (any heading): a
    # second peak nearly as high means the match is ambiguous (Olson 2009, sec. IV)
    th2 = init.theta + theta_step_rad * float(t2 - n_th)
    second_pose = Pose2(init.x + ax2 * resolution_m, init.y + ay2 * resolution_m, th2)
    return pose, sc / src.shape[0], second / src.shape[0], second_pose


def correlative_search_multires(
    source: FloatArray,
    target_points: FloatArray,
    init: Pose2,
    search_xy_m: float,
    search_theta_rad: float,
    max_points: int = 300,
) -> Pose2:
    """Coarse-to-fine :func:`correlative_search`: a coarse grid over the whole window (cell
    ~ window/15, at least 0.1 m), then a 0.1 m / 0.5 degree search around its best (ICP
    refines from there)."""
    return correlative_search_peaks(
        source, target_points, init, search_xy_m, search_theta_rad, max_points
    )[0]


def correlative_search_peaks(
    source: FloatArray,
    target_points: FloatArray,
    init: Pose2,
    search_xy_m: float,
    search_theta_rad: float,
    max_points: int = 300,
) -> tuple[Pose2, float, float]:
    """:func:`correlative_search_multires` that also returns the coarse best score and the
    best score of a pose at least ``max(3 cells, 0.5 m)`` away from it: ``(pose, best,
    second)``, for a best-vs-second-best peak test (Olson 2009)."""
    pose, best, second, _ = correlative_search_runner_up(
        source, target_points, init, search_xy_m, search_theta_rad, max_points
    )
    return pose, best, second


def correlative_search_runner_up(
    source: FloatArray,
    target_points: FloatArray,
    init: Pose2,
    search_xy_m: float,
    search_theta_rad: float,
    max_points: int = 300,
) -> tuple[Pose2, float, float, Pose2 | None]:
    """:func:`correlative_search_peaks` with the coarse runner-up's pose as well: ``(pose,
    best, second, runner_up)`` (``runner_up`` None when no pose is that far). A caller can
    refine the runner-up to tell a look-alike from the flank of the winner's own peak."""
    src = np.asarray(source, dtype=np.float64).reshape(-1, 2)
    if src.shape[0] > max_points:  # evenly thinned: the score is a mean anyway
        src = src[np.linspace(0, src.shape[0] - 1, max_points).astype(np.int64)]
    coarse = max(0.1, search_xy_m / 15.0)
    res = _correlative_search(
        src,
        target_points,
        init,
        search_xy_m,
        search_theta_rad,
        resolution_m=coarse,
        theta_step_rad=math.radians(2.0),
        sigma_m=coarse,
        max_range_m=30.0,
        second_peak_m=max(3 * coarse, 0.5),
    )
    fine = correlative_search(
        src,
        target_points,
        res[0],
        2 * coarse,
        math.radians(2.0),
        resolution_m=0.1,
        theta_step_rad=FINE_THETA_STEP_RAD,
        sigma_m=0.1,
    )
    return fine[0], res[1], res[2], res[3]


def register_to_keyframes(
    points_base: list[FloatArray],
    initial: FloatArray,
    nearest: np.ndarray,
    keyframe_poses: FloatArray,
    keyframe_points: list[FloatArray],
    config: SlamConfig,
    window: int = 2,
) -> tuple[FloatArray, np.ndarray]:
    """Every scan at a pose of its own: registered to the local map of the keyframes
    around it, at their (final) SLAM poses.

    Between two keyframes a scan's pose is otherwise its keyframe's pose composed with the
    odometry since, and wheel odometry can be many degrees off within a fraction of a second
    (MIT CSAIL: FLASER poses that lag and then jump, up to 20 degrees in a 46 degree step).
    Each scan is aligned by :func:`icp_2d` from that composed pose, with the odometry model
    of the front end (``odometry_sigma_*``) as a prior around it so degenerate geometry stays
    there, and accepted on the front end's fitness / RMSE / correction bounds; otherwise it
    keeps the composed pose.

    :param points_base: N scans as (M_i, 2) endpoints in the base frame (NaN rows dropped).
    :param initial: (N, 3) composed map poses ``[x, y, theta]``.
    :param nearest: (N,) index of the keyframe each scan is nearest to; < 0 = keep
        ``initial`` (the keyframe's own scan, or a scan before the first keyframe).
    :param keyframe_poses: (K, 3) keyframe map poses.
    :param keyframe_points: K (P_k, 2) keyframe scan points in their base frames.
    :param window: keyframes ``nearest +- window`` make the local map.
    :returns: (N, 3) poses and the (N,) mask of the scans whose registration was accepted.
    """
    cfg = config
    out = np.array(initial, dtype=np.float64).reshape(-1, 3).copy()
    accepted = np.zeros(out.shape[0], dtype=bool)
    info = np.diag(
        [cfg.odometry_sigma_xy_m**-2, cfg.odometry_sigma_xy_m**-2, cfg.odometry_sigma_theta_rad**-2]
    )
    target: MatchTarget | None = None
    target_of = -1
    n_kf = keyframe_poses.shape[0]
    for i in np.flatnonzero(np.asarray(nearest) >= 0).tolist():
        k = int(nearest[i])
        src = np.asarray(points_base[i], dtype=np.float64).reshape(-1, 2)
        src = voxel_thin(src[np.isfinite(src).all(axis=1)], cfg.scan_voxel_m)
        if src.shape[0] < 10:
            continue
        if k != target_of:  # scans come in log order: one local map per keyframe
            nodes = range(max(0, k - window), min(n_kf, k + window + 1))
            chunks = [
                Pose2.from_array(keyframe_poses[n]).transform_points(keyframe_points[n])
                for n in nodes
            ]
            pts = voxel_thin(np.concatenate(chunks), cfg.scan_voxel_m)
            target, target_of = (MatchTarget.build(pts) if pts.shape[0] >= 10 else None), k
        if target is None:
            continue
        init = Pose2.from_array(out[i])
        # the prior is on the motion in the scan's frame: rotate it into the map frame
        c, s = math.cos(init.theta), math.sin(init.theta)
        A = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        res = icp_2d(
            src,
            target,
            init,
            cfg.scan_match_max_correspondence_m,
            cfg.scan_match_iterations,
            cfg.scan_match_inlier_m,
            cfg.scan_match_point_sigma_m,
            prior=(init, A.T @ info @ A),
        )
        corr = init.between(res.T_target_source)
        if (
            res.fitness >= cfg.scan_match_min_fitness
            and res.rmse_m <= cfg.scan_match_max_rmse_m
            and math.hypot(corr.x, corr.y) <= cfg.scan_match_max_correction_m
            and abs(corr.theta) <= cfg.scan_match_max_correction_rad
        ):
            out[i] = res.T_target_source.as_array()
            accepted[i] = True
    return out, accepted
