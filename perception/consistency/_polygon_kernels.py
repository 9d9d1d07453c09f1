"""Compiled construction of the consistency test's polygons: local polygons from scans, their
placement at poses, the pair kernel's candidate rasters (layout: :mod:`._geometry`).

:func:`local_polygon` builds a scan's local polygon and :func:`place` places a set of them
(both repeat the former numpy steps one for one: the arrays are bit-identical), so a test
costs a few compiled calls rather than dozens of numpy calls per scan.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from perception.consistency._geometry import (
    BLOCK,
    BLOCK_SHIFT,
    S_CREF,
    S_CX,
    S_CY,
    S_LSCALE,
    S_RMAX2,
    S_SEAM,
    S_SREF,
    S_XMAX,
    S_XMIN,
    S_YMAX,
    S_YMIN,
    V_EX,
    V_EY,
    V_IL2,
    V_PA,
    V_RHO,
    V_UX,
    V_UY,
    V_X,
    V_Y,
    mark_boundary,
    pseudo_angle,
)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def build_rasters(V, S, voff, loff, lut, max_cells):  # type: ignore[no-untyped-def]
    """Per-scan candidate rasters (see module docstring); cell side >= 0.2 m, at most
    ``max_cells`` cells per scan. Returns ``(R uint8, roff (n+1,), rdim (n, 2) [nx, ny],
    rcell (n,) cell side m)``."""
    n = S.shape[0]
    rdim = np.empty((n, 2), dtype=np.int64)
    rcell = np.empty(n)
    roff = np.zeros(n + 1, dtype=np.int64)
    for j in range(n):
        w = S[j, S_XMAX] - S[j, S_XMIN]
        hgt = S[j, S_YMAX] - S[j, S_YMIN]
        h = max(0.2, math.sqrt(max(w * hgt, 1e-12) / max_cells))
        nx = int(w / h) + 1
        ny = int(hgt / h) + 1
        rdim[j, 0] = nx
        rdim[j, 1] = ny
        rcell[j] = h
        roff[j + 1] = roff[j] + nx * ny
    R = np.zeros(roff[n], dtype=np.uint8)
    for j in range(n):
        nx = rdim[j, 0]
        ny = rdim[j, 1]
        h = rcell[j]
        base = roff[j]
        x0 = S[j, S_XMIN]
        y0 = S[j, S_YMIN]
        cxj = S[j, S_CX]
        cyj = S[j, S_CY]
        cr = S[j, S_CREF]
        sr = S[j, S_SREF]
        sc = S[j, S_LSCALE]
        s = voff[j]
        last = voff[j + 1] - 1
        pa0 = V[s, V_PA]
        pa1 = V[last, V_PA]
        l0 = loff[j]
        for iy in range(ny):  # cells whose centre is inside (polar lookup as in `locate`)
            y = y0 + (iy + 0.5) * h
            for ix in range(nx):
                x = x0 + (ix + 0.5) * h
                dx = x - cxj
                dy = y - cyj
                a = pseudo_angle(cr * dx + sr * dy, cr * dy - sr * dx)
                if a <= pa0 or a >= pa1:
                    continue
                k = s + lut[l0 + int((a - pa0) * sc)]
                while V[k + 1, V_PA] <= a:
                    k += 1
                if V[k, V_EX] * (y - V[k, V_Y]) - V[k, V_EY] * (x - V[k, V_X]) > 0.0:
                    R[base + iy * nx + ix] = 1
        # cells the boundary passes through; a cell no edge touches is wholly inside or
        # outside, as its centre
        mark_boundary(V, s, last, cxj, cyj, x0, y0, h, 0, nx - 1, 0, ny - 1, R, base, nx)
    return R, roff, rdim, rcell


@njit(cache=True, nogil=True, error_model="numpy")
def local_polygon(a, r, max_range, range_eps, max_wedge):  # type: ignore[no-untyped-def]
    """Local free-space polygon of one scan from its valid beams (Consist's rule, see
    ``perception.consistency.scan_polygon``, whose numpy steps this repeats one for one).

    :param a, r: bearings (rad) and ranges (m) of the valid beams.
    :returns: ``(x, y, pa, occluding, ref, seam, ux, uy, rho, il2, lut, lscale)``, or a
        polygon with fewer than 2 vertices (caller: unusable scan).
    """
    if a.shape[0] > 1:
        unsorted = False
        for t in range(a.shape[0] - 1):
            if a[t + 1] < a[t]:
                unsorted = True
                break
        if unsorted:
            o = np.argsort(a, kind="mergesort")
            a = a[o]
            r = r[o]
    # a full turn at most: beams repeating the first bearing would break the polar lookup
    m0 = 0
    while m0 < a.shape[0] and (a[m0] - a[0]) < 2.0 * math.pi - 1e-6:
        m0 += 1
    ng = 0
    for t in range(m0 - 1):
        if a[t + 1] - a[t] > max_wedge:
            ng += 1
    m = m0 + 2 * ng
    aa = np.empty(m)
    rc = np.empty(m)
    occ = np.zeros(m, dtype=np.bool_)
    v = 0
    for t in range(m0):
        aa[v] = a[t]
        rc[v] = min(r[t], max_range)
        occ[v] = r[t] <= max_range - range_eps
        v += 1
        if t + 1 < m0 and a[t + 1] - a[t] > max_wedge:
            # two virtual vertices next to the viewpoint keep every wedge convex
            aa[v] = a[t] + 1e-6
            rc[v] = 1e-3
            aa[v + 1] = a[t + 1] - 1e-6
            rc[v + 1] = 1e-3
            v += 2
    ref = aa[0] - 1e-7 if m > 0 else 0.0
    pa = np.empty(m)
    ux = np.empty(m)
    uy = np.empty(m)
    x = np.empty(m)
    y = np.empty(m)
    for t in range(m):
        rel = aa[t] - ref
        pa[t] = pseudo_angle(math.cos(rel), math.sin(rel))
        ux[t] = math.cos(aa[t])
        uy[t] = math.sin(aa[t])
        x[t] = rc[t] * ux[t]
        y[t] = rc[t] * uy[t]
    il2 = np.zeros(m)
    for t in range(m - 1):
        l2 = (x[t + 1] - x[t]) ** 2 + (y[t + 1] - y[t]) ** 2
        il2[t] = 1.0 / l2 if l2 > 0 else 0.0
    # lookup table: bin b (pseudo-angle pa[0] + b / lscale) -> last vertex at or before it
    bins = max(4, 4 * m)  # ~4 bins per wedge: the walk after the table rarely steps
    lut = np.zeros(bins + 1, dtype=np.int64)
    lscale = 0.0
    if m >= 2:
        span = pa[m - 1] - pa[0]
        lscale = bins / span if span > 0 else 0.0
        k = 0
        for b in range(bins + 1):
            st = pa[0] + b / lscale if span > 0 else pa[0]
            while k < m and pa[k] <= st:  # searchsorted(side="right")
                k += 1
            lut[b] = min(max(k - 1, 0), m - 2)
    seam = m >= 2 and aa[m - 1] - aa[0] > math.pi
    return x, y, pa, occ, ref, seam, ux, uy, rc, il2, lut, lscale


@njit(cache=True, nogil=True, error_model="numpy")
def local_arrays_batch(A, RG, aoff, rmin, rmax, max_range, range_eps, max_wedge):  # type: ignore[no-untyped-def]
    """:func:`local_polygon` of many scans at once, straight into the flat local arrays of
    ``perception.consistency.local_arrays`` (the same arrays, without a Python object per scan).

    :param A, RG: (N,) bearings (rad) and ranges (m) of all beams, scan s's at
        ``aoff[s]:aoff[s+1]``; a beam is valid as in ``LaserScan.valid_mask`` (finite range in
        [rmin[s], rmax[s])) with a finite bearing.
    :returns: ``(L, occ, voff, loff, lut, ref, lscale, seam, ok)``; ``ok[s]`` is False for a
        scan with fewer than 2 vertices (its rows are empty).
    """
    n = aoff.shape[0] - 1
    tot = aoff[n]
    L = np.empty((3 * tot + 2 * n, 7))
    occ = np.zeros(3 * tot + 2 * n, dtype=np.bool_)
    lut = np.empty(12 * tot + 9 * n, dtype=np.int64)
    voff = np.zeros(n + 1, dtype=np.int64)
    loff = np.zeros(n + 1, dtype=np.int64)
    ref = np.zeros(n)
    lscale = np.zeros(n)
    seam = np.zeros(n, dtype=np.bool_)
    ok = np.zeros(n, dtype=np.bool_)
    for s in range(n):
        a0 = aoff[s]
        a1 = aoff[s + 1]
        nv = 0
        for t in range(a0, a1):
            r = RG[t]
            nv += np.isfinite(r) and r >= rmin[s] and r < rmax[s] and np.isfinite(A[t])
        a = np.empty(nv)
        rr = np.empty(nv)
        u = 0
        for t in range(a0, a1):
            r = RG[t]
            if np.isfinite(r) and r >= rmin[s] and r < rmax[s] and np.isfinite(A[t]):
                a[u] = A[t]
                rr[u] = r
                u += 1
        v0 = voff[s]
        l0 = loff[s]
        voff[s + 1] = v0
        loff[s + 1] = l0
        if nv < 2:
            continue
        x, y, pa, oc, rf, sm, ux, uy, rc, il2, lt, ls = local_polygon(
            a, rr, max_range, range_eps, max_wedge
        )
        m = x.shape[0]
        if m < 2:
            continue
        for t in range(m):
            L[v0 + t, 0] = x[t]
            L[v0 + t, 1] = y[t]
            L[v0 + t, 2] = pa[t]
            L[v0 + t, 3] = ux[t]
            L[v0 + t, 4] = uy[t]
            L[v0 + t, 5] = rc[t]
            L[v0 + t, 6] = il2[t]
            occ[v0 + t] = oc[t]
        for t in range(lt.shape[0]):
            lut[l0 + t] = lt[t]
        voff[s + 1] = v0 + m
        loff[s + 1] = l0 + lt.shape[0]
        ref[s] = rf
        lscale[s] = ls
        seam[s] = sm
        ok[s] = True
    return L[: voff[n]], occ[: voff[n]], voff, loff, lut[: loff[n]], ref, lscale, seam, ok


@njit(cache=True, nogil=True, error_model="numpy")
def place(L, occ, voff, ref, lscale, seam, poses):  # type: ignore[no-untyped-def]
    """Local polygons (``L`` (nv, 7): x, y, pseudo-angle, unit bearing x/y, range, inverse
    squared edge length; rows ``voff[j]:voff[j+1]``) placed at the laser ``poses`` (n, 3).

    :returns: ``(V, S, P, poff)`` (module docstring); P holds each scan's occluding points
        sorted by x (stable).
    """
    n = poses.shape[0]
    nv = L.shape[0]
    V = np.zeros((nv, 9))
    S = np.empty((n, 11))
    poff = np.zeros(n + 1, dtype=np.int64)
    for j in range(n):
        c = math.cos(poses[j, 2])
        s = math.sin(poses[j, 2])
        px = poses[j, 0]
        py = poses[j, 1]
        xmin = px
        ymin = py
        xmax = px
        ymax = py
        rmax = -math.inf
        cnt = 0
        for t in range(voff[j], voff[j + 1]):
            lx = L[t, 0]
            ly = L[t, 1]
            x = c * lx - s * ly + px
            y = s * lx + c * ly + py
            V[t, V_X] = x
            V[t, V_Y] = y
            V[t, V_PA] = L[t, 2]
            V[t, V_UX] = c * L[t, 3] - s * L[t, 4]
            V[t, V_UY] = s * L[t, 3] + c * L[t, 4]
            V[t, V_RHO] = L[t, 5]
            V[t, V_IL2] = L[t, 6]
            xmin = min(xmin, x)
            ymin = min(ymin, y)
            xmax = max(xmax, x)
            ymax = max(ymax, y)
            rmax = max(rmax, L[t, 5])
            if occ[t]:
                cnt += 1
        r = poses[j, 2] + ref[j]
        S[j, S_CX] = px
        S[j, S_CY] = py
        S[j, S_CREF] = math.cos(r)
        S[j, S_SREF] = math.sin(r)
        S[j, S_LSCALE] = lscale[j]
        S[j, S_XMIN] = xmin
        S[j, S_YMIN] = ymin
        S[j, S_XMAX] = xmax
        S[j, S_YMAX] = ymax
        S[j, S_SEAM] = 1.0 if seam[j] else 0.0
        S[j, S_RMAX2] = rmax**2
        poff[j + 1] = poff[j] + cnt
    for t in range(nv - 1):  # across two scans the inverse length (V_IL2) is 0
        V[t, V_EX] = V[t + 1, V_X] - V[t, V_X]
        V[t, V_EY] = V[t + 1, V_Y] - V[t, V_Y]
    P = np.empty((poff[n], 2))
    for j in range(n):
        m = poff[j + 1] - poff[j]
        xs = np.empty(m)
        ys = np.empty(m)
        u = 0
        for t in range(voff[j], voff[j + 1]):
            if occ[t]:
                xs[u] = V[t, V_X]
                ys[u] = V[t, V_Y]
                u += 1
        o = np.argsort(xs, kind="mergesort")  # by x within the scan (the kernel bisects)
        for u in range(m):
            P[poff[j] + u, 0] = xs[o[u]]
            P[poff[j] + u, 1] = ys[o[u]]
    return V, S, P, poff


@njit(cache=True, nogil=True, error_model="numpy")
def block_boxes(V):  # type: ignore[no-untyped-def]
    """Bounding boxes (nb, 4) [xmin, ymin, xmax, ymax] of the vertices ``b * BLOCK`` to
    ``(b + 1) * BLOCK`` (inclusive), i.e. of edges ``b * BLOCK ...``: a lower bound on the
    distance to any of the block's edges lets the boundary walk skip it whole."""
    nv = V.shape[0]
    nb = (nv + BLOCK - 1) >> BLOCK_SHIFT
    BB = np.empty((nb, 4))
    for b in range(nb):
        t0 = b << BLOCK_SHIFT
        t1 = min(t0 + BLOCK, nv - 1)
        xmin = V[t0, V_X]
        xmax = xmin
        ymin = V[t0, V_Y]
        ymax = ymin
        for t in range(t0 + 1, t1 + 1):
            xmin = min(xmin, V[t, V_X])
            xmax = max(xmax, V[t, V_X])
            ymin = min(ymin, V[t, V_Y])
            ymax = max(ymax, V[t, V_Y])
        BB[b, 0] = xmin
        BB[b, 1] = ymin
        BB[b, 2] = xmax
        BB[b, 3] = ymax
    return BB
