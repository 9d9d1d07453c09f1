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


@njit(cache=True, nogil=True)
def dijkstra_to_targets(cost, width, start, targets):  # type: ignore[no-untyped-def]
    """Cost-to-come from ``start`` (padded flat grid), stopping once every cell in
    ``targets`` is settled (or the open set is empty): `planning._astar_kernel`'s
    Dijkstra, so every settled cell — the targets included — gets bit-identical values;
    cells not settled when the search stops keep a tentative value (or ``inf``).
    """
    return dijkstra_until(cost, width, start, np.inf, targets, True)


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
