"""Compiled geometry of the consistency test's free-space polygons (shared by the kernels).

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

All functions are ``numba.njit(cache=True, nogil=True)`` (a check running as a job on a worker
thread leaves the tick thread free): the first call in a fresh checkout compiles them
(a few seconds) and later processes load the cache.
"""

from __future__ import annotations

import math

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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def locate(px, py, j, V, S, voff, loff, lut):  # type: ignore[no-untyped-def]
    """Wedge index (local to scan j) of p if p is strictly inside polygon j, else -1.

    The wedge comes from a per-scan lookup table over the pseudo-angle (``lut[loff[j]:]``,
    ``S[j, S_LSCALE]`` bins per unit from the first vertex), then a short forward walk.
    (:func:`._pair_kernel.pair_kernel` and the sweep repeat this inline, batched.)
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


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def boundary_walk(px, py, j, k, best, V, S, voff, BB):  # type: ignore[no-untyped-def]
    """Squared distance (m^2) from p, inside polygon j in wedge ``k`` (global vertex index),
    to the polygon's boundary, given ``best`` = the squared distance to the wedge's edge.

    The boundary is the viewpoint ray to the first vertex, the chain of vertices and the ray
    back from the last vertex (DESIGN.md "Map consistency test"). The walk starts at wedge k
    and stops in each direction at the first wedge whose bounding ray on p's side is farther
    than the best distance so far (that wedge, and all beyond it, cannot hold a closer edge);
    whole blocks of ``BLOCK`` edges whose box (``BB``) is farther are skipped. The result is
    the minimum over all edges (:func:`boundary_distance_brute`), bit for bit.
    """
    s = voff[j]
    last = voff[j + 1] - 1
    wx = px - S[j, S_CX]
    wy = py - S[j, S_CY]
    r2 = wx * wx + wy * wy
    seam = S[j, S_SEAM] > 0.0
    if seam or best >= r2:  # else the viewpoint rays are edges of the walk's last wedges
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[s, V_UX], V[s, V_UY], V[s, V_RHO]))
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]))
    if best >= r2:  # the disc of radius best holds the viewpoint: no angular pruning
        for t in range(s, last):
            d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
            best = min(best, d)
        return best
    # the neighbouring edges first, unconditionally (fewer mispredicted exits); then the
    # walk: hi is the next wedge counter-clockwise (bounded on p's side by ray hi), lo the
    # next clockwise (bounded by ray lo + 1)
    hi = min(k + 2, last)
    for t in range(k + 1, hi):
        d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
        best = min(best, d)
    lo = max(k - 2, s - 1)
    for t in range(lo + 1, k):
        d = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
        best = min(best, d)
    while hi < last and _ray_dist2(wx, wy, r2, V[hi, V_UX], V[hi, V_UY]) < best:
        if (hi & (BLOCK - 1)) == 0 and hi + BLOCK <= last:
            b = hi >> BLOCK_SHIFT
            ex = max(BB[b, 0] - px, px - BB[b, 2], 0.0)
            ey = max(BB[b, 1] - py, py - BB[b, 3], 0.0)
            if ex * ex + ey * ey > best + BLOCK_EPS_M2:
                hi += BLOCK
                continue
        d = _seg_dist2(px - V[hi, V_X], py - V[hi, V_Y], V[hi, V_EX], V[hi, V_EY], V[hi, V_IL2])
        best = min(best, d)
        hi += 1
    if hi >= last and not seam:  # reached the ray back from the last vertex
        best = min(best, _ray_seg_dist2(wx, wy, r2, V[last, V_UX], V[last, V_UY], V[last, V_RHO]))
    while lo >= s and _ray_dist2(wx, wy, r2, V[lo + 1, V_UX], V[lo + 1, V_UY]) < best:
        if ((lo + 1) & (BLOCK - 1)) == 0 and lo + 1 - BLOCK >= s:
            b = ((lo + 1) >> BLOCK_SHIFT) - 1
            ex = max(BB[b, 0] - px, px - BB[b, 2], 0.0)
            ey = max(BB[b, 1] - py, py - BB[b, 3], 0.0)
            if ex * ex + ey * ey > best + BLOCK_EPS_M2:
                lo -= BLOCK
                continue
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
    return best


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def boundary_distance(px, py, j, k, V, S, voff, BB):  # type: ignore[no-untyped-def]
    """Distance (m) from p, inside polygon j in wedge k (local to scan j, as :func:`locate`
    returns it), to the polygon's boundary: :func:`boundary_walk` from the wedge's edge, as
    the pair kernel computes d(p)."""
    t = voff[j] + k
    best = _seg_dist2(px - V[t, V_X], py - V[t, V_Y], V[t, V_EX], V[t, V_EY], V[t, V_IL2])
    return math.sqrt(boundary_walk(px, py, j, t, best, V, S, voff, BB))


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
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


#: Edges per block of :func:`block_boxes` (a power of two).
BLOCK_SHIFT = 3
BLOCK = 1 << BLOCK_SHIFT
#: A block is skipped only when its box is this much (m^2) farther than the best distance
#: so far: far above the rounding of squared distances of a few metres, so the minimum is the
#: one the full walk finds, bit for bit.
BLOCK_EPS_M2 = 1e-9
