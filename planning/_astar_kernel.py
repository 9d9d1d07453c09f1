"""Compiled grid search kernels (numba, ``cache=True``).

The grid is a *padded* step-cost array (one border of ``inf``), flattened C-order, so that
neighbour indices never leave the array and no bounds checks are needed. The search is
8-connected without corner cutting (a diagonal move needs both orthogonal neighbours
traversable), the edge cost is ``step * (c[u] + c[v]) / 2`` with ``step`` 1 or sqrt(2)
cells (the same convention as scikit-image's ``MCP_Geometric``).

Open lists are bucket queues, not binary heaps: a cell goes into the bucket
``floor(key / width)`` of a circular array of buckets (singly linked lists threaded
through one recycled entry pool), so a push and a pop are O(1) and touch a few cache lines.
Stale entries (a cell pushed again with a smaller cost) are skipped when popped.

- Dijkstra (:func:`dijkstra_until`): buckets as wide as the cheapest edge are exact (Dial
  1969; Dinitz 1978): a cell popped from bucket k cannot be improved by another cell of
  bucket k, since any edge leaves that bucket. Every settled value is the same as a
  binary-heap Dijkstra's, bit for bit (both compute the unique solution of
  ``g[v] = min_u fl(g[u] + c(u, v))`` in increasing order).
- A* (:func:`astar_buckets`): the reduced edge costs of a consistent heuristic can be 0, so
  no bucket width is exact by itself. The search orders by ``f = g + h`` in narrow buckets
  (LIFO inside one: deeper cells first, which on plateaus of equal ``f`` is the usual tie
  breaking), reopens a closed cell whose ``g`` improves (rare: only paths inside one bucket
  can do it), and stops only once the lowest bucket's lower bound reaches the goal's
  ``g``: optimal for an admissible heuristic, like a label-correcting search pruned by the
  incumbent.

Units here are cells; the Python wrapper in `planning.astar` converts to metres.
"""

from __future__ import annotations

import numpy as np
from numba import njit

SQRT2 = 1.4142135623730951
#: A* bucket width (cells of f): narrower = fewer reopened cells, more empty buckets
#: visited; measured on 2000 x 2000 mazes (scripts/planning_bench.py), 0.02-0.1 are alike.
ASTAR_BUCKET_CELLS = 0.05
_MAX_BUCKETS = 1 << 20
_NO_PARENT = np.uint8(255)


@njit(cache=True, nogil=True)
def cost_range(cost):  # type: ignore[no-untyped-def]
    """(smallest, largest) finite step cost of a flat cost array; (inf, 0) if none."""
    # selects, not branches, and the accumulators in the array's float32 (the values are
    # float32 ones: exact either way): a vectorised loop, ~3x faster on a mission's maps
    lo = np.float32(np.inf)
    hi = np.float32(0.0)
    for i in range(cost.shape[0]):
        c = cost[i]
        lo = c if c < lo else lo
        d = c if c != np.inf else np.float32(0.0)
        hi = d if d > hi else hi
    return np.float64(lo), np.float64(hi)


@njit(cache=True, nogil=True)
def bucket_layout(width_cells, max_key_step):  # type: ignore[no-untyped-def]
    """(bucket width, number of buckets) so that one step raises a key by less than the
    circular array spans: ``n * width > max_key_step``; n is a power of two, capped (the
    width grows instead)."""
    w = width_cells
    n = 2
    need = max_key_step / w + 2.0
    while n < need and n < _MAX_BUCKETS:
        n *= 2
    if n < need:
        w = max_key_step / (n - 2)
    return w, n


@njit(cache=True, inline="always")
def _octile(dr, dc):  # type: ignore[no-untyped-def]
    ady = abs(dr)
    adx = abs(dc)
    return adx + ady + (SQRT2 - 2.0) * min(adx, ady)


