"""Compiled inner loops of the map consistency test (perception/consistency.py).

Geometry is passed as flat arrays (one block of rows per scan):

- ``V`` (nv, 9): polygon vertices of scan ``j`` at rows ``voff[j]:voff[j+1]``, in bearing
  order around the viewpoint; columns ``V_*``: world position, pseudo-angle (monotone in
  the bearing, measured from the scan's first beam, see :func:`pseudo_angle`), unit bearing
  and range from the viewpoint, vector to the next vertex and its inverse squared length;
- ``S`` (ns, 11): per scan (columns ``S_*``): viewpoint, cosine/sine of the reference
  bearing, lookup-table scale, bounding box, whether the scan spans more than pi, and the
  squared range of its farthest vertex;
- ``lut`` / ``loff``: per-scan wedge lookup tables over the pseudo-angle;
- ``P`` (np, 2) / ``poff``: occluding endpoints of each scan, sorted by x within a scan;
- ``BB``: boxes of blocks of ``BLOCK`` consecutive edges (:func:`block_boxes`);
- ``R`` / ``roff`` / ``rdim`` / ``rcell``: per scan a coarse raster over its bounding box,
  1 where a cell may hold points inside the polygon (its centre is inside, or an edge
  passes through it); points in 0 cells are rejected without the lookup (about 90 % of the
  points inside a bounding box lie outside the polygon).

The free-space polygon of a scan is star-shaped around its viewpoint, so "is p inside" is a
polar lookup: the bearing of p picks one wedge (lookup table + short walk) and one cross
product against that wedge's edge decides. The distance from an inside point to the boundary
starts from that edge and the two viewpoint rays, then walks outwards wedge by wedge while the
next wedge's bounding ray is still closer than the best distance so far, so a point costs a
few edges, not all of them (whole blocks of edges whose box is farther are skipped).

Most pairs do not need the exact distances: the distance to the edge of a point's own wedge
is an upper bound of d(p), and a pair whose mean of these bounds stays clearly under its
z-test cut-off passes whatever the exact mean (``MODE_TEST``); in the noise estimate a pair
whose bounds keep it under the half-normal prior cannot change any scan's (mu, sigma^2)
(``MODE_NOISE``). Only the other pairs get the walk, and their sums are accumulated in the
same order as always (x-sorted points, side A-in-B first), so every statistic that reaches a
result is bit-identical to the exact computation.

:func:`local_polygon` builds a scan's local polygon and :func:`place` places a set of them
(both repeat the former numpy steps one for one: the arrays are bit-identical), so a test
costs a few compiled calls rather than dozens of numpy calls per scan.

All functions are ``numba.njit(cache=True)``: the first call in a fresh checkout compiles them
(a few seconds) and later processes load the cache.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def pseudo_angle(x: float, y: float) -> float:
    """A monotone stand-in for ``atan2(y, x)`` mapped to [0, 4) (0 along +x, counter-clockwise).

    Cheaper than atan2 and exact enough for ordering bearings.
    """
    if y >= 0.0:
        if x >= 0.0:
            s = x + y
            return y / s if s > 0.0 else 0.0
        return 1.0 - x / (y - x)
    if x < 0.0:
        return 2.0 - y / (-x - y)
    return 3.0 + x / (x - y)


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _seg_dist2(wx, wy, ex, ey, il2):  # type: ignore[no-untyped-def]
    """Squared distance from w (relative to the segment start) to the segment e (1/|e|^2=il2)."""
    u = min(max((wx * ex + wy * ey) * il2, 0.0), 1.0)  # branch-free clamp
    dx = wx - u * ex
    dy = wy - u * ey
    return dx * dx + dy * dy


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _ray_seg_dist2(wx, wy, r2, ux, uy, rho):  # type: ignore[no-untyped-def]
    """Squared distance from p (w = p - c) to the segment c -> c + rho * u (|u| = 1)."""
    s = wx * ux + wy * uy
    if s <= 0.0:
        return r2
    if s >= rho:
        dx = wx - rho * ux
        dy = wy - rho * uy
        return dx * dx + dy * dy
    c = ux * wy - uy * wx
    return c * c


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _ray_dist2(wx, wy, r2, ux, uy):  # type: ignore[no-untyped-def]
    """Squared distance from p (w = p - c) to the half-line from c along the unit u."""
    c = ux * wy - uy * wx
    return c * c if wx * ux + wy * uy > 0.0 else r2


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def half_plane_angles(xs, ys, nc, cx, cy, cr, sr, pa0, pa1, rmax2, out):  # type: ignore[no-untyped-def]
    """Pseudo-angles of the points ``xs[:nc], ys[:nc]`` seen from (cx, cy) with reference
    bearing (cr, sr) = (cos, sin), branch-free (vectorised), for a scan spanning at most pi
    (``pa1 <= 2``); ``out[u]`` is -1 where the point is outside (pa0, pa1) or not closer
    than ``sqrt(rmax2)``. Same values as :func:`pseudo_angle` where it matters."""
    for u in range(nc):
        dx = xs[u] - cx
        dy = ys[u] - cy
        lx = cr * dx + sr * dy
        ly = cr * dy - sr * dx
        neg = lx < 0.0
        num = -lx if neg else ly
        den = ly - lx if neg else lx + ly
        den = den if den > 0.0 else 1.0
        a = (1.0 if neg else 0.0) + num / den
        ok = (ly >= 0.0) & (a > pa0) & (a < pa1) & (dx * dx + dy * dy < rmax2)
        out[u] = a if ok else -1.0


# Scan-level columns of S and vertex-level columns of V (see module docstring).
S_CX, S_CY, S_CREF, S_SREF, S_LSCALE, S_XMIN, S_YMIN, S_XMAX, S_YMAX, S_SEAM, S_RMAX2 = range(11)
S_COLUMNS = 11
V_X, V_Y, V_PA, V_UX, V_UY, V_RHO, V_EX, V_EY, V_IL2 = range(9)


@njit(cache=True, error_model="numpy", fastmath=True)
def locate(px, py, j, V, S, voff, loff, lut):  # type: ignore[no-untyped-def]
    """Wedge index (local to scan j) of p if p is strictly inside polygon j, else -1.

    The wedge comes from a per-scan lookup table over the pseudo-angle (``lut[loff[j]:]``,
    ``S[j, S_LSCALE]`` bins per unit from the first vertex), then a short forward walk.
    (:func:`pair_statistics` repeats this inline: calls passing arrays are slow in numba.)
    """
    s = voff[j]
    e = voff[j + 1]
    dx = px - S[j, S_CX]
    dy = py - S[j, S_CY]
    a = pseudo_angle(S[j, S_CREF] * dx + S[j, S_SREF] * dy, S[j, S_CREF] * dy - S[j, S_SREF] * dx)
    if a <= V[s, V_PA] or a >= V[e - 1, V_PA]:
        return -1
    k = s + lut[loff[j] + int((a - V[s, V_PA]) * S[j, S_LSCALE])]
    while V[k + 1, V_PA] <= a:
        k += 1
    # inside = same side of the wedge's edge as the viewpoint (vertices are counter-clockwise)
    if V[k, V_EX] * (py - V[k, V_Y]) - V[k, V_EY] * (px - V[k, V_X]) > 0.0:
        return k - s
    return -1


@njit(cache=True, error_model="numpy", fastmath=True)
def boundary_distance(px, py, j, k, V, S, voff):  # type: ignore[no-untyped-def]
    """Distance (m) from p, inside polygon j in wedge k, to the polygon's boundary.

    The boundary is the viewpoint ray to the first vertex, the chain of vertices and the ray
    back from the last vertex (DESIGN.md "Map consistency test"). The walk starts at wedge k
    and stops in each direction at the first wedge whose bounding ray on p's side is farther
    than the best distance so far (that wedge, and all beyond it, cannot hold a closer edge).
    (:func:`pair_statistics` repeats this inline.)
    """
    s = voff[j]
    last = voff[j + 1] - 1
    wx = px - S[j, S_CX]
    wy = py - S[j, S_CY]
    r2 = wx * wx + wy * wy
    t = s + k
    best = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
    seam = S[j, S_SEAM] > 0.0
    if seam or best >= r2:  # else the viewpoint rays are edges of the walk's last wedges
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO]))
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]))
    if best >= r2:  # the disc of radius best holds the viewpoint: no angular pruning
        for t in range(s, last):
            d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
            best = min(best, d)
        return math.sqrt(best)
    lo = s + k - 1  # next wedge clockwise, bounded on p's side by ray lo + 1
    hi = s + k + 1  # next wedge counter-clockwise, bounded on p's side by ray hi
    while hi < last and _ray_dist2(wx, wy, r2, V[hi, V_UX], V[hi, V_UY]) < best:
        d = _seg_dist2(px - V[hi, V_X], py - V[hi, V_Y], V[hi, V_EX], V[hi, V_EY], V[hi, V_IL2])
        best = min(best, d)
        hi += 1
    if hi >= last and not seam:  # reached the ray back from the last vertex
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]))
    while lo >= s and _ray_dist2(wx, wy, r2, V[lo + 1, V_UX], V[lo + 1, V_UY]) < best:
        d = _seg_dist2(px - V[lo, V_X], py - V[lo, V_Y], V[lo, V_EX], V[lo, V_EY], V[lo, V_IL2])
        best = min(best, d)
        lo -= 1
    if lo < s and not seam:  # reached the ray to the first vertex
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO]))
    if seam:  # wide scans: the last wedges may be close across the gap
        t = last - 1
        while t > hi - 1 and _ray_dist2(wx, wy, r2, V[t + 1, V_UX], V[t + 1, V_UY]) < best:
            d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
            best = min(best, d)
            t -= 1
        t = s
        while t < lo + 1 and _ray_dist2(wx, wy, r2, V[t, V_UX], V[t, V_UY]) < best:
            d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
            best = min(best, d)
            t += 1
    return math.sqrt(best)


@njit(cache=True, error_model="numpy", fastmath=True)
def boundary_distance_brute(px, py, j, V, S, voff):  # type: ignore[no-untyped-def]
    """Reference for :func:`boundary_distance`: minimum over all edges (for tests)."""
    s = voff[j]
    last = voff[j + 1] - 1
    wx = px - S[j, S_CX]
    wy = py - S[j, S_CY]
    r2 = wx * wx + wy * wy
    best = _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO])
    best = min(best, _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]))
    for t in range(s, last):
        d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
        best = min(best, d)
    return math.sqrt(best)


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _first_above(P, lo, hi, x):  # type: ignore[no-untyped-def]
    """First row in [lo, hi) of the x-sorted points with P[row, 0] > x."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if P[mid, 0] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


