"""Which scans a consistency test looks at: subsampling along the trajectory and the
path-local selection (homing paper III-B)."""

from __future__ import annotations

import math

from perception.geometry import FloatArray, distance_to_polyline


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
    return distance_to_polyline(xy, path_xy)
