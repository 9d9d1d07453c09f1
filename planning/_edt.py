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


@njit(cache=True, nogil=True)
def _row_pass(f, r, out, v, z, sites):  # type: ignore[no-untyped-def]
    """Row ``r`` of the squared transform from the column pass ``f`` into ``out`` (the
    second pass of `_edt_sq`, without indices)."""
    w = f.shape[1]
    fr = f[r]
    _lower_envelope(fr, sites, w, v, z)
    k = 0
    for q in range(w):
        while z[k + 1] < q:
            k += 1
        dq = q - v[k]
        out[r, q] = dq * dq + fr[v[k]]


@njit(cache=True, nogil=True)
def _edt_sq_col(feature):  # type: ignore[no-untyped-def]
    """`_edt_sq` without indices, also returning its column pass (what `_edt_sq_repair`
    starts from): ``(squared transform, column pass)``, both (H, W) float64."""
    h, w = feature.shape
    big = 4.0 * (h * h + w * w) + 1.0
    f, _ = _column_pass(feature, big, False)
    out = np.empty((h, w), dtype=np.float64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    sites = np.arange(w)
    for r in range(h):
        _row_pass(f, r, out, v, z, sites)
    return out, f


@njit(cache=True, nogil=True)
def _changed_column_pass(f, feature, chg, nchg, big):  # type: ignore[no-untyped-def]
    """`_column_pass` for the columns ``chg[:nchg]`` (int64 indices) of ``f`` (H, W) in place:
    the squared vertical distance to the nearest ``feature`` cell of the column, ``big``
    where it has none. Swept row by row (the columns side by side in memory, not one
    strided column after another)."""
    h = f.shape[0]
    last = np.full(nchg, -1, dtype=np.int64)
    for r in range(h):
        for j in range(nchg):
            c = chg[j]
            if feature[r, c]:
                last[j] = r
            lc = last[j]
            if lc >= 0:
                d = r - lc
                f[r, c] = d * d
            else:
                f[r, c] = big
    last[:] = -1
    for r in range(h - 1, -1, -1):
        for j in range(nchg):
            c = chg[j]
            if feature[r, c]:
                last[j] = r
            lc = last[j]
            if lc >= 0:
                d = lc - r
                if d * d < f[r, c]:
                    f[r, c] = d * d


@njit(cache=True, nogil=True)
def _edt_sq_repair(feature, old_feature, old_col, old_sq, r0, c0):  # type: ignore[no-untyped-def]
    """`_edt_sq_col` of ``feature`` (H, W) from the one of ``old_feature`` (H0, W0), which
    covers rows ``r0:r0 + H0`` and columns ``c0:c0 + W0`` of the new grid (the same cells,
    a grid grown by its edges).

    Exact by construction: a column without a changed cell has the same features, so the
    same column pass (copied; the "no feature" sentinel follows the grid's size); a row
    whose column pass is unchanged and whose width is the same has the same lower envelope,
    so the same squared distances (copied). Only the changed columns' pass and the rows it
    changes are computed again (a new keyframe changes a few hundred cells near the robot).
    Squared distances are integers, held exactly: the values are those of a full transform.
    """
    h, w = feature.shape
    h0, w0 = old_feature.shape
    big = 4.0 * (h * h + w * w) + 1.0
    big0 = 4.0 * (h0 * h0 + w0 * w0) + 1.0
    same_rows = h == h0
    same_cols = w == w0
    # columns with a changed cell (every column when rows were added: their new rows)
    colflag = np.zeros(w, dtype=np.bool_)
    if not same_rows:
        colflag[:] = True
    elif same_cols:  # the same cells (r0 = c0 = 0): rows compared as they lie
        for r in range(h):
            new_r = feature[r]
            old_r = old_feature[r]
            for c in range(w):
                if new_r[c] != old_r[c]:
                    colflag[c] = True
    else:
        for r in range(h):
            for c in range(w):
                co = c - c0
                old = 0 <= co < w0 and old_feature[r, co]
                if feature[r, c] != old:
                    colflag[c] = True
    nchg = 0
    chg = np.empty(w, dtype=np.int64)  # the changed columns, in order
    for c in range(w):
        if colflag[c]:
            chg[nchg] = c
            nchg += 1
    f = np.empty((h, w), dtype=np.float64)
    if same_rows and same_cols:  # the old pass row by row (the same sentinel: big0 = big)
        for r in range(h):
            f[r, :] = old_col[r, :]
    elif same_rows:  # unchanged columns: the old pass (a new column without features: none)
        for r in range(h):
            for c in range(w):
                if colflag[c]:
                    continue
                co = c - c0
                if 0 <= co < w0:
                    x = old_col[r, co]
                    f[r, c] = big if x == big0 else x
                else:
                    f[r, c] = big
    # the changed columns' pass, as `_column_pass` does it
    _changed_column_pass(f, feature, chg, nchg, big)
    # rows whose column pass changed (all when columns were added: their new cells);
    # rowflag 1: only lowered (features added nearer), 2: raised somewhere (recomputed)
    rowflag = np.zeros(h, dtype=np.int8)
    if not same_cols:
        rowflag[:] = 2
    else:
        for r in range(h):
            ro = r - r0
            if not (0 <= ro < h0):
                rowflag[r] = 2
                continue
            for j in range(nchg):
                c = chg[j]
                x = old_col[ro, c]
                x = big if x == big0 else x
                if f[r, c] > x:
                    rowflag[r] = 2
                    break
                if f[r, c] < x:
                    rowflag[r] = 1
    out = np.empty((h, w), dtype=np.float64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    sites = np.arange(w)
    for r in range(h):
        if rowflag[r] == 2:
            _row_pass(f, r, out, v, z, sites)
            continue
        ro = r - r0
        out[r, :] = old_sq[ro, :]
        if rowflag[r] == 1:  # the lowered columns' parabolas under the old row
            for j in range(nchg):
                c = chg[j]
                x = old_col[ro, c]
                if f[r, c] < (big if x == big0 else x):
                    _lower_row(out[r], c, f[r, c])
    return out, f


@njit(cache=True, nogil=True)
def _edt_sq_repair_inplace(feature, old_feature, f, out):  # type: ignore[no-untyped-def]
    """`_edt_sq_repair` of a grid of the same shape and cells as ``old_feature``, written
    over the old column pass ``f`` and squared transform ``out`` (both (H, W) float64,
    updated in place): the same values, without copying the unchanged columns and rows
    (two whole-grid copies a map version). The changed columns' old pass is kept aside
    first, for the rows' comparison with the new one. A row where a column's pass rose is
    computed again only when that column's old parabola touched the row (`_attains`): a
    wall cell cleared in a column raises its pass down the whole column, but far from it
    the row rests on nearer obstacles in other columns (the demo: ~200 of 485 rows raised
    per repair, a few touched)."""
    h, w = feature.shape
    big = 4.0 * (h * h + w * w) + 1.0
    colflag = np.zeros(w, dtype=np.bool_)
    for r in range(h):
        new_r = feature[r]
        old_r = old_feature[r]
        for c in range(w):
            if new_r[c] != old_r[c]:
                colflag[c] = True
    nchg = 0
    chg = np.empty(w, dtype=np.int64)
    for c in range(w):
        if colflag[c]:
            chg[nchg] = c
            nchg += 1
    if nchg == 0:
        return
    old = np.empty((h, nchg), dtype=np.float64)  # the changed columns' old pass
    for r in range(h):
        for j in range(nchg):
            old[r, j] = f[r, chg[j]]
    _changed_column_pass(f, feature, chg, nchg, big)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    sites = np.arange(w)
    for r in range(h):
        # 1: lowered columns only (or raised ones whose old parabola lay above the old
        # row everywhere, which cannot change it), 2: a raised column the row's values
        # rest on somewhere (the row computed again)
        flag = 0
        for j in range(nchg):
            x = f[r, chg[j]]
            if x > old[r, j]:
                if _attains(out[r], chg[j], old[r, j]):
                    flag = 2
                    break
            elif x < old[r, j]:
                flag = 1
        if flag == 2:
            _row_pass(f, r, out, v, z, sites)
        elif flag == 1:  # the lowered columns' parabolas under the old row
            for j in range(nchg):
                c = chg[j]
                if f[r, c] < old[r, j]:
                    _lower_row(out[r], c, f[r, c])


@njit(cache=True, nogil=True)
def _attains(row, c, fc):  # type: ignore[no-untyped-def]
    """Whether column ``c``'s parabola ``(q - c)^2 + fc`` meets the row of squared
    distances ``row`` (their lower envelope, that parabola among them) at some column q.

    If it does not, the row is the envelope of the other columns' parabolas alone, and
    raising ``fc`` leaves it as it is: the new envelope of the row is the old one with
    the lowered columns' new parabolas (`_lower_row`) and nothing else. ``D(q) = (q - c)^2
    + fc - row[q] >= 0`` is the maximum of the differences to the row's parabolas, each
    linear in q, so D is convex: walked downhill from ``c`` to its minimum, which is 0
    where the parabola meets the row (every value an integer, held exactly)."""
    w = row.shape[0]
    d = fc - row[c]
    if d <= 0.0:
        return True
    step = 0
    if c + 1 < w and (1.0 + fc - row[c + 1]) < d:
        step = 1
    elif c - 1 >= 0 and (1.0 + fc - row[c - 1]) < d:
        step = -1
    if step == 0:
        return False  # the minimum is at c, above 0
    q = c + step
    while 0 <= q < w:
        dq = q - c
        dn = dq * dq + fc - row[q]
        if dn <= 0.0:
            return True
        if dn >= d:
            return False
        d = dn
        q += step
    return False


@njit(cache=True, nogil=True)
def _lower_row(row, c, fc):  # type: ignore[no-untyped-def]
    """``row[q] = min(row[q], (q - c)^2 + fc)`` for every column ``q`` of a row of squared
    distances (a lower envelope of parabolas ``(q - c')^2 + f[c']``): exactly what the row
    pass gives once column ``c``'s value drops to ``fc`` (the minimum of the old parabolas
    and the new one is the new envelope; every value an integer, held exactly).

    Touches only where the new parabola wins and the way there: ``D(q) = (q - c)^2 + fc -
    row[q]`` is the maximum of the differences to the row's parabolas, each linear in q,
    so D is convex and ``D < 0`` an interval. From ``c`` the walk goes downhill (at most
    one side descends) until D turns negative or stops falling."""
    w = row.shape[0]
    d_c = fc - row[c]
    q = c
    if d_c >= 0.0:
        step = 0
        if c + 1 < w and (1.0 + fc - row[c + 1]) < d_c:
            step = 1
        elif c - 1 >= 0 and (1.0 + fc - row[c - 1]) < d_c:
            step = -1
        if step == 0:
            return
        d_prev = d_c
        q = c + step
        while True:
            dq = q - c
            d = dq * dq + fc - row[q]
            if d < 0.0:
                break
            if d >= d_prev:
                return  # the minimum of D is not negative: the new parabola never wins
            d_prev = d
            q += step
            if q < 0 or q >= w:
                return
        # the interval starts at q and runs on in the walk's direction
        while 0 <= q < w:
            dq = q - c
            val = dq * dq + fc
            if val >= row[q]:
                break
            row[q] = val
            q += step
        return
    # the new parabola wins at c: the interval around it
    row[c] = fc
    q = c + 1
    while q < w:
        dq = q - c
        val = dq * dq + fc
        if val >= row[q]:
            break
        row[q] = val
        q += 1
    q = c - 1
    while q >= 0:
        dq = q - c
        val = dq * dq + fc
        if val >= row[q]:
            break
        row[q] = val
        q -= 1


def edt_sq_with_columns(
    feature: NDArray[np.bool_],
    previous: tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]] | None = None,
    offset: tuple[int, int] = (0, 0),
    inplace: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(squared distance in cells^2, column pass)`` of every cell to the nearest
    ``feature`` cell (which must exist), both (H, W) float64: ``distance_cells(feature)**2``
    exactly. With ``previous = (old_feature, old_sq, old_col)`` of a grid whose cell
    ``(0, 0)`` is cell ``offset`` (row, col) of this one and which lies inside it, only
    what the changed cells can change is computed again (`_edt_sq_repair`); the values
    are the same either way. With ``inplace`` (the caller gives up ``old_sq`` and
    ``old_col``) a grid of the same shape and cells is repaired over them
    (`_edt_sq_repair_inplace`: no whole-grid copies) and they are returned.
    """
    feat = np.ascontiguousarray(feature, dtype=np.bool_)
    if previous is None:
        sq, col = _edt_sq_col(feat)
        return sq, col
    old_feature, old_sq, old_col = previous
    h, w = feat.shape
    h0, w0 = old_feature.shape
    r0, c0 = int(offset[0]), int(offset[1])
    if not (0 <= r0 and r0 + h0 <= h and 0 <= c0 and c0 + w0 <= w):
        raise ValueError(f"previous grid {h0} x {w0} at {offset} is not inside {h} x {w}")
    if (
        inplace
        and (h0, w0) == (h, w)
        and (r0, c0) == (0, 0)
        and all(
            a.dtype == np.float64
            and a.flags.c_contiguous
            and a.flags.writeable
            and a.shape == (h, w)
            for a in (old_sq, old_col)
        )
    ):
        _edt_sq_repair_inplace(
            feat, np.ascontiguousarray(old_feature, dtype=np.bool_), old_col, old_sq
        )
        return old_sq, old_col
    sq, col = _edt_sq_repair(
        feat,
        np.ascontiguousarray(old_feature, dtype=np.bool_),
        np.ascontiguousarray(old_col, dtype=np.float64),
        np.ascontiguousarray(old_sq, dtype=np.float64),
        r0,
        c0,
    )
    return sq, col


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
    # Costmap.padded_cost: cost as float32 inside a border of inf, written alongside
    padded = np.empty((h + 2, w + 2), dtype=np.float32)
    padded[0, :] = np.inf
    padded[h + 1, :] = np.inf
    padded[:, 0] = np.inf
    padded[:, w + 1] = np.inf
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
                padded[r + 1, c + 1] = np.inf
                continue
            # the same operations, in the same order, as planning.footprint.Footprint.cost
            v = 1.0
            if shaped:
                excess = max(d - r_inflated, 0.0)
                v = v + clearance_weight * min(max(1.0 - excess / clearance_distance, 0.0), 1.0)
            if in_margin:
                v = v + margin_weight * min(max((r_inflated - d) / margin, 0.0), 1.0)
            cost[r, c] = v
            padded[r + 1, c + 1] = np.float32(v)
    return dist, trav, cost, padded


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
    distance_m, traversable, cost, _ = clearance_and_cost_of(sq, resolution_m, footprint, space)
    return distance_m, traversable, cost


def clearance_and_cost_of(
    sq: NDArray[np.float64],
    resolution_m: float,
    footprint: Footprint,
    space: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float32]]:
    """:func:`clearance_and_cost` from the obstacles' squared transform ``sq`` (cells^2,
    e.g. :func:`edt_sq_with_columns`'s), and ``Costmap.padded_cost`` of that cost (float32,
    a border of ``inf``) from the same pass."""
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
def _candidates_within(  # type: ignore[no-untyped-def]
    feature,
    radius,
    allowed,
    labels,
    clearance,
    min_clearance,
    target_r,
    target_c,
    reduce,
    r_lo,
    r_hi,
    c_lo,
    c_hi,
):
    # As _edt_sq with indices, but only distances <= radius are resolved: a parabola whose
    # column distance exceeds radius^2 can never give such a value, so each row's envelope
    # holds only the few columns near a feature (frontier masks are sparse). Emits only the
    # cells a caller keeps (allowed, within radius), row-major, not three (H, W) arrays.
    # The column pass is not swept over the grid either: each row reads the nearest
    # feature above and below it in every column that has features (per-column sorted
    # feature rows, a pointer per column moving down with the row), the value and the
    # row _column_pass gives (ties: the feature above), so the cost follows the features
    # and no (H, W) distance or row array is written (their writes cost more than the rest).
    h, w = feature.shape
    r2 = radius * radius
    reach = int(np.floor(radius))
    # the feature cells, row-major, then grouped by column (a counting sort keeps each
    # column's rows increasing)
    fr_all = np.empty(h * w, dtype=np.int64)
    fc_all = np.empty(h * w, dtype=np.int64)
    nf = 0
    count = np.zeros(w + 1, dtype=np.int64)
    for r in range(h):
        for c in range(w):
            if feature[r, c]:
                fr_all[nf] = r
                fc_all[nf] = c
                nf += 1
                count[c + 1] += 1
    start = np.cumsum(count)
    frows = np.empty(nf, dtype=np.int64)
    fill = start[:w].copy()
    for i in range(nf):
        c = fc_all[i]
        frows[fill[c]] = fr_all[i]
        fill[c] += 1
    nfc = 0
    fcols = np.empty(w, dtype=np.int64)
    for c in range(w):
        if count[c + 1] > 0:
            fcols[nfc] = c
            nfc += 1
    ptr = start[:w].copy()  # per column: its first feature below the current row
    fr = np.empty(w, dtype=np.float64)  # squared column distance (read at active columns)
    near_row = np.empty(w, dtype=np.int64)  # that feature's row
    out_r = np.empty(h * w, dtype=np.int64)
    out_c = np.empty(h * w, dtype=np.int64)
    out_label = np.empty(h * w, dtype=labels.dtype)
    out_clear = np.empty(h * w, dtype=np.bool_)
    n = 0
    # reduce: per label, the least squared cell distance to its target among its clear
    # candidates and among all (-1: none yet); only candidates that tie it are kept
    nl = target_r.shape[0]
    best_clear = np.full(nl, -1, dtype=np.int64)
    best_any = np.full(nl, -1, dtype=np.int64)
    out_d = np.empty(h * w if reduce else 1, dtype=np.int64)
    act = np.empty(w, dtype=np.int64)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    # only cells in rows r_lo:r_hi and columns c_lo:c_hi are emitted (a window's inner
    # part; the features around it are all weighed); the pointers catch up at r_lo
    for r in range(r_lo, r_hi):
        m = 0
        for j in range(nfc):
            c = fcols[j]
            p = ptr[c]
            e = start[c + 1]
            while p < e and frows[p] <= r:
                p += 1
            ptr[c] = p
            best = -1
            bd = 0
            if p > start[c]:  # the nearest feature at or above
                best = frows[p - 1]
                bd = (r - best) * (r - best)
            if p < e:  # ... or below, if strictly nearer
                d = frows[p] - r
                if best < 0 or d * d < bd:
                    best = frows[p]
                    bd = d * d
            if best >= 0 and bd <= r2:
                fr[c] = bd
                near_row[c] = best
                act[m] = c
                m += 1
        if m == 0:
            continue
        _lower_envelope(fr, act, m, v, z)
        k = 0
        q0 = max(act[0] - reach, c_lo)
        q1 = min(act[m - 1] + reach + 1, c_hi)
        for q in range(q0, q1):
            while z[k + 1] < q:
                k += 1
            dq = q - v[k]
            val = dq * dq + fr[v[k]]
            if val <= r2 and allowed[r, q] and np.sqrt(val) * 1.0 <= radius:
                lab = labels[near_row[v[k]], v[k]]
                ok = clearance[r, q] >= min_clearance
                if reduce:
                    if target_r[lab] < 0:
                        continue
                    dr = r - target_r[lab]
                    dc = q - target_c[lab]
                    dd = dr * dr + dc * dc
                    keep = False
                    if best_any[lab] < 0 or dd <= best_any[lab]:
                        best_any[lab] = dd
                        keep = True
                    if ok and (best_clear[lab] < 0 or dd <= best_clear[lab]):
                        best_clear[lab] = dd
                        keep = True
                    if not keep:
                        continue
                    out_d[n] = dd
                out_r[n] = r
                out_c[n] = q
                out_label[n] = lab
                out_clear[n] = ok
                n += 1
    if reduce:  # the ties of the final minima, of the clear class where a label has one
        kept = 0
        for i in range(n):
            lab = out_label[i]
            if best_clear[lab] >= 0:
                if not (out_clear[i] and out_d[i] == best_clear[lab]):
                    continue
            elif out_d[i] != best_any[lab]:
                continue
            out_r[kept] = out_r[i]
            out_c[kept] = out_c[i]
            out_label[kept] = lab
            out_clear[kept] = out_clear[i]
            kept += 1
        n = kept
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
    return _candidates(feature, radius_cells, allowed, labels, clearance, min_clearance, None)


def nearest_candidates(
    feature: NDArray[np.bool_],
    radius_cells: float,
    allowed: NDArray[np.bool_],
    labels: NDArray[np.integer],
    clearance: NDArray[np.float64],
    min_clearance: float,
    target_rc: NDArray[np.int64],
    inner: tuple[int, int, int, int] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.integer], NDArray[np.bool_]]:
    """:func:`candidates_within`, reduced per label to those nearest to its target cell.

    For label ``l`` (``target_rc[l]``, ``(row, col)``; a negative row drops the label) the
    candidates kept are, among its clear ones if it has any, else among all, those whose
    squared cell distance to the target is the least (all of a tie), in row-major order.
    A caller choosing per label the candidate nearest to the target's centre in metres,
    clear ones first (first of equals in row-major order), chooses the same one from this
    set as from all of :func:`candidates_within`: a cell distance larger than the least
    exceeds it by more than 1 / (2 * the distance) cells, far beyond the rounding of the
    metric distances. Emitting a few cells per frontier instead of every cell near one
    (~100k on an office map) is what makes this several times faster.

    :param target_rc: (L + 1, 2) int, row 0 unused (labels start at 1).
    :param inner: ``(row_lo, row_hi, col_lo, col_hi)``: only candidates in these rows and
        columns (half-open) are emitted, each with the nearest of *all* the feature cells
        (a window's inside; its margin holds the features the inside weighs). None: all.
    """
    return _candidates(
        feature, radius_cells, allowed, labels, clearance, min_clearance, target_rc, inner
    )


def _candidates(
    feature: NDArray[np.bool_],
    radius_cells: float,
    allowed: NDArray[np.bool_],
    labels: NDArray[np.integer],
    clearance: NDArray[np.float64],
    min_clearance: float,
    target_rc: NDArray[np.int64] | None,
    inner: tuple[int, int, int, int] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.integer], NDArray[np.bool_]]:
    """The kernel's call for :func:`candidates_within` (``target_rc`` None) and
    :func:`nearest_candidates`."""
    t = np.empty((0, 2), dtype=np.int64) if target_rc is None else target_rc
    t = np.ascontiguousarray(t, dtype=np.int64).reshape(-1, 2)
    h, w = np.shape(feature)
    r_lo, r_hi, c_lo, c_hi = (0, h, 0, w) if inner is None else inner
    r, c, lab, clear = _candidates_within(
        np.ascontiguousarray(feature, dtype=np.bool_),
        float(radius_cells),
        np.ascontiguousarray(allowed, dtype=np.bool_),
        np.ascontiguousarray(labels),
        np.ascontiguousarray(clearance, dtype=np.float64),
        float(min_clearance),
        np.ascontiguousarray(t[:, 0]),
        np.ascontiguousarray(t[:, 1]),
        target_rc is not None,
        max(int(r_lo), 0),
        min(int(r_hi), h),
        max(int(c_lo), 0),
        min(int(c_hi), w),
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
