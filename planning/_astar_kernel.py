"""Compiled grid search kernels (numba, ``cache=True``).

The grid is a *padded* step-cost array (one border of ``inf``), flattened C-order, so that
neighbour indices never leave the array and no bounds checks are needed. The search is
8-connected without corner cutting (a diagonal move needs both orthogonal neighbours
traversable), the edge cost is ``step * (c[u] + c[v]) / 2`` with ``step`` 1 or sqrt(2)
cells (the same convention as scikit-image's ``MCP_Geometric``), and the open list is an
indexed binary heap with decrease-key stored in flat arrays, so its size is bounded by the
open set rather than by the number of pushes.

Units here are cells; the Python wrapper in `planning.astar` converts to metres.
"""

from __future__ import annotations

import numpy as np
from numba import njit

SQRT2 = 1.4142135623730951

_UNSEEN = np.uint8(0)
_OPEN = np.uint8(1)
_CLOSED = np.uint8(2)


@njit(cache=True, inline="always")
def _less(fa: float, ha: float, fb: float, hb: float) -> bool:
    # Order by f, ties by smaller h (deeper nodes first): far fewer expansions on plateaus.
    return fa < fb or (fa == fb and ha < hb)


@njit(cache=True, inline="always")
def _sift_up(hn, hf, hh, pos, i):  # type: ignore[no-untyped-def]
    node, f, h = hn[i], hf[i], hh[i]
    while i > 0:
        parent = (i - 1) >> 1
        if _less(f, h, hf[parent], hh[parent]):
            hn[i], hf[i], hh[i] = hn[parent], hf[parent], hh[parent]
            pos[hn[i]] = i
            i = parent
        else:
            break
    hn[i], hf[i], hh[i] = node, f, h
    pos[node] = i


@njit(cache=True, inline="always")
def _sift_down(hn, hf, hh, pos, i, n):  # type: ignore[no-untyped-def]
    node, f, h = hn[i], hf[i], hh[i]
    while True:
        child = 2 * i + 1
        if child >= n:
            break
        right = child + 1
        if right < n and _less(hf[right], hh[right], hf[child], hh[child]):
            child = right
        if _less(hf[child], hh[child], f, h):
            hn[i], hf[i], hh[i] = hn[child], hf[child], hh[child]
            pos[hn[i]] = i
            i = child
        else:
            break
    hn[i], hf[i], hh[i] = node, f, h
    pos[node] = i


@njit(cache=True)
def astar_padded(cost, width, start, goal, heuristic_weight):  # type: ignore[no-untyped-def]
    """A* from ``start`` to ``goal`` (flat indices into the padded grid).

    :param cost: (Hp * Wp,) float64 step-cost multipliers, ``inf`` = blocked, border inf.
    :param width: Wp, the padded row length.
    :param heuristic_weight: 1.0 = optimal A*; > 1 = weighted A* (faster, suboptimal).
    :returns: (path flat indices start..goal (int64, empty if unreachable), g of the goal
        in cells, number of expanded cells).
    """
    n_cells = cost.shape[0]
    pos = np.full(n_cells, -1, dtype=np.int32)
    g = np.empty(n_cells, dtype=np.float64)
    parent = np.empty(n_cells, dtype=np.int32)  # int32: half the memory traffic
    return astar_workspace(cost, width, start, goal, heuristic_weight, pos, g, parent)


@njit(cache=True)
def astar_workspace(  # type: ignore[no-untyped-def]
    cost, width, start, goal, heuristic_weight, pos, g, parent
):
    """:func:`astar_padded` with caller-provided work arrays.

    ``pos`` must be all -1 on entry: it is both the cell state (-1 unseen, -2 closed) and,
    for open cells, the index in the heap. Reusing the arrays between searches on the same
    grid size avoids page faults on fresh memory, a large part of a search on big grids.
    """
    n_cells = cost.shape[0]
    if n_cells >= 2**31 - 1:
        raise ValueError("grid too large for int32 indices")
    cap = 1 << 14
    hn = np.empty(cap, dtype=np.int32)
    hf = np.empty(cap, dtype=np.float64)
    hh = np.empty(cap, dtype=np.float64)

    gr = goal // width
    gc = goal - gr * width
    offsets = np.array(
        [1, -1, width, -width, width + 1, width - 1, -width + 1, -width - 1], dtype=np.int64
    )
    drs = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)
    dcs = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)
    inf = np.inf

    g[start] = 0.0
    parent[start] = -1
    sr = start // width
    sc = start - sr * width
    ady, adx = abs(sr - gr), abs(sc - gc)
    h0 = heuristic_weight * (adx + ady + (SQRT2 - 2.0) * min(adx, ady))
    hn[0], hf[0], hh[0] = start, h0, h0
    pos[start] = 0
    n = 1
    expanded = 0
    found = False
    while n > 0:
        u = np.int64(hn[0])
        n -= 1
        if n > 0:
            hn[0], hf[0], hh[0] = hn[n], hf[n], hh[n]
            pos[hn[0]] = 0
            _sift_down(hn, hf, hh, pos, 0, n)
        pos[u] = -2
        expanded += 1
        if u == goal:
            found = True
            break
        gu = g[u]
        cu = cost[u]
        ur = u // width
        uc = u - ur * width
        for k in range(8):
            v = u + offsets[k]
            cv = cost[v]
            if cv == inf:
                continue
            pv = pos[v]
            if pv == -2:
                continue
            if k >= 4:
                # no corner cutting: both orthogonal neighbours must be traversable
                if cost[u + drs[k] * width] == inf or cost[u + dcs[k]] == inf:
                    continue
                step = SQRT2
            else:
                step = 1.0
            gv = gu + step * 0.5 * (cu + cv)
            if pv >= 0:
                if gv >= g[v]:
                    continue
                g[v] = gv
                parent[v] = u
                hf[pv] = gv + hh[pv]
                _sift_up(hn, hf, hh, pos, pv)
            else:
                vr = ur + drs[k]
                vc = uc + dcs[k]
                ady = abs(vr - gr)
                adx = abs(vc - gc)
                hv = heuristic_weight * (adx + ady + (SQRT2 - 2.0) * min(adx, ady))
                g[v] = gv
                parent[v] = u
                if n == cap:
                    cap *= 2
                    hn2 = np.empty(cap, dtype=np.int32)
                    hf2 = np.empty(cap, dtype=np.float64)
                    hh2 = np.empty(cap, dtype=np.float64)
                    hn2[:n] = hn[:n]
                    hf2[:n] = hf[:n]
                    hh2[:n] = hh[:n]
                    hn, hf, hh = hn2, hf2, hh2
                hn[n], hf[n], hh[n] = v, gv + hv, hv
                pos[v] = n
                n += 1
                _sift_up(hn, hf, hh, pos, n - 1)
    if not found:
        return np.empty(0, dtype=np.int64), np.inf, expanded
    length = 1
    w = goal
    while parent[w] != -1:
        w = np.int64(parent[w])
        length += 1
    path = np.empty(length, dtype=np.int64)
    w = goal
    for i in range(length - 1, -1, -1):
        path[i] = w
        w = np.int64(parent[w])
    return path, g[goal], expanded


