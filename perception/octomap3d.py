"""3D occupancy map (OctoMap via ``pyoctomap``) and its projection to a 2D obstacle map.

Depth-camera paper III-A/B:

- the map is an OctoMap; each voxel's occupancy is updated in log-odds with the beam-based
  inverse sensor model (end voxel hit, voxels along the beam free; eq. 1 in log-odds form),
  with clamping thresholds so the map can change again ("bounded occupancy values");
- "we filter out points corresponding to the floor, prior to map updates. Therefore, we
  consider a point's normal from its local neighborhood": points whose normal is (nearly)
  vertical and which lie at floor height are removed (Open3D's estimate_normals, computed
  by a compiled pass);
- "only obstacles within the vertical extent of the robot are hereby projected into the 2D
  obstacle map": occupied voxels with ``z`` in ``[floor_height_max_m, robot_height_m]``
  mark their column; an underpass above the robot stays free, a low beam is an obstacle.

The projection is maintained incrementally: after each insertion the voxels hit by in-band
points, and the previously occupied in-band voxels within sensor range, are re-queried.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.geometry import FloatArray, Pose2
from perception.grid import FREE, OCCUPIED, UNKNOWN, GridMap
from perception.keyframes import finite_points
from perception.voxels import voxel_means

if TYPE_CHECKING:
    from perception.config import MappingConfig

#: grid cells of the normals' neighbour search beyond which Open3D's k-d tree is used
_MAX_NORMAL_CELLS = 1 << 22

logger = logging.getLogger(__name__)


@njit(cache=True, nogil=True)
def _smallest_eigenvector_abs_z(a00, a01, a02, a11, a12, a22):  # type: ignore[no-untyped-def]
    """``|z|`` of the unit eigenvector of the symmetric 3x3 matrix's least eigenvalue, by
    the closed form Open3D's ``FastEigen3x3`` uses (Geometric Tools' robust symmetric
    solver: the matrix scaled by its largest entry, eigenvalues by the trigonometric
    formula, the eigenvector as the longest cross product of two rows of ``A - l I``);
    ``-1.0`` for the zero matrix (Open3D's zero normal)."""
    mx = max(a00, a01, a02, a11, a12, a22)
    if mx == 0.0:
        return -1.0
    a00 /= mx
    a01 /= mx
    a02 /= mx
    a11 /= mx
    a12 /= mx
    a22 /= mx
    norm = a01 * a01 + a02 * a02 + a12 * a12
    if norm <= 0.0:  # diagonal: the axis of the least entry (Open3D's order of tests)
        if a00 < a11 and a00 < a22:
            return 0.0
        if a11 < a00 and a11 < a22:
            return 0.0
        return 1.0
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + norm * 2.0) / 6.0)
    c00 = b11 * b22 - a12 * a12
    c01 = a01 * b22 - a12 * a02
    c02 = a01 * a12 - b11 * a02
    half_det = min(max((b00 * c00 - a01 * c01 + a02 * c02) / (p * p * p) * 0.5, -1.0), 1.0)
    angle = math.acos(half_det) / 3.0
    ev = q + p * math.cos(angle + 2.09439510239319549) * 2.0  # the least eigenvalue
    r0x, r0y, r0z = a00 - ev, a01, a02
    r1x, r1y, r1z = a01, a11 - ev, a12
    r2x, r2y, r2z = a02, a12, a22 - ev
    best_z = 0.0
    best = -1.0
    for ux, uy, uz, vx, vy, vz in (
        (r0x, r0y, r0z, r1x, r1y, r1z),
        (r0x, r0y, r0z, r2x, r2y, r2z),
        (r1x, r1y, r1z, r2x, r2y, r2z),
    ):
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        d = cx * cx + cy * cy + cz * cz
        if d > best:
            best = d
            best_z = cz
    if best <= 0.0:
        return -1.0
    return abs(best_z) / math.sqrt(best)


