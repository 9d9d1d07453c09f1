"""2D log-odds occupancy grid with ray tracing, clamping and growing bounds.

Classic occupancy grid mapping in log-odds form (the 2D counterpart of depth-camera paper
III-B, eq. 1 with the prior P(n) = 0.5): each beam adds ``log_odds_miss`` to every cell it
passes and ``log_odds_hit`` to its end cell; values are clamped to
``[log_odds_min, log_odds_max]`` so the map can change again later (depth-camera III-A,
"bounded occupancy values"). Within one scan a cell is updated at most once (a hit wins
over a pass), so cells near the sensor are not over-counted by the many beams crossing them.
Beams without a return (``inf`` or at/over the sensor's max range) only clear free space up
to ``max_range_m``; NaN ranges are dropped.

The grid grows (in chunks) to contain whatever is inserted. Ray tracing runs in numba
(``cache=True``) over all beams of one or many scans at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.geometry import FloatArray, Pose2
from perception.grid import FREE, OCCUPIED, UNKNOWN, GridMap
from perception.observation import LaserScan

if TYPE_CHECKING:
    from perception.config import MappingConfig

_GROW_CELLS = 64


@njit(cache=True)
def _trace(
    logodds: np.ndarray,
    mark: np.ndarray,
    start_rc: np.ndarray,
    end_rc: np.ndarray,
    hit: np.ndarray,
    scan_of_beam: np.ndarray,
    first_mark: int,
    l_hit: float,
    l_miss: float,
    l_min: float,
    l_max: float,
) -> None:  # pragma: no cover - compiled
    """Update ``logodds`` in place for all beams, scan by scan (beams sorted by scan).

    ``mark`` holds, per cell, ``2*scan + first_mark`` (free) or ``+1`` (hit) of the last
    scan that touched it, so each scan updates a cell once; a hit in a scan wins.
    """
    n = start_rc.shape[0]
    b0 = 0
    while b0 < n:
        s = scan_of_beam[b0]
        b1 = b0
        while b1 < n and scan_of_beam[b1] == s:
            b1 += 1
        mfree = first_mark + 2 * s
        mhit = mfree + 1
        # pass 1: hits
        for b in range(b0, b1):
            if hit[b]:
                r, c = end_rc[b, 0], end_rc[b, 1]
                if mark[r, c] != mhit:
                    mark[r, c] = mhit
                    v = logodds[r, c] + l_hit
                    logodds[r, c] = min(max(v, l_min), l_max)
        # pass 2: free cells along each beam (Bresenham), the end cell too for no-returns
        for b in range(b0, b1):
            r0, c0 = start_rc[b, 0], start_rc[b, 1]
            r1, c1 = end_rc[b, 0], end_rc[b, 1]
            dr = abs(r1 - r0)
            dc = abs(c1 - c0)
            sr = 1 if r1 > r0 else -1
            sc = 1 if c1 > c0 else -1
            err = dc - dr
            r, c = r0, c0
            while True:
                at_end = r == r1 and c == c1
                if at_end and hit[b]:
                    break
                m = mark[r, c]
                if m != mfree and m != mhit:
                    mark[r, c] = mfree
                    v = logodds[r, c] + l_miss
                    logodds[r, c] = min(max(v, l_min), l_max)
                if at_end:
                    break
                e2 = 2 * err
                if e2 > -dr:
                    err -= dr
                    c += sc
                if e2 < dc:
                    err += dc
                    r += sr
        b0 = b1


@njit(cache=True, nogil=True)
def _trinary(
    logodds: np.ndarray,
    mark: np.ndarray,
    free_threshold: np.floating[Any],
    occupied_threshold: np.floating[Any],
) -> np.ndarray:  # pragma: no cover - compiled
    """-1/0/100 of each cell: unknown unless marked; occupied above, free below the thresholds."""
    h, w = logodds.shape
    out = np.empty((h, w), dtype=np.int8)
    for r in range(h):
        for c in range(w):
            v = UNKNOWN
            if mark[r, c] != 0:
                L = logodds[r, c]
                if occupied_threshold < L:
                    v = OCCUPIED
                elif free_threshold > L:
                    v = FREE
            out[r, c] = v
    return out


class OccupancyGrid2D:
    """A growing log-odds grid in the map frame.

    :param resolution_m: cell side, metres.
    :param log_odds_hit, log_odds_miss: per-observation increments (> 0, < 0).
    :param log_odds_min, log_odds_max: clamping bounds.
    :param max_range_m: beams are cut here; no-return beams clear free space up to it.
    :param occupied_threshold: log-odds above which :meth:`to_gridmap` reports occupied.
    :param free_threshold: log-odds below which it reports free (between: unknown).
    """

    def __init__(
        self,
        resolution_m: float = 0.05,
        log_odds_hit: float = 0.85,
        log_odds_miss: float = -0.4,
        log_odds_min: float = -2.0,
        log_odds_max: float = 3.5,
        max_range_m: float = 8.0,
        occupied_threshold: float = 0.5,
        free_threshold: float = -0.2,
    ) -> None:
        if not resolution_m > 0:
            raise ValueError(f"resolution must be positive, got {resolution_m}")
        self.resolution_m = float(resolution_m)
        self.l_hit, self.l_miss = float(log_odds_hit), float(log_odds_miss)
        self.l_min, self.l_max = float(log_odds_min), float(log_odds_max)
        self.max_range_m = float(max_range_m)
        self.occupied_threshold = float(occupied_threshold)
        self.free_threshold = float(free_threshold)
        self.clear()

    @classmethod
    def from_config(cls, mapping: MappingConfig) -> OccupancyGrid2D:
        return cls(
            mapping.grid_resolution_m,
            mapping.log_odds_hit,
            mapping.log_odds_miss,
            mapping.log_odds_min,
            mapping.log_odds_max,
            mapping.grid_max_range_m,
        )

    def clear(self) -> None:
        """Forget everything (bounds included)."""
        self.logodds = np.zeros((0, 0), dtype=np.float32)
        self._mark = np.zeros((0, 0), dtype=np.int32)
        self._cell0 = np.array([0, 0], dtype=np.int64)  # global (row, col) of array [0, 0]
        self._next_mark = 1
        self.scans_inserted = 0
        # global (row, col) bounds of the marked cells: every beam marks its start and end
        # cell and only cells between them, so the union of those cells' boxes is exact
        # (to_gridmap's crop without a pass over the whole array); None while empty
        self._known: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
        # the trinary rendering of the arrays (to_gridmap), re-rendered only in the box of
        # the cells the insertions since touched (array (row, col) bounds, inclusive): a
        # scan touches a few metres around the robot, the map grows to hundreds
        self._render: NDArray[np.int8] = np.zeros((0, 0), dtype=np.int8)
        self._render_of: tuple[Any, Any] | None = None  # the (logodds, mark) it renders
        self._dirty: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None

    # --- geometry -----------------------------------------------------------------------
    def _global_cells(self, xy: FloatArray) -> NDArray[np.int64]:
        """(N, 2) world xy -> (N, 2) global (row, col) with cell 0 at the world origin."""
        return np.floor(xy[:, ::-1] / self.resolution_m).astype(np.int64)

    def _ensure(self, lo: NDArray[np.int64], hi: NDArray[np.int64]) -> None:
        """Grow the arrays so global cells in [lo, hi] fit."""
        h, w = self.logodds.shape
        if h and w:
            cur_lo, cur_hi = self._cell0, self._cell0 + np.array([h - 1, w - 1])
            if (lo >= cur_lo).all() and (hi <= cur_hi).all():
                return
            new_lo = np.where(lo < cur_lo, lo - _GROW_CELLS, cur_lo)
            new_hi = np.where(hi > cur_hi, hi + _GROW_CELLS, cur_hi)
        else:
            new_lo, new_hi = lo - _GROW_CELLS, hi + _GROW_CELLS
        shape = tuple(int(v) for v in (new_hi - new_lo + 1))
        L = np.zeros(shape, dtype=np.float32)
        M = np.zeros(shape, dtype=np.int32)
        if h and w:
            off = self._cell0 - new_lo
            L[off[0] : off[0] + h, off[1] : off[1] + w] = self.logodds
            M[off[0] : off[0] + h, off[1] : off[1] + w] = self._mark
        if self._render_of is not None and self._render_of[0] is self.logodds:
            # the rendering moves with the arrays (new cells: unmarked, unknown)
            R = np.full(shape, UNKNOWN, dtype=np.int8)
            if h and w:
                R[off[0] : off[0] + h, off[1] : off[1] + w] = self._render
            self._render = R
            self._render_of = (L, M)
            if self._dirty is not None:
                self._dirty = (self._dirty[0] + off, self._dirty[1] + off)
        self.logodds, self._mark = L, M  # type: ignore[assignment]
        self._cell0 = new_lo.astype(np.int64)

    # --- insertion ----------------------------------------------------------------------
    def _beams(self, T_map_base: Pose2, scan: LaserScan) -> tuple[FloatArray, np.ndarray]:
        """End points (M, 2) in the map frame and hit flags for the usable beams."""
        r = np.asarray(scan.ranges_m, dtype=np.float64)
        a = np.asarray(scan.angles_rad, dtype=np.float64)
        keep = ~np.isnan(r) & np.isfinite(a)
        r, a = r[keep], a[keep]
        no_return = ~np.isfinite(r) | (r >= scan.range_max_m)
        keep2 = no_return | (r >= scan.range_min_m)
        r, a, no_return = r[keep2], a[keep2], no_return[keep2]
        hit = ~no_return & (r <= self.max_range_m)
        rr = np.where(hit, r, min(self.max_range_m, float(scan.range_max_m)))
        c, s = math.cos(T_map_base.theta), math.sin(T_map_base.theta)
        xb, yb = rr * np.cos(a), rr * np.sin(a)
        end = np.column_stack([T_map_base.x + c * xb - s * yb, T_map_base.y + s * xb + c * yb])
        return end, hit

    def _beams_of_many(
        self, poses: Sequence[Pose2], scans: Sequence[LaserScan]
    ) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, NDArray[np.int64]] | None:
        """``(ends (M, 2), hits (M,), starts (M, 2), scan index (M,))`` of all beams of
        ``scans`` at ``poses``: :meth:`_beams` of each, concatenated in scan order, in one
        pass over the (S, B) ranges when every scan has the same bearings (a rebuild's
        hundreds of lidar scans); the same elementwise operations, so the same beams. None
        when the bearings differ (the caller goes scan by scan)."""
        a = np.asarray(scans[0].angles_rad, dtype=np.float64)
        for scan in scans[1:]:
            b = scan.angles_rad
            if b is not a and not (b.shape == a.shape and np.array_equal(b, a)):
                return None
        if not all(np.asarray(sc.ranges_m).shape == a.shape for sc in scans):
            return None
        R = np.stack([np.asarray(sc.ranges_m, dtype=np.float64) for sc in scans])
        rmin = np.array([float(sc.range_min_m) for sc in scans])[:, None]
        rmax = np.array([float(sc.range_max_m) for sc in scans])[:, None]
        # _beams' masks, elementwise over every scan at once
        keep = ~np.isnan(R) & np.isfinite(a)[None, :]
        no_return = ~np.isfinite(R) | (R >= rmax)
        keep &= no_return | (R >= rmin)
        hit = ~no_return & (R <= self.max_range_m)
        cut = np.minimum(self.max_range_m, rmax)  # min(max_range_m, float(range_max_m))
        rr = np.where(hit, R, cut)
        th = np.array([p.theta for p in poses])
        c = np.array([math.cos(t) for t in th])[:, None]
        s = np.array([math.sin(t) for t in th])[:, None]
        px = np.array([p.x for p in poses])
        py = np.array([p.y for p in poses])
        with np.errstate(invalid="ignore"):  # a non-finite bearing's beams are not kept
            ca, sa = np.cos(a), np.sin(a)
        xb, yb = rr * ca[None, :], rr * sa[None, :]
        ex = px[:, None] + c * xb - s * yb
        ey = py[:, None] + s * xb + c * yb
        counts = keep.sum(axis=1)
        end = np.column_stack([ex[keep], ey[keep]])
        starts = np.repeat(np.column_stack([px, py]), counts, axis=0)
        sid = np.repeat(np.arange(len(scans), dtype=np.int64), counts)
        return end, hit[keep], starts, sid

    def insert_scan(self, T_map_base: Pose2, scan: LaserScan) -> None:
        """Ray-trace one scan taken at ``T_map_base`` (scan in the base frame)."""
        self.insert_scans([T_map_base], [scan])

    def insert_scans(self, poses: Sequence[Pose2], scans: Sequence[LaserScan]) -> None:
        """Ray-trace many scans in one compiled call (used for rebuilds after a loop closure)."""
        if len(poses) != len(scans):
            raise ValueError(f"{len(poses)} poses but {len(scans)} scans")
        beams = self._beams_of_many(poses, scans) if len(scans) > 1 else None
        if beams is None:
            ends, hits, starts, sid = [], [], [], []
            for i, (pose, scan) in enumerate(zip(poses, scans, strict=True)):
                e, h = self._beams(pose, scan)
                if e.shape[0] == 0:
                    continue
                ends.append(e)
                hits.append(h)
                starts.append(np.repeat([[pose.x, pose.y]], e.shape[0], axis=0))
                sid.append(np.full(e.shape[0], i, dtype=np.int64))
            if not ends:
                return
            beams = (
                np.concatenate(ends), np.concatenate(hits), np.concatenate(starts),
                np.concatenate(sid),
            )  # fmt: skip
        end_xy, hit_all, start_xy, sid_all = beams
        if end_xy.shape[0] == 0:
            return
        end_g = self._global_cells(end_xy)
        start_g = self._global_cells(start_xy)
        allc = np.concatenate([end_g, start_g])
        lo, hi = allc.min(axis=0), allc.max(axis=0)
        self._ensure(lo, hi)
        if self._known is not None:
            lo, hi = np.minimum(lo, self._known[0]), np.maximum(hi, self._known[1])
        self._known = (lo, hi)
        _trace(
            self.logodds,
            self._mark,
            start_g - self._cell0,
            end_g - self._cell0,
            hit_all,
            sid_all,
            self._next_mark,
            self.l_hit,
            self.l_miss,
            self.l_min,
            self.l_max,
        )
        self._next_mark += 2 * len(scans) + 2
        self.scans_inserted += len(scans)
        # every cell a beam touches lies in the box of its start and end cells
        d_lo, d_hi = allc.min(axis=0) - self._cell0, allc.max(axis=0) - self._cell0
        if self._dirty is not None:
            d_lo, d_hi = np.minimum(d_lo, self._dirty[0]), np.maximum(d_hi, self._dirty[1])
        self._dirty = (d_lo, d_hi)

    # --- output -------------------------------------------------------------------------
    def known_mask(self) -> NDArray[np.bool_]:
        return np.asarray(self._mark != 0)

    def to_gridmap(self, margin_cells: int = 2) -> GridMap:
        """Trinary :class:`GridMap` (-1/0/100) cropped to the observed area (+ margin)."""
        if self._known is None:
            return GridMap(np.full((1, 1), UNKNOWN, dtype=np.int8), self.resolution_m, (0.0, 0.0))
        lo = self._known[0] - self._cell0
        hi = self._known[1] - self._cell0
        lo_r, lo_c, hi_r, hi_c = int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])
        r0 = max(int(lo_r) - margin_cells, 0)
        r1 = min(int(hi_r) + margin_cells + 1, self._mark.shape[0])
        c0 = max(int(lo_c) - margin_cells, 0)
        c1 = min(int(hi_c) + margin_cells + 1, self._mark.shape[1])
        data = self._rendered()[r0:r1, c0:c1].copy()
        origin = (
            float((self._cell0[1] + c0) * self.resolution_m),
            float((self._cell0[0] + r0) * self.resolution_m),
        )
        return GridMap(data, self.resolution_m, origin)

    def _rendered(self) -> NDArray[np.int8]:
        """The trinary rendering of the whole arrays, brought up to date: in the box the
        insertions since touched, or everywhere when the arrays were replaced (cleared, or
        set from outside). Each cell's value is its own log-odds' and mark's, so the box's
        pass gives what a pass over everything would."""
        L, M = self.logodds, self._mark
        # the thresholds compared at the log-odds' own precision (float32), as numpy's
        # comparison of the array with a Python float does
        t = L.dtype.type
        lo_t, hi_t = t(self.free_threshold), t(self.occupied_threshold)
        if self._render_of is None or self._render_of[0] is not L or self._render_of[1] is not M:
            self._render = _trinary(L, M, lo_t, hi_t)
            self._render_of = (L, M)
        elif self._dirty is not None:
            lo, hi = self._dirty
            r0, c0, r1, c1 = int(lo[0]), int(lo[1]), int(hi[0]) + 1, int(hi[1]) + 1
            self._render[r0:r1, c0:c1] = _trinary(L[r0:r1, c0:c1], M[r0:r1, c0:c1], lo_t, hi_t)
        self._dirty = None
        return self._render

    def probability(self) -> FloatArray:
        """Occupancy probabilities of the whole array, ``1 - 1/(1+exp(L))``."""
        return 1.0 - 1.0 / (1.0 + np.exp(self.logodds.astype(np.float64)))
