"""Open3D's voxel downsampling (``PointCloud.voxel_down_sample``, legacy) in compiled passes.

Open3D indexes each point's voxel as ``floor((p - (min - voxel / 2)) / voxel)`` (``min``
the cloud's per-axis minimum) and gives each voxel the mean of its points: their sum in
input order from 0.0, divided by their count. :func:`voxel_means` does the same float
operations, so the same points bit for bit, in first-seen order; :func:`voxel_down_sample`
also returns them in Open3D's own order (that of its hash map) for callers that write them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from perception.geometry import FloatArray

__all__ = ["voxel_down_sample", "voxel_means"]

#: voxel boxes larger than this fall back to Open3D (the dense slot array, int32)
_MAX_CELLS = 1 << 24


@njit(cache=True, nogil=True)
def _voxel_means(points, voxel_m, max_cells, f32):  # type: ignore[no-untyped-def]
    """``(means (M, 3), reps (M, 3), slot, lo (3,), shape (3,), ok)``: the voxels' means in
    first-seen order; for each voxel a point inside it whose coordinate on each axis is
    the cloud's minimum where the voxel holds that minimum, else its first point's (so the
    reps have the cloud's bounds' minimum and each lies in its own voxel); the dense
    voxel -> mean index ``slot`` over the voxels' box ``shape``, and the voxels' origin
    ``lo``. ``ok`` False (nothing else valid) when the box exceeds ``max_cells``. With
    ``f32`` the points are taken rounded to float32 (``astype(np.float32)``) first."""
    n = points.shape[0]
    lo = np.empty(3)
    amin = np.zeros(3, dtype=np.int64)
    for j in range(3):
        m = np.float64(np.float32(points[0, j])) if f32 else points[0, j]
        for i in range(1, n):
            x = np.float64(np.float32(points[i, j])) if f32 else points[i, j]
            if x < m:
                m = x
                amin[j] = i
        lo[j] = m - voxel_m * 0.5
    shape = np.zeros(3, dtype=np.int64)
    cell = np.empty((n, 3), dtype=np.int64)  # each point's voxel, computed once
    for i in range(n):
        for j in range(3):
            x = np.float64(np.float32(points[i, j])) if f32 else points[i, j]
            k = np.int64(np.floor((x - lo[j]) / voxel_m))
            cell[i, j] = k
            if k + 1 > shape[j]:
                shape[j] = k + 1
    ny, nz = shape[1], shape[2]
    if shape[0] * ny * nz > max_cells:
        e = np.empty((0, 3))
        return e, e, np.empty(0, dtype=np.int32), lo, shape, False
    slot = np.full(shape[0] * ny * nz, -1, dtype=np.int32)
    keys = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        key = (cell[i, 0] * shape[1] + cell[i, 1]) * shape[2] + cell[i, 2]
        keys[i] = key
        if slot[key] < 0:
            slot[key] = m
            m += 1
    acc = np.zeros((m, 3))  # summed from 0.0 as Open3D does
    reps = np.empty((m, 3))
    count = np.zeros(m, dtype=np.int64)
    for i in range(n):
        s = slot[keys[i]]
        first = count[s] == 0
        for j in range(3):
            x = np.float64(np.float32(points[i, j])) if f32 else points[i, j]
            acc[s, j] += x
            if first:
                reps[s, j] = x
        count[s] += 1
    for j in range(3):  # the minimum on each axis into its voxel's rep
        i = amin[j]
        reps[slot[keys[i]], j] = np.float64(np.float32(points[i, j])) if f32 else points[i, j]
    means = np.empty((m, 3))
    for s in range(m):
        c = np.float64(count[s])
        for j in range(3):
            means[s, j] = acc[s, j] / c
    return means, reps, slot, lo, shape, True


@njit(cache=True, nogil=True)
def _in_order(ordered, means, slot, lo, shape, voxel_m):  # type: ignore[no-untyped-def]
    """``means`` in the order of ``ordered`` (one point inside each voxel, as Open3D
    returned the reps)."""
    m = ordered.shape[0]
    out = np.empty((m, 3))
    for i in range(m):
        key = 0
        for j in range(3):
            key = key * shape[j] + np.int64(np.floor((ordered[i, j] - lo[j]) / voxel_m))
        s = slot[key]
        for j in range(3):
            out[i, j] = means[s, j]
    return out


def _open3d(points: FloatArray, voxel_m: float) -> FloatArray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pc.voxel_down_sample(voxel_m).points)


def voxel_means(points: FloatArray, voxel_m: float) -> FloatArray:
    """(M, 3) one point per ``voxel_m`` voxel of the finite (N, 3) ``points``: the points
    of Open3D's ``voxel_down_sample``, bit for bit, in first-seen order (for callers to
    whom the order does not matter)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.shape[0] == 0:
        return p.reshape(0, 3)
    means, _, _, _, _, ok = _voxel_means(p, float(voxel_m), _MAX_CELLS, False)
    return np.asarray(means) if ok else _open3d(p, voxel_m)


def voxel_down_sample(points: FloatArray, voxel_m: float, float32: bool = False) -> FloatArray:
    """``voxel_down_sample(voxel_m).points`` of an Open3D cloud of the finite (N, 3)
    ``points`` (with ``float32``: of the points rounded to float32, as a PCD holds them),
    bit for bit and in Open3D's order, at a fraction of its cost.

    Open3D's order is that of its hash map from voxels to sums, which only the sequence of
    voxels first met decides (a point of a voxel met before is a lookup, which leaves the
    map as it is). So Open3D is given one point per voxel, inside it, in first-seen order,
    with the cloud's minimum on every axis (the voxels' origin): its output is those points
    in its order, and the means computed here (:func:`voxel_means`) are put in that order.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.shape[0] == 0:
        return p.reshape(0, 3)
    means, reps, slot, lo, shape, ok = _voxel_means(p, float(voxel_m), _MAX_CELLS, float32)
    if not ok:
        return _open3d(p.astype(np.float32).astype(np.float64) if float32 else p, voxel_m)
    ordered = _open3d(reps, voxel_m)  # each rep alone in its voxel: itself, in Open3D's order
    return np.asarray(_in_order(ordered, means, slot, lo, shape, float(voxel_m)))