#: Margin (m) of the raster's boundary cells.
RASTER_EPS_M = 1e-6


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def mark_boundary(V, s, last, cx, cy, x0, y0, h, jx0, jx1, jy0, jy1, M, base, stride):  # type: ignore[no-untyped-def]
    """Mark the cells of side ``h`` m (grid origin ``x0, y0``) that the boundary of a polygon
    passes through: viewpoint (cx, cy) -> vertex s -> ... -> vertex ``last`` -> viewpoint.

    Each edge is cut in pieces no longer than a cell, and every cell overlapping a piece's box
    (grown by RASTER_EPS_M, far above the rounding of the pieces and of the points' cell
    indices) gets ``M[base + (iy - jy0) * stride + ix - jx0] = 1``, for cells in
    [jx0, jx1] x [jy0, jy1] only.
    """
    for e in range(last - s + 2):
        if e == 0:
            ax, ay, bx, by = cx, cy, V[s, V_X], V[s, V_Y]
        elif e == last - s + 1:
            ax, ay, bx, by = V[last, V_X], V[last, V_Y], cx, cy
        else:
            t = s + e - 1
            ax, ay, bx, by = V[t, V_X], V[t, V_Y], V[t + 1, V_X], V[t + 1, V_Y]
        steps = int(math.sqrt((bx - ax) ** 2 + (by - ay) ** 2) / h) + 1
        for u in range(steps):
            f0 = u / steps
            f1 = (u + 1) / steps
            px0 = ax + f0 * (bx - ax)
            px1 = ax + f1 * (bx - ax)
            py0 = ay + f0 * (by - ay)
            py1 = ay + f1 * (by - ay)
            ix0 = max(int((min(px0, px1) - RASTER_EPS_M - x0) / h), jx0)
            ix1 = min(int((max(px0, px1) + RASTER_EPS_M - x0) / h), jx1)
            iy0 = max(int((min(py0, py1) - RASTER_EPS_M - y0) / h), jy0)
            iy1 = min(int((max(py0, py1) + RASTER_EPS_M - y0) / h), jy1)
            for yy in range(iy0, iy1 + 1):
                for xx in range(ix0, ix1 + 1):
                    M[base + (yy - jy0) * stride + xx - jx0] = 1


