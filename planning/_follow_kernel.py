"""Compiled pieces of the path follower's tick (`planning.controller.PathFollower`).

The follower projects the robot on a window of its path every tick; through
`perception.geometry.project_on_segments` that is a dozen small numpy temporaries for a
handful of segments, most of a tick's cost. :func:`project_window` is the same arithmetic
(the same operations in the same order, IEEE doubles without contraction), one loop over
the window's segments, so the values are those of ``project_on_segments`` bit for bit
(tests compare them on random paths).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def project_window(path, lo, hi, x, y):  # type: ignore[no-untyped-def]
    """``(k, distance_m, along_m)``: the projection of the point ``(x, y)`` (m) on the
    segments ``path[j] -> path[j + 1]`` for ``j`` in ``lo .. hi - 1`` of the (N, 2) float64
    ``path``, as ``project_on_segments(xy, path[lo:hi], path[lo + 1:hi + 1])`` gives it:
    ``k`` the window's nearest segment (relative to ``lo``; the first of equally near
    ones), its distance and the projection's distance from that segment's start, m."""
    best_k = 0
    best_d = np.inf
    best_t = 0.0
    best_den = 1.0
    for j in range(lo, hi):
        ax = path[j, 0]
        ay = path[j, 1]
        abx = path[j + 1, 0] - ax
        aby = path[j + 1, 1] - ay
        # denom = max(sum(ab ** 2), 1e-12); t = clip(sum((q - a) * ab) / denom, 0, 1)
        den = max(abx * abx + aby * aby, 1e-12)
        t = ((x - ax) * abx + (y - ay) * aby) / den
        # np.clip's float semantics (a NaN and signed zeros kept as they come)
        if t < 0.0:
            t = 0.0
        if t > 1.0:
            t = 1.0
        # d = hypot(a + t ab - q)
        d = np.hypot(ax + t * abx - x, ay + t * aby - y)
        # np.argmin: the first of equal minima; a NaN is the minimum (its first)
        if j == lo or (best_d == best_d and (d < best_d or d != d)):
            best_k = j - lo
            best_d = d
            best_t = t
            best_den = den
    return best_k, best_d, best_t * np.sqrt(best_den)
