"""The 3D map of a multi-level world and its projection at the robot's level.

Depth-camera paper III-A/D: the map is an OctoMap; "only obstacles within the vertical
extent of the robot are projected into the 2D obstacle map", "we filter out points
corresponding to the floor [...] we consider a point's normal", and "when the robot's
z-coordinate changes, the projection is updated accordingly. This is only possible because
we keep the 3D structure, hence enabling navigation in multi-level scenarios."

With ramps and levels, "the vertical extent of the robot" is a band above the floor *under
each column*, not one height for the whole map, and a column may hold several floors (an
underpass below a gallery). `LevelMap` therefore keeps, besides the OctoMap:

- a floor map: per 2D column (the OctoMap's resolution) up to `FLOOR_SLOTS` floor surfaces
  (mean height, count, the highest viewpoint it was seen from) from the points classified
  as floor by their normal (oriented towards the sensor, in the gravity-aligned map frame:
  ``n_z >= floor_normal_min_z``), in the spirit of multi-level surface maps (Triebel et al. 2006; the paper's [11]);
- the obstacle voxels: voxels hit by a non-floor point and still occupied in the OctoMap
  (re-queried after each insertion, so free space seen later clears them).

`LevelMap.project` makes the 2D map at the robot's level:

1. which floor of each column belongs to the robot's level: a Dijkstra over the columns
   from the robot's, stepping to a neighbour's floor when it lies within ``step_height_m``
   of the current one (the tracks climb it), cost = distance + `CLIMB_COST` x the height change, so
   at an overlap the floor reached with less climbing wins (below a gallery the
   underpass, on the gallery the gallery); past the level's last known floor, where a
   column holds nothing or only floors of a lower level seen from below, the Dijkstra
   carries the level on for `VIRTUAL_COLUMNS` columns and keeps them unknown, so a lower
   level reached the long way round (down a ramp) cannot claim the columns where this
   level's floor was simply not seen yet;
2. between neighbouring floors of the level more than ``step_height_m`` apart (a step, a
   drop-off, or two levels meeting in plan view), the one further from the robot is not on
   its level: occupied if it is higher (a wall from here) or if it is lower and was seen
   from a viewpoint above the near floor (over the edge: a drop-off), else unknown — a floor
   seen only from below may lie under a floor of this level not seen yet (a gallery over an
   underpass), and exploration must go and look; a column whose floors are all of other
   heights follows the same rule;
3. a gap of at most ``floor_gap_m`` in the level's floor, with the level's floor on both
   sides (along a grid axis) at compatible heights, is floor: the cameras never see the
   floor within about 1 m in front of them, so a corridor seen only from around a corner
   would otherwise stay cut off by its unseen first metre (obstacles there are still seen
   above the floor: the cameras' view starts at 0.5 m range);
4. per column, occupied if an obstacle voxel or another floor (a table top) lies within
   ``(floor + obstacle_clearance_m, floor + robot_height_m]``, or if the floor is steeper
   than ``max_incline_deg`` (a least-squares plane over +-0.25 m of the same surface, about
   the robot's size); walls (no floor) use the floor of the nearest column of the level;
   free where the level's floor is known and clear; unknown elsewhere.

Floors seen at different times differ by the odometry's height drift, which no single
cloud has: each cloud votes per column (`floor_evidence`) whether its own floor there is
continuous with its four neighbours and not steep (smooth) or shows a step, a steep slope
or two floors (rough). Where a column's votes are smooth (`drift_safe`), steps 1, 2 and 4
tolerate up to `DRIFT_M` more between neighbouring floors and skip the slope test: where
two passes' floors meet inside observed floor their heights interleave column by column,
and the step and slope rules on the merged heights drew a wall across the corridor (levels
seeds 3, 11, 14: the way to the ramp closed, its frontier given up). A real step or steep
ramp is seen as such by the clouds that see it, and keeps the rules.

The floor under the robot is known: the footprint is added to the floor map at every
keyframe (and ``start_floor_radius_m`` around the start), so the robot is always on its
level.

Frames: everything in the map frame, z up (gravity-aligned); clouds come in the base frame
with the base pose ``T_map_base`` as a `perception.geometry.Pose3`.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.config import MappingConfig
from perception.geometry import FloatArray, Pose3
from perception.grid import GridMap
from perception.keyframes import finite_points
from perception.observation import LaserScan, Observation
from perception.octomap3d import unique_rows

#: floor surfaces per column
FLOOR_SLOTS = 3
#: a floor surface's count saturates here: its mean then follows new observations
#: (exponential forgetting), so a surface re-observed after drift moves with the map
FLOOR_COUNT_CAP = 30.0
#: growth margin of the floor map's arrays when points fall outside, m
GROW_MARGIN_M = 8.0
#: a lower floor next to the robot's level is a drop-off only if it was seen from a
#: viewpoint at least this high above the level's floor (from up here, over the edge);
#: a floor seen only from below may lie under a floor of this level not yet seen
EYE_ABOVE_M = 0.2
#: the Dijkstra's cost of a metre of height change, in columns of distance: at an overlap
#: (a gallery over a corridor) the floor reached with less climbing is the robot's level,
#: whatever the detour (depth-camera paper III-D: the projection at the robot's *current
#: height*); at 10 a 1.2 m climb cost a 1.2 m detour and from the foot of a ramp the gallery
#: could win a column of the corridor under it, its wall then standing in the corridor
CLIMB_COST = 100.0
#: height drift tolerated between floors seen at different times, m: where every cloud that
#: saw a column saw its floor continuous with its neighbours and not steep (`drift_safe`),
#: neighbouring floors up to a step plus this apart are one floor, not a step, a wall or a
#: slope. The odometry's height drifts with the IMU's pitch bias (~0.14 m over a 60 m loop
#: in levels seed 3); 0.25 m is the floor lock's window (`LevelMapper.keyframe_pose`)
DRIFT_M = 0.25
#: columns the projection keeps for the robot's level past its last known floor (unknown),
#: so that where a lower level reached the long way round lies under a floor of this level
#: not seen yet, the gap stays a frontier (module docstring)
VIRTUAL_COLUMNS = 10


def classify_floor(
    cloud_base: FloatArray,
    sensor_base: FloatArray,
    R_map_base: FloatArray,
    voxel_m: float,
    radius_m: float,
    normal_min_z: float,
) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.int64]]:
    """Downsample a cloud to one point per voxel and tell the floor by the normals.

    Normals (Open3D, PCA of the neighbourhood within ``radius_m``) are oriented towards the
    sensor and rotated into the gravity-aligned frame with ``R_map_base`` (the base's roll
    and pitch); a voxel is floor when its normal's z component is at least
    ``normal_min_z`` (floors and ramps face up; ceilings face down, walls sideways).

    :param cloud_base: (N, 3) finite points, base frame, m.
    :param sensor_base: (3,) the cameras' optical centre in the base frame.
    :returns: ``(voxel means (M, 3) base frame, floor (M,) bool, voxel of each input
        point (N,))``: ``floor[voxel]`` labels the full cloud.
    """
    import open3d as o3d

    p = np.asarray(cloud_base, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return p, np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64)
    keys = np.floor(p / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    m = counts.shape[0]
    pts = np.column_stack(
        [np.bincount(inverse, weights=p[:, j], minlength=m) / counts for j in range(3)]
    )
    if m < 3:
        return pts, np.zeros(m, dtype=bool), inverse
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=max(radius_m, 2.5 * voxel_m), max_nn=16)
    )
    n = np.asarray(pc.normals)
    flip = np.einsum("ij,ij->i", n, np.asarray(sensor_base)[None, :] - pts) < 0
    n[flip] *= -1.0
    nz = n @ np.asarray(R_map_base)[2, :]  # z of the normals in the gravity frame
    return pts, nz >= normal_min_z, inverse


def floor_level(
    points: FloatArray, floor_points: FloatArray, clearance_m: float, radius_m: float
) -> NDArray[np.bool_]:
    """(N,) which of the non-floor ``points`` (N, 3) of one cloud lie near a floor point of
    the same cloud ``floor_points`` (M, 3): within the ellipsoid of semi-axes ``radius_m``
    in plan and ``clearance_m`` in height (map frame, m). Floor-level returns whose normal was not told as floor (the rim of
    a floor patch seen at grazing range, a few points around a bump), not obstacles.

    Judged within one cloud (one keyframe, map frame): the heights are relative to the floor
    the same beams saw, free of the odometry's height drift that separates floors seen at
    different times (a floor-level point compared with the floor mapped from the other end
    of a corridor would stand above the clearance)."""
    if points.shape[0] == 0 or floor_points.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool)
    from scipy.spatial import cKDTree

    scale = np.array([1.0, 1.0, radius_m / max(clearance_m, 1e-6)])
    tree = cKDTree(np.asarray(floor_points) * scale)
    d, _ = tree.query(np.asarray(points) * scale, k=1, distance_upper_bound=radius_m)
    return np.asarray(np.isfinite(d))


def floor_evidence(
    points_map: FloatArray,
    step_m: float,
    max_tan: float,
    radius_m: float = 0.3,
    min_neighbours: int = 6,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """One cloud's votes on its own floor points (module docstring): heights within one
    cloud are free of the odometry's height drift between clouds.

    For each floor point, its neighbours of the same cloud within ``radius_m`` in plan:
    *rough* when one differs in height by more than ``step_m`` plus what the steepest
    allowed slope explains over their distance (a step, a drop-off, a table over the
    floor), or when the least-squares plane through them is steeper than ``max_tan``;
    *smooth* when it has at least ``min_neighbours`` neighbours spread in both axes, and
    is not rough.

    :param points_map: (N, 3) the cloud's floor, one point per column (its mean height),
        map frame, m.
    :returns: ``(smooth (N,), rough (N,))``.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points_map, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    if n < min_neighbours + 1:
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    k = min(n, 20)
    d, idx = cKDTree(p[:, :2]).query(p[:, :2], k=k, distance_upper_bound=radius_m)
    ok = np.isfinite(d)
    idx = np.where(ok, idx, 0)
    q = p[idx]  # (N, k, 3)
    u = np.where(ok, q[:, :, 0] - p[:, None, 0], 0.0)
    v = np.where(ok, q[:, :, 1] - p[:, None, 1], 0.0)
    dz = np.where(ok, q[:, :, 2] - p[:, None, 2], 0.0)
    dist = np.where(ok, d, 0.0)
    rough = np.any(ok & (np.abs(dz) > step_m + max_tan * dist), axis=1)
    # the plane z = z0 + gx u + gy v through the neighbourhood (centred normal equations)
    m = ok.sum(axis=1).astype(np.float64)
    mu = np.maximum(m, 1.0)
    su, sv, sz = u.sum(1), v.sum(1), dz.sum(1)
    cuu = (u * u).sum(1) - su * su / mu
    cuv = (u * v).sum(1) - su * sv / mu
    cvv = (v * v).sum(1) - sv * sv / mu
    cuz = (u * dz).sum(1) - su * sz / mu
    cvz = (v * dz).sum(1) - sv * sz / mu
    det = cuu * cvv - cuv * cuv
    spread = (m >= min_neighbours) & (det > (0.05**2 * np.maximum(m, 1.0)) ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        gx = np.where(spread, (cvv * cuz - cuv * cvz) / np.where(spread, det, 1.0), 0.0)
        gy = np.where(spread, (cuu * cvz - cuv * cuz) / np.where(spread, det, 1.0), 0.0)
    steep = spread & (gx * gx + gy * gy > max_tan * max_tan)
    rough |= steep
    return spread & ~rough, rough


@njit(cache=True)
def _group_columns(keys, z, tol):  # type: ignore[no-untyped-def]
    # keys (N, 2) int64 sorted by (row, col) then z; consecutive points of one column
    # closer than tol in height form one group -> (row, col, mean z, count)
    n = keys.shape[0]
    out_rc = np.empty((n, 2), dtype=np.int64)
    out_z = np.empty(n)
    out_n = np.empty(n)
    g = -1
    for i in range(n):
        if (
            i == 0
            or keys[i, 0] != keys[i - 1, 0]
            or keys[i, 1] != keys[i - 1, 1]
            or z[i] - z[i - 1] > tol
        ):
            g += 1
            out_rc[g, 0] = keys[i, 0]
            out_rc[g, 1] = keys[i, 1]
            out_z[g] = 0.0
            out_n[g] = 0.0
        out_z[g] += z[i]
        out_n[g] += 1.0
    for j in range(g + 1):
        out_z[j] /= out_n[j]
    return out_rc[: g + 1], out_z[: g + 1], out_n[: g + 1]


@njit(cache=True)
def _merge_floors(zsum, cnt, cam, view, rc, z, n, tol, cap, camera, only_empty, view_z):  # type: ignore[no-untyped-def]
    # fold grouped floor observations into the per-column slots (module docstring); view
    # keeps the highest viewpoint (sensor z) a surface was seen from
    k_slots = zsum.shape[2]
    for i in range(rc.shape[0]):
        r = rc[i, 0]
        c = rc[i, 1]
        best = -1
        bd = tol
        for k in range(k_slots):
            if cnt[r, c, k] > 0.0:
                d = abs(zsum[r, c, k] / cnt[r, c, k] - z[i])
                if d < bd:
                    bd = d
                    best = k
        if best >= 0:
            if only_empty:
                continue
            zsum[r, c, best] += z[i] * n[i]
            cnt[r, c, best] += n[i]
            if cnt[r, c, best] > cap:
                zsum[r, c, best] *= cap / cnt[r, c, best]
                cnt[r, c, best] = cap
            if camera:
                cam[r, c, best] = True
                view[r, c, best] = max(view[r, c, best], view_z)
            continue
        slot = -1
        low = 1e30
        for k in range(k_slots):
            if cnt[r, c, k] <= 0.0:
                slot = k
                break
            if cnt[r, c, k] < low:
                low = cnt[r, c, k]
                slot = k
        if cnt[r, c, slot] > 0.0 and cnt[r, c, slot] >= n[i]:
            continue  # full: a weaker new surface does not displace a stronger one
        zsum[r, c, slot] = z[i] * n[i]
        cnt[r, c, slot] = n[i]
        cam[r, c, slot] = camera
        view[r, c, slot] = view_z if camera else -np.inf


@njit(cache=True)
def _assign_floors(mean, view, r0, c0, z0, step, w_z, eye, v_max, v_cost, overhead, safe, drift):  # type: ignore[no-untyped-def]
    # Dijkstra over the columns from (r0, c0) (module docstring, step 1): the level's floor
    # height per column (NaN on virtual ones), the height carried into the virtual
    # continuation (unknown to the level, NaN elsewhere), the path cost and the slot (-1:
    # the robot's own floor or virtual)
    h, w, k_slots = mean.shape
    A = np.full((h, w), np.nan)
    dist = np.full((h, w), np.inf)
    slot = np.full((h, w), -1, dtype=np.int64)
    depth = np.zeros((h, w), dtype=np.int64)  # > 0: virtual, columns past the last floor
    done = np.zeros((h, w), dtype=np.bool_)
    A[r0, c0] = z0
    dist[r0, c0] = 0.0
    heap = [(0.0, r0, c0)]
    while len(heap) > 0:
        d, r, c = heapq.heappop(heap)
        if done[r, c]:
            continue
        done[r, c] = True
        a = A[r, c]
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                nr = r + dr
                nc = c + dc
                if nr < 0 or nr >= h or nc < 0 or nc >= w or done[nr, nc]:
                    continue
                diag = dr != 0 and dc != 0
                ds = 1.4142135623730951 if diag else 1.0
                lim = step * ds
                if safe[r, c] and safe[nr, nc]:
                    lim += drift  # floors of one surface seen with different drift
                best = -1
                bd = lim
                blocked = False
                for k in range(k_slots):
                    m = mean[nr, nc, k]
                    if np.isnan(m):
                        continue
                    dz = abs(m - a)
                    if dz <= bd:
                        bd = dz
                        best = k
                    elif (m > a and m <= a + overhead) or (m < a and view[nr, nc, k] >= a + eye):
                        # a step up, or a drop-off seen from up here; a floor more than the
                        # robot's height above is overhead (the gallery over an underpass):
                        # this level's floor under it is simply not seen yet
                        blocked = True
                if best >= 0:
                    nd = d + ds + w_z * bd
                    if nd < dist[nr, nc]:
                        dist[nr, nc] = nd
                        A[nr, nc] = mean[nr, nc, best]
                        slot[nr, nc] = best
                        depth[nr, nc] = 0
                        heapq.heappush(heap, (nd, nr, nc))
                elif not blocked and depth[r, c] < v_max:
                    # nothing known of this level here (at most floors of a level below,
                    # seen from below): the level may continue, a few columns are kept for
                    # it (unknown) so that a level reached the long way round does not
                    # claim them
                    nd = d + ds * v_cost
                    if nd < dist[nr, nc]:
                        dist[nr, nc] = nd
                        A[nr, nc] = a
                        slot[nr, nc] = -1
                        depth[nr, nc] = depth[r, c] + 1
                        heapq.heappush(heap, (nd, nr, nc))
    virtual = depth > 0
    carried = np.full((h, w), np.nan)
    for r in range(h):
        for c in range(w):
            if virtual[r, c]:
                carried[r, c] = A[r, c]
                A[r, c] = np.nan
    return A, carried, dist, slot


@njit(cache=True)
def _seen_from(view, r, c, k, above_z):  # type: ignore[no-untyped-def]
    # was floor slot k of column (r, c) seen from a viewpoint above `above_z`?
    return k >= 0 and view[r, c, k] >= above_z


@njit(cache=True)
def _occupancy(  # type: ignore[no-untyped-def]
    A, carried, dist, slot, mean, view, obs_rc, obs_z, clear, robot_h, step, max_tan, res,
    fill, slope_w, eye, gap, safe, drift,
):  # fmt: skip
    # module docstring, steps 2-3; returns int8 grid values
    h, w, k_slots = mean.shape
    out = np.full((h, w), -1, dtype=np.int8)
    occ = np.zeros((h, w), dtype=np.bool_)
    # a short gap of the level between its floors on both sides (the cameras' blind zone
    # in front of the robot, which it never sees from close by) is floor, at the height
    # interpolated between the two sides: they were often seen at different times, with
    # different odometry height drift, and the height carried from one side would make a
    # step (or put floor-level clutter above the clearance) where the other side begins
    A = A.copy()
    for r in range(h):
        for c in range(w):
            z = carried[r, c]
            if np.isnan(z):
                continue
            for dr, dc in ((0, 1), (1, 0)):
                ok = 0
                zs = 0.0
                ks = 0.0
                for sgn in (-1, 1):
                    for k in range(1, gap + 1):
                        rr = r + sgn * k * dr
                        cc = c + sgn * k * dc
                        if rr < 0 or rr >= h or cc < 0 or cc >= w:
                            break
                        b = A[rr, cc] if np.isnan(carried[rr, cc]) else np.nan
                        if not np.isnan(b):
                            if abs(b - z) <= step * k:
                                ok += 1
                                # weight of a side: the other side's distance
                                zs = b if ok == 1 else zs
                                ks = k if ok == 1 else ks
                                if ok == 2:
                                    zs = zs + (b - zs) * ks / (ks + k)
                            break
                if ok == 2:
                    A[r, c] = zs
                    break
    # between neighbouring floors of the level more than a step apart, the one further from
    # the robot is not on its level: a wall if it is higher, a drop-off if it is lower and
    # was seen from up here, else unknown (the floor above it may simply not be seen yet)
    level = A.copy()
    for r in range(h):
        for c in range(w):
            a = A[r, c]
            if np.isnan(a):
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    if dr == 0 and dc == 0:
                        continue
                    rr = r + dr
                    cc = c + dc
                    if rr < 0 or rr >= h or cc < 0 or cc >= w:
                        continue
                    b = A[rr, cc]
                    lim = step * (1.4142135623730951 if dr != 0 and dc != 0 else 1.0)
                    if safe[r, c] and safe[rr, cc]:
                        lim += drift
                    if np.isnan(b) or abs(b - a) <= lim or dist[rr, cc] < dist[r, c]:
                        continue
                    if b > a or _seen_from(view, rr, cc, slot[rr, cc], a + eye):
                        occ[rr, cc] = True
                    else:
                        level[rr, cc] = np.nan
    # the level's floor for columns without one (walls): nearest assigned, `fill` rounds;
    # where the neighbours' floors are more than a step apart (a wall between a gallery and
    # the corridor below it) the lowest and the highest are kept apart, not averaged: an
    # average half-way up would put the gallery's slab into the robot's height band
    lo = level.copy()
    hi = level.copy()
    for _ in range(fill):
        nlo = lo.copy()
        nhi = hi.copy()
        for r in range(h):
            for c in range(w):
                if not np.isnan(lo[r, c]):
                    continue
                s = 0.0
                n = 0
                vmin = np.inf
                vmax = -np.inf
                split = False
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    rr = r + dr
                    cc = c + dc
                    if 0 <= rr < h and 0 <= cc < w and not np.isnan(lo[rr, cc]):
                        s += lo[rr, cc]
                        n += 1
                        vmin = min(vmin, lo[rr, cc])
                        vmax = max(vmax, hi[rr, cc])
                        split = split or hi[rr, cc] != lo[rr, cc]
                if n > 0:
                    if split or vmax - vmin > step:
                        nlo[r, c] = vmin
                        nhi[r, c] = vmax
                    else:
                        nlo[r, c] = s / n
                        nhi[r, c] = s / n
        lo = nlo
        hi = nhi
    for i in range(obs_rc.shape[0]):
        r = obs_rc[i, 0]
        c = obs_rc[i, 1]
        if r < 0 or r >= h or c < 0 or c >= w or np.isnan(lo[r, c]):
            continue
        for a in (lo[r, c], hi[r, c]):
            dz = obs_z[i] - a
            if dz > clear and dz <= robot_h:
                occ[r, c] = True
    for r in range(h):
        for c in range(w):
            a = level[r, c]
            if np.isnan(a):
                continue
            for k in range(k_slots):
                m = mean[r, c, k]
                if not np.isnan(m):
                    dz = m - a
                    if safe[r, c] and dz <= step + drift:
                        continue  # the same floor seen with another drift (a table is rough)
                    if dz > clear and dz <= robot_h:
                        occ[r, c] = True  # another floor in the band: a table, a shelf
            # slope: least-squares plane through the level's floor within +-slope_w columns
            # (about the robot's size: one noisy column does not make a ramp steep); only
            # where the window holds the surface on both sides of the column along both
            # axes: at the edge of what was seen (the crest of a ramp seen from its foot)
            # a one-sided fit is an extrapolation from two noisy rows, and its flicker over
            # the limit sealed the ramp's top frontier off (levels seed 9); a steep ramp's
            # interior columns are two-sided and blocked. Skipped where the clouds saw the
            # floor smooth (drift_safe): the merged heights of two passes are no slope
            sxx = sxy = syy = sx = sy = sz = sxz = syz = 0.0
            n_pts = 0
            sides = 0
            for dr in range(-slope_w, slope_w + 1):
                for dc in range(-slope_w, slope_w + 1):
                    rr = r + dr
                    cc = c + dc
                    if rr < 0 or rr >= h or cc < 0 or cc >= w or np.isnan(level[rr, cc]):
                        continue
                    dz = level[rr, cc] - a
                    if abs(dz) > step * max(abs(dr), abs(dc)):
                        continue  # not the same surface
                    u = dc * res
                    v = dr * res
                    sides |= (1 if dc < 0 else 0) | (2 if dc > 0 else 0)
                    sides |= (4 if dr < 0 else 0) | (8 if dr > 0 else 0)
                    sxx += u * u
                    sxy += u * v
                    syy += v * v
                    sx += u
                    sy += v
                    sz += dz
                    sxz += u * dz
                    syz += v * dz
                    n_pts += 1
            gx = 0.0
            gy = 0.0
            if n_pts >= 6 and sides == 15 and not safe[r, c]:
                # centred normal equations of z = z0 + gx u + gy v
                cxx = sxx - sx * sx / n_pts
                cxy = sxy - sx * sy / n_pts
                cyy = syy - sy * sy / n_pts
                cxz = sxz - sx * sz / n_pts
                cyz = syz - sy * sz / n_pts
                det = cxx * cyy - cxy * cxy
                if det > 1e-12:
                    gx = (cyy * cxz - cxy * cyz) / det
                    gy = (cxx * cyz - cxy * cxz) / det
            if gx * gx + gy * gy > max_tan * max_tan:
                occ[r, c] = True
            # a neighbour whose floors are all of other heights: a wall or step up, or a
            # drop-off seen from up here; unknown otherwise. A floor within a step of this
            # one is not of another height: the column was claimed by another level's
            # virtual continuation (a gallery's, over an underpass) and stays unknown
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    if dr == 0 and dc == 0:
                        continue
                    rr = r + dr
                    cc = c + dc
                    if rr < 0 or rr >= h or cc < 0 or cc >= w or not np.isnan(A[rr, cc]):
                        continue
                    lim = step * (1.4142135623730951 if dr and dc else 1.0)
                    if safe[r, c] and safe[rr, cc]:
                        lim += drift
                    for k in range(k_slots):
                        m = mean[rr, cc, k]
                        if np.isnan(m) or abs(m - a) <= lim:
                            continue
                        if (m > a and m <= a + robot_h) or (
                            m < a and _seen_from(view, rr, cc, k, a + eye)
                        ):
                            occ[rr, cc] = True
                            break
    for r in range(h):
        for c in range(w):
            if occ[r, c]:
                out[r, c] = 100
            elif not np.isnan(level[r, c]):
                out[r, c] = 0
    return out


@dataclass(slots=True)
class LevelProjection:
    """The 2D map at the robot's level (`LevelMap.project`).

    :param grid: -1 unknown / 0 free / 100 occupied, map frame, the floor map's columns.
    :param floor_m: (H, W) the level's floor height per column (NaN: not on the level).
    :param robot_floor_m: the floor height the projection started from.
    """

    grid: GridMap
    floor_m: FloatArray
    robot_floor_m: float

    def floor_at(self, xy: tuple[float, float]) -> float:
        """The level's floor height in the column of ``xy`` (map frame, m); NaN outside
        the grid or where the column holds no floor of the level."""
        rc = self.grid.world_to_cell(np.asarray(xy, dtype=np.float64).reshape(1, 2))
        if not bool(self.grid.in_bounds(rc)[0]):
            return math.nan
        return float(self.floor_m[rc[0, 0], rc[0, 1]])


def on_level(
    projection: LevelProjection,
    xy: FloatArray,
    z_m: FloatArray,
    band_m: float,
    radius_m: float = 0.0,
) -> NDArray[np.bool_]:
    """Which of the points ``xy`` (N, 2) at heights ``z_m`` (N,) stand on the level of
    ``projection``: within ``band_m`` of its floor in their column (map frame, m). False
    outside the grid and where the column holds no floor of the level (a point under a
    gallery is not on the gallery's level, whose walls stand above it).

    With ``radius_m`` > 0 also every column of the level within ``radius_m`` must be within
    ``band_m``: next to where the projection passes from one level to another (the columns
    of a gallery over a corridor that the projection gives the corridor's floor) the 2D map
    marks the edge between the two as a wall, which a point on either floor stood beside;
    such a point is not judged on this map."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z_m, dtype=np.float64).reshape(-1)
    grid = projection.grid
    cells = grid.world_to_cell(p)
    inside = grid.in_bounds(cells)
    floor = np.full(len(p), np.nan)
    floor[inside] = projection.floor_m[cells[inside, 0], cells[inside, 1]]
    with np.errstate(invalid="ignore"):
        on = np.asarray(np.abs(floor - z) <= band_m)
    n = math.ceil(radius_m / grid.resolution_m)
    if n > 0 and on.any():
        d = np.arange(-n, n + 1)
        dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
        disc = np.hypot(dr, dc) * grid.resolution_m <= radius_m
        h, w = projection.floor_m.shape
        rr = np.clip(cells[on, 0][:, None] + dr[disc][None, :], 0, h - 1)
        cc = np.clip(cells[on, 1][:, None] + dc[disc][None, :], 0, w - 1)
        near = projection.floor_m[rr, cc]  # (M, K)
        with np.errstate(invalid="ignore"):
            other = np.abs(near - z[on][:, None]) > band_m  # NaN: no floor, not other
        on[np.flatnonzero(on)[other.any(axis=1)]] = False
    return on


class LevelMap:
    """OctoMap + floor map + obstacle voxels of a multi-level world (module docstring).

    :param config: mapping parameters (resolution, inverse sensor model, floor normals,
        robot height, step height, incline, clearance).
    """

    def __init__(self, config: MappingConfig) -> None:
        import pyoctomap

        self.config = config
        self.resolution_m = float(config.octomap_resolution_m)
        self.tree = pyoctomap.OcTree(self.resolution_m)
        self.tree.setProbHit(config.octomap_prob_hit)
        self.tree.setProbMiss(config.octomap_prob_miss)
        self.tree.setClampingThresMin(config.octomap_clamp_min)
        self.tree.setClampingThresMax(config.octomap_clamp_max)
        self._obstacles = np.zeros((0, 3), dtype=np.int64)  # voxel keys (non-floor hits)
        self._occupied = np.zeros((0, 3), dtype=np.int64)  # voxel keys (every hit)
        self._origin = np.zeros(2)  # floor map origin (x, y), m
        self._zsum = np.zeros((0, 0, FLOOR_SLOTS))
        self._cnt = np.zeros((0, 0, FLOOR_SLOTS))
        self._cam = np.zeros((0, 0, FLOOR_SLOTS), dtype=bool)
        self._view = np.zeros((0, 0, FLOOR_SLOTS))  # highest viewpoint z of each surface
        # per column, clouds that saw its floor smooth / rough (`floor_evidence`)
        self._smooth = np.zeros((0, 0), dtype=np.int32)
        self._rough = np.zeros((0, 0), dtype=np.int32)
        self._dirty_inner = False
        self.clouds_inserted = 0
        self.version = 0

    # --- floor map storage -------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return int(self._zsum.shape[0]), int(self._zsum.shape[1])

    def _cells(self, xy: FloatArray) -> NDArray[np.int64]:
        """(N, 2) map points -> (N, 2) ``(row, col)`` of the floor map."""
        rc = np.floor((np.asarray(xy)[:, ::-1] - self._origin[::-1]) / self.resolution_m)
        return rc.astype(np.int64)

    def _ensure(self, xy: FloatArray) -> None:
        """Grow the floor map's arrays to hold the points ``xy`` (N, 2)."""
        if xy.shape[0] == 0:
            return
        res = self.resolution_m
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        h, w = self.shape
        cur_lo = self._origin
        cur_hi = self._origin + np.array([w, h]) * res
        if h and w and np.all(lo >= cur_lo) and np.all(hi < cur_hi):
            return
        if h and w:
            new_lo = np.minimum(cur_lo, np.floor((lo - GROW_MARGIN_M) / res) * res)
            new_hi = np.maximum(cur_hi, np.ceil((hi + GROW_MARGIN_M) / res) * res)
        else:
            new_lo = np.floor((lo - GROW_MARGIN_M) / res) * res
            new_hi = np.ceil((hi + GROW_MARGIN_M) / res) * res
        nw, nh = (np.round((new_hi - new_lo) / res)).astype(int)
        off = np.round((cur_lo - new_lo) / res).astype(int)
        zs = np.zeros((nh, nw, FLOOR_SLOTS))
        cn = np.zeros((nh, nw, FLOOR_SLOTS))
        ca = np.zeros((nh, nw, FLOOR_SLOTS), dtype=bool)
        vw = np.full((nh, nw, FLOOR_SLOTS), -np.inf)
        sm = np.zeros((nh, nw), dtype=np.int32)
        ro = np.zeros((nh, nw), dtype=np.int32)
        if h and w:
            sm[off[1] : off[1] + h, off[0] : off[0] + w] = self._smooth
            ro[off[1] : off[1] + h, off[0] : off[0] + w] = self._rough
            zs[off[1] : off[1] + h, off[0] : off[0] + w] = self._zsum
            cn[off[1] : off[1] + h, off[0] : off[0] + w] = self._cnt
            ca[off[1] : off[1] + h, off[0] : off[0] + w] = self._cam
            vw[off[1] : off[1] + h, off[0] : off[0] + w] = self._view
        self._zsum, self._cnt, self._cam, self._view, self._origin = zs, cn, ca, vw, new_lo
        self._smooth, self._rough = sm, ro

    def _add_floor(
        self,
        points_map: FloatArray,
        camera: bool,
        only_empty: bool = False,
        view_z: float = -math.inf,
    ) -> None:
        if points_map.shape[0] == 0:
            return
        self._ensure(points_map[:, :2])
        rc = self._cells(points_map[:, :2])
        z = points_map[:, 2]
        order = np.lexsort((z, rc[:, 1], rc[:, 0]))
        grc, gz, gn = _group_columns(
            np.ascontiguousarray(rc[order]),
            np.ascontiguousarray(z[order]),
            0.5 * self.config.step_height_m + 0.05,
        )
        _merge_floors(
            self._zsum, self._cnt, self._cam, self._view, grc, gz, gn, 0.15, FLOOR_COUNT_CAP,
            camera, only_empty, float(view_z),
        )  # fmt: skip

    def _add_evidence(self, floor_map: FloatArray) -> None:
        """One cloud's votes (`floor_evidence`) on the columns it saw floor in, judged on
        its mean floor height per column; a column whose floor points span more than a
        step (two floors: a table over the floor) is rough. The floor map already holds
        the columns (`_add_floor` grew it)."""
        if floor_map.shape[0] == 0:
            return
        cfg = self.config
        res = self.resolution_m
        w = self.shape[1]
        rc = self._cells(floor_map[:, :2])
        flat = rc[:, 0] * w + rc[:, 1]
        cells, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
        z = floor_map[:, 2]
        zmean = np.bincount(inverse, weights=z) / counts
        zmin = np.full(len(cells), np.inf)
        zmax = np.full(len(cells), -np.inf)
        np.minimum.at(zmin, inverse, z)
        np.maximum.at(zmax, inverse, z)
        centres = np.column_stack(
            [
                self._origin[0] + (cells % w + 0.5) * res,
                self._origin[1] + (cells // w + 0.5) * res,
                zmean,
            ]
        )
        smooth, rough = floor_evidence(
            centres, cfg.step_height_m, math.tan(math.radians(cfg.max_incline_deg))
        )
        rough |= zmax - zmin > cfg.step_height_m
        self._smooth.reshape(-1)[cells[smooth & ~rough]] += 1
        self._rough.reshape(-1)[cells[rough]] += 1

    def drift_safe(self) -> NDArray[np.bool_]:
        """(H, W) columns whose floor the clouds saw smooth: at least one smooth vote and
        at most a quarter as many rough ones (a stray return at a wall's foot does not
        void a corridor's evidence; a step is seen rough by every cloud seeing both sides)."""
        return np.asarray((self._smooth > 0) & (4 * self._rough <= self._smooth))

    def floor_means(self) -> FloatArray:
        """(H, W, FLOOR_SLOTS) mean heights of the floor surfaces, NaN in empty slots."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._cnt > 0, self._zsum / np.maximum(self._cnt, 1e-12), np.nan)

    def floor_surfaces_xyz(self, camera_only: bool = True) -> FloatArray:
        """(M, 3) centre and height of every floor surface (column centre x, y; mean z)."""
        m = self.floor_means()
        keep = np.isfinite(m) & (self._cam if camera_only else True)
        r, c, _ = np.nonzero(keep)
        res = self.resolution_m
        return np.column_stack(
            [self._origin[0] + (c + 0.5) * res, self._origin[1] + (r + 0.5) * res, m[keep]]
        )

    # --- insertion ----------------------------------------------------------------------
    def add_footprint(self, T_map_base: Pose3, radius_m: float) -> None:
        """The floor under the robot (a disk of ``radius_m``) at its height, where no floor
        at that height is known yet."""
        res = self.resolution_m
        g = np.arange(-radius_m, radius_m + 1e-9, res)
        u, v = np.meshgrid(g, g)
        disk = np.column_stack([u.ravel(), v.ravel()])
        disk = disk[np.hypot(disk[:, 0], disk[:, 1]) <= radius_m]
        pts = T_map_base.transform_points(np.column_stack([disk, np.zeros(len(disk))]))
        self._add_floor(pts, camera=False, only_empty=True)
        self.version += 1

    def insert_cloud(
        self, T_map_base: Pose3, cloud_base: FloatArray, sensor_base: FloatArray
    ) -> int:
        """Integrate one depth cloud taken at ``T_map_base`` (6D).

        :param sensor_base: (3,) the beams' origin in the base frame, m.
        :returns: points inserted (after downsampling and range cut).
        """
        cfg = self.config
        R = T_map_base.rotation()
        pts, floor, _ = classify_floor(
            finite_points(cloud_base),
            np.asarray(sensor_base, dtype=np.float64),
            R,
            self.resolution_m,
            cfg.normal_radius_m,
            cfg.floor_normal_min_z,
        )
        return self.insert_classified(T_map_base, pts, floor, sensor_base)

    def insert_classified(
        self,
        T_map_base: Pose3,
        points_base: FloatArray,
        floor: NDArray[np.bool_],
        sensor_base: FloatArray,
    ) -> int:
        """`insert_cloud` for points already downsampled and classified (a rebuild)."""
        if points_base.shape[0] == 0:
            return 0
        s = np.asarray(sensor_base, dtype=np.float64)
        rng = np.linalg.norm(points_base - s[None, :], axis=1)
        keep = rng <= self.config.octomap_max_range_m
        pts, floor = points_base[keep], floor[keep]
        if pts.shape[0] == 0:
            return 0
        pm = np.ascontiguousarray(T_map_base.transform_points(pts))
        origin = T_map_base.transform_points(s[None, :])[0]
        self.tree.insertPointCloud(
            pm, origin, max_range=self.config.octomap_max_range_m + self.resolution_m,
            lazy_eval=True,
        )  # fmt: skip
        self._dirty_inner = True
        self._add_floor(pm[floor], camera=True, view_z=float(origin[2]))
        self._add_evidence(pm[floor])
        hits = pm[~floor]
        hits = hits[
            ~floor_level(hits, pm[floor], self.config.obstacle_clearance_m, 2 * self.resolution_m)
        ]
        self._obstacles = self._requery(self._obstacles, hits, pm, origin)
        self._occupied = self._requery(self._occupied, pm, pm, origin)
        self.clouds_inserted += 1
        self.version += 1
        return int(pm.shape[0])

    def _requery(
        self, old: NDArray[np.int64], hits: FloatArray, all_pts: FloatArray, origin: FloatArray
    ) -> NDArray[np.int64]:
        """Voxel keys ``old`` believed occupied, updated after an insertion: the voxels of
        ``hits`` and the old ones the beams may have crossed, re-queried in the tree."""
        res = self.resolution_m
        cur = np.floor(hits / res).astype(np.int64)
        # beams pass only inside the box of the origin and the points: the voxels believed
        # occupied there are re-queried (a beam may have cleared them)
        lo = np.minimum(all_pts.min(axis=0), origin) - res
        hi = np.maximum(all_pts.max(axis=0), origin) + res
        centres = (old + 0.5) * res
        inside = np.all((centres >= lo) & (centres <= hi), axis=1)
        cand = unique_rows(np.vstack([cur, old[inside]]))
        if cand.shape[0] == 0:
            return old
        labels = np.asarray(self.tree.getLabels(np.ascontiguousarray((cand + 0.5) * res)))
        return np.vstack([old[~inside], cand[labels == 1]])

    def update_inner(self) -> None:
        if self._dirty_inner:
            self.tree.updateInnerOccupancy()
            self._dirty_inner = False

    def occupied_voxels(self) -> FloatArray:
        """(M, 3) centres of the OctoMap's occupied voxels (floors included), map frame,
        kept in step with the tree (localization casts its rays in them)."""
        return np.asarray((self._occupied + 0.5) * self.resolution_m, dtype=np.float64)

    def floor_heights_at(self, xy: FloatArray, z: FloatArray) -> FloatArray:
        """(N,) the floor of column ``xy[i]`` nearest to ``z[i]`` (any observed), NaN where
        the column has none."""
        h, w = self.shape
        out = np.full(len(xy), np.nan)
        if not (h and w) or len(xy) == 0:
            return out
        rc = self._cells(np.asarray(xy)[:, :2])
        ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        m = self.floor_means()[rc[ok, 0], rc[ok, 1]]  # (K, slots)
        d = np.abs(m - np.asarray(z)[ok][:, None])
        d = np.where(np.isnan(d), np.inf, d)
        k = np.argmin(d, axis=1)
        best = m[np.arange(len(k)), k]
        out[ok] = np.where(np.isfinite(d[np.arange(len(k)), k]), best, np.nan)
        return out

    def obstacle_voxels(self) -> FloatArray:
        """(M, 3) centres of the obstacle voxels, map frame."""
        return np.asarray((self._obstacles + 0.5) * self.resolution_m, dtype=np.float64)

    # --- queries ------------------------------------------------------------------------
    def floor_under(self, x: float, y: float, z: float, within_m: float = 0.3) -> float:
        """Height of the camera-observed floor of column (x, y) nearest to ``z`` (within
        ``within_m``), or NaN."""
        h, w = self.shape
        if not (h and w):
            return math.nan
        r, c = self._cells(np.array([[x, y]]))[0]
        if not (0 <= r < h and 0 <= c < w):
            return math.nan
        best, bd = math.nan, within_m
        for k in range(FLOOR_SLOTS):
            if self._cnt[r, c, k] > 0 and self._cam[r, c, k]:
                m = self._zsum[r, c, k] / self._cnt[r, c, k]
                if abs(m - z) <= bd:
                    best, bd = float(m), abs(m - z)
        return best

    def near_floor(self, points_map: FloatArray, tol_m: float) -> NDArray[np.bool_]:
        """(N,) points within ``tol_m`` of a known floor of their column (e.g. a lidar beam
        that hit the ramp rising in front of the robot)."""
        out = np.zeros(points_map.shape[0], dtype=bool)
        h, w = self.shape
        if not (h and w) or points_map.shape[0] == 0:
            return out
        rc = self._cells(points_map[:, :2])
        ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        m = self.floor_means()[rc[ok, 0], rc[ok, 1]]  # (K, slots)
        d = np.abs(m - points_map[ok, 2][:, None])
        out[ok] = np.any(d <= tol_m, axis=1)
        return out

    def project(self, robot_xyz: FloatArray) -> LevelProjection:
        """The 2D map at the level of a robot whose base is at ``robot_xyz`` (module
        docstring); the grid covers the floor map."""
        cfg = self.config
        res = self.resolution_m
        x, y, z = (float(v) for v in robot_xyz)
        self._ensure(np.array([[x, y]]))
        r0, c0 = self._cells(np.array([[x, y]]))[0]
        mean = self.floor_means()
        safe = self.drift_safe()
        z0 = self.floor_under(x, y, z, within_m=0.3)
        z0 = z if math.isnan(z0) else z0
        A, carried, dist, slot = _assign_floors(
            mean, self._view, int(r0), int(c0), float(z0), cfg.step_height_m, CLIMB_COST,
            EYE_ABOVE_M, VIRTUAL_COLUMNS, 1.5, cfg.robot_height_m, safe, DRIFT_M,
        )  # fmt: skip
        keys = self._obstacles
        off = np.round(self._origin / res).astype(np.int64)  # the origin is on the voxel grid
        obs_rc = np.column_stack([keys[:, 1] - off[1], keys[:, 0] - off[0]])
        obs_z = (keys[:, 2] + 0.5) * res
        data = _occupancy(
            A,
            carried,
            dist,
            slot,
            mean,
            self._view,
            np.ascontiguousarray(obs_rc.reshape(-1, 2)),
            np.ascontiguousarray(obs_z, dtype=np.float64),
            cfg.obstacle_clearance_m,
            cfg.robot_height_m,
            cfg.step_height_m,
            math.tan(math.radians(cfg.max_incline_deg)),
            res,
            3,
            max(1, round(0.25 / res)),
            EYE_ABOVE_M,
            max(1, round(cfg.floor_gap_m / res)),
            safe,
            DRIFT_M,
        )
        grid = GridMap(data, res, (float(self._origin[0]), float(self._origin[1])))
        return LevelProjection(grid, A, float(z0))

    def insert_model(self, points_map: FloatArray, normals_map: FloatArray) -> None:
        """A known 3D model as the map (depth-camera paper IV: "we sketched the structure in
        a 3D CAD software and converted it to an OctoMap"): surface samples ``points_map``
        (N, 3) with their outward normals are occupied voxels; those facing up are floors,
        known from every viewpoint."""
        pts = np.ascontiguousarray(points_map, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] == 0:
            return
        floor = np.asarray(normals_map)[:, 2] >= self.config.floor_normal_min_z
        self.tree.updateNodes(pts, True)
        self._dirty_inner = True
        keys = unique_rows(np.floor(pts / self.resolution_m).astype(np.int64))
        self._occupied = unique_rows(np.vstack([self._occupied, keys]))
        obst = unique_rows(np.floor(pts[~floor] / self.resolution_m).astype(np.int64))
        self._obstacles = unique_rows(np.vstack([self._obstacles, obst]))
        self._add_floor(pts[floor], camera=True, view_z=math.inf)
        self.version += 1

    def memory_bytes(self) -> int:
        return int(self.tree.memoryUsage()) + int(
            self._zsum.nbytes
            + self._cnt.nbytes
            + self._cam.nbytes
            + self._obstacles.nbytes
            + self._occupied.nbytes
        )

    def write(self, path: object) -> None:
        """The OctoMap as a binary ``.bt`` file."""
        self.update_inner()
        self.tree.writeBinary(str(path).encode())


def warmup() -> None:
    """Compile (or load from the numba cache) the kernels on a tiny map."""
    mean = np.full((3, 3, FLOOR_SLOTS), np.nan)
    mean[:, :, 0] = 0.0
    view = np.zeros_like(mean)
    safe = np.zeros((3, 3), dtype=np.bool_)
    A, carried, dist, slot = _assign_floors(
        mean, view, 1, 1, 0.0, 0.1, CLIMB_COST, 0.2, 3, 1.5, 0.5, safe, DRIFT_M
    )
    _occupancy(
        A, carried, dist, slot, mean, view, np.zeros((1, 2), np.int64), np.zeros(1), 0.1, 0.5,
        0.1, 0.3, 0.1, 1, 2, 0.2, 3, safe, DRIFT_M,
    )  # fmt: skip
    keys = np.zeros((2, 2), dtype=np.int64)
    _group_columns(keys, np.zeros(2), 0.1)


@dataclass(slots=True)
class PreparedCloud3D:
    """A keyframe cloud as the level map uses it: voxel means (base frame, float32) and
    their floor labels; kept in memory for rebuilds after SLAM corrections."""

    points_base: NDArray[np.float32]
    floor: NDArray[np.bool_]


class LevelMapper:
    """What the world model does on levels (6D keyframes, the 3D map, its projection).

    - keyframe height: the odometry's z plus an offset that locks the robot to the floor
      it mapped before: when the column under the robot holds a camera-observed floor
      within 0.25 m of the estimate, ``floor_lock_gain`` of the difference is added (the
      IMU's pitch bias makes the odometry's z drift; on a revisit the map holds it);
    - roll and pitch from the IMU (gravity-referenced);
    - clouds: floor told by normals (`classify_floor`); the virtual scan and the OctoMap's
      obstacles use the rest, so a ramp in front of the robot is not a wall;
    - lidar beams ending on a known floor (the ramp rising into the scan plane) are invalid;
    - the projection (`LevelMap.project`) at the robot's current 6D pose.

    :param mapping: mapping parameters.
    :param sensor_base: (3,) origin of the depth beams in the base frame, m.
    :param robot_radius_m: the footprint added to the floor map under the robot.
    :param lidar_height_m: height of the lidar's scan plane in the base frame, m.
    """

    floor_lock_gain = 0.5

    def __init__(
        self,
        mapping: MappingConfig,
        sensor_base: FloatArray,
        robot_radius_m: float,
        lidar_height_m: float = 0.3,
    ) -> None:
        self.mapping = mapping
        self.lidar_height_m = float(lidar_height_m)
        self.sensor_base = np.asarray(sensor_base, dtype=np.float64)
        self.robot_radius_m = float(robot_radius_m)
        self.map = LevelMap(mapping)
        self._clouds: dict[int, PreparedCloud3D] = {}
        self._poses: dict[int, Pose3] = {}  # the poses the map was built with
        self.z_offset_m = 0.0
        self.rebuilds = 0
        self._last_odom_z = 0.0
        self._last_kf_z = 0.0
        self._imu = (0.0, 0.0)

    # --- per observation ----------------------------------------------------------------
    def observe(self, obs: Observation) -> None:
        """Remember the latest 3D odometry and IMU (for `pose3`)."""
        if obs.odom_z_m is not None:
            self._last_odom_z = float(obs.odom_z_m)
        if obs.imu is not None:
            self._imu = (float(obs.imu.roll_rad), float(obs.imu.pitch_rad))

    def height_now(self) -> float:
        """The base's height in the map frame now, m."""
        return self._last_odom_z + self.z_offset_m

    def attitude_now(self) -> tuple[float, float]:
        return self._imu

    def prepare(
        self, obs: Observation, cloud: FloatArray
    ) -> tuple[PreparedCloud3D, NDArray[np.bool_]]:
        """Classify a keyframe's cloud: the prepared cloud and the floor mask of ``cloud``."""
        roll, pitch = (obs.imu.roll_rad, obs.imu.pitch_rad) if obs.imu is not None else (0.0, 0.0)
        R = Pose3(roll=roll, pitch=pitch).rotation()
        pts, floor, inverse = classify_floor(
            cloud,
            self.sensor_base,
            R,
            self.map.resolution_m,
            self.mapping.normal_radius_m,
            self.mapping.floor_normal_min_z,
        )
        return PreparedCloud3D(pts.astype(np.float32), floor), floor[inverse]

    def keyframe_pose(self, obs: Observation, T_map_base_planar: Any) -> Pose3:
        """The 6D pose of a new keyframe at the planar map pose ``T_map_base_planar``
        (height locked to the mapped floor, see the class docstring)."""
        z = (0.0 if obs.odom_z_m is None else float(obs.odom_z_m)) + self.z_offset_m
        x, y = T_map_base_planar.x, T_map_base_planar.y
        floor = self.map.floor_under(x, y, z, within_m=0.25)
        if math.isfinite(floor):
            dz = self.floor_lock_gain * (floor - z)
            self.z_offset_m += dz
            z += dz
        roll, pitch = (obs.imu.roll_rad, obs.imu.pitch_rad) if obs.imu is not None else (0.0, 0.0)
        return Pose3.from_pose2(T_map_base_planar, z, roll, pitch)

    def filter_scan(self, scan: LaserScan, T_map_base: Pose3) -> LaserScan:
        """The lidar scan as a level robot would see it: endpoints levelled with the roll
        and pitch (on a 15 degree ramp a wall ahead is 3.5 % nearer than its range), beams
        that end on a known floor (the ramp rising into the scan plane, the floor behind
        the robot on a ramp) invalid (NaN).

        :param scan: base frame, its plane at ``lidar_height_m``.
        :returns: a scan whose bearings and ranges are the levelled endpoints' (horizontal).
        """
        r = np.asarray(scan.ranges_m, dtype=np.float64)
        a = np.asarray(scan.angles_rad, dtype=np.float64)
        ok = np.isfinite(r)
        if not ok.any():
            return scan
        pts = np.column_stack(
            [r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]), np.full(ok.sum(), self.lidar_height_m)]
        )
        hit = self.map.near_floor(T_map_base.transform_points(pts), 0.08)
        level = pts @ Pose3(roll=T_map_base.roll, pitch=T_map_base.pitch).rotation().T
        ang, rng = a.copy(), r.copy()
        idx = np.flatnonzero(ok)
        ang[idx] = np.arctan2(level[:, 1], level[:, 0])
        rng[idx] = np.hypot(level[:, 0], level[:, 1])
        rng[idx[hit]] = np.nan
        return LaserScan(ang, rng, scan.range_min_m, scan.range_max_m)

    def insert(
        self, kid: int, T_map_base: Pose3, prepared: PreparedCloud3D | None, first: bool
    ) -> None:
        """Add keyframe ``kid``: its footprint (and the start disk) and its cloud."""
        if first and self.mapping.start_floor_radius_m > 0:
            self.map.add_footprint(T_map_base, self.mapping.start_floor_radius_m)
        self.map.add_footprint(T_map_base, self.robot_radius_m)
        self._poses[kid] = T_map_base
        self._last_kf_z = T_map_base.z
        if prepared is not None and prepared.points_base.shape[0]:
            self._clouds[kid] = prepared
            self.map.insert_classified(
                T_map_base,
                prepared.points_base.astype(np.float64),
                prepared.floor,
                self.sensor_base,
            )

    # --- rebuild after SLAM moved keyframes ----------------------------------------------
    def needs_rebuild(self, poses: dict[int, Pose3], threshold_m: float) -> bool:
        for kid, p in poses.items():
            q = self._poses.get(kid)
            if q is None:
                continue
            d = math.hypot(p.x - q.x, p.y - q.y) + 4.0 * abs(
                math.remainder(p.yaw - q.yaw, 2 * math.pi)
            )
            if d > threshold_m:
                return True
        return False

    def rebuild(self, poses: dict[int, Pose3]) -> None:
        """Re-insert every keyframe at ``poses`` (id -> 6D map pose) into a fresh map."""
        self.map = LevelMap(self.mapping)
        first = True
        for kid in sorted(poses):
            p = poses[kid]
            if first and self.mapping.start_floor_radius_m > 0:
                self.map.add_footprint(p, self.mapping.start_floor_radius_m)
                first = False
            self.map.add_footprint(p, self.robot_radius_m)
            c = self._clouds.get(kid)
            if c is not None:
                self.map.insert_classified(
                    p, c.points_base.astype(np.float64), c.floor, self.sensor_base
                )
        self._poses = dict(poses)
        self.rebuilds += 1

    def project(self, T_map_base: Pose3) -> LevelProjection:
        return self.map.project(np.array([T_map_base.x, T_map_base.y, T_map_base.z]))
