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
