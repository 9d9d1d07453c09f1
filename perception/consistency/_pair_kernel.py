"""Compiled pair kernel of the consistency test: the inconsistency distances of candidate pairs
(layout of the arrays: :mod:`._geometry`).

Most pairs do not need the exact distances: the distance to the edge of a point's own wedge
is an upper bound of d(p), and a pair whose mean of these bounds stays clearly under its
z-test cut-off passes whatever the exact mean (``MODE_TEST``); in the noise estimate a pair
whose bounds keep it under the half-normal prior cannot change any scan's (mu, sigma^2)
(``MODE_NOISE``). Only the other pairs get the walk, and their sums are accumulated in the
same order as always (x-sorted points, side A-in-B first), so every statistic that reaches a
result is bit-identical to the exact computation.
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
    _first_above,
    _seg_dist2,
    boundary_walk,
    half_plane_angles,
    pseudo_angle,
)
from perception.consistency.pairs import MODE_EXACT, MODE_NOISE, MODE_TEST

#: Margin (m) on the bound decisions of :func:`pair_kernel` (modes 1 and 2).
BOUND_EPS_M = 1e-6

#: MODE_NOISE walks the points whose first-edge bound exceeds this (m) before deciding.
NOISE_WALK_M = 0.1


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _keep_largest(top, ntop, drop, d):  # type: ignore[no-untyped-def]
    """Keep the ``drop`` largest distances seen in ``top[:ntop]``, ascending; adds ``d``
    and returns the new ``ntop`` (insertion: a point costs a step or two)."""
    if ntop < drop:
        v = ntop
        ntop += 1
        while v > 0 and top[v - 1] > d:
            top[v] = top[v - 1]
            v -= 1
        top[v] = d
    elif d > top[0]:
        v = 0
        while v + 1 < drop and top[v + 1] < d:
            top[v] = top[v + 1]
            v += 1
        top[v] = d
    return ntop


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def pair_kernel(  # type: ignore[no-untyped-def]
    pi,
    pj,
    P,
    poff,
    V,
    S,
    voff,
    loff,
    lut,
    R,
    roff,
    rdim,
    rcell,
    BB,
    min_count,
    drop,
    mode,
    pa,
    pb,
    prm,
):
    """Inconsistency distances pooled both ways for each candidate pair (Mazuran et al. 2014).

    :param pi, pj: (P,) scan indices of the candidate pairs.
    :param P: (np, 2) occluding endpoints, scan i's at ``poff[i]:poff[i+1]``.
    :param BB: :func:`block_boxes` of ``V``.
    :param min_count: a pair is tested only with at least this many occluding points.
    :param drop: the ``drop`` largest distances are discarded as outliers for ``mean_drop``.
    :param mode: ``MODE_EXACT``: every tested pair gets its exact statistics.
        ``MODE_TEST``: a pair whose mean (after the drop) provably stays below the z-test's
        cut-off ``pa[p] + prm[0] * sqrt(pb[p] / n_drop)`` (pa, pb: the pair's mu and sigma^2,
        prm[0] = Phi^-1(1 - alpha)) is decided from upper bounds alone (``exact`` 0).
        ``MODE_NOISE``: a pair whose sample variance provably stays below ``prm[1]`` and whose
        mean minus ``prm[0] * sqrt(prm[1] / count)`` below ``prm[2]`` (the half-normal
        prior's sigma^2 and mu, prm[0] = z_{1-noise_alpha} >= 0) cannot raise any scan's
        noise parameters above the prior (``exact`` 0); the variance bound subtracts
        ``n * mlo^2``, mlo the mean of the exact d(p) known so far (the mean is at least
        that). The upper bound of d(p) is the
        distance to the edge of p's wedge (the walk's first edge); undecided pairs get the
        full walk, so their statistics are exactly those of ``MODE_EXACT``.
    :returns: ``count`` (P,) occluding points (before the drop), ``mean_drop`` (P,) mean of
        the remaining distances, ``n_drop`` (P,) how many remain, ``mean_all`` and
        ``var_all`` (P,) mean and sample variance (n - 1) of all distances (for the noise
        estimate, no drop), ``exact`` (P,) 1 where the means and variance are exact (0: the
        pair was decided from bounds, the values are bounds). Entries of untested pairs
        (count < min_count) are 0.
    """
    npairs = pi.shape[0]
    count = np.zeros(npairs, dtype=np.int64)
    mean_drop = np.zeros(npairs)
    n_drop = np.zeros(npairs, dtype=np.int64)
    mean_all = np.zeros(npairs)
    var_all = np.zeros(npairs)
    exact = np.zeros(npairs, dtype=np.uint8)
    maxp = 0
    for s in range(poff.shape[0] - 1):
        maxp = max(maxp, poff[s + 1] - poff[s])
    cap = 2 * maxp + 1
    bq = np.empty(cap, dtype=np.int64)  # occluding point
    bk = np.empty(cap, dtype=np.int64)  # its wedge (global vertex index)
    bs = np.empty(cap, dtype=np.int64)  # the polygon's scan
    bu = np.empty(cap)  # squared distance to the edge of the point's wedge, then exact
    bw = np.empty(cap, dtype=np.uint8)  # bu holds the exact squared d(p)
    cand = np.empty(maxp + 1, dtype=np.int64)  # candidates of one side
    cxs = np.empty(maxp + 1)
    xlo = np.empty(2, dtype=np.int64)  # x-range slice of each side
    xhi = np.empty(2, dtype=np.int64)
    cys = np.empty(maxp + 1)
    cas = np.empty(maxp + 1)
    top = np.empty(max(drop, 1))
    for p in range(npairs):
        # tight pre-filter: points of i in j's x-range (and vice versa) bound the occluding
        # count from above; two bisections per side on the x-sorted points
        bound = 0
        for side in range(2):
            i = pi[p] if side == 0 else pj[p]
            j = pj[p] if side == 0 else pi[p]
            xlo[side] = _first_above(P, poff[i], poff[i + 1], S[j, S_XMIN])
            xhi[side] = _first_above(P, xlo[side], poff[i + 1], S[j, S_XMAX])
            bound += xhi[side] - xlo[side]
        if bound < min_count or bound == 0:
            count[p] = bound
            continue
        n = 0
        for side in range(2):
            i = pi[p] if side == 0 else pj[p]  # points of i ...
            j = pj[p] if side == 0 else pi[p]  # ... inside the polygon of j
            xmin = S[j, S_XMIN]
            ymin = S[j, S_YMIN]
            xmax = S[j, S_XMAX]
            ymax = S[j, S_YMAX]
            cxj = S[j, S_CX]
            cyj = S[j, S_CY]
            cr = S[j, S_CREF]
            sr = S[j, S_SREF]
            sc = S[j, S_LSCALE]
            s = voff[j]
            pa0 = V[s, V_PA]
            pa1 = V[voff[j + 1] - 1, V_PA]
            l0 = loff[j]
            rmax2 = S[j, S_RMAX2]
            rb = roff[j]
            rnx = rdim[j, 0]
            rny = rdim[j, 1]
            rih = 1.0 / rcell[j]
            # scan i's points are sorted by x: only the slice inside j's x-range is visited
            lo = xlo[side]
            end = xhi[side]
            # pass 1 (branch-free): points in j's bounding box and in a marked raster cell
            nc = 0
            for q in range(lo, end):
                x = P[q, 0]
                y = P[q, 1]
                ix = min(max(int((x - xmin) * rih), 0), rnx - 1)
                iy = min(max(int((y - ymin) * rih), 0), rny - 1)
                cand[nc] = q
                cxs[nc] = x
                cys[nc] = y
                nc += (x < xmax) & (y > ymin) & (y < ymax) & (R[rb + iy * rnx + ix] != 0)
            # pass 2: polar lookup (same as `locate`)
            if pa0 < pa1 <= 2.0:
                half_plane_angles(cxs, cys, nc, cxj, cyj, cr, sr, pa0, pa1, rmax2, cas)  # 2a
                for u in range(nc):  # 2b: wedge and edge test (branch-free: coin tosses)
                    a = cas[u]
                    ok = a >= 0.0
                    a = a if ok else pa0
                    x = cxs[u]
                    y = cys[u]
                    k = s + lut[l0 + int((a - pa0) * sc)]
                    k += V[k + 1, V_PA] <= a  # one step after the table is common
                    while V[k + 1, V_PA] <= a:
                        k += 1
                    bq[n] = cand[u]
                    bk[n] = k
                    bs[n] = j
                    n += ok & (V[k, V_EX] * (y - V[k, V_Y]) - V[k, V_EY] * (x - V[k, V_X]) > 0.0)
                continue
            for u in range(nc):
                q = cand[u]
                x = P[q, 0]
                y = P[q, 1]
                dx = x - cxj
                dy = y - cyj
                if dx * dx + dy * dy >= rmax2:  # beyond the farthest vertex: outside
                    continue
                a = pseudo_angle(cr * dx + sr * dy, cr * dy - sr * dx)
                if a <= pa0 or a >= pa1:
                    continue
                k = s + lut[l0 + int((a - pa0) * sc)]
                while V[k + 1, V_PA] <= a:
                    k += 1
                bq[n] = q
                bk[n] = k
                bs[n] = j
                n += V[k, V_EX] * (y - V[k, V_Y]) - V[k, V_EY] * (x - V[k, V_X]) > 0.0
        count[p] = n
        if n < min_count or n == 0:
            continue
        for u in range(n):  # the walk's first edge: an upper bound of d(p)
            q = bq[u]
            t = bk[u]
            bu[u] = _seg_dist2(
                P[q, 0] - V[t, V_X], P[q, 1] - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
            )
            bw[u] = 0
        # phase 0 (MODE_NOISE only): exact d(p) for the points whose bound is loose, so the
        # variance bound stays tight; phase 1: the decision from the bounds, then (when
        # undecided) exact d(p) for the remaining points
        decided = False
        for phase in range(2):
            if phase == 0 and mode != MODE_NOISE:
                continue
            thr2 = NOISE_WALK_M * NOISE_WALK_M if phase == 0 else -1.0
            if phase == 1 and mode != MODE_EXACT:
                total = 0.0
                total2 = 0.0
                walked = 0.0  # sum of the exact d(p) so far: a lower bound of n * mean
                ntop = 0
                for u in range(n):
                    d = math.sqrt(bu[u])
                    total += d
                    total2 += d * d
                    walked += d if bw[u] != 0 else 0.0
                    if drop > 0 and mode == MODE_TEST:
                        ntop = _keep_largest(top, ntop, drop, d)
                kept = n - ntop
                if mode == MODE_TEST:
                    n_drop[p] = kept
                    if kept <= 0:  # no statistic: the pair cannot fail
                        decided = True
                        break
                    dropped = 0.0
                    for v in range(ntop):
                        dropped += top[v]
                    m = (total - dropped) / kept
                    mean_drop[p] = m
                    if m < pa[p] + prm[0] * math.sqrt(pb[p] / kept) - BOUND_EPS_M:
                        decided = True
                        break
                else:
                    # sample variance <= (sum of squared bounds - n * mlo^2) / (n - 1), with
                    # mlo <= mean the mean of the exact distances so far (the others >= 0)
                    m = total / n
                    mlo = walked / n
                    vb = (total2 - n * mlo * mlo) / (n - 1) if n > 1 else 0.0
                    mean_all[p] = m
                    var_all[p] = vb
                    if (
                        vb < prm[1] - BOUND_EPS_M**2
                        and m - prm[0] * math.sqrt(prm[1] / n) < prm[2] - BOUND_EPS_M
                    ):
                        decided = True
                        break
            for u in range(n):
                if bw[u] != 0 or bu[u] <= thr2:
                    continue
                bw[u] = 1
                # the exact d(p)^2: the one boundary walk (also `boundary_distance`'s)
                q = bq[u]
                bu[u] = boundary_walk(P[q, 0], P[q, 1], bs[u], bk[u], bu[u], V, S, voff, BB)
        if decided:
            continue
        exact[p] = 1
        # accumulate in the order of the x-sorted points within each side (the order of
        # the sums fixes their rounding)
        total = 0.0
        total2 = 0.0
        ntop = 0
        for uu in range(n):
            best = bu[uu]
            d = math.sqrt(best)
            total += d
            total2 += d * d
            if drop > 0:
                ntop = _keep_largest(top, ntop, drop, d)
        mean = total / n
        mean_all[p] = mean
        if n > 1:
            var_all[p] = max(0.0, (total2 - n * mean * mean) / (n - 1))
        kept = n - ntop
        n_drop[p] = kept
        if kept > 0:
            dropped = 0.0
            for v in range(ntop):
                dropped += top[v]
            mean_drop[p] = (total - dropped) / kept
    return count, mean_drop, n_drop, mean_all, var_all, exact