@njit(cache=True, error_model="numpy", fastmath=True)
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


#: Edges per block of :func:`block_boxes` (a power of two).
BLOCK_SHIFT = 3
BLOCK = 1 << BLOCK_SHIFT
#: A block is skipped only when its box is this much (m^2) farther than the best distance
#: so far: far above the rounding of squared distances of a few metres, so the minimum is the
#: one the full walk finds, bit for bit.
BLOCK_EPS_M2 = 1e-9
#: Margin (m) on the bound decisions of :func:`pair_statistics` (modes 1 and 2).
BOUND_EPS_M = 1e-6

#: MODE_NOISE walks the points whose first-edge bound exceeds this (m) before deciding.
NOISE_WALK_M = 0.1

#: Modes of :func:`pair_statistics`.
MODE_EXACT, MODE_TEST, MODE_NOISE = 0, 1, 2


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy", fastmath=True)
def pair_statistics(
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
):  # type: ignore[no-untyped-def]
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
                # boundary distance (same as `boundary_distance`)
                q = bq[u]
                j = bs[u]
                px = P[q, 0]
                py = P[q, 1]
                s = voff[j]
                last = voff[j + 1] - 1
                wx = px - S[j, S_CX]
                wy = py - S[j, S_CY]
                r2 = wx * wx + wy * wy
                t = bk[u]
                best = bu[u]
                seam = S[j, S_SEAM] > 0.0
                if seam or best >= r2:
                    best = min(
                        best, _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO])
                    )
                    best = min(
                        best,
                        _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]),
                    )
                if best >= r2:
                    for t in range(s, last):
                        d = _seg_dist2(
                            px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
                        )
                        best = min(best, d)
                else:
                    # the neighbouring edges first, unconditionally (fewer mispredicted exits);
                    # then the walk, skipping whole blocks whose box is farther than the best
                    k = bk[u]
                    hi = min(k + 2, last)
                    for t in range(k + 1, hi):
                        d = _seg_dist2(
                            px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
                        )
                        best = min(best, d)
                    lo = max(k - 2, s - 1)
                    for t in range(lo + 1, k):
                        d = _seg_dist2(
                            px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
                        )
                        best = min(best, d)
                    while hi < last and _ray_dist2(wx, wy, r2, V[hi, V_UX], V[hi, V_UY]) < best:
                        if (hi & (BLOCK - 1)) == 0 and hi + BLOCK <= last:
                            b = hi >> BLOCK_SHIFT
                            ex = max(BB[b, 0] - px, px - BB[b, 2], 0.0)
                            ey = max(BB[b, 1] - py, py - BB[b, 3], 0.0)
                            if ex * ex + ey * ey > best + BLOCK_EPS_M2:
                                hi += BLOCK
                                continue
                        d = _seg_dist2(
                            px - V[hi, V_X], py - V[hi, V_Y], V[hi, V_EX], V[hi, V_EY], V[hi, V_IL2]
                        )
                        best = min(best, d)
                        hi += 1
                    if hi >= last and not seam:
                        best = min(
                            best,
                            _ray_seg_dist2(
                                wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]
                            ),
                        )
                    while (
                        lo >= s and _ray_dist2(wx, wy, r2, V[lo + 1, V_UX], V[lo + 1, V_UY]) < best
                    ):
                        if ((lo + 1) & (BLOCK - 1)) == 0 and lo + 1 - BLOCK >= s:
                            b = ((lo + 1) >> BLOCK_SHIFT) - 1
                            ex = max(BB[b, 0] - px, px - BB[b, 2], 0.0)
                            ey = max(BB[b, 1] - py, py - BB[b, 3], 0.0)
                            if ex * ex + ey * ey > best + BLOCK_EPS_M2:
                                lo -= BLOCK
                                continue
                        d = _seg_dist2(
                            px - V[lo, V_X], py - V[lo, V_Y], V[lo, V_EX], V[lo, V_EY], V[lo, V_IL2]
                        )
                        best = min(best, d)
                        lo -= 1
                    if lo < s and not seam:
                        best = min(
                            best, _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO])
                        )
                    if seam:
                        t = last - 1
                        while (
                            t > hi - 1
                            and _ray_dist2(wx, wy, r2, V[t + 1, V_UX], V[t + 1, V_UY]) < best
                        ):
                            d = _seg_dist2(
                                px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
                            )
                            best = min(best, d)
                            t -= 1
                        t = s
                        while t < lo + 1 and _ray_dist2(wx, wy, r2, V[t, V_UX], V[t, V_UY]) < best:
                            d = _seg_dist2(
                                px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2]
                            )
                            best = min(best, d)
                            t += 1
                bu[u] = best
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
            if drop > 0:  # keep the `drop` largest in `top`, ascending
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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
