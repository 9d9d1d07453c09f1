"""Depth-camera rays cast against a flat world's extruded grid, one plan-view ray a column.

A flat world (`World` without terrain or dynamic obstacles) is its ground-truth grid's wall
cells extruded from the floor (z = 0) to ``wall_height_m``, over a floor covering the grid
(`world.extrude_walls`). A level camera (pitch 0) sends every ray of one image column along
the same horizontal direction from the same origin: in plan view they are one ray, and the
first wall cell it enters is where each of them meets the walls, unless it reaches the
floor first (going down) or passes over the walls (going up: above ``wall_height_m`` before
it gets there, it never comes down). So a depth frame of 2 x 160 x 120 rays needs 320
plan-view traversals of the grid (exact cell stepping) and O(1) work a pixel, instead of
38,400 rays through Embree's BVH: the same geometry and rays (the sensor is unchanged),
distances within float32 rounding of Embree's (a test compares them on the worlds).

Rays are grouped once (`column_groups`): rays with the same origin and horizontal
direction in the base frame share a group; a rig whose groups are not much fewer than its
rays (a pitched camera) is cast by Open3D as before.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.geometry import FloatArray


def column_groups(
    origins_base: FloatArray, dirs_base: FloatArray
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(group (N,), first (G,))``: the group of each ray (same origin and same x, y of
    its direction, by value) and each group's first ray, groups in order of first ray.

    The same groups as ``np.unique(key, axis=0)`` of the (N, 5) rows would give, from a
    stable lexicographic sort of the columns: ``np.unique`` with ``axis`` sorts the rows as
    structured records, 60 ms for a 38,400-ray rig on the mission's first depth frame,
    against 4 ms here. Equal rows are adjacent after the sort and keep their ray order
    (the sort is stable), so each run's first element is its group's first ray.
    """
    key = np.column_stack([origins_base, dirs_base[:, :2]])
    n = key.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(key.T[::-1])  # by column 0, then 1, ...; ties in ray order
    rows = key[order]
    starts_run = np.empty(n, dtype=bool)
    starts_run[0] = True
    np.any(rows[1:] != rows[:-1], axis=1, out=starts_run[1:])
    first_sorted = order[starts_run]  # each run's (group's) first ray
    run = np.cumsum(starts_run) - 1  # the run of each sorted row
    by_first = np.argsort(first_sorted, kind="stable")  # groups numbered by their first ray
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(by_first.size)
    group = np.empty(n, dtype=np.int64)
    group[order] = rank[run]
    return group, first_sorted[by_first].astype(np.int64)


@njit(cache=True, nogil=True)
def _plan_view_hit(wall, x0, y0, res, px, py, dx, dy, t_max):  # type: ignore[no-untyped-def]
    """``(t_wall, t_out)`` of the plan-view ray ``(px, py) + t (dx, dy)``: where it enters
    its first wall cell (inf: none before it leaves the grid or passes ``t_max``), and
    where it leaves the grid (or ``t_max``). Cells are stepped exactly (Amanatides-Woo)."""
    h, w = wall.shape
    c = math.floor((px - x0) / res)
    r = math.floor((py - y0) / res)
    if r < 0 or r >= h or c < 0 or c >= w:
        return np.inf, 0.0
    if wall[r, c]:
        return 0.0, 0.0
    step_c = 1 if dx > 0.0 else -1
    step_r = 1 if dy > 0.0 else -1
    if dx != 0.0:
        tx = (x0 + (c + (1 if dx > 0.0 else 0)) * res - px) / dx
        dtx = res / abs(dx)
    else:
        tx = np.inf
        dtx = np.inf
    if dy != 0.0:
        ty = (y0 + (r + (1 if dy > 0.0 else 0)) * res - py) / dy
        dty = res / abs(dy)
    else:
        ty = np.inf
        dty = np.inf
    while True:
        if tx < ty:
            t = tx
            c += step_c
            tx += dtx
        else:
            t = ty
            r += step_r
            ty += dty
        if t > t_max:
            return np.inf, t_max
        if r < 0 or r >= h or c < 0 or c >= w:
            return np.inf, t
        if wall[r, c]:
            # the entry into the cell's box, from its faces (not the running sums)
            ex = ((x0 + c * res if dx > 0.0 else x0 + (c + 1) * res) - px) / dx if dx else -np.inf
            ey = ((y0 + r * res if dy > 0.0 else y0 + (r + 1) * res) - py) / dy if dy else -np.inf
            return max(ex, ey), max(ex, ey)


def cast_columns(  # type: ignore[no-untyped-def]
    rays, group, first, wall, x0, y0, res, height, t_max, out
):
    """Fill ``out`` (N,) float32 with the hit distances (in direction lengths, as Open3D's
    ``t_hit``; inf: no hit within ``t_max``) of the (N, 6) float32 world-frame ``rays``
    ``[ox, oy, oz, dx, dy, dz]`` against ``wall`` (H, W) bool cells of side ``res`` from
    ``(x0, y0)``, extruded to ``height``, over a floor at z = 0 covering the grid.

    :param group: (N,) each ray's plan-view group (`column_groups`); ``first`` (G,) a
        ray of each group, whose origin and x, y direction all the group's rays share.
    """
    r = np.asarray(rays)
    return cast_groups(
        np.ascontiguousarray(r[first]),
        np.ascontiguousarray(r[:, 2]),
        np.ascontiguousarray(r[:, 5]),
        group, wall, x0, y0, res, height, t_max, out,
    )  # fmt: skip


@njit(cache=True, nogil=True)
def cast_groups(  # type: ignore[no-untyped-def]
    group_rays, oz_all, dz_all, group, wall, x0, y0, res, height, t_max, out
):
    """:func:`cast_columns` from what it reads of the rays: ``group_rays`` (G, 6) float32,
    a ray of each plan-view group (its origin and x, y direction), and every ray's origin
    height ``oz_all`` and vertical direction ``dz_all`` (N,) float32. A rig whose rays'
    heights and vertical directions do not change with the robot's pose (a flat world)
    fills G rays a frame instead of N."""
    ng = group_rays.shape[0]
    t_wall = np.empty(ng)
    t_out = np.empty(ng)
    for g in range(ng):
        t_wall[g], t_out[g] = _plan_view_hit(
            wall,
            x0,
            y0,
            res,
            np.float64(group_rays[g, 0]),
            np.float64(group_rays[g, 1]),
            np.float64(group_rays[g, 3]),
            np.float64(group_rays[g, 4]),
            t_max,
        )
    for i in range(oz_all.shape[0]):
        g = group[i]
        tw = t_wall[g]
        oz = np.float64(oz_all[i])
        dz = np.float64(dz_all[i])
        t = np.inf
        if dz < 0.0:
            tf = -oz / dz
            if tf < tw and tf <= t_out[g]:
                t = tf  # the floor, inside the grid, before any wall
        if t == np.inf and tw < np.inf:
            z = oz + dz * tw
            if 0.0 <= z <= height:
                t = tw
        out[i] = np.float32(t) if t <= t_max else np.float32(np.inf)
    return out