@njit(cache=True, nogil=True)
def astar_buckets(  # type: ignore[no-untyped-def]
    cost, width, start, goal, heuristic_weight, bucket_width, n_buckets, g, state, parent
):
    """A* from ``start`` to ``goal`` (flat indices into the padded grid).

    :param cost: (Hp * Wp,) float32/64 step-cost multipliers >= 1, ``inf`` = blocked,
        border inf.
    :param width: Wp, the padded row length.
    :param heuristic_weight: 1.0 = optimal A*; > 1 = weighted A* (stops at the first
        expansion of the goal: faster, suboptimal by at most that factor).
    :param bucket_width, n_buckets: from :func:`bucket_layout` for the largest possible
        one-step increase of f, ``sqrt(2) * (max cost + heuristic_weight)``.
    :param g: (n,) float64 work array (no initialisation needed).
    :param state: (n,) uint8 work array, all 0 on entry (0 unseen, 1 open, 2 closed).
    :param parent: (n,) uint8 work array: the move (0..7) that reached each cell.
    :returns: (path flat indices start..goal (int64, empty if unreachable), cost of that
        path in cells (summed along it), number of expansions (reopened cells count again)).
    """
    mask = n_buckets - 1
    inv_w = 1.0 / bucket_width
    head = np.full(n_buckets, -1, dtype=np.int32)
    cap = 1 << 12
    e_node = np.empty(cap, dtype=np.int32)
    e_next = np.empty(cap, dtype=np.int32)
    e_g = np.empty(cap, dtype=np.float64)
    free = -1
    used = 1
    offs = np.array([1, -1, width, -width, width + 1, width - 1, -width + 1, -width - 1])
    drs = np.array([0, 0, 1, -1, 1, 1, -1, -1])
    dcs = np.array([1, -1, 0, 0, 1, -1, 1, -1])
    inf32 = np.float32(np.inf)
    gr = goal // width
    gc = goal - gr * width
    sr = start // width
    sc = start - sr * width
    exact = heuristic_weight == 1.0
    g[start] = 0.0
    state[start] = 1
    parent[start] = _NO_PARENT
    kcur = np.int64(heuristic_weight * _octile(sr - gr, sc - gc) * inv_w)
    e_node[0] = start
    e_next[0] = -1
    e_g[0] = 0.0
    head[kcur & mask] = 0
    count = 1
    expanded = 0
    g_best = np.inf
    while count > 0:
        slot = kcur & mask
        e = head[slot]
        if e < 0:
            kcur += 1
            if kcur * bucket_width >= g_best:
                break  # every open cell's f (a lower bound) is at least the goal's g
            continue
        head[slot] = e_next[e]
        count -= 1
        u = np.int64(e_node[e])
        g_pushed = e_g[e]
        e_next[e] = free
        free = e
        gu = g[u]
        if g_pushed > gu or state[u] == 2:
            continue  # stale: pushed again with a smaller g, or already expanded
        state[u] = 2
        expanded += 1
        if u == goal:
            g_best = gu
            if not exact:
                break
            continue
        cu = cost[u]
        ur = u // width
        uc = u - ur * width
        c_e = cost[u + 1]
        c_w = cost[u - 1]
        c_n = cost[u + width]
        c_s = cost[u - width]
        for k in range(8):
            if k == 0:
                cv = c_e
            elif k == 1:
                cv = c_w
            elif k == 2:
                cv = c_n
            elif k == 3:
                cv = c_s
            else:
                # no corner cutting: both orthogonal neighbours must be traversable
                if k == 4:
                    if c_n == inf32 or c_e == inf32:
                        continue
                elif k == 5:
                    if c_n == inf32 or c_w == inf32:
                        continue
                elif k == 6:
                    if c_s == inf32 or c_e == inf32:
                        continue
                elif c_s == inf32 or c_w == inf32:
                    continue
                cv = cost[u + offs[k]]
            if cv == inf32:
                continue
            v = u + offs[k]
            sv = state[v]
            if k >= 4:
                gv = gu + SQRT2 * 0.5 * (cu + cv)
            else:
                gv = gu + 0.5 * (cu + cv)
            if sv != 0 and gv >= g[v]:
                continue
            g[v] = gv
            state[v] = 1  # a closed cell reached more cheaply is reopened
            parent[v] = k
            fv = gv + heuristic_weight * _octile(ur + drs[k] - gr, uc + dcs[k] - gc)
            if fv >= g_best:
                continue  # cannot lead to a cheaper goal
            kv = np.int64(fv * inv_w)
            if kv < kcur:
                kv = kcur  # rounding only (f never decreases along an edge)
            if free >= 0:
                e = free
                free = e_next[e]
            else:
                if used == cap:
                    cap *= 2
                    a = np.empty(cap, dtype=np.int32)
                    a[:used] = e_node[:used]
                    e_node = a
                    b = np.empty(cap, dtype=np.int32)
                    b[:used] = e_next[:used]
                    e_next = b
                    c = np.empty(cap, dtype=np.float64)
                    c[:used] = e_g[:used]
                    e_g = c
                e = used
                used += 1
            e_node[e] = v
            e_g[e] = gv
            s = kv & mask
            e_next[e] = head[s]
            head[s] = e
            count += 1
    if g_best == np.inf:
        return np.empty(0, dtype=np.int64), np.inf, expanded
    path = trace_parents(parent, offs, goal)
    return path, path_cost(cost, width, path), expanded


