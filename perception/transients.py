"""Offline removal of transient scan points (people walking by) before a map is written.

Free-space carving of dynamic objects (Hähnel et al. 2003, "Map building with mobile robots
in dynamic environments"): a static surface blocks every beam aimed at it, whenever it is
observed; a person stands in a place only for a while, and beams of other times pass
*through* that place. An endpoint ``p`` of scan ``k`` is removed when

1. "seen through": at least ``min_see_through_scans`` scans ``j`` taken more than
   ``min_separation_s`` from scan ``k``, with ``p`` inside their field of view and within
   ``max_range_m``, have a beam towards ``p`` that reads longer than
   ``|p - viewpoint_j| + see_through_margin_m`` (a no-return beam reads ``max_range_m``);
2. not confirmed: no endpoint of a scan taken more than ``min_separation_s`` from ``k``
   lies within ``confirm_radius_m`` of ``p`` (something really is there at other times);
3. small: ``p`` lies in a run of beam-adjacent candidates (at most ``max_beam_gap`` beams
   apart) whose end-to-end extent is at most ``max_run_length_m`` — a person, not a wall
   that a badly placed scan "sees through" (so SLAM errors are not hidden: a misplaced
   keyframe's walls are long runs, kept, and the consistency test still flags them).

Removed beams get ``NaN`` range (invalid in :meth:`LaserScan.valid_mask`; the occupancy grid
drops NaN beams, so no free space is carved along them); beam indexing is kept.

Used by :func:`perception.offline_slam.build_map_from_log` after the final optimisation,
never on a live mission (the evidence needs the whole log). Configuration:
:class:`perception.config.TransientFilterConfig` (``mapping.transients``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from numba import njit

from perception.config import TransientFilterConfig
from perception.geometry import FloatArray
from perception.observation import LaserScan

log = logging.getLogger(__name__)


def _beam_grid(scans: Sequence[LaserScan]) -> tuple[FloatArray, FloatArray, np.ndarray, FloatArray]:
    """Per scan: first bearing, bearing step, beam count; ranges padded with NaN (N, B)."""
    n = len(scans)
    a0, step = np.zeros(n), np.ones(n)
    count = np.array([len(s.angles_rad) for s in scans], dtype=np.int64)
    R = np.full((n, max(int(count.max(initial=0)), 1)), np.nan)
    for j, s in enumerate(scans):
        a = np.asarray(s.angles_rad, dtype=np.float64)
        if len(a):
            a0[j] = a[0]
            # nearest beam by a uniform grid (CARMEN and virtual scans are uniform)
            step[j] = (a[-1] - a[0]) / (len(a) - 1) if len(a) > 1 else 1.0
            R[j, : len(a)] = s.ranges_m
    return a0, step, count, R


@njit(cache=True)
def _see_through_counts(
    pts: FloatArray,
    P: FloatArray,
    cand: np.ndarray,
    a0: FloatArray,
    step: FloatArray,
    count: np.ndarray,
    R: FloatArray,
    max_range_m: float,
    margin_m: float,
) -> np.ndarray:
    """Per point of ``pts`` (M, 2), how many scans ``cand`` see through it (rule 1)."""
    out = np.zeros(pts.shape[0], dtype=np.int64)
    r2max = max_range_m * max_range_m
    for c in range(cand.shape[0]):
        j = cand[c]
        x, y, th = P[j, 0], P[j, 1], P[j, 2]
        a_last = a0[j] + step[j] * (count[j] - 1)
        for i in range(pts.shape[0]):
            dx, dy = pts[i, 0] - x, pts[i, 1] - y
            d2 = dx * dx + dy * dy
            if d2 >= r2max:
                continue
            b = np.arctan2(dy, dx) - th
            b = (b + np.pi) % (2 * np.pi) - np.pi
            if b < a0[j] or b > a_last:
                continue
            bi = min(max(int(np.rint((b - a0[j]) / step[j])), 0), count[j] - 1)
            r = R[j, bi]
            if np.isnan(r):
                continue
            if min(r, max_range_m) > np.sqrt(d2) + margin_m:  # no return reads max range
                out[i] += 1
    return out


@njit(cache=True)
def _confirmed(
    q: FloatArray,
    q_stamp: float,
    keys: np.ndarray,
    pts: FloatArray,
    stamps: FloatArray,
    x0: float,
    y0: float,
    ny: int,
    radius_m: float,
    sep_s: float,
) -> np.ndarray:
    """Rule 2: has each point of ``q`` (M, 2) an endpoint of another time (|dt| > sep_s)
    within ``radius_m``? ``pts``/``stamps``/``keys``: all endpoints sorted by their cell key
    (cells of ``radius_m``, key = ix * ny + iy)."""
    out = np.zeros(q.shape[0], dtype=np.bool_)
    for i in range(q.shape[0]):
        out[i] = _confirmed_one(
            q[i, 0], q[i, 1], q_stamp, keys, pts, stamps, x0, y0, ny, radius_m, sep_s
        )
    return out


@njit(cache=True, inline="always")
def _confirmed_one(  # type: ignore[no-untyped-def]
    px, py, q_stamp, keys, pts, stamps, x0, y0, ny, radius_m, sep_s
):
    """:func:`_confirmed` for the one point (px, py): the 3 x 3 cells around it."""
    r2 = radius_m * radius_m
    ix = int(np.floor((px - x0) / radius_m))
    iy = int(np.floor((py - y0) / radius_m))
    for cx in range(max(ix - 1, 0), ix + 2):
        for cy in range(max(iy - 1, 0), min(iy + 2, ny)):
            key = cx * ny + cy
            lo = np.searchsorted(keys, key, side="left")
            hi = np.searchsorted(keys, key, side="right")
            for n in range(lo, hi):
                if abs(stamps[n] - q_stamp) > sep_s:
                    dx, dy = pts[n, 0] - px, pts[n, 1] - py
                    if dx * dx + dy * dy <= r2:
                        return True
    return False


def transient_mask(
    poses_map: FloatArray,
    scans: Sequence[LaserScan],
    stamps_s: FloatArray,
    config: TransientFilterConfig | None = None,
) -> list[np.ndarray]:
    """Which beams of each scan hit a transient object (module docstring).

    :param poses_map: (N, 3) scan poses ``[x, y, theta]`` in the map frame (m, rad).
    :param scans: N scans in the base frame.
    :param stamps_s: (N,) scan times, s.
    :returns: N boolean arrays, one per scan, over its beams (True = transient).
    """
    from scipy.spatial import cKDTree

    cfg = config or TransientFilterConfig()
    P = np.asarray(poses_map, dtype=np.float64).reshape(-1, 3)
    st = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
    n = len(scans)
    if P.shape[0] != n or st.shape[0] != n:
        raise ValueError(f"{n} scans but {P.shape[0]} poses and {st.shape[0]} stamps")
    masks = [np.zeros(len(s.ranges_m), dtype=bool) for s in scans]
    if n < cfg.min_see_through_scans + 1:
        return masks
    rmax, sep = cfg.max_range_m, cfg.min_separation_s
    # endpoints within range, in the map frame; hits[k] = their beam indices in scan k
    hits, world = [], []
    for k, s in enumerate(scans):
        with np.errstate(invalid="ignore"):
            h = np.flatnonzero(s.valid_mask() & (s.ranges_m <= rmax))
        a, r = s.angles_rad[h] + P[k, 2], s.ranges_m[h]
        hits.append(h)
        world.append(np.column_stack([P[k, 0] + r * np.cos(a), P[k, 1] + r * np.sin(a)]))
    owner_st = np.concatenate([np.full(len(w), st[k]) for k, w in enumerate(world)])
    all_pts = np.concatenate(world)
    if not len(all_pts):
        return masks
    vtree = cKDTree(P[:, :2])
    # endpoints hashed into cells of confirm_radius_m for rule 2
    cell = cfg.confirm_radius_m
    x0, y0 = all_pts.min(axis=0) - cell
    ij = np.floor((all_pts - [x0, y0]) / cell).astype(np.int64)
    ny = int(ij[:, 1].max()) + 2
    keys = ij[:, 0] * ny + ij[:, 1]
    order = np.argsort(keys, kind="stable")
    keys, hashed, hashed_st = keys[order], all_pts[order], owner_st[order]
    a0, step, count, R = _beam_grid(scans)
    for k in range(n):
        pts = world[k]
        if not len(pts):
            continue
        # viewpoints that can see a point of scan k: within 2 * max_range of its viewpoint
        cand = np.asarray(vtree.query_ball_point(P[k, :2], 2 * rmax), dtype=np.int64)
        cand = cand[np.abs(st[cand] - st[k]) > sep]
        if len(cand) < cfg.min_see_through_scans:
            continue
        # 2. not confirmed by an endpoint of another time; tested first (the rules are a
        # conjunction): a wall seen at other times is confirmed nearly everywhere, and the
        # see-through count (the quadratic part: candidate scans x points) is then needed
        # only for the few points left (FR079: ~10x less work, the same points removed)
        confirmed = _confirmed(pts, st[k], keys, hashed, hashed_st, x0, y0, ny, cell, sep)
        idx = np.flatnonzero(~confirmed)
        if not len(idx):
            continue
        # 1. seen through (compiled loop over candidate scans x points)
        through = _see_through_counts(
            pts[idx], P, cand, a0, step, count, R, rmax, cfg.see_through_margin_m
        )
        candidate = np.zeros(len(pts), dtype=bool)
        candidate[idx] = through >= cfg.min_see_through_scans
        if not candidate.any():
            continue
        # 3. runs of beam-adjacent candidates, kept when longer than max_run_length_m
        adjacent = np.diff(hits[k]) <= cfg.max_beam_gap
        cont = np.zeros(len(pts), dtype=bool)
        cont[1:] = candidate[1:] & candidate[:-1] & adjacent
        starts = candidate & ~cont
        pos = np.flatnonzero(candidate)
        rid = (np.cumsum(starts) - 1)[pos]  # run of each candidate
        first = np.flatnonzero(starts)
        last = np.zeros(len(first), dtype=np.int64)
        np.maximum.at(last, rid, pos)
        extent = np.hypot(*(pts[last] - pts[first]).T)
        drop = np.zeros(len(pts), dtype=bool)
        drop[pos] = extent[rid] <= cfg.max_run_length_m
        masks[k][hits[k][drop]] = True
    return masks


def remove_transient_points(
    poses_map: FloatArray,
    scans: Sequence[LaserScan],
    stamps_s: FloatArray,
    config: TransientFilterConfig | None = None,
) -> tuple[list[LaserScan], np.ndarray]:
    """The scans with their transient beams invalidated (range ``NaN``, same beams).

    :param poses_map: (N, 3) scan poses in the map frame.
    :param scans: N scans in the base frame (not modified).
    :param stamps_s: (N,) scan times, s.
    :returns: ``(scans, removed)``: new scans (the input object where nothing was removed)
        and (N,) int, the number of points removed from each.
    """
    masks = transient_mask(poses_map, scans, stamps_s, config)
    out: list[LaserScan] = []
    removed = np.zeros(len(scans), dtype=np.int64)
    for k, (s, m) in enumerate(zip(scans, masks, strict=True)):
        if not m.any():
            out.append(s)
            continue
        r = np.array(s.ranges_m, dtype=np.float64)
        r[m] = np.nan
        removed[k] = int(m.sum())
        out.append(LaserScan(s.angles_rad, r, s.range_min_m, s.range_max_m))
    log.info(
        "transient filter: %d points removed from %d scans", removed.sum(), (removed > 0).sum()
    )
    return out, removed
