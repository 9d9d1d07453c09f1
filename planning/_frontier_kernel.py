"""Compiled kernels of the frontier search (numba, ``cache=True``).

Same padded-grid conventions as `planning._astar_kernel` (flat C-order step-cost array with
a one-cell ``inf`` border, 8-connected without corner cutting, edge cost
``step * (c[u] + c[v]) / 2``). Units are cells.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planning._astar_kernel import _CLOSED, _OPEN, SQRT2, _sift_down, _sift_up


@njit(cache=True)
def reachable_padded(cost, width, start):  # type: ignore[no-untyped-def]
    """(n_cells,) bool: cells connected to ``start`` through finite-cost cells.

    4-connectivity is exact for the 8-connected search: a diagonal move needs both
    orthogonal neighbours traversable, so it can always be replaced by two straight moves.
    """
    n_cells = cost.shape[0]
    seen = np.zeros(n_cells, dtype=np.bool_)
    if cost[start] == np.inf:
        return seen
    stack = np.empty(n_cells, dtype=np.int64)
    stack[0] = start
    seen[start] = True
    n = 1
    offsets = np.array([1, -1, width, -width], dtype=np.int64)
    while n > 0:
        n -= 1
        u = stack[n]
        for k in range(4):
            v = u + offsets[k]
            if not seen[v] and cost[v] != np.inf:
                seen[v] = True
                stack[n] = v
                n += 1
    return seen


@njit(cache=True)
def dijkstra_to_targets(cost, width, start, targets):  # type: ignore[no-untyped-def]
    """Cost-to-come from ``start`` (padded flat grid), stopping once every cell in
    ``targets`` is settled (or the open set is empty).

    The expansion is that of `planning._astar_kernel.dijkstra_padded` step for step, so
    every settled cell — the targets included — gets bit-identical values; cells not
    settled when the search stops keep a tentative value (or ``inf``).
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
    while n > 0 and remaining > 0:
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
    _warm = True