@njit(cache=True, nogil=True)
def trace_parents(parent, offs, goal):  # type: ignore[no-untyped-def]
    """Flat indices from the root (the cell without a parent move) to ``goal``."""
    length = 1
    x = goal
    while parent[x] != _NO_PARENT:
        x = x - offs[parent[x]]
        length += 1
    path = np.empty(length, dtype=np.int64)
    x = goal
    for i in range(length - 1, -1, -1):
        path[i] = x
        if parent[x] != _NO_PARENT:
            x = x - offs[parent[x]]
    return path


@njit(cache=True, nogil=True)
def path_cost(cost, width, path):  # type: ignore[no-untyped-def]
    """Cost of a path of 8-adjacent flat indices, summed from its first cell, cells."""
    total = 0.0
    for i in range(1, path.shape[0]):
        a = path[i - 1]
        b = path[i]
        d = abs(b - a)
        step = 1.0 if (d == 1 or d == width) else SQRT2
        total += step * 0.5 * (cost[a] + cost[b])
    return total


@njit(cache=True, nogil=True)
def dijkstra_padded(cost, width, start, max_cost):  # type: ignore[no-untyped-def]
    """Cost-to-come from ``start`` to every cell (padded flat grid), ``inf`` if unreachable.

    Same moves and edge costs as :func:`astar_buckets`; cells beyond ``max_cost`` (cells)
    are not expanded (their value may be tentative). Used for frontier reachability and
    as a whole-map distance field.
    """
    return dijkstra_until(cost, width, start, max_cost, np.empty(0, dtype=np.int64), False)


@njit(cache=True, nogil=True)
def dijkstra_until(cost, width, start, max_cost, targets, until_targets):  # type: ignore[no-untyped-def]
    """:func:`dijkstra_padded`, which with ``until_targets`` stops once every cell of
    ``targets`` is settled: every settled cell (the targets included) has its exact value;
    cells not settled when it stops keep a tentative value (or inf).
    """
    n_cells = cost.shape[0]
    g = np.full(n_cells, np.inf)
    if cost[start] == np.inf:
        g[start] = 0.0  # a blocked start reaches nothing
        return g
    lo, hi = cost_range(cost)
    if not lo > 0.0:
        raise ValueError("Dijkstra needs step costs > 0")
    state = np.zeros(n_cells, dtype=np.uint8)
    remaining = 0
    for t in targets:
        if state[t] == 0:
            state[t] = 3  # 3 = unseen target, 4 = open target
            remaining += 1
    # Buckets as wide as the cheapest edge (one straight step between two cheapest cells)
    # are exact; a hair narrower, so that rounding in floor(g / w) cannot put two values
    # an edge apart into one bucket. A step raises g by at most sqrt(2) * the largest cost.
    w0 = lo * (1.0 - 1e-6)
    w, n_buckets = bucket_layout(w0, SQRT2 * hi)
    if w > w0:
        raise ValueError("cost range too wide for an exact bucket queue")
    settle_bucket_queue(
        cost, width, start, max_cost, until_targets, remaining, w, n_buckets, g, state
    )
    return g