@njit(cache=True, nogil=True)
def _normals_abs_z(p, radius, max_nn, max_cells):  # type: ignore[no-untyped-def]
    """``((N,) |n_z|, ok)`` of the normals Open3D's ``estimate_normals`` with
    ``KDTreeSearchParamHybrid(radius, max_nn)`` gives the (N, 3) points ``p``: the plane
    of each point's ``max_nn`` nearest neighbours within ``radius`` (itself included; its
    covariance from the cumulants, as Open3D's ``ComputeNormal``), ``1.0`` (Open3D's
    ``(0, 0, 1)``) with fewer than three. Neighbours are found in a grid of ``radius``
    cells over x, y instead of a k-d tree; ``ok`` False (nothing computed) when that grid
    would exceed ``max_cells``."""
    n = p.shape[0]
    out = np.ones(n)
    if n == 0:
        return out, True
    r2 = radius * radius
    x0 = p[:, 0].min()
    y0 = p[:, 1].min()
    w = np.int64(np.floor((p[:, 0].max() - x0) / radius)) + 1
    h = np.int64(np.floor((p[:, 1].max() - y0) / radius)) + 1
    if w * h > max_cells:
        return out, False
    cell = np.empty(n, dtype=np.int64)
    start = np.zeros(w * h + 1, dtype=np.int64)
    for i in range(n):
        k = np.int64(np.floor((p[i, 1] - y0) / radius)) * w + np.int64(
            np.floor((p[i, 0] - x0) / radius)
        )
        cell[i] = k
        start[k + 1] += 1
    for c in range(w * h):
        start[c + 1] += start[c]
    order = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):  # a counting sort: each cell's points in input order
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    # the max_nn nearest so far, by distance (a tie keeps the one met first)
    near_i = np.empty(max_nn, dtype=np.int64)
    near_d = np.empty(max_nn)
    for i in range(n):
        gx0 = cell[i] % w
        gy0 = cell[i] // w
        m = 0
        for gy in range(max(gy0 - 1, 0), min(gy0 + 2, h)):
            for gx in range(max(gx0 - 1, 0), min(gx0 + 2, w)):
                q0 = gy * w + gx
                for t in range(start[q0], start[q0 + 1]):
                    j = order[t]
                    ddx = p[j, 0] - p[i, 0]
                    ddy = p[j, 1] - p[i, 1]
                    ddz = p[j, 2] - p[i, 2]
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    if d2 > r2 or (m == max_nn and d2 >= near_d[m - 1]):
                        continue
                    q = m if m < max_nn else max_nn - 1
                    while q > 0 and near_d[q - 1] > d2:
                        near_d[q] = near_d[q - 1]
                        near_i[q] = near_i[q - 1]
                        q -= 1
                    near_d[q] = d2
                    near_i[q] = j
                    if m < max_nn:
                        m += 1
        if m < 3:
            continue
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = 0.0
        for t in range(m):
            j = near_i[t]
            x, y, z = p[j, 0], p[j, 1], p[j, 2]
            s0 += x
            s1 += y
            s2 += z
            s3 += x * x
            s4 += x * y
            s5 += x * z
            s6 += y * y
            s7 += y * z
            s8 += z * z
        s0 /= m
        s1 /= m
        s2 /= m
        s3 /= m
        s4 /= m
        s5 /= m
        s6 /= m
        s7 /= m
        s8 /= m
        nz = _smallest_eigenvector_abs_z(
            s3 - s0 * s0, s4 - s0 * s1, s5 - s0 * s2, s6 - s1 * s1, s7 - s1 * s2, s8 - s2 * s2
        )
        out[i] = 1.0 if nz < 0.0 else nz
    return out, True


