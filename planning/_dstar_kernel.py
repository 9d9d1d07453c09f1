"""Compiled kernels of the incremental home field (D* Lite; numba, ``cache=True``).

Koenig & Likhachev, "D* Lite" (AAAI 2002), the optimized version (their Fig. 4), on the
padded grid of `planning._astar_kernel` (same moves, edge costs and arithmetic, so a cost
computed here is the cost A* computes for the same path). The search runs from the goal
(home): ``g[s]`` is the cost-to-go from ``s`` to the goal, ``rhs[s]`` its one-step
look-ahead ``min_s' c(s, s') + g[s']``; a cell is consistent when the two are equal.
Keys are ``[min(g, rhs) + h(start, s) + km, min(g, rhs)]`` with the octile distance to the
robot's cell as ``h`` (admissible: every step costs at least its length) and ``km`` the
heuristic's drift as the robot moves (the paper's key modifier).

The field starts complete (a bucket-queue Dijkstra from the goal, every reachable cell
consistent, the queue empty), so a replan on an unchanged map only reads the path off the
field. When step costs change, the cells around the changed ones get their ``rhs``
recomputed and the queue repairs only what the robot's path needs (keys below the
robot's).

Units are cells; `planning.replanning.HomeField` converts.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planning._astar_kernel import SQRT2, bucket_layout, cost_range, settle_bucket_queue

_INF = np.inf


@njit(cache=True)
def neighbour_offsets(width):  # type: ignore[no-untyped-def]
    """Flat offsets of the 8 moves (E, W, N, S, NE, NW, SE, SW), as the A* kernel's."""
    return np.array([1, -1, width, -width, width + 1, width - 1, -width + 1, -width - 1])


@njit(cache=True, inline="always")
def _edge(cost, width, u, k, offs):  # type: ignore[no-untyped-def]
    """Cost of move ``k`` from ``u`` (inf if either end is blocked or it cuts a corner)."""
    v = u + offs[k]
    cu = cost[u]
    cv = cost[v]
    if cu == _INF or cv == _INF:
        return _INF
    if k >= 4:
        # the two orthogonal cells a diagonal passes between: row step and column step
        if k == 4:
            a, b = u + width, u + 1
        elif k == 5:
            a, b = u + width, u - 1
        elif k == 6:
            a, b = u - width, u + 1
        else:
            a, b = u - width, u - 1
        if cost[a] == _INF or cost[b] == _INF:
            return _INF
        return SQRT2 * 0.5 * (cu + cv)
    return 0.5 * (cu + cv)


@njit(cache=True)
def full_field(cost, width, goal, g, rhs):  # type: ignore[no-untyped-def]
    """Cost-to-go to ``goal`` from every cell into ``g`` and ``rhs`` (consistent, inf =
    unreachable): the bucket-queue Dijkstra of `planning._astar_kernel`, whose values are
    the fixpoint ``g[v] = min_u fl(g[u] + c(u, v))`` that D* Lite's ``rhs`` also computes."""
    n = cost.shape[0]
    g[:] = _INF
    if cost[goal] == _INF:
        g[goal] = 0.0
        rhs[:] = g
        return n
    lo, hi = cost_range(cost)
    w, n_buckets = bucket_layout(lo * (1.0 - 1e-6), SQRT2 * hi)
    state = np.zeros(n, dtype=np.uint8)
    settle_bucket_queue(cost, width, goal, _INF, False, 0, w, n_buckets, g, state)
    rhs[:] = g
    settled = 0
    for i in range(n):
        if state[i] == 2:
            settled += 1
    return settled


@njit(cache=True)
def changed_cells(old, new, out):  # type: ignore[no-untyped-def]
    """Indices where ``old != new`` into ``out`` (up to its length), copying ``new`` into
    ``old`` there; returns the number of changed cells (may exceed ``len(out)``: then the
    caller starts over instead of repairing, and ``old`` is not fully updated)."""
    m = 0
    cap = out.shape[0]
    for i in range(old.shape[0]):
        if old[i] != new[i]:
            if m < cap:
                out[m] = i
                old[i] = new[i]
            m += 1
    return m


@njit(cache=True, inline="always")
def _octile_to(u, sr, sc, width):  # type: ignore[no-untyped-def]
    r = u // width
    c = u - r * width
    ady = abs(r - sr)
    adx = abs(c - sc)
    return adx + ady + (SQRT2 - 2.0) * min(adx, ady)


@njit(cache=True, inline="always")
def _less(a1, a2, b1, b2):  # type: ignore[no-untyped-def]
    return a1 < b1 or (a1 == b1 and a2 < b2)


