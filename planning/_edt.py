"""Exact Euclidean distance transform of a 2D grid (numba, ``cache=True``).

Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled Functions" (2012): a 1D pass
down every column (distance to the nearest feature cell in the column), then the lower
envelope of parabolas along every row. Squared distances are integers, held exactly in
float64, so the result equals ``scipy.ndimage.distance_transform_edt`` bit for bit (both
are exact); it is several times faster on the costmap sizes of a mission because it does
not build the feature transform unless asked.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from planning.footprint import Footprint


@njit(cache=True, nogil=True)
def _column_pass(feature, big, want_index):  # type: ignore[no-untyped-def]
    """Squared distance to the nearest feature in the same column (``big`` when none), and
    that feature's row when ``want_index`` ((1, 1) placeholder otherwise)."""
    h, w = feature.shape
    f = np.empty((h, w), dtype=np.float64)
    near_row = np.empty((h, w) if want_index else (1, 1), dtype=np.int64)
    # swept row by row (C order: cache friendly), one "last feature" per column
    last = np.full(w, -1, dtype=np.int64)
    for r in range(h):  # distance to the nearest feature at or above
        for c in range(w):
            if feature[r, c]:
                last[c] = r
            lc = last[c]
            if lc >= 0:
                d = r - lc
                f[r, c] = d * d
                if want_index:
                    near_row[r, c] = lc
            else:
                f[r, c] = big
                if want_index:
                    near_row[r, c] = -1
    last[:] = -1
    for r in range(h - 1, -1, -1):  # ... or below (strictly nearer wins)
        for c in range(w):
            if feature[r, c]:
                last[c] = r
            lc = last[c]
            if lc >= 0:
                d = lc - r
                if d * d < f[r, c]:
                    f[r, c] = d * d
                    if want_index:
                        near_row[r, c] = lc
    return f, near_row


