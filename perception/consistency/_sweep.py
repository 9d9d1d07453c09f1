"""Polygon-major bound stage of the pairwise consistency test (:mod:`perception.consistency`).

:func:`perception.consistency._pair_kernel.pair_kernel` visits pairs one at a time: for pair
(i, j) it scans the slice of scan i's points inside j's bounding box, keeps those in the cells
of j's raster the polygon may cover, and locates each in j's polygon. In a full test a scan
is in a few hundred pairs, so each of its points is scanned a few hundred times, most of them
to be rejected by the raster.

Here the occluding points of all scans are bucketed once on one grid (:func:`point_grid`) and
the polygons are visited one at a time (:func:`sweep_bounds`): for polygon j only the grid
cells it may cover are visited (cells the boundary passes through, and non-empty cells whose
centre is inside), and every point there that belongs to one of j's partner scans is located
in j exactly as the pair kernel does. An inside point adds an upper bound of d(p) (the
distance to the edge of its wedge and the two neighbouring edges) to its pair's count and sum.

The ``drop`` largest distances are discarded before the z-test. Keeping them exactly per pair
costs a branchy insertion per point; instead point number c of a pair goes to bucket
``c mod drop``, which keeps its largest bound. The bucket maxima are ``drop`` distinct bounds,
so their sum is at most that of the ``drop`` largest, and (total - bucket sum) / (n - drop)
is still an upper bound of the mean after the drop. A pair whose bound stays clearly under
its z-test cut-off passes whatever its exact statistics (the decision of the pair kernel's
``MODE_TEST``); the others are returned as undecided and go to the pair kernel (exact largest
bounds, then the exact walk, summed in the canonical order). The counts are those of the pair
kernel (same inside rule; the grid is only a pre-filter), so every number that reaches a
result is the same as with the pair kernel alone.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from perception.consistency._geometry import (
    S_CREF,
    S_CX,
    S_CY,
    S_LSCALE,
    S_RMAX2,
    S_SREF,
    S_XMAX,
    S_XMIN,
    S_YMAX,
    S_YMIN,
    V_EX,
    V_EY,
    V_IL2,
    V_PA,
    V_X,
    V_Y,
    _seg_dist2,
    half_plane_angles,
    mark_boundary,
    pseudo_angle,
)
from perception.consistency._pair_kernel import BOUND_EPS_M

#: Side (m) of the cells of :func:`point_grid`, and the most cells it may have (a larger map
#: gets larger cells: memory stays under ~40 MB).
GRID_CELL_M = 0.1
GRID_MAX_CELLS = 1 << 22


def grid_cell(P: np.ndarray) -> float:
    """Cell side (m) of :func:`point_grid` for the points P (np, 2) m."""
    if P.shape[0] == 0:
        return GRID_CELL_M
    area = float(np.ptp(P[:, 0]) + 1.0) * float(np.ptp(P[:, 1]) + 1.0)
    return max(GRID_CELL_M, math.sqrt(area / GRID_MAX_CELLS))


@njit(cache=True, nogil=True, error_model="numpy")
def point_grid(P, poff, cell):  # type: ignore[no-untyped-def]
    """Occluding points of all scans bucketed on one grid of ``cell`` m (counting sort).

    :param P: (np, 2) points in the map frame, scan s's at rows ``poff[s]:poff[s+1]``.
    :returns: ``(org (2,) m, dim (2,) [nx, ny], cstart (nx * ny + 1,), G (np, 2), GS (np,))``:
        cell (ix, iy) holds rows ``cstart[iy * nx + ix]:cstart[iy * nx + ix + 1]`` of ``G``
        (points, in scan order) and ``GS`` (their scans).
    """
    n = P.shape[0]
    org = np.zeros(2)
    dim = np.ones(2, dtype=np.int64)
    if n > 0:
        org[0] = P[:, 0].min() - cell
        org[1] = P[:, 1].min() - cell
        dim[0] = int((P[:, 0].max() - org[0]) / cell) + 2
        dim[1] = int((P[:, 1].max() - org[1]) / cell) + 2
    nx = dim[0]
    cstart = np.zeros(nx * dim[1] + 1, dtype=np.int64)
    ci = np.empty(n, dtype=np.int64)
    for q in range(n):
        c = int((P[q, 1] - org[1]) / cell) * nx + int((P[q, 0] - org[0]) / cell)
        ci[q] = c
        cstart[c + 1] += 1
    for c in range(cstart.shape[0] - 1):
        cstart[c + 1] += cstart[c]
    fill = cstart[:-1].copy()
    G = np.empty((n, 2))
    GS = np.empty(n, dtype=np.int64)
    for s in range(poff.shape[0] - 1):
        for q in range(poff[s], poff[s + 1]):
            r = fill[ci[q]]
            fill[ci[q]] += 1
            G[r, 0] = P[q, 0]
            G[r, 1] = P[q, 1]
            GS[r] = s
    return org, dim, cstart, G, GS


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def sweep_bounds(  # type: ignore[no-untyped-def]
    pi, pj, V, S, voff, loff, lut, org, dim, cstart, G, GS, cell, pa, pb, zth, min_count, drop
):
    """Occluding counts of the pairs and whether their bounds decide the z-test.

    :param pi, pj: (P,) scan indices of the candidate pairs (no pair twice, no i == j).
    :param V, S, voff, loff, lut: the placed polygons (:mod:`._geometry`).
    :param org, dim, cstart, G, GS: :func:`point_grid` of the same scans' points.
    :param pa, pb: (P,) each pair's mu (m) and sigma^2 (m^2); ``zth`` = Phi^-1(1 - alpha).
    :param min_count: a pair is tested with at least this many occluding points.
    :param drop: the ``drop`` largest distances are discarded as outliers.
    :returns: ``count`` (P,) occluding points of each pair (both ways) and ``undecided``
        (P,) 1 where a tested pair's upper-bound mean does not clear the cut-off.
    """
    npairs = pi.shape[0]
    ns = S.shape[0]
    deg = np.zeros(ns + 1, dtype=np.int64)
    for p in range(npairs):
        deg[pi[p] + 1] += 1
        deg[pj[p] + 1] += 1
    for s in range(ns):
        deg[s + 1] += deg[s]
    fill = deg[:-1].copy()
    adj_s = np.empty(2 * npairs, dtype=np.int64)
    adj_p = np.empty(2 * npairs, dtype=np.int64)
    for p in range(npairs):
        for a, b in ((pi[p], pj[p]), (pj[p], pi[p])):
            adj_s[fill[a]] = b
            adj_p[fill[a]] = p
            fill[a] += 1
    slot = np.full(ns, -1, dtype=np.int64)
    count = np.zeros(npairs, dtype=np.int64)
    total = np.zeros(npairs)
    nd = max(drop, 1)
    top = np.zeros((npairs, nd))  # the largest bound of each bucket
    bucket = np.zeros(npairs, dtype=np.int64)  # count mod drop (no division per point)
    gx0 = org[0]
    gy0 = org[1]
    gnx = dim[0]
    gny = dim[1]
    ih = 1.0 / cell
    x0 = np.empty(ns, dtype=np.int64)  # each polygon's range of grid cells (clipped)
    x1 = np.empty(ns, dtype=np.int64)
    y0 = np.empty(ns, dtype=np.int64)
    y1 = np.empty(ns, dtype=np.int64)
    maxc = 1
    for j in range(ns):
        x0[j] = max(int((S[j, S_XMIN] - gx0) * ih) - 1, 0)
        x1[j] = min(int((S[j, S_XMAX] - gx0) * ih) + 1, gnx - 1)
        y0[j] = max(int((S[j, S_YMIN] - gy0) * ih) - 1, 0)
        y1[j] = min(int((S[j, S_YMAX] - gy0) * ih) + 1, gny - 1)
        if x0[j] <= x1[j] and y0[j] <= y1[j]:
            maxc = max(maxc, (x1[j] - x0[j] + 1) * (y1[j] - y0[j] + 1))
    mark = np.zeros(maxc, dtype=np.uint8)
    qx = np.empty(1024)  # candidates of one polygon: position, pair, pseudo-angle
    qy = np.empty(1024)
    qp = np.empty(1024, dtype=np.int64)
    qa = np.empty(1024)
    qk = np.empty(1024, dtype=np.int64)
    for j in range(ns):
        if deg[j] == deg[j + 1]:
            continue
        xmin = S[j, S_XMIN]
        ymin = S[j, S_YMIN]
        xmax = S[j, S_XMAX]
        ymax = S[j, S_YMAX]
        ix0 = x0[j]
        ix1 = x1[j]
        iy0 = y0[j]
        iy1 = y1[j]
        if ix0 > ix1 or iy0 > iy1:
            continue
        for u in range(deg[j], deg[j + 1]):
            slot[adj_s[u]] = adj_p[u]
        mw = ix1 - ix0 + 1
        mh = iy1 - iy0 + 1
        mark[: mw * mh] = 0
        cxj = S[j, S_CX]
        cyj = S[j, S_CY]
        cr = S[j, S_CREF]
        sr = S[j, S_SREF]
        sc = S[j, S_LSCALE]
        rmax2 = S[j, S_RMAX2]
        s = voff[j]
        last = voff[j + 1] - 1
        pa0 = V[s, V_PA]
        pa1 = V[last, V_PA]
        l0 = loff[j]
        # cells the boundary passes through (as `build_rasters`, on the common grid)
        mark_boundary(V, s, last, cxj, cyj, gx0, gy0, cell, ix0, ix1, iy0, iy1, mark, 0, mw)
        # pass 1: the points of partner scans in the cells the polygon may cover, inside
        # its bounding box (branch-free appends)
        need = 0
        for iy in range(iy0, iy1 + 1):
            need += cstart[iy * gnx + ix1 + 1] - cstart[iy * gnx + ix0]
        if need > qx.shape[0]:
            qx = np.empty(2 * need)
            qy = np.empty(2 * need)
            qp = np.empty(2 * need, dtype=np.int64)
            qa = np.empty(2 * need)
            qk = np.empty(2 * need, dtype=np.int64)
        nc = 0
        for iy in range(iy0, iy1 + 1):
            row = iy * gnx
            for ix in range(ix0, ix1 + 1):
                c0 = cstart[row + ix]
                c1 = cstart[row + ix + 1]
                if c0 == c1:
                    continue
                if mark[(iy - iy0) * mw + ix - ix0] == 0:
                    # no boundary in the cell: all inside or all outside, as its centre
                    x = gx0 + (ix + 0.5) * cell
                    y = gy0 + (iy + 0.5) * cell
                    dx = x - cxj
                    dy = y - cyj
                    a = pseudo_angle(cr * dx + sr * dy, cr * dy - sr * dx)
                    if a <= pa0 or a >= pa1:
                        continue
                    k = s + lut[l0 + int((a - pa0) * sc)]
                    while V[k + 1, V_PA] <= a:
                        k += 1
                    if V[k, V_EX] * (y - V[k, V_Y]) - V[k, V_EY] * (x - V[k, V_X]) <= 0.0:
                        continue
                for r in range(c0, c1):
                    p = slot[GS[r]]
                    x = G[r, 0]
                    y = G[r, 1]
                    qx[nc] = x
                    qy[nc] = y
                    qp[nc] = p
                    nc += (p >= 0) & (x > xmin) & (x < xmax) & (y > ymin) & (y < ymax)
        # pass 2a: pseudo-angles (branch-free for scans of at most pi, the common case)
        if pa0 < pa1 <= 2.0:
            half_plane_angles(qx, qy, nc, cxj, cyj, cr, sr, pa0, pa1, rmax2, qa)
        else:
            for u in range(nc):
                dx = qx[u] - cxj
                dy = qy[u] - cyj
                a = pseudo_angle(cr * dx + sr * dy, cr * dy - sr * dx)
                ok = (a > pa0) & (a < pa1) & (dx * dx + dy * dy < rmax2)
                qa[u] = a if ok else -1.0
        # pass 2b: wedge and edge test, branch-free (the outcome is a coin toss for points
        # on a wall both scans saw): the inside candidates are compacted in place
        m = 0
        for u in range(nc):
            a = qa[u]
            ok = a >= 0.0
            a = a if ok else pa0
            k = s + lut[l0 + int((a - pa0) * sc)]
            k += V[k + 1, V_PA] <= a  # one step after the table is common: no branch
            while V[k + 1, V_PA] <= a:
                k += 1
            x = qx[u]
            y = qy[u]
            ok &= V[k, V_EX] * (y - V[k, V_Y]) - V[k, V_EY] * (x - V[k, V_X]) > 0.0
            qx[m] = x
            qy[m] = y
            qp[m] = qp[u]
            qk[m] = k
            m += ok
        # pass 3: an upper bound of d(p) into the pair's sums
        for u in range(m):
            x = qx[u]
            y = qy[u]
            k = qk[u]
            p = qp[u]
            # the edge of p's wedge and its two neighbours: a much tighter bound than the one
            # edge for points near a corner or a grazing wall, for two more segment distances
            b2 = _seg_dist2(x - V[k, V_X], y - V[k, V_Y], V[k, V_EX], V[k, V_EY], V[k, V_IL2])
            for t in range(max(k - 1, s), min(k + 2, last)):
                b2 = min(
                    b2,
                    _seg_dist2(x - V[t, V_X], y - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]),
                )
            d = math.sqrt(b2)
            if drop > 0:  # bucket (count mod drop) keeps its largest: see the docstring
                c = bucket[p]
                top[p, c] = max(top[p, c], d)
                bucket[p] = c + 1 if c + 1 < drop else 0
            count[p] += 1
            total[p] += d
        for u in range(deg[j], deg[j + 1]):
            slot[adj_s[u]] = -1
    undecided = np.zeros(npairs, dtype=np.uint8)
    for p in range(npairs):
        n = count[p]
        if n < min_count or n == 0:
            continue
        nt = min(n, drop)
        kept = n - nt
        if kept <= 0:  # no statistic: the pair cannot fail
            continue
        dropped = 0.0
        for v in range(nt):
            dropped += top[p, v]
        m = (total[p] - dropped) / kept
        if not (m < pa[p] + zth * math.sqrt(pb[p] / kept) - BOUND_EPS_M):
            undecided[p] = 1
    return count, undecided