@njit(cache=True)
def _sift_up(hn, hk1, hk2, pos, i):  # type: ignore[no-untyped-def]
    node, k1, k2 = hn[i], hk1[i], hk2[i]
    while i > 0:
        p = (i - 1) >> 1
        if _less(k1, k2, hk1[p], hk2[p]):
            hn[i], hk1[i], hk2[i] = hn[p], hk1[p], hk2[p]
            pos[hn[i]] = i
            i = p
        else:
            break
    hn[i], hk1[i], hk2[i] = node, k1, k2
    pos[node] = i


@njit(cache=True)
def _sift_down(hn, hk1, hk2, pos, i, n):  # type: ignore[no-untyped-def]
    node, k1, k2 = hn[i], hk1[i], hk2[i]
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        r = c + 1
        if r < n and _less(hk1[r], hk2[r], hk1[c], hk2[c]):
            c = r
        if _less(hk1[c], hk2[c], k1, k2):
            hn[i], hk1[i], hk2[i] = hn[c], hk1[c], hk2[c]
            pos[hn[i]] = i
            i = c
        else:
            break
    hn[i], hk1[i], hk2[i] = node, k1, k2
    pos[node] = i


@njit(cache=True)
def repair(  # type: ignore[no-untyped-def]
    cost, width, goal, start, km, g, rhs, pos, heap, n_heap, changed, n_changed, mark
):
    """D* Lite after the step costs of the cells ``changed[:n_changed]`` changed (already
    written into ``cost``): recompute ``rhs`` around them, then ComputeShortestPath until
    the robot's cell ``start`` is consistent and no queued key is below its key.

    :param heap: (hn int32, hk1 float64, hk2 float64) open-list arrays, ``n_heap`` used;
        ``pos`` (n,) int32 is each cell's heap slot or -1.
    :param mark: (n,) uint8 scratch, all 0 (left all 0).
    :returns: (heap arrays (possibly grown), n_heap, cells expanded).
    """
    hn, hk1, hk2 = heap
    offs = neighbour_offsets(width)
    sr = start // width
    sc = start - sr * width
    # 1. every cell whose incident edges changed: the changed cells and their 8 neighbours
    #    (a blocked cell also removes the diagonals between its 4-neighbours)
    todo = np.empty(9 * n_changed, dtype=np.int64)
    m = 0
    for i in range(n_changed):
        x = changed[i]
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                u = x + dr * width + dc
                if u < 0 or u >= cost.shape[0] or mark[u]:
                    continue
                mark[u] = 1
                todo[m] = u
                m += 1
    for i in range(m):
        u = todo[i]
        mark[u] = 0
        if u != goal:
            rhs[u] = _min_succ(cost, width, g, u, offs)
        hn, hk1, hk2, n_heap = _update_vertex(
            g, rhs, pos, hn, hk1, hk2, n_heap, u, sr, sc, width, km
        )
    # 2. ComputeShortestPath (Koenig & Likhachev 2002, Fig. 4, lines 10-28), continued
    #    through keys *equal* to the start's (up to rounding): the path is read off the
    #    field by descent, and a cell whose g is stale-low with a key tied to the start's
    #    would otherwise tie with the true successor and be followed.
    expanded = 0
    while n_heap > 0:
        ks1, _ = _key(g, rhs, start, sr, sc, width, km)
        tie = 1e-9 * max(1.0, abs(ks1))
        if not (hk1[0] <= ks1 + tie or rhs[start] > g[start]):
            break
        u = np.int64(hn[0])
        k1_old, k2_old = hk1[0], hk2[0]
        k1_new, k2_new = _key(g, rhs, u, sr, sc, width, km)
        expanded += 1
        if _less(k1_old, k2_old, k1_new, k2_new):
            hk1[0], hk2[0] = k1_new, k2_new
            _sift_down(hn, hk1, hk2, pos, 0, n_heap)
            continue
        if g[u] > rhs[u]:
            g[u] = rhs[u]
            n_heap = _remove(hn, hk1, hk2, pos, n_heap, u)
            gu = g[u]
            for k in range(8):
                c = _edge(cost, width, u, k, offs)
                if c == _INF:
                    continue
                s = u + offs[k]
                if s != goal and c + gu < rhs[s]:
                    rhs[s] = c + gu
                hn, hk1, hk2, n_heap = _update_vertex(
                    g, rhs, pos, hn, hk1, hk2, n_heap, s, sr, sc, width, km
                )
        else:
            g_old = g[u]
            g[u] = _INF
            for k in range(8):
                c = _edge(cost, width, u, k, offs)
                if c == _INF:
                    continue
                s = u + offs[k]
                if s != goal and rhs[s] == c + g_old:
                    rhs[s] = _min_succ(cost, width, g, s, offs)
                hn, hk1, hk2, n_heap = _update_vertex(
                    g, rhs, pos, hn, hk1, hk2, n_heap, s, sr, sc, width, km
                )
            hn, hk1, hk2, n_heap = _update_vertex(
                g, rhs, pos, hn, hk1, hk2, n_heap, u, sr, sc, width, km
            )
    return (hn, hk1, hk2), n_heap, expanded