@njit(cache=True, nogil=True)
def _lower_envelope(fr, sites, m, v, z):  # type: ignore[no-untyped-def]
    """Felzenszwalb-Huttenlocher lower envelope of the parabolas rooted at ``sites[:m]``
    (increasing columns) with heights ``fr``: their columns into ``v``, the boundaries into
    ``z`` (``z[0] = -inf``, one past the last = +inf)."""
    k = 0
    v[0] = sites[0]
    z[0] = -np.inf
    z[1] = np.inf
    for j in range(1, m):
        q = sites[j]
        s = ((fr[q] + q * q) - (fr[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        while s <= z[k]:
            k -= 1
            s = ((fr[q] + q * q) - (fr[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf


@njit(cache=True, nogil=True)
def _edt_sq(feature, want_index):  # type: ignore[no-untyped-def]
    """Squared distance of every cell to the nearest ``feature`` cell, in cells^2, and —
    when ``want_index`` — that cell's (row, col) (ties: the lower row, then the lower col).
    Without any feature every value is a large sentinel (callers check ``feature.any()``)."""
    h, w = feature.shape
    big = 4.0 * (h * h + w * w) + 1.0  # > any real squared distance: a finite "infinity"
    f, near_row = _column_pass(feature, big, want_index)
    out = np.empty((h, w), dtype=np.float64)
    col = np.empty((h, w) if want_index else (1, 1), dtype=np.int64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    sites = np.arange(w)
    for r in range(h):
        fr = f[r]
        _lower_envelope(fr, sites, w, v, z)
        k = 0
        for q in range(w):
            while z[k + 1] < q:
                k += 1
            dq = q - v[k]
            out[r, q] = dq * dq + fr[v[k]]
            if want_index:
                col[r, q] = v[k]
    rows = np.empty((h, w) if want_index else (1, 1), dtype=np.int64)
    if want_index:
        for r in range(h):
            for q in range(w):
                rows[r, q] = near_row[r, col[r, q]]
    return out, rows, col


def distance_cells(feature: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(H, W) Euclidean distance from each cell centre to the nearest ``True`` cell centre,
    in cells (0 on features) — ``scipy.ndimage.distance_transform_edt(~feature)``.

    ``feature`` must contain at least one ``True`` cell.
    """
    sq, _, _ = _edt_sq(np.ascontiguousarray(feature, dtype=np.bool_), False)
    return np.asarray(np.sqrt(sq))


def nearest_feature(
    feature: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """``(distance_cells, rows, cols)``: :func:`distance_cells` plus the (row, col) of the
    nearest feature cell of every cell (ties: lower row, then lower column).
    """
    sq, rows, cols = _edt_sq(np.ascontiguousarray(feature, dtype=np.bool_), True)
    return np.sqrt(sq), rows, cols


@njit(cache=True, nogil=True)
def _clearance_cost(  # type: ignore[no-untyped-def]
    sq, res, radius, margin, space, clearance_distance, clearance_weight, margin_weight
):
    h, w = sq.shape
    dist = np.empty((h, w), dtype=np.float64)
    trav = np.empty((h, w), dtype=np.bool_)
    cost = np.empty((h, w), dtype=np.float64)
    half = 0.5 * res
    r_inflated = radius + margin
    shaped = clearance_distance > 0 and clearance_weight > 0
    in_margin = margin > 0 and margin_weight > 0
    for r in range(h):
        for c in range(w):
            d = max(np.sqrt(sq[r, c]) * res - half, 0.0)
            dist[r, c] = d
            t = space[r, c] and d >= radius
            trav[r, c] = t
            if not t:
                cost[r, c] = np.inf
                continue
            # the same operations, in the same order, as planning.footprint.Footprint.cost
            v = 1.0
            if shaped:
                excess = max(d - r_inflated, 0.0)
                v = v + clearance_weight * min(max(1.0 - excess / clearance_distance, 0.0), 1.0)
            if in_margin:
                v = v + margin_weight * min(max((r_inflated - d) / margin, 0.0), 1.0)
            cost[r, c] = v
    return dist, trav, cost


def clearance_and_cost(
    obstacle: NDArray[np.bool_],
    resolution_m: float,
    footprint: Footprint,
    space: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """The costmap layers in one pass after the transform (``planning.costmap.Costmap``):

    - ``distance_m = max(edt(obstacle) * res - res / 2, 0)`` (clearance of cell centres),
    - ``traversable = space & (distance_m >= footprint.radius_m)`` (no physical collision),
    - ``cost = footprint.cost(distance_m)`` where traversable, else ``inf``,

    bit-identical to the numpy expressions, without their full-grid temporaries.
    ``obstacle`` must contain at least one ``True`` cell.
    """
    sq, _, _ = _edt_sq(np.ascontiguousarray(obstacle, dtype=np.bool_), False)
    fp = footprint
    return _clearance_cost(  # type: ignore[no-any-return]
        sq,
        float(resolution_m),
        float(fp.radius_m),
        float(fp.safety_margin_m),
        np.ascontiguousarray(space, dtype=np.bool_),
        float(fp.clearance_distance_m),
        float(fp.clearance_weight),
        float(fp.margin_weight),
    )


@njit(cache=True, nogil=True)
def _candidates_within(feature, radius, allowed, labels, clearance, min_clearance):  # type: ignore[no-untyped-def]
    # As _edt_sq with indices, but only distances <= radius are resolved: a parabola whose
    # column distance exceeds radius^2 can never give such a value, so each row's envelope
    # holds only the few columns near a feature (frontier masks are sparse). Emits only the
    # cells a caller keeps (allowed, within radius), row-major, not three (H, W) arrays.
    h, w = feature.shape
    r2 = radius * radius
    big = 4.0 * (h * h + w * w) + 1.0
    f, near_row = _column_pass(feature, big, True)
    out_r = np.empty(h * w, dtype=np.int64)
    out_c = np.empty(h * w, dtype=np.int64)
    out_label = np.empty(h * w, dtype=labels.dtype)
    out_clear = np.empty(h * w, dtype=np.bool_)
    n = 0
    act = np.empty(w, dtype=np.int64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    reach = int(np.floor(radius))
    for r in range(h):
        fr = f[r]
        m = 0
        for c in range(w):
            if fr[c] <= r2:
                act[m] = c
                m += 1
        if m == 0:
            continue
        _lower_envelope(fr, act, m, v, z)
        k = 0
        q0 = max(act[0] - reach, 0)
        q1 = min(act[m - 1] + reach + 1, w)
        for q in range(q0, q1):
            while z[k + 1] < q:
                k += 1
            dq = q - v[k]
            val = dq * dq + fr[v[k]]
            if val <= r2 and allowed[r, q] and np.sqrt(val) * 1.0 <= radius:
                out_r[n] = r
                out_c[n] = q
                out_label[n] = labels[near_row[r, v[k]], v[k]]
                out_clear[n] = clearance[r, q] >= min_clearance
                n += 1
    return out_r[:n].copy(), out_c[:n].copy(), out_label[:n].copy(), out_clear[:n].copy()


def candidates_within(
    feature: NDArray[np.bool_],
    radius_cells: float,
    allowed: NDArray[np.bool_],
    labels: NDArray[np.integer],
    clearance: NDArray[np.float64],
    min_clearance: float,
) -> tuple[NDArray[np.int64], NDArray[np.integer], NDArray[np.bool_]]:
    """The ``allowed`` cells within ``radius_cells`` of a ``feature`` cell, in row-major
    order, with the label of that nearest feature cell and whether their ``clearance``
    reaches ``min_clearance``: ``(rc (K, 2), label (K,), clear (K,))``. The nearest feature
    cell is :func:`nearest_feature`'s (ties: lower row, then lower column), resolved only
    within the radius: several times faster when features are sparse (frontier cells).
    """
    r, c, lab, clear = _candidates_within(
        np.ascontiguousarray(feature, dtype=np.bool_),
        float(radius_cells),
        np.ascontiguousarray(allowed, dtype=np.bool_),
        np.ascontiguousarray(labels),
        np.ascontiguousarray(clearance, dtype=np.float64),
        float(min_clearance),
    )
    return np.column_stack([r, c]), lab, clear


@njit(cache=True, nogil=True)
def _nearest_sq_at(feature, r, c):  # type: ignore[no-untyped-def]
    # Rings of growing Chebyshev radius k around (r, c): a cell on ring k is at least k
    # cells away, so once k^2 reaches the best squared distance no farther ring can beat it.
    h, w = feature.shape
    best = -1
    kmax = max(r, h - 1 - r, c, w - 1 - c)
    k = 0
    while k <= kmax:
        if best >= 0 and k * k >= best:
            break
        r0, r1 = r - k, r + k
        for q in range(max(c - k, 0), min(c + k, w - 1) + 1):
            dq = q - c
            if r0 >= 0 and feature[r0, q]:
                d = k * k + dq * dq
                if best < 0 or d < best:
                    best = d
            if k > 0 and r1 < h and feature[r1, q]:
                d = k * k + dq * dq
                if best < 0 or d < best:
                    best = d
        for p in range(max(r0 + 1, 0), min(r1 - 1, h - 1) + 1):
            dp = p - r
            if c - k >= 0 and feature[p, c - k]:
                d = dp * dp + k * k
                if best < 0 or d < best:
                    best = d
            if k > 0 and c + k < w and feature[p, c + k]:
                d = dp * dp + k * k
                if best < 0 or d < best:
                    best = d
        k += 1
    return best


def distance_sq_at(feature: NDArray[np.bool_], row: int, col: int) -> int:
    """Squared distance from cell ``(row, col)`` to the nearest ``True`` cell, in cells^2
    (-1 without any): the value :func:`distance_cells` squares at that one cell, found by
    searching outwards from it (cost grows with the distance, not with the grid)."""
    return int(_nearest_sq_at(np.ascontiguousarray(feature, dtype=np.bool_), int(row), int(col)))