def normals_abs_z(points: FloatArray, radius_m: float, max_nn: int = 16) -> FloatArray:
    """(N,) ``|n_z|`` of the (N, 3) ``points``' normals as Open3D's ``estimate_normals``
    with ``KDTreeSearchParamHybrid(radius_m, max_nn)`` estimates them (`_normals_abs_z`;
    Open3D itself for points spread over more than ``_MAX_NORMAL_CELLS`` grid cells)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    nz, ok = _normals_abs_z(p, float(radius_m), int(max_nn), _MAX_NORMAL_CELLS)
    if ok:
        return np.asarray(nz, dtype=np.float64)
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    return np.asarray(np.abs(np.asarray(pc.normals)[:, 2]), dtype=np.float64)


def remove_floor(
    points: FloatArray,
    normal_min_z: float,
    floor_height_max_m: float,
    radius_m: float,
    voxel_m: float | None = None,
    max_nn: int = 16,
) -> FloatArray:
    """Drop floor points: normal with ``|n_z| >= normal_min_z`` and ``z <= floor_height_max_m``.

    Only points at floor height can be floor, so normals (PCA of the neighbourhood: the
    ``max_nn`` nearest within the radius, as Open3D's hybrid search, compiled here) are
    estimated on those alone: the floor's come out vertical, the foot of a wall's
    horizontal (its points spread along the wall and a few cm up, not across it).

    :param points: (N, 3) base or map frame with z up (z = height above the floor), m.
    :param voxel_m: downsample to this voxel size first (faster); ``None`` = no.
    :returns: (M, 3) remaining points (downsampled if ``voxel_m``).
    """
    p = finite_points(points)
    if p.shape[0] == 0:
        return p
    if voxel_m:
        # the points Open3D's voxel_down_sample gives, in another order: what follows
        # judges each point by its neighbours, and the OctoMap update is a set of voxels
        p = voxel_means(p, voxel_m)
    low = p[:, 2] <= floor_height_max_m
    if low.sum() < 3:
        return p
    radius = max(radius_m, 2.5 * voxel_m) if voxel_m else radius_m
    # Open3D's estimate_normals (a k-d tree, its bindings) took ~1.8 ms for the ~900 low
    # points of a depth frame; the same neighbourhoods in a grid take a fraction of it
    nz = normals_abs_z(p[low], radius, max_nn)
    keep = ~low
    keep[np.flatnonzero(low)[nz < normal_min_z]] = True
    return np.asarray(p[keep], dtype=np.float64)


def unique_rows(a: np.ndarray) -> np.ndarray:
    """``np.unique(a, axis=0)`` of (N, D) integer rows (voxel indices) via one int64 key per
    row: several times faster than numpy's structured-view sort, same lexicographic order."""
    if a.shape[0] == 0:
        return a
    lo = a.min(axis=0)
    span = a.max(axis=0) - lo + 1
    key = np.zeros(a.shape[0], dtype=np.int64)
    for j in range(a.shape[1]):  # row-major key == lexicographic order of the rows
        key = key * span[j] + (a[:, j] - lo[j])
    _, first = np.unique(key, return_index=True)
    return a[first]


@njit(cache=True, nogil=True)
def _overlay_columns(data, cols, res, step, x0, y0, off_x, off_y, reach):  # type: ignore[no-untyped-def]
    """`OctoMap3D.overlay`'s marks in one pass over the band's voxels ``cols`` (M, 2) (x, y
    voxel indices; repeats only mark the same cells again): the fine cells of ``data``
    (H, W) under each column at the offsets ``(off_x, off_y)`` become occupied, except
    cells seen free where a fine obstacle lies within ``reach`` cells of the column's
    centre. The same float operations as ``obstacle_cells_xy`` / ``GridMap.world_to_cell``
    (cell of the column centre plus offset), so the same cells, bit for bit."""
    h, w = data.shape
    out = data.copy()
    # a column's centre cell is its own when columns are at least a fine cell apart: a
    # column met again (the band holds a voxel per height) has made its marks already
    dedupe = res >= step
    done = np.zeros((h, w) if dedupe else (1, 1), dtype=np.bool_)
    for i in range(cols.shape[0]):
        cx = (cols[i, 0] + 0.5) * res
        cy = (cols[i, 1] + 0.5) * res
        cr = np.int64(np.floor((cy - y0) / step))
        cc = np.int64(np.floor((cx - x0) / step))
        near = False
        if 0 <= cr < h and 0 <= cc < w:
            if dedupe:
                if done[cr, cc]:
                    continue
                done[cr, cc] = True
            for r in range(max(cr - reach, 0), min(cr + reach + 1, h)):
                for c in range(max(cc - reach, 0), min(cc + reach + 1, w)):
                    if data[r, c] >= OCCUPIED:
                        near = True
                        break
                if near:
                    break
        for k in range(off_x.shape[0]):
            fr = np.int64(np.floor((cy + off_y[k] - y0) / step))
            fc = np.int64(np.floor((cx + off_x[k] - x0) / step))
            if not (0 <= fr < h and 0 <= fc < w):
                continue
            if near and data[fr, fc] == FREE:
                continue  # the fine map's own view of that surface (see overlay)
            out[fr, fc] = OCCUPIED
    return out


# --- the band-only map's own voxels ------------------------------------------------------
#: OctoMap's key offset (``tree_max_val`` of its 16-bit keys): key = floor(coord / res) + this
_KEY_OFFSET = 32768


@njit(cache=True, nogil=True)
def _key_of(c, inv_res):  # type: ignore[no-untyped-def]
    """OctoMap's ``coordToKey`` of one float32 coordinate (taken as double)."""
    return np.int64(math.floor(inv_res * np.float64(c))) + _KEY_OFFSET


@njit(cache=True, nogil=True)
def _key_ok(k):  # type: ignore[no-untyped-def]
    """``coordToKeyChecked``'s range test of a key."""
    return 0 <= k < 2 * _KEY_OFFSET


@njit(cache=True, nogil=True)
def _grown(buf, rows):  # type: ignore[no-untyped-def]
    """A copy of ``buf`` (K, 3) with room for ``rows`` rows (explicit loops: numba compiles
    them in a fraction of the time a slice assignment takes)."""
    out = np.empty((rows, 3), dtype=np.int64)
    for i in range(buf.shape[0]):
        for j in range(3):
            out[i, j] = buf[i, j]
    return out


@njit(cache=True, nogil=True)
def _ray_keys(ox, oy, oz, ex, ey, ez, res, inv_res, out, n):  # type: ignore[no-untyped-def]
    """OctoMap 1.10's ``computeRayKeys(origin, end, ray)`` (OcTreeBaseImpl.hxx) with the same
    float operations: float32 points and direction, double voxel borders and steps.

    Writes the keys of the voxels the ray passes (the origin's first, the end's not) to
    ``out`` from row ``n``; returns the new row count, or -1 when ``out`` has no room for
    them (the caller grows it and casts the ray again). Nothing is written when either end
    is out of the tree's range or both share a voxel (OctoMap's early returns)."""
    k0x, k0y, k0z = _key_of(ox, inv_res), _key_of(oy, inv_res), _key_of(oz, inv_res)
    k1x, k1y, k1z = _key_of(ex, inv_res), _key_of(ey, inv_res), _key_of(ez, inv_res)
    if not (
        _key_ok(k0x) and _key_ok(k0y) and _key_ok(k0z)
        and _key_ok(k1x) and _key_ok(k1y) and _key_ok(k1z)
    ):  # fmt: skip
        return n
    if k0x == k1x and k0y == k1y and k0z == k1z:
        return n
    if n >= out.shape[0]:
        return -1
    out[n, 0], out[n, 1], out[n, 2] = k0x, k0y, k0z
    n += 1
    dx, dy, dz = ex - ox, ey - oy, ez - oz  # float32
    # Vector3::norm(): the float sum of the float squares, its square root in double
    length = np.float32(math.sqrt(np.float64(dx * dx + dy * dy + dz * dz)))
    dx, dy, dz = dx / length, dy / length, dz / length  # float32 (operator/=)
    big = math.inf  # OctoMap's DBL_MAX: never stepped, never below a finite tMax either
    sx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
    sy = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
    sz = 1 if dz > 0.0 else (-1 if dz < 0.0 else 0)
    # the corner of the voxel in the ray's direction: keyToCoord + (float)(step * res / 2)
    tx = dtx = ty = dty = tz = dtz = big
    if sx != 0:
        b = (np.float64(k0x - _KEY_OFFSET) + 0.5) * res + np.float64(np.float32(sx * res * 0.5))
        tx = (b - np.float64(ox)) / np.float64(dx)
        dtx = res / np.float64(abs(dx))
    if sy != 0:
        b = (np.float64(k0y - _KEY_OFFSET) + 0.5) * res + np.float64(np.float32(sy * res * 0.5))
        ty = (b - np.float64(oy)) / np.float64(dy)
        dty = res / np.float64(abs(dy))
    if sz != 0:
        b = (np.float64(k0z - _KEY_OFFSET) + 0.5) * res + np.float64(np.float32(sz * res * 0.5))
        tz = (b - np.float64(oz)) / np.float64(dz)
        dtz = res / np.float64(abs(dz))
    kx, ky, kz = k0x, k0y, k0z
    length64 = np.float64(length)
    while True:
        if tx < ty:
            dim = 0 if tx < tz else 2
        else:
            dim = 1 if ty < tz else 2
        if dim == 0:
            kx += sx
            tx += dtx
        elif dim == 1:
            ky += sy
            ty += dty
        else:
            kz += sz
            tz += dtz
        if kx == k1x and ky == k1y and kz == k1z:
            break
        if min(min(tx, ty), tz) > length64:
            break
        if n >= out.shape[0]:
            return -1
        out[n, 0], out[n, 1], out[n, 2] = kx, ky, kz
        n += 1
    return n


@njit(cache=True, nogil=True)
def _cloud_update_keys(points, origin, res, max_range, free):  # type: ignore[no-untyped-def]
    """``(free (F, 3), occupied (M, 3), kmin (3,), kmax (3,), buffer)``: the voxel keys of
    OctoMap 1.10's ``computeUpdate`` for the (N, 3) float32 ``points`` seen from the
    float32 ``origin`` with ``maxrange`` ``max_range`` (double; < 0: none), repeats and
    overlaps included (the caller makes them sets, occupied first), and their bounding box:
    a beam within range frees its voxels and hits its end's; a longer one frees the voxels
    up to ``max_range`` along it. ``free`` (K, 3) int64 is the buffer the free keys are
    written to (grown when short: the one returned; ``free`` rows are a view of it)."""
    inv_res = 1.0 / res
    ox, oy, oz = origin[0], origin[1], origin[2]
    occ = np.empty((points.shape[0], 3), dtype=np.int64)
    nf = 0
    no = 0
    fr = np.float32(max_range)
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        dx, dy, dz = px - ox, py - oy, pz - oz
        norm = math.sqrt(np.float64(dx * dx + dy * dy + dz * dz))
        within = max_range < 0.0 or norm <= max_range
        if not within:  # Vector3::normalized(): divided by (float) norm(), scaled by (float)range
            if norm > 0.0:
                n32 = np.float32(norm)
                dx, dy, dz = dx / n32, dy / n32, dz / n32
            px, py, pz = ox + dx * fr, oy + dy * fr, oz + dz * fr
        while True:  # a ray steps once per voxel border it crosses (a few more at its end)
            m = _ray_keys(ox, oy, oz, px, py, pz, res, inv_res, free, nf)
            if m >= 0:
                nf = m
                break
            free = _grown(free, 2 * free.shape[0])
        if within:
            kx, ky, kz = _key_of(px, inv_res), _key_of(py, inv_res), _key_of(pz, inv_res)
            if _key_ok(kx) and _key_ok(ky) and _key_ok(kz):
                occ[no, 0], occ[no, 1], occ[no, 2] = kx, ky, kz
                no += 1
    # the keys' bounding box (the block must cover it before the update)
    kmin = np.full(3, 2 * _KEY_OFFSET, dtype=np.int64)
    kmax = np.full(3, -1, dtype=np.int64)
    _extend_box(free, nf, kmin, kmax)
    _extend_box(occ, no, kmin, kmax)
    return free[:nf], occ[:no], kmin, kmax, free


@njit(cache=True, nogil=True)
def _extend_box(keys, m, kmin, kmax):  # type: ignore[no-untyped-def]
    """Grow the box ``kmin..kmax`` (3,) in place to hold rows ``0..m`` of ``keys``."""
    for i in range(m):
        for j in range(3):
            k = keys[i, j]
            if k < kmin[j]:
                kmin[j] = k
            if k > kmax[j]:
                kmax[j] = k


@njit(cache=True, nogil=True)
def _apply_update(logodds, mark, lo, stamp, free, occ, miss, hit, lmin, lmax):  # type: ignore[no-untyped-def]
    """OctoMap's ``insertPointCloud`` update of the dense float32 log-odds block ``logodds``
    (NaN: unknown; voxel key - ``lo`` indexes it): every voxel of ``free`` not in ``occ``
    once by ``miss``, every voxel of ``occ`` once by ``hit`` (a new voxel starts at 0),
    clamped to ``[lmin, lmax]`` after each addition (``updateNodeLogOdds``; its early
    return for a voxel already at the clamp leaves the same value). ``mark`` (same shape,
    below ``3 * stamp + 1`` before the call) makes the key lists sets."""
    occ_mark = 3 * stamp + 1
    free_mark = occ_mark + 1
    done_mark = occ_mark + 2
    x0, y0, z0 = lo[0], lo[1], lo[2]
    for i in range(occ.shape[0]):
        mark[occ[i, 0] - x0, occ[i, 1] - y0, occ[i, 2] - z0] = occ_mark
    for i in range(free.shape[0]):
        a, b, c = free[i, 0] - x0, free[i, 1] - y0, free[i, 2] - z0
        if mark[a, b, c] >= occ_mark:  # occupied wins (computeUpdate), or done already
            continue
        mark[a, b, c] = free_mark
        v = logodds[a, b, c]
        v = (np.float32(0.0) if np.isnan(v) else v) + miss
        logodds[a, b, c] = lmin if v < lmin else (lmax if v > lmax else v)
    for i in range(occ.shape[0]):
        a, b, c = occ[i, 0] - x0, occ[i, 1] - y0, occ[i, 2] - z0
        if mark[a, b, c] != occ_mark:
            continue
        mark[a, b, c] = done_mark
        v = logodds[a, b, c]
        v = (np.float32(0.0) if np.isnan(v) else v) + hit
        logodds[a, b, c] = lmin if v < lmin else (lmax if v > lmax else v)


@njit(cache=True, nogil=True)
def _labels_at(logodds, lo, points, inv_res, threshold):  # type: ignore[no-untyped-def]
    """(N,) int32 labels of the voxels holding the (N, 3) float32 ``points`` (pyoctomap's
    ``getLabels``: 1 occupied, log-odds >= ``threshold``; 0 free; -1 unknown)."""
    out = np.full(points.shape[0], -1, dtype=np.int32)
    nx, ny, nz = logodds.shape
    for i in range(points.shape[0]):
        a = _key_of(points[i, 0], inv_res) - lo[0]
        b = _key_of(points[i, 1], inv_res) - lo[1]
        c = _key_of(points[i, 2], inv_res) - lo[2]
        if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz:
            v = logodds[a, b, c]
            if not np.isnan(v):
                out[i] = 1 if v >= threshold else 0
    return out


@njit(cache=True, nogil=True)
def _band_candidates(points, ox, oy, old, res, z_min, z_max):  # type: ignore[no-untyped-def]
    """``(cand (K, 3), inside (M,))`` of `OctoMap3D._update_projection`, as its numpy
    operations give them: the voxel indices of the in-band (N, 3) ``points``, then those of
    the band ``old`` inside the box of the points and the origin ``(ox, oy)`` (one voxel
    around), and which of ``old`` those are."""
    n = points.shape[0]
    px0, py0 = np.inf, np.inf
    px1, py1 = -np.inf, -np.inf
    for i in range(n):
        px0 = min(px0, points[i, 0])
        py0 = min(py0, points[i, 1])
        px1 = max(px1, points[i, 0])
        py1 = max(py1, points[i, 1])
    # np.minimum(points.min(axis=0), origin) - res, and the maximum's + res
    bx0, by0 = min(px0, ox) - res, min(py0, oy) - res
    bx1, by1 = max(px1, ox) + res, max(py1, oy) + res
    cand = np.empty((n + old.shape[0], 3), dtype=np.int64)
    m = 0
    for i in range(n):
        z = points[i, 2]
        if z >= z_min and z <= z_max:
            for j in range(3):
                cand[m, j] = np.int64(np.floor(points[i, j] / res))
            m += 1
    inside = np.zeros(old.shape[0], dtype=np.bool_)
    for i in range(old.shape[0]):
        cx = (old[i, 0] + 0.5) * res
        cy = (old[i, 1] + 0.5) * res
        if cx >= bx0 and cy >= by0 and cx <= bx1 and cy <= by1:
            inside[i] = True
            for j in range(3):
                cand[m, j] = old[i, j]
            m += 1
    return cand[:m], inside


@njit(cache=True, nogil=True)
def _occupied_rows(cand, logodds, lo, res):  # type: ignore[no-untyped-def]
    """(K,) bool: the voxels ``cand`` (K, 3) that the block (`BandVoxels`) holds occupied,
    each read at its centre in float32 as pyoctomap's ``getLabels`` reads it."""
    inv_res = 1.0 / res
    nx, ny, nz = logodds.shape
    out = np.zeros(cand.shape[0], dtype=np.bool_)
    for i in range(cand.shape[0]):
        a = _key_of(np.float32((cand[i, 0] + 0.5) * res), inv_res) - lo[0]
        b = _key_of(np.float32((cand[i, 1] + 0.5) * res), inv_res) - lo[1]
        c = _key_of(np.float32((cand[i, 2] + 0.5) * res), inv_res) - lo[2]
        if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz:
            v = logodds[a, b, c]
            out[i] = not np.isnan(v) and v >= 0.0
    return out


class BandVoxels:
    """The voxels of a band-only OctoMap (`OctoMap3D` ``band_only``) in a dense block of
    float32 log-odds, updated exactly as OctoMap 1.10's ``insertPointCloud`` updates its
    leaves (``lazy_eval``: no pruning, so every voxel is a leaf of its own).

    A band-only map holds a few voxel layers (the rays end one layer above the band), so a
    dense block over the explored area is small (``8 B`` a voxel with its set marks: an
    office's 40 m x 30 m, 8 layers, ~8 MB) and a voxel is an index, not a walk down a
    16-level tree: a keyframe's update takes a fraction of OctoMap's, and the band's
    labels are read without pyoctomap's per-point Python loop.

    :param resolution_m: voxel size, m.
    :param prob_hit, prob_miss, clamp_min, clamp_max: as OctoMap's setters take them.
    """

    #: voxels added around the block when it grows (x, y; z), so growth is rare
    _MARGIN = (64, 2)
    #: bytes a voxel of the block takes (float32 log-odds, int32 set mark)
    _VOXEL_BYTES = 8

    def __init__(
        self,
        resolution_m: float,
        prob_hit: float,
        prob_miss: float,
        clamp_min: float,
        clamp_max: float,
    ) -> None:
        self.resolution_m = float(resolution_m)

        def logodds(p: float) -> np.float32:  # octomap::logodds: (float) log(p / (1 - p))
            return np.float32(math.log(p / (1.0 - p)))

        self._hit, self._miss = logodds(prob_hit), logodds(prob_miss)
        self._lmin, self._lmax = logodds(clamp_min), logodds(clamp_max)
        #: OctoMap key of the block's voxel (0, 0, 0)
        self.lo = np.zeros(3, dtype=np.int64)
        #: (X, Y, Z) log-odds of the voxels with keys ``lo + index`` (NaN: unknown)
        self.logodds: NDArray[np.float32] = np.full((0, 0, 0), np.nan, dtype=np.float32)
        self._mark: NDArray[np.int32] = np.zeros((0, 0, 0), dtype=np.int32)
        self._stamp = 0
        self._buffer = np.empty((1 << 16, 3), dtype=np.int64)

    def _grown(
        self, kmin: NDArray[np.int64], kmax: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], tuple[int, int, int]] | None:
        """``(lo, shape)`` of the block grown to hold keys ``kmin..kmax`` (inclusive, (3,)
        each), None when it holds them already."""
        lo0, sh = self.lo, self.logodds.shape
        if all(lo0[i] <= kmin[i] and kmax[i] < lo0[i] + sh[i] for i in range(3)):
            return None  # (the common case, in plain Python: cheaper than numpy's reductions)
        shape = np.array(sh, dtype=np.int64)
        hi = self.lo + shape - 1
        margin = np.array([self._MARGIN[0], self._MARGIN[0], self._MARGIN[1]])
        lo = np.minimum(self.lo, kmin - margin) if shape.all() else kmin - margin
        top = np.maximum(hi, kmax + margin) if shape.all() else kmax + margin
        a, b, c = (int(v) for v in top - lo + 1)
        return lo, (a, b, c)

    def _cover(self, kmin: NDArray[np.int64], kmax: NDArray[np.int64]) -> None:
        """Grow the block to hold keys ``kmin..kmax`` (inclusive, (3,) each)."""
        grown = self._grown(kmin, kmax)
        if grown is None:
            return
        lo, new_shape = grown
        shape = np.array(self.logodds.shape, dtype=np.int64)
        logodds = np.full(new_shape, np.nan, dtype=np.float32)
        mark = np.zeros(new_shape, dtype=np.int32)
        if shape.all():
            a = self.lo - lo
            sl = tuple(slice(int(a[i]), int(a[i] + shape[i])) for i in range(3))
            logodds[sl] = self.logodds
            mark[sl] = self._mark
        self.lo, self.logodds, self._mark = lo, logodds, mark

    def insert(
        self,
        points_map: FloatArray,
        origin: FloatArray,
        max_range_m: float,
        max_bytes: int | None = None,
    ) -> bool:
        """``insertPointCloud(points, origin, max_range_m, lazy_eval=True)`` as pyoctomap
        calls it: (N, 3) map-frame points and the origin rounded to float32.

        :param max_bytes: the block may not grow past this (None: no bound).
        :returns: False, with nothing inserted, when holding the cloud would take the block
            past ``max_bytes``.
        """
        pts = np.ascontiguousarray(points_map, dtype=np.float32)
        o = np.ascontiguousarray(origin, dtype=np.float32)
        # the free keys' buffer is kept between clouds (a fresh one a cloud cost its page
        # faults: a few MB written once)
        free, occ, kmin, kmax, self._buffer = _cloud_update_keys(
            pts, o, self.resolution_m, float(max_range_m), self._buffer
        )
        if free.shape[0] == 0 and occ.shape[0] == 0:
            return True
        if max_bytes is not None:
            grown = self._grown(kmin, kmax)
            if grown is not None and math.prod(grown[1]) * self._VOXEL_BYTES > max_bytes:
                return False
        self._cover(kmin, kmax)
        self._stamp += 1
        _apply_update(
            self.logodds, self._mark, self.lo, self._stamp, free, occ,
            self._miss, self._hit, self._lmin, self._lmax,
        )  # fmt: skip
        return True

    def labels(self, points_map: FloatArray) -> NDArray[np.int32]:
        """(N,) labels of the voxels at (N, 3) map points, as pyoctomap's ``getLabels``:
        1 occupied (log-odds >= 0, OctoMap's default threshold 0.5), 0 free, -1 unknown."""
        pts = np.ascontiguousarray(np.atleast_2d(points_map), dtype=np.float32)
        return _labels_at(self.logodds, self.lo, pts, 1.0 / self.resolution_m, np.float32(0.0))  # type: ignore[no-any-return]

    def known(self) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """``(keys (K, 3), log-odds (K,))`` of every voxel the map holds (OctoMap keys)."""
        idx = np.argwhere(~np.isnan(self.logodds))
        return idx + self.lo, self.logodds[tuple(idx.T)]

    @property
    def nbytes(self) -> int:
        return int(self.logodds.nbytes + self._mark.nbytes)


