"""Compiled kernel of the local safety layer (numba, ``cache=True``): nearest-point distances.

The layer's obstacle set is small (a thinned scan plus a few thinned depth clouds: a few
hundred to a few thousand 2D points) and is replaced at the scan rate (10 Hz), while a tick
asks for a handful of positions (the robot, an arc every 5 cm). Building a KD-tree for every
new scan cost more than all the queries it answered; a brute-force pass over the points is
exact and, at these sizes, several times cheaper. Large queries (a correction checked along
a long path) still go to a KD-tree (`planning.safety.LocalSafety.clearance`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from perception.scan_matching import cell_means


@njit(cache=True, nogil=True)
def nearest_distances(points, queries, upper_m):  # type: ignore[no-untyped-def]
    """(K,) distance from each of ``queries`` (K, 2) to the nearest of ``points`` (N, 2), m;
    ``inf`` where no point is nearer than ``upper_m``.

    The same numbers as ``scipy.spatial.cKDTree(points).query(queries, k=1,
    distance_upper_bound=upper_m)[0]``: the squared distance summed over x then y, a point
    counted only when strictly within the bound (squared), then the square root.
    """
    n = points.shape[0]
    ub2 = upper_m * upper_m
    out = np.empty(queries.shape[0])
    for k in range(queries.shape[0]):
        qx = queries[k, 0]
        qy = queries[k, 1]
        best = np.inf
        for i in range(n):
            dx = points[i, 0] - qx
            dy = points[i, 1] - qy
            d = dx * dx + dy * dy
            if d < best:
                best = d
        out[k] = math.sqrt(best) if best < ub2 else np.inf
    return out


@njit(cache=True, nogil=True)
def scan_xy(ranges, cos_a, sin_a, range_min, range_max):  # type: ignore[no-untyped-def]
    """(M, 2) ``LaserScan.points()`` from the ranges and the cosines and sines of the beams'
    bearings: ``r * cos(a), r * sin(a)`` of the finite ranges in ``[range_min, range_max)``."""
    n = ranges.shape[0]
    out = np.empty((n, 2))
    m = 0
    for i in range(n):
        r = ranges[i]
        if np.isfinite(r) and r >= range_min and r < range_max:
            out[m, 0] = r * cos_a[i]
            out[m, 1] = r * sin_a[i]
            m += 1
    return out[:m]


@njit(cache=True, nogil=True)
def band_xy(cloud, min_height, max_height):  # type: ignore[no-untyped-def]
    """(M, 2) x, y of the (N, 3) ``cloud``'s points with ``min_height <= z <= max_height``."""
    n = cloud.shape[0]
    out = np.empty((n, 2))
    m = 0
    for i in range(n):
        z = cloud[i, 2]
        if z >= min_height and z <= max_height:
            out[m, 0] = cloud[i, 0]
            out[m, 1] = cloud[i, 1]
            m += 1
    return out[:m]


@njit(cache=True, nogil=True)
def thin_to_odom(xy, range_m, voxel_m, c, s, tx, ty, max_cells):  # type: ignore[no-untyped-def]
    """``(points (K, 2), ok)``: the base-frame points ``xy`` (M, 2) within ``range_m`` of the
    base, thinned as `perception.scan_matching.voxel_thin` thins them (the mean of each
    ``voxel_m`` cell, summed in point order, cells in the order of their row-major keys)
    and moved to the odometry frame as `perception.geometry.Pose2.transform_points` moves
    them (``c, s`` the cosine and sine of the pose's heading, ``tx, ty`` its position);
    the same floating-point operations, so the same points. The cells are sorted by a
    counting sort (stable, as voxel_thin's argsort); ``ok`` False (nothing computed) when
    the cells' box exceeds ``max_cells``."""
    n = xy.shape[0]
    keep = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if math.hypot(xy[i, 0], xy[i, 1]) <= range_m:
            keep[m] = i
            m += 1
    if m == 0:
        return np.empty((0, 2)), True
    pts = np.empty((m, 2))
    for j in range(m):
        pts[j, 0] = xy[keep[j], 0]
        pts[j, 1] = xy[keep[j], 1]
    kx = np.empty(m, dtype=np.int64)
    ky = np.empty(m, dtype=np.int64)
    for j in range(m):
        kx[j] = np.int64(np.floor(pts[j, 0] / voxel_m))
        ky[j] = np.int64(np.floor(pts[j, 1] / voxel_m))
    x0, x1, y0, y1 = kx.min(), kx.max(), ky.min(), ky.max()
    span = y1 - y0 + 1
    cells = (x1 - x0 + 1) * span
    if cells > max_cells:
        return np.empty((0, 2)), False
    flat = np.empty(m, dtype=np.int64)
    for j in range(m):
        flat[j] = (kx[j] - x0) * span + (ky[j] - y0)
    if cells > 16 * m:
        # few points in a large box (a scan: ~360 points over ~20,000 cells): a stable
        # merge sort of the keys, not a pass over every cell; the same order
        order = np.argsort(flat, kind="mergesort")
    else:
        count = np.zeros(cells + 1, dtype=np.int64)
        for j in range(m):
            count[flat[j] + 1] += 1
        for k in range(cells):
            count[k + 1] += count[k]
        order = np.empty(m, dtype=np.int64)
        for j in range(m):  # stable: each cell's points in their order
            order[count[flat[j]]] = j
            count[flat[j]] += 1
    means = cell_means(pts, flat, order)
    out = np.empty_like(means)
    for k in range(means.shape[0]):
        px, py = means[k, 0], means[k, 1]
        out[k, 0] = c * px - s * py + tx
        out[k, 1] = s * px + c * py + ty
    return out, True


@njit(cache=True, nogil=True)
def arc_clearances(points, n, ds, kappa, sign, c, s, tx, ty, upper_m):  # type: ignore[no-untyped-def]
    """(n,) `nearest_distances` of the ``n`` samples of a unicycle arc, without the arc's
    numpy temporaries: sample ``i`` has travel ``ds * (i + 1)`` and heading change
    ``kappa * |travel|`` and lies at ``(travel, 0)`` (straight, ``|kappa| < 1e-9``) or at
    ``sign * (sin, 1 - cos) / kappa`` in the pose's frame, moved to the odometry frame by
    the pose's ``c, s`` (cosine and sine of its heading) and ``tx, ty``: the operations of
    `planning.safety.LocalSafety._arc` and `Pose2.transform_points`, in their order."""
    q = np.empty((n, 2))
    straight = abs(kappa) < 1e-9
    for i in range(n):
        t = ds * np.float64(i + 1)
        if straight:
            x = t
            y = 0.0
        else:
            th = kappa * abs(t)
            x = sign * np.sin(th) / kappa
            y = sign * (1.0 - np.cos(th)) / kappa
        q[i, 0] = c * x - s * y + tx
        q[i, 1] = s * x + c * y + ty
    return nearest_distances(points, q, upper_m)
