"""Compiled kernels of the frontier search (numba, ``cache=True``).

Same padded-grid conventions as `planning._astar_kernel` (flat C-order step-cost array with
a one-cell ``inf`` border, 8-connected without corner cutting, edge cost
``step * (c[u] + c[v]) / 2``). Units are cells.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planning._astar_kernel import dijkstra_until


@njit(cache=True, nogil=True)
def _claim_span(cost, seen, i):  # type: ignore[no-untyped-def]
    """The run ``a..b`` of finite-cost cells not yet ``seen`` through cell ``i`` (flat
    padded indices, one row: the ``inf`` border ends it), marked seen; ``(a, b)``."""
    a = i
    while cost[a - 1] != np.inf and not seen[a - 1]:
        a -= 1
    b = i
    while cost[b + 1] != np.inf and not seen[b + 1]:
        b += 1
    for k in range(a, b + 1):
        seen[k] = True
    return a, b


@njit(cache=True, nogil=True)
def reachable_padded(cost, width, start):  # type: ignore[no-untyped-def]
    """(n_cells,) bool: cells connected to ``start`` through finite-cost cells.

    4-connectivity is exact for the 8-connected search: a diagonal move needs both
    orthogonal neighbours traversable, so it can always be replaced by two straight moves.
    Filled a row span at a time (each span of the component once, the rows above and below
    it scanned for the spans they touch): the component is the same set as a cell-by-cell
    flood's, in sequential sweeps instead of a push and pop per cell. The ``inf`` border
    ends every span and keeps the scans inside the grid.
    """
    n_cells = cost.shape[0]
    seen = np.zeros(n_cells, dtype=np.bool_)
    if cost[start] == np.inf:
        return seen
    # the spans to scan around (a span is followed by a cell it cannot hold: at most
    # n_cells / 2 of them, each pushed once)
    lo = np.empty(n_cells // 2 + 1, dtype=np.int64)
    hi = np.empty(n_cells // 2 + 1, dtype=np.int64)
    a, b = _claim_span(cost, seen, start)
    lo[0] = a
    hi[0] = b
    top = 1
    while top > 0:
        top -= 1
        first = lo[top]
        last = hi[top]
        for nb in (-width, width):
            i = first + nb
            end = last + nb
            while i <= end:
                if cost[i] != np.inf and not seen[i]:
                    a, b = _claim_span(cost, seen, i)
                    lo[top] = a
                    hi[top] = b
                    top += 1
                    i = b + 2  # b + 1 cannot be filled
                else:
                    i += 1
    return seen


@njit(cache=True, nogil=True)
def dijkstra_to_targets(cost, width, start, targets):  # type: ignore[no-untyped-def]
    """Cost-to-come from ``start`` (padded flat grid), stopping once every cell in
    ``targets`` is settled (or the open set is empty): `planning._astar_kernel`'s
    Dijkstra, so every settled cell — the targets included — gets bit-identical values;
    cells not settled when the search stops keep a tentative value (or ``inf``).
    """
    return dijkstra_until(cost, width, start, np.inf, targets, True)


@njit(cache=True, nogil=True)
def open_unknown_padded(data, occupied):  # type: ignore[no-untyped-def]
    """(H + 2, W + 2) bool: unknown cells (``data < 0``) with no cell ``>= occupied`` in
    their 3 x 3 neighbourhood, inside a border of ``True`` (off the map is unknown): one
    pass over the grid and one over its (few) obstacle cells, instead of the masks, shifts
    and pad of the numpy expression (the same cells)."""
    h, w = data.shape
    out = np.ones((h + 2, w + 2), dtype=np.bool_)
    for r in range(h):  # (a loop: numba's slice assignment of a comparison cost a temporary)
        row = data[r]
        dst = out[r + 1]
        for c in range(w):
            dst[c + 1] = row[c] < 0
    for r in range(h):
        row = data[r]
        for c in range(w):
            if row[c] >= occupied:
                for rr in range(max(r - 1, 0), min(r + 2, h)):
                    for cc in range(max(c - 1, 0), min(c + 2, w)):
                        out[rr + 1, cc + 1] = False
    return out


@njit(cache=True, nogil=True)
def large_open_components(unk, min_cells):  # type: ignore[no-untyped-def]
    """(H, W) bool: the cells of the 4-connected components of ``unk`` with at least
    ``min_cells`` cells, and all of the one at ``[0, 0]`` (the padded outside of the map,
    which must be set): the components of ``scipy.ndimage.label(unk)`` kept by their
    ``np.bincount`` size, without the labels. The outside is flooded first and most unknown
    cells are in it (kept whatever its size: marked as it is flooded), the enclosed pockets
    one flood each, sized and kept or dropped. The floods run on a copy inside a ring of
    ``False`` cells: neighbours are index offsets, without a cell's row and column (two
    integer divisions a cell) for the edge tests; a component is the same set either way."""
    h, w = unk.shape
    wp = w + 2
    flat = np.zeros((h + 2) * wp, dtype=np.bool_)  # unk inside a ring of False
    for r in range(h):
        row = unk[r]
        base = (r + 1) * wp + 1
        for c in range(w):
            flat[base + c] = row[c]
    seen = np.zeros((h + 2) * wp, dtype=np.bool_)
    keep = np.zeros((h + 2) * wp, dtype=np.bool_)
    stack = np.empty(h * w, dtype=np.int64)
    members = np.empty(h * w, dtype=np.int64)
    for r0 in range(h):
        for c0 in range(w):
            start = (r0 + 1) * wp + c0 + 1
            if not flat[start] or seen[start]:
                continue
            seen[start] = True
            top = 0
            stack[0] = start
            m = 0
            kept = (r0 == 0 and c0 == 0) or min_cells <= 1  # kept whatever its size
            while top >= 0:
                i = stack[top]
                top -= 1
                if kept:
                    keep[i] = True
                else:
                    members[m] = i
                m += 1
                for v in (i - wp, i + wp, i - 1, i + 1):
                    if flat[v] and not seen[v]:
                        seen[v] = True
                        top += 1
                        stack[top] = v
            if not kept and m >= min_cells:
                for j in range(m):
                    keep[members[j]] = True
    out = np.empty((h, w), dtype=np.bool_)
    for r in range(h):
        base = (r + 1) * wp + 1
        for c in range(w):
            out[r, c] = keep[base + c]
    return out


@njit(cache=True, nogil=True)
def free_next_to(data, occupied, unk):  # type: ignore[no-untyped-def]
    """(H, W) bool: known-free cells (``0 <= data < occupied``) with a 4-neighbour set in
    the padded ``unk`` (H + 2, W + 2)."""
    h, w = data.shape
    out = np.zeros((h, w), dtype=np.bool_)
    for r in range(h):
        up, mid, down = unk[r], unk[r + 1], unk[r + 2]
        row = data[r]
        for c in range(w):
            v = row[c]
            if v >= 0 and v < occupied:
                out[r, c] = up[c + 1] or down[c + 1] or mid[c] or mid[c + 2]
    return out


@njit(cache=True, nogil=True)
def label_cells(mask):  # type: ignore[no-untyped-def]
    """8-connected components of the (H, W) bool ``mask`` as ``scipy.ndimage.label`` with
    a 3 x 3 structure numbers them (1..n in the raster order of each one's first cell):
    ``(labels (H, W) int32, n, cells (K, 2) int64 row-major, cell_label (K,) int32)`` —
    the label image, and the mask's cells (``np.argwhere(mask)``) with their labels
    (``labels[mask]``), from flood fills instead of a labelling pass and two array scans
    (frontier masks are sparse: the fills touch only their cells)."""
    h, w = mask.shape
    labels = np.zeros((h, w), dtype=np.int32)
    k = 0
    for r in range(h):
        for c in range(w):
            if mask[r, c]:
                k += 1
    cells = np.empty((k, 2), dtype=np.int64)
    cell_label = np.empty(k, dtype=np.int32)
    stack = np.empty(k, dtype=np.int64)
    n = 0
    i = 0
    for r in range(h):
        for c in range(w):
            if not mask[r, c]:
                continue
            if labels[r, c] == 0:  # a new component's first cell in raster order
                n += 1
                labels[r, c] = n
                top = 0
                stack[top] = r * w + c
                top += 1
                while top > 0:
                    top -= 1
                    q = stack[top]
                    qr, qc = q // w, q % w
                    for nr in range(max(qr - 1, 0), min(qr + 2, h)):
                        for nc in range(max(qc - 1, 0), min(qc + 2, w)):
                            if mask[nr, nc] and labels[nr, nc] == 0:
                                labels[nr, nc] = n
                                stack[top] = nr * w + nc
                                top += 1
            cells[i, 0] = r
            cells[i, 1] = c
            cell_label[i] = labels[r, c]
            i += 1
    return labels, n, cells, cell_label


_warm = False


def warmup() -> None:
    """Load/compile the kernels on a tiny grid (so timed calls exclude JIT)."""
    global _warm
    if _warm:
        return
    c = np.ones((5, 5), dtype=np.float32)
    c[0, :] = c[-1, :] = c[:, 0] = c[:, -1] = np.inf
    reachable_padded(c.ravel(), 5, 6)
    dijkstra_to_targets(c.ravel(), 5, 6, np.array([18], dtype=np.int64))
    g = np.zeros((3, 3), dtype=np.int8)
    free_next_to(g, 50, large_open_components(open_unknown_padded(g, 50), 2.0))
    label_cells(np.zeros((3, 3), dtype=np.bool_))
    _warm = True