class OctoMap3D:
    """An OctoMap in the map frame with a 2D projection of the robot's height band.

    :param resolution_m: voxel size.
    :param prob_hit, prob_miss: inverse sensor model, ``P(n | z_t)`` for end / passed voxels.
    :param clamp_min, clamp_max: clamping probabilities.
    :param max_range_m: beams are cut at this length.
    :param z_min_m, z_max_m: the robot's height band (obstacles projected to 2D).
    :param band_only: keep only what the band's projection reads: a ray to a point above
        the band ends in the first voxel layer wholly above it (`band_top_m`), where it
        marks a hit no projection reads. The free voxels it passes below that layer are
        the full ray's (the same line from the same origin, up to the float32 rounding of
        its end), so the band, its clearing and the projection are the full map's; the
        voxels above are not kept (the flat world's 3D map is read only through the band).
        With the cameras at 0.4 m, about two thirds of a depth frame's points lie above a
        0.5 m band, most of their beams' length above it: OctoMap's update of an office
        keyframe takes ~1.5 ms instead of ~3 ms.
    """

    def __init__(
        self,
        resolution_m: float = 0.1,
        prob_hit: float = 0.7,
        prob_miss: float = 0.4,
        clamp_min: float = 0.12,
        clamp_max: float = 0.97,
        max_range_m: float = 4.5,
        z_min_m: float = 0.08,
        z_max_m: float = 0.5,
        floor_normal_min_z: float = 0.85,
        normal_radius_m: float = 0.15,
        band_only: bool = False,
        band_block_max_mb: float | None = None,
    ) -> None:
        self.resolution_m = float(resolution_m)
        self.band_only = bool(band_only)
        self._block_max_bytes = None if band_block_max_mb is None else int(band_block_max_mb * 1e6)
        self._params = (prob_hit, prob_miss, clamp_min, clamp_max)
        # band-only: the map's few voxel layers in a dense block, updated as OctoMap does
        # (`BandVoxels`); else the OctoMap itself
        self._voxels: BandVoxels | None = None
        self._tree: Any = None
        if self.band_only:
            self._voxels = BandVoxels(self.resolution_m, *self._params)
        else:
            self._tree = self._new_tree()
        self.max_range_m = float(max_range_m)
        self.z_min_m, self.z_max_m = float(z_min_m), float(z_max_m)
        self.floor_normal_min_z = float(floor_normal_min_z)
        self.normal_radius_m = float(normal_radius_m)
        # in-band voxels believed occupied, (M, 3) voxel indices
        self._band = np.zeros((0, 3), dtype=np.int64)
        self._dirty_inner = False
        self.clouds_inserted = 0

    def _new_tree(self) -> Any:
        import pyoctomap

        tree = pyoctomap.OcTree(self.resolution_m)
        prob_hit, prob_miss, clamp_min, clamp_max = self._params
        tree.setProbHit(prob_hit)
        tree.setProbMiss(prob_miss)
        tree.setClampingThresMin(clamp_min)
        tree.setClampingThresMax(clamp_max)
        return tree

    @property
    def tree(self) -> Any:
        """The ``pyoctomap.OcTree``; of a band-only map, one built from its voxels (their
        log-odds as leaves: the tree OctoMap's own insertions would have made)."""
        if self._voxels is None:
            return self._tree
        tree = self._new_tree()
        keys, values = self._voxels.known()
        centres = (keys - _KEY_OFFSET + 0.5) * self.resolution_m
        for c, v in zip(centres, values, strict=True):
            tree.updateNode(c, float(v), True)  # a new leaf at 0 plus v (within the clamps)
        return tree

    @classmethod
    def from_config(cls, mapping: MappingConfig) -> OctoMap3D:
        return cls(
            mapping.octomap_resolution_m,
            mapping.octomap_prob_hit,
            mapping.octomap_prob_miss,
            mapping.octomap_clamp_min,
            mapping.octomap_clamp_max,
            mapping.octomap_max_range_m,
            mapping.floor_height_max_m,
            mapping.robot_height_m,
            mapping.floor_normal_min_z,
            mapping.normal_radius_m,
            mapping.octomap_band_only,
            mapping.octomap_band_block_max_mb,
        )

    def _voxel(self, p: FloatArray) -> np.ndarray:
        return np.floor(p / self.resolution_m).astype(np.int64)

    def insert_cloud(
        self, T_map_base: Pose2, cloud_base: FloatArray, sensor_height_m: float = 0.4
    ) -> int:
        """Integrate one depth cloud (base frame) taken at ``T_map_base``.

        :param sensor_height_m: height of the beams' origin above the floor.
        :returns: the number of points inserted (after floor removal and downsampling).
        """
        pts = remove_floor(
            cloud_base,
            self.floor_normal_min_z,
            self.floor_height_max_m,
            self.normal_radius_m,
            voxel_m=self.resolution_m,  # one point per voxel: the map cannot hold more
        )
        r = np.hypot(pts[:, 0], pts[:, 1])
        pts = pts[r <= self.max_range_m]
        if pts.shape[0] == 0:  # all floor, or all beyond range (an open cave hall)
            return 0
        pm = np.ascontiguousarray(T_map_base.transform_points(pts))
        origin = np.array([T_map_base.x, T_map_base.y, sensor_height_m])
        if self.band_only:
            pm = self._cut_above_band(pm, origin)
        max_range = self.max_range_m + self.resolution_m
        if self._voxels is not None and not self._voxels.insert(
            pm, origin, max_range, self._block_max_bytes
        ):
            self._to_tree()
        if self._voxels is None:
            # lazy: inner nodes are refreshed in :meth:`update_inner` (leaf queries do not
            # need them)
            self._tree.insertPointCloud(pm, origin, max_range=max_range, lazy_eval=True)
            self._dirty_inner = True
        self.clouds_inserted += 1
        self._update_projection(pm, origin)
        return int(pm.shape[0])

    def _to_tree(self) -> None:
        """Hand a band-only map's voxels to an OctoMap tree and go on in it (the block
        would outgrow ``band_block_max_mb``): the same leaves, so the same map."""
        assert self._voxels is not None
        logger.warning(
            "octomap: the band's dense block would outgrow %.0f MB (%d voxels held); the"
            " map continues in OctoMap's sparse tree",
            (self._block_max_bytes or 0) / 1e6,
            int(np.count_nonzero(~np.isnan(self._voxels.logodds))),
        )
        self._tree = self.tree
        self._dirty_inner = True
        self._voxels = None

    @property
    def band_top_m(self) -> float:
        """Height where `band_only` cuts rays: the middle of the first voxel layer wholly
        above the band (the band's voxels are those of points in ``[z_min_m, z_max_m]``,
        so the layer of ``z_max_m`` is one of them), m."""
        return (math.floor(self.z_max_m / self.resolution_m) + 1.5) * self.resolution_m

    def _cut_above_band(self, points_map: FloatArray, origin: FloatArray) -> FloatArray:
        """(N, 3) ``points_map`` with each point above `band_top_m` moved back along its
        ray from ``origin`` to that height (the others unchanged); all unchanged when the
        origin is not below it (a ray from above passes the band on its way down)."""
        top = self.band_top_m
        if not origin[2] < top:
            return points_map
        up = points_map[:, 2] > top
        if not up.any():
            return points_map
        out = points_map.copy()
        d = points_map[up] - origin
        out[up] = origin + d * ((top - origin[2]) / d[:, 2])[:, None]
        return out

    @property
    def floor_height_max_m(self) -> float:
        return self.z_min_m

    def _update_projection(self, points_map: FloatArray, origin: FloatArray) -> None:
        res = self.resolution_m
        if self._voxels is not None:  # the same rows, in compiled passes
            old = self._band
            cand, inside = _band_candidates(
                np.ascontiguousarray(points_map), float(origin[0]), float(origin[1]),
                old, res, self.z_min_m, self.z_max_m,
            )  # fmt: skip
            if cand.shape[0] == 0:
                return
            cand = unique_rows(cand)
            occ = _occupied_rows(cand, self._voxels.logodds, self._voxels.lo, res)
            self._band = np.vstack([old[~inside], cand[occ]])
            return
        band = (points_map[:, 2] >= self.z_min_m) & (points_map[:, 2] <= self.z_max_m)
        cur = self._voxel(points_map[band])
        old = self._band
        # beams only pass inside the box spanned by the origin and the points: in-band voxels
        # believed occupied there are re-queried (a beam may have cleared them)
        lo = np.minimum(points_map[:, :2].min(axis=0), origin[:2]) - res
        hi = np.maximum(points_map[:, :2].max(axis=0), origin[:2]) + res
        centres_xy = (old[:, :2] + 0.5) * res
        inside = np.all((centres_xy >= lo) & (centres_xy <= hi), axis=1)
        cand = unique_rows(np.vstack([cur, old[inside]]))
        if cand.shape[0] == 0:
            return
        labels = self.is_occupied((cand + 0.5) * res)
        self._band = np.vstack([old[~inside], cand[np.asarray(labels) == 1]])

    def update_inner(self) -> None:
        """Refresh the inner nodes after lazy insertions (before writing or pruning)."""
        if self._dirty_inner:
            self._tree.updateInnerOccupancy()
            self._dirty_inner = False

    def obstacle_cells_xy(self) -> FloatArray:
        """(M, 2) centres of the 2D columns holding an occupied in-band voxel, map frame."""
        if self._band.shape[0] == 0:
            return np.zeros((0, 2))
        cols = unique_rows(self._band[:, :2])
        return np.asarray((cols + 0.5) * self.resolution_m, dtype=np.float64)

    def project(self, resolution_m: float | None = None) -> GridMap:
        """The 2D obstacle map: 100 where an in-band voxel is occupied, else 0 (free) inside
        the obstacles' bounding box; -1 if nothing has been seen."""
        res = resolution_m or self.resolution_m
        xy = self.obstacle_cells_xy()
        if xy.shape[0] == 0:
            return GridMap(np.full((1, 1), UNKNOWN, dtype=np.int8), res, (0.0, 0.0))
        lo = np.floor(xy.min(axis=0) / res) * res - res
        cells = np.floor((xy - lo) / res).astype(np.int64)
        shape = (int(cells[:, 1].max()) + 2, int(cells[:, 0].max()) + 2)
        data = np.full(shape, FREE, dtype=np.int8)
        data[cells[:, 1], cells[:, 0]] = OCCUPIED
        return GridMap(data, res, (float(lo[0]), float(lo[1])))

    def is_occupied(self, xyz: FloatArray) -> np.ndarray:
        """(N,) int labels of the voxels at (N, 3) map points: 1 occupied, 0 free, -1 unknown."""
        pts = np.ascontiguousarray(np.atleast_2d(xyz), dtype=np.float64)
        if self._voxels is not None:
            return self._voxels.labels(pts)
        labels: NDArray[Any] = self._tree.getLabels(pts)
        return labels

    def overlay(self, grid: GridMap) -> GridMap:
        """``grid`` with the projected 3D obstacles marked occupied (same extent).

        A column marks every fine cell it covers (columns may be coarser than ``grid``),
        except where the fine 2D map has its own obstacle within one column of it: there
        the column is the same surface the 2D sensor sees, and the fine map's cells that it
        has observed *free* stay free. Otherwise a 0.1 m voxel straddling a wall face would
        push the wall up to a voxel into the free space (a 0.8 m door would map 0.6 m wide);
        obstacles the 2D sensor cannot see (a table top, a low beam) keep the whole column.
        """
        if self._band.shape[0] == 0:
            return GridMap(grid.data.copy(), grid.resolution_m, grid.origin_xy)
        # every fine cell covered by an obstacle column (columns may be coarser)
        step = grid.resolution_m
        half = self.resolution_m / 2
        offs = np.arange(-half + step / 2, half, step)
        ox, oy = np.meshgrid(offs, offs)
        reach = int(np.ceil((half + self.resolution_m) / step))
        data = _overlay_columns(
            np.ascontiguousarray(grid.data),
            np.ascontiguousarray(self._band[:, :2]),
            self.resolution_m,
            step,
            float(grid.origin_xy[0]),
            float(grid.origin_xy[1]),
            np.ascontiguousarray(ox.ravel()),
            np.ascontiguousarray(oy.ravel()),
            reach,
        )
        return GridMap(data, grid.resolution_m, grid.origin_xy)

    def memory_bytes(self) -> int:
        if self._voxels is not None:
            return self._voxels.nbytes
        return int(self._tree.memoryUsage())

    def write(self, path: str | Path) -> None:
        """Write the tree as an OctoMap binary ``.bt`` file."""
        if self._voxels is not None:
            tree = self.tree
            tree.updateInnerOccupancy()
            tree.writeBinary(str(path).encode())
            return
        self.update_inner()
        self._tree.writeBinary(str(path).encode())