@njit(cache=True, nogil=True)
def settle_bucket_queue(  # type: ignore[no-untyped-def]
    cost, width, start, max_cost, until_targets, remaining, w, n_buckets, g, state
):
    """Dijkstra's loop of :func:`dijkstra_until` (``state`` 0/1/2, targets 3/4)."""
    mask = n_buckets - 1
    inv_w = 1.0 / w
    head = np.full(n_buckets, -1, dtype=np.int32)
    cap = 1 << 12
    e_node = np.empty(cap, dtype=np.int32)
    e_next = np.empty(cap, dtype=np.int32)
    e_g = np.empty(cap, dtype=np.float64)
    free = -1
    used = 1
    offs = np.array([1, -1, width, -width, width + 1, width - 1, -width + 1, -width - 1])
    inf32 = np.float32(np.inf)
    g[start] = 0.0
    state[start] = 4 if state[start] == 3 else 1
    e_node[0] = start
    e_next[0] = -1
    e_g[0] = 0.0
    kcur = np.int64(0)
    head[0] = 0
    count = 1
    while count > 0 and (remaining > 0 or not until_targets):
        slot = kcur & mask
        e = head[slot]
        if e < 0:
            kcur += 1
            if kcur * w > max_cost:
                break  # every open cell is beyond max_cost: none would be expanded
            continue
        head[slot] = e_next[e]
        count -= 1
        u = np.int64(e_node[e])
        g_pushed = e_g[e]
        e_next[e] = free
        free = e
        gu = g[u]
        su = state[u]
        if g_pushed > gu or su == 2:
            continue
        if su == 4:
            remaining -= 1
        state[u] = 2
        if gu > max_cost:
            continue
        cu = cost[u]
        c_e = cost[u + 1]
        c_w = cost[u - 1]
        c_n = cost[u + width]
        c_s = cost[u - width]
        for k in range(8):
            if k == 0:
                cv = c_e
            elif k == 1:
                cv = c_w
            elif k == 2:
                cv = c_n
            elif k == 3:
                cv = c_s
            else:
                # written out as in astar_buckets, on purpose: the same branches as a
                # numba function (inline="always") made both searches 2.8-3.8x slower
                # (scripts/planning_bench.py, hard maze: 115 -> 437 ms)
                if k == 4:
                    if c_n == inf32 or c_e == inf32:
                        continue
                elif k == 5:
                    if c_n == inf32 or c_w == inf32:
                        continue
                elif k == 6:
                    if c_s == inf32 or c_e == inf32:
                        continue
                elif c_s == inf32 or c_w == inf32:
                    continue
                cv = cost[u + offs[k]]
            if cv == inf32:
                continue
            v = u + offs[k]
            sv = state[v]
            if sv == 2:
                continue
            if k >= 4:
                gv = gu + SQRT2 * 0.5 * (cu + cv)
            else:
                gv = gu + 0.5 * (cu + cv)
            if (sv == 1 or sv == 4) and gv >= g[v]:
                continue
            g[v] = gv
            if sv == 0:
                state[v] = 1
            elif sv == 3:
                state[v] = 4
            kv = np.int64(gv * inv_w)
            if free >= 0:
                e = free
                free = e_next[e]
            else:
                if used == cap:
                    cap *= 2
                    a = np.empty(cap, dtype=np.int32)
                    a[:used] = e_node[:used]
                    e_node = a
                    b = np.empty(cap, dtype=np.int32)
                    b[:used] = e_next[:used]
                    e_next = b
                    c = np.empty(cap, dtype=np.float64)
                    c[:used] = e_g[:used]
                    e_g = c
                e = used
                used += 1
            e_node[e] = v
            e_g[e] = gv
            s = kv & mask
            e_next[e] = head[s]
            head[s] = e
            count += 1