@njit(cache=True)
def dijkstra_padded(cost, width, start, max_cost):  # type: ignore[no-untyped-def]
    """Cost-to-come from ``start`` to every cell (padded flat grid), ``inf`` if unreachable.

    Same moves and edge costs as :func:`astar_padded`; stops expanding beyond ``max_cost``
    (cells). Used for frontier reachability and as a whole-map distance field.
    """
    return dijkstra_until(cost, width, start, max_cost, np.empty(0, dtype=np.int64), False)


@njit(cache=True)
def dijkstra_until(cost, width, start, max_cost, targets, until_targets):  # type: ignore[no-untyped-def]
    """:func:`dijkstra_padded`, which with ``until_targets`` stops once every cell of
    ``targets`` is settled: the expansion is the same step for step, so every settled cell
    gets the same value; cells not settled when it stops keep a tentative value (or inf).
    """
    n_cells = cost.shape[0]
    state = np.zeros(n_cells, dtype=np.uint8)
    is_target = np.zeros(n_cells, dtype=np.bool_)
    remaining = 0
    for t in targets:
        if not is_target[t]:
            is_target[t] = True
            remaining += 1
    g = np.full(n_cells, np.inf)
    pos = np.empty(n_cells, dtype=np.int32)
    cap = 1 << 14
    hn = np.empty(cap, dtype=np.int32)
    hf = np.empty(cap, dtype=np.float64)
    hh = np.zeros(cap, dtype=np.float64)
    offsets = np.array(
        [1, -1, width, -width, width + 1, width - 1, -width + 1, -width - 1], dtype=np.int64
    )
    drs = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)
    dcs = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)
    g[start] = 0.0
    state[start] = _OPEN
    hn[0], hf[0] = start, 0.0
    pos[start] = 0
    n = 1
    while n > 0 and (remaining > 0 or not until_targets):
        u = hn[0]
        n -= 1
        if n > 0:
            hn[0], hf[0] = hn[n], hf[n]
            pos[hn[0]] = 0
            _sift_down(hn, hf, hh, pos, 0, n)
        state[u] = _CLOSED
        if is_target[u]:
            remaining -= 1
        gu = g[u]
        if gu > max_cost:
            continue
        cu = cost[u]
        for k in range(8):
            v = u + offsets[k]
            cv = cost[v]
            if cv == np.inf or state[v] == _CLOSED:
                continue
            if k >= 4:
                if cost[u + drs[k] * width] == np.inf or cost[u + dcs[k]] == np.inf:
                    continue
                step = SQRT2
            else:
                step = 1.0
            gv = gu + step * 0.5 * (cu + cv)
            if state[v] == _OPEN:
                if gv >= g[v]:
                    continue
                g[v] = gv
                i = pos[v]
                hf[i] = gv
                _sift_up(hn, hf, hh, pos, i)
            else:
                g[v] = gv
                state[v] = _OPEN
                if n == cap:
                    cap *= 2
                    hn2 = np.empty(cap, dtype=np.int32)
                    hf2 = np.empty(cap, dtype=np.float64)
                    hh2 = np.zeros(cap, dtype=np.float64)
                    hn2[:n] = hn[:n]
                    hf2[:n] = hf[:n]
                    hn, hf, hh = hn2, hf2, hh2
                hn[n], hf[n] = v, gv
                pos[v] = n
                n += 1
                _sift_up(hn, hf, hh, pos, n - 1)
    return g
