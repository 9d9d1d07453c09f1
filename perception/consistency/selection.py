"""Which scans a consistency test looks at: subsampling along the trajectory and the
path-local selection (homing paper III-B)."""

from __future__ import annotations

import math

import numpy as np

from perception.geometry import FloatArray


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