@njit(cache=True, inline="always")
def _key(g, rhs, u, sr, sc, width, km):  # type: ignore[no-untyped-def]
    m = min(g[u], rhs[u])
    return m + _octile_to(u, sr, sc, width) + km, m


@njit(cache=True)
def _min_succ(cost, width, g, u, offs):  # type: ignore[no-untyped-def]
    best = _INF
    for k in range(8):
        c = _edge(cost, width, u, k, offs)
        if c == _INF:
            continue
        v = c + g[u + offs[k]]
        if v < best:
            best = v
    return best


@njit(cache=True)
def _remove(hn, hk1, hk2, pos, n, u):  # type: ignore[no-untyped-def]
    i = pos[u]
    pos[u] = -1
    n -= 1
    if i == n:
        return n
    hn[i], hk1[i], hk2[i] = hn[n], hk1[n], hk2[n]
    pos[hn[i]] = i
    p = (i - 1) >> 1
    if i > 0 and _less(hk1[i], hk2[i], hk1[p], hk2[p]):
        _sift_up(hn, hk1, hk2, pos, i)
    else:
        _sift_down(hn, hk1, hk2, pos, i, n)
    return n


@njit(cache=True)
def _update_vertex(g, rhs, pos, hn, hk1, hk2, n, u, sr, sc, width, km):  # type: ignore[no-untyped-def]
    i = pos[u]
    if g[u] != rhs[u]:
        k1, k2 = _key(g, rhs, u, sr, sc, width, km)
        if i >= 0:
            up = _less(k1, k2, hk1[i], hk2[i])
            hk1[i], hk2[i] = k1, k2
            if up:
                _sift_up(hn, hk1, hk2, pos, i)
            else:
                _sift_down(hn, hk1, hk2, pos, i, n)
        else:
            if n == hn.shape[0]:
                cap = 2 * n
                a = np.empty(cap, dtype=np.int32)
                a[:n] = hn[:n]
                b = np.empty(cap, dtype=np.float64)
                b[:n] = hk1[:n]
                c = np.empty(cap, dtype=np.float64)
                c[:n] = hk2[:n]
                hn, hk1, hk2 = a, b, c
            hn[n], hk1[n], hk2[n] = u, k1, k2
            pos[u] = n
            n += 1
            _sift_up(hn, hk1, hk2, pos, n - 1)
    elif i >= 0:
        n = _remove(hn, hk1, hk2, pos, n, u)
    return hn, hk1, hk2, n


@njit(cache=True)
def descend(cost, width, g, start, goal):  # type: ignore[no-untyped-def]
    """The path from ``start`` down the field to ``goal``: each step to the neighbour
    minimising ``c(s, s') + g[s']`` (first of the 8 moves on exact ties; the paper's
    robot move, repeated). ``start``'s own ``g`` is not read: D* Lite leaves the start
    cell itself possibly over-consistent (``rhs < g``).

    :returns: (flat indices start..goal, empty if ``start`` cannot reach the goal).
    """
    offs = neighbour_offsets(width)
    cap = 1024
    path = np.empty(cap, dtype=np.int64)
    path[0] = start
    m = 1
    s = start
    limit = cost.shape[0]
    while s != goal:
        best = _INF
        nxt = -1
        for k in range(8):
            c = _edge(cost, width, s, k, offs)
            if c == _INF:
                continue
            v = c + g[s + offs[k]]
            if v < best:
                best = v
                nxt = s + offs[k]
        if nxt < 0 or m >= limit:
            return np.empty(0, dtype=np.int64)  # not a descent (cannot happen on a field)
        if m == cap:
            cap *= 2
            p2 = np.empty(cap, dtype=np.int64)
            p2[:m] = path[:m]
            path = p2
        path[m] = nxt
        m += 1
        s = nxt
    return path[:m].copy()
