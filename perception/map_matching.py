"""Map matching between a temporary and a static map (sonar mapping paper, 3.2).

Every queued scan is stored with its pose belief (paper 3.2: "a queue where all measurements
are stored together with the respective odometry position"). Scans leave the queue and join
the static map once the robot has travelled ``window_m`` past them; the temporary map is
rebuilt from the queue at every matching attempt (paper Fig. 7). Both maps are log-odds
occupancy grids (`perception.occupancy.OccupancyGrid2D`).

Matching (paper 3.2, Fig. 8):
1. features: the edges between obstacles and free space (occupied cells with a free
   4-neighbour) of both maps; the static edges are blurred a little so the scalar product
   varies smoothly with the shift;
2. cross-correlation: the temporary edge cells are rotated about the robot by each
   ``dtheta`` within the bounds and the scalar product with the static edge image is taken
   for every ``(dx, dy)`` shift within the bounds (vectorised gather over the sparse
   temporary edges) — a 3-D fit matrix. The ``(dx, dy)`` bound may grow with the travel
   since the last full correction (``search_xy_drift_fraction``, `MapMatcher.search_xy_m`):
   small right after a correction (no jump to a periodic structure's next period), large
   enough after a long unmatched loop to catch its drift;
3. the best rotation is picked — unless it lies at the rotation bound or beats dtheta = 0
   by less than ``min_rotation_gain`` (a flat profile), then the rotation is deferred and
   dtheta = 0 is used — and the 2-D correlation matrix at that rotation is analysed:
   the cells around the peak (>= ``peak_fraction`` of it, connected to it) give a weighted
   second-moment matrix whose eigenvectors/eigenvalues describe the peak's shape; if the
   spread along the first eigenvector exceeds ``max_spread_m`` (a corridor), only the
   offset along the second eigenvector is corrected and the other is deferred;
4. a correction is only computed when enough edge features exist in both maps, the
   temporary edges overlap known static cells, and the peak explains enough of them;
5. the correction updates the pose belief (``T_map_odom``) and the queued scans, these
   with a factor decreasing with their travel distance from the current position, to 0
   over the travel since the previous correction (at least ``queue_falloff_m``): the offset
   is the drift accumulated since then.

Sonar rings (tests/mission/test_calibrate_office_sonar.py ``SONAR_MATCHING``, measured with
scripts/sonar_office_sweep.py) want a longer window (6 m), a wide growing search (1.5 m,
3 % of travel) and ``min_rotation_gain`` 0.05; the defaults are tuned on the ACES lidar log.

Scans may come from a sonar ring, a lidar or a virtual scan (any `LaserScan`).
Frames: ``T_map_odom`` maps the odometry frame into the map frame; poses are ``T_map_base``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from perception.config import MapMatchingConfig
from perception.geometry import FloatArray, Pose2, normalize_angle
from perception.grid import GridMap
from perception.observation import LaserScan
from perception.occupancy import OccupancyGrid2D

if TYPE_CHECKING:
    from perception.config import MappingConfig
    from perception.logs import CarmenLog
    from perception.odometry import OdometryCalibration

log = logging.getLogger(__name__)


# --- features -------------------------------------------------------------------------------
def edge_features(grid: GridMap) -> NDArray[np.bool_]:
    """Obstacle/free boundary cells (paper 3.2, Fig. 7): occupied with a free 4-neighbour.

    :returns: (H, W) bool mask in the grid's cell layout.
    """
    occ = grid.occupied()
    free = grid.free()
    pad = np.pad(free, 1, constant_values=False)
    near_free = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    return occ & near_free


def _grid_cell0(grid: GridMap) -> NDArray[np.int64]:
    """Global (row, col) of the grid's cell (0, 0) on the lattice with cell 0 at the origin."""
    res = grid.resolution_m
    return np.array(
        [round(grid.origin_xy[1] / res), round(grid.origin_xy[0] / res)], dtype=np.int64
    )


def _blur(img: FloatArray, sigma_cells: float) -> FloatArray:
    """Gaussian blur normalised so that a one-cell-wide line keeps a peak of ~1."""
    if sigma_cells <= 0:
        return img
    from scipy.ndimage import gaussian_filter

    out = gaussian_filter(img, sigma_cells, mode="constant")
    # a line's blurred peak is 1 / (sqrt(2 pi) sigma)
    prob: FloatArray = np.minimum(out * math.sqrt(2.0 * math.pi) * sigma_cells, 1.0)
    return prob


# --- result ---------------------------------------------------------------------------------
@dataclass
class MatchResult:
    """One matching attempt.

    Offsets are the transform that moves the temporary map onto the static map: rotate by
    ``dtheta_rad`` about ``pivot_xy``, then translate by ``(dx_m, dy_m)`` (map frame).
    ``applied_*`` is what was actually corrected (zero when ``applied`` is False; only the
    component along ``minor_axis`` when ``elongated``).
    """

    applied: bool
    reason: str
    dx_m: float = 0.0
    dy_m: float = 0.0
    dtheta_rad: float = 0.0
    applied_dx_m: float = 0.0
    applied_dy_m: float = 0.0
    applied_dtheta_rad: float = 0.0
    pivot_xy: tuple[float, float] = (0.0, 0.0)
    search_xy_m: float = 0.0
    spread_major_m: float = 0.0
    spread_minor_m: float = 0.0
    major_axis: tuple[float, float] = (1.0, 0.0)
    minor_axis: tuple[float, float] = (0.0, 1.0)
    elongated: bool = False
    score_fraction: float = 0.0
    overlap_fraction: float = 0.0
    features_temporary: int = 0
    features_static: int = 0
    time_s: float = 0.0
    travel_m: float = 0.0
    theta_scores: tuple[float, ...] = ()
    dtheta_best_rad: float = 0.0
    rotation_deferred: bool = False

    def correction(self) -> Pose2:
        """The applied correction as a map-frame transform ``T_map_map'``."""
        return correction_transform(
            self.applied_dx_m, self.applied_dy_m, self.applied_dtheta_rad, self.pivot_xy
        )


def correction_transform(
    dx_m: float, dy_m: float, dtheta_rad: float, pivot_xy: tuple[float, float]
) -> Pose2:
    """``p -> R(dtheta) (p - c) + c + t`` as a Pose2 (left-multiply poses with it)."""
    c, s = math.cos(dtheta_rad), math.sin(dtheta_rad)
    px, py = pivot_xy
    return Pose2(px - (c * px - s * py) + dx_m, py - (s * px + c * py) + dy_m, dtheta_rad)


# --- matching of two grids --------------------------------------------------------------------
def match_maps(
    static_grid: GridMap,
    temporary_grid: GridMap,
    pivot_xy: tuple[float, float],
    config: MapMatchingConfig,
    search_xy_m: float | None = None,
) -> MatchResult:
    """Cross-correlate the edge features of two grids (paper 3.2) and analyse the peak.

    Both grids must share the resolution and lie on the same cell lattice (cell 0 at the
    map origin, as `OccupancyGrid2D.to_gridmap` produces). Nothing is applied here; the
    ``applied_*`` fields say what *would* be corrected.

    :param pivot_xy: rotation centre (the robot position), map frame, metres.
    :param search_xy_m: bound on dx, dy (default ``config.search_xy_m``), metres.
    """
    t0 = time.perf_counter()
    res = config.resolution_m
    if abs(static_grid.resolution_m - res) > 1e-9 or abs(temporary_grid.resolution_m - res) > 1e-9:
        raise ValueError("both grids must have the configured map-matching resolution")
    result = MatchResult(
        applied=False,
        reason="",
        pivot_xy=(float(pivot_xy[0]), float(pivot_xy[1])),
    )

    # features of the temporary map, as world points of their cell centres
    e_t = edge_features(temporary_grid)
    rc_t = np.argwhere(e_t)
    result.features_temporary = int(rc_t.shape[0])
    if rc_t.shape[0] < config.min_features:
        result.reason = "too few temporary features"
        return _done(result, t0)
    pts_t = temporary_grid.cell_to_world(rc_t)

    # the static map in a window around the temporary features (+ search + blur margins)
    search = config.search_xy_m if search_xy_m is None else search_xy_m
    S = max(1, round(search / res))
    result.search_xy_m = S * res
    r_max = float(np.max(np.hypot(pts_t[:, 0] - pivot_xy[0], pts_t[:, 1] - pivot_xy[1])))
    rot_margin = math.ceil(r_max * math.sin(config.search_theta_rad) / res) + 1
    margin = S + rot_margin + math.ceil(3 * config.feature_blur_cells) + 1
    g0_s = _grid_cell0(static_grid)
    lo = np.floor(pts_t.min(axis=0)[::-1] / res).astype(np.int64) - margin  # global (r, c)
    hi = np.floor(pts_t.max(axis=0)[::-1] / res).astype(np.int64) + margin
    a_lo, a_hi = lo - g0_s, hi - g0_s + 1  # into the static array
    H, W = static_grid.shape
    crop_lo = np.maximum(a_lo, 0)
    crop_hi = np.minimum(a_hi, [H, W])
    if (crop_hi <= crop_lo).any():
        result.reason = "no overlap with the static map"
        return _done(result, t0)
    win_shape = (int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
    known = np.zeros(win_shape, dtype=bool)
    edges_s = np.zeros(win_shape, dtype=np.float64)
    sub = static_grid.data[crop_lo[0] : crop_hi[0], crop_lo[1] : crop_hi[1]]
    sub_grid = GridMap(sub, res)
    o = crop_lo - a_lo
    sl = (slice(o[0], o[0] + sub.shape[0]), slice(o[1], o[1] + sub.shape[1]))
    known[sl] = sub >= 0
    edges_s[sl] = edge_features(sub_grid)
    result.features_static = int(edges_s.sum())
    if result.features_static < config.min_features:
        result.reason = "too few static features"
        return _done(result, t0)

    # overlap: temporary edges that fall on known static cells (paper: only when they overlap)
    cells_t = np.floor(pts_t[:, ::-1] / res).astype(np.int64) - lo
    result.overlap_fraction = float(known[cells_t[:, 0], cells_t[:, 1]].mean())
    if result.overlap_fraction < config.min_overlap_fraction:
        result.reason = "too little overlap"
        return _done(result, t0)

    F = _blur(edges_s, config.feature_blur_cells)

    # 3-D fit matrix over (dtheta, dy, dx): scalar product of the shifted/rotated features
    n_th = math.floor(config.search_theta_rad / config.theta_step_rad + 1e-9)
    thetas = np.arange(-n_th, n_th + 1) * config.theta_step_rad
    rel = pts_t - np.asarray(pivot_xy)
    Wf = F.shape[1]
    flat = F.ravel()
    shifts = np.arange(-S, S + 1)
    # flat offsets of every (dy, dx) shift: (2S+1)^2, row-major so reshape gives [i, j]
    shift_off = (shifts[:, None] * Wf + shifts[None, :]).ravel()
    fits: list[FloatArray] = []
    for th in thetas:
        c, s = math.cos(th), math.sin(th)
        p = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]])
        p += np.asarray(pivot_xy)
        cells = np.floor(p[:, ::-1] / res).astype(np.int64) - lo
        # the temporary edges are sparse: the scalar product with the static edge image for
        # every shift is a sum of gathered values, scores[i, j] = sum_k F[cell_k + (i-S, j-S)]
        base = cells[:, 0] * Wf + cells[:, 1]
        fits.append(flat[base[:, None] + shift_off[None, :]].sum(axis=0).reshape(2 * S + 1, -1))
    n_t = rc_t.shape[0]
    peaks = np.array([float(f.max()) for f in fits])
    result.theta_scores = tuple(float(v) for v in peaks / n_t)
    # the best rotation first (paper 3.2). It must be defined: a best rotation at the search
    # bound (the true one may lie beyond) or one that barely beats no rotation (a flat
    # profile: sparse sonar edges over a few metres hardly constrain the heading) is
    # deferred like a corridor's along-axis offset, and the 2-D matrix at dtheta = 0 is used
    k_best = int(np.argmax(peaks))
    k_zero = n_th
    at_bound = n_th > 0 and k_best in (0, 2 * n_th)
    if k_best != k_zero and (
        at_bound or peaks[k_best] < (1.0 + config.min_rotation_gain) * peaks[k_zero]
    ):
        result.rotation_deferred = True
        result.dtheta_best_rad = float(thetas[k_best])
        k_best = k_zero
    else:
        result.dtheta_best_rad = float(thetas[k_best])
    C = fits[k_best]
    peak = float(peaks[k_best])
    result.score_fraction = peak / n_t
    result.dtheta_rad = float(thetas[k_best])
    if result.score_fraction < config.min_match_fraction:
        result.reason = "weak correlation peak"
        return _done(result, t0)

    # peak position, refined by a parabola through the neighbours in each axis
    i0, j0 = (int(v) for v in np.unravel_index(int(np.argmax(C)), C.shape))
    di = _parabola(C, i0, j0, axis=0)
    dj = _parabola(C, i0, j0, axis=1)
    dy = (i0 - S + di) * res
    dx = (j0 - S + dj) * res
    result.dx_m, result.dy_m = float(dx), float(dy)

    # eigen-analysis of the peak (paper 3.2, Fig. 8): second moments of the cells connected
    # to the peak and above peak_fraction * peak
    from scipy.ndimage import label

    thr = config.peak_fraction * peak
    labels, _ = label(C >= thr, structure=np.ones((3, 3), dtype=bool))
    comp = labels == labels[i0, j0]
    ii, jj = np.nonzero(comp)
    w = C[ii, jj] - thr + 1e-9 * peak
    xy = np.column_stack([(jj - S) * res, (ii - S) * res])
    mean = (w[:, None] * xy).sum(axis=0) / w.sum()
    d = xy - mean
    cov = (w[:, None, None] * (d[:, :, None] * d[:, None, :])).sum(axis=0) / w.sum()
    cov += np.eye(2) * (res * res / 12.0)  # a single cell has the spread of a uniform cell
    evals, evecs = np.linalg.eigh(cov)  # ascending
    sd_minor, sd_major = math.sqrt(max(evals[0], 0.0)), math.sqrt(max(evals[1], 0.0))
    e_minor, e_major = evecs[:, 0], evecs[:, 1]
    result.spread_major_m, result.spread_minor_m = sd_major, sd_minor
    result.major_axis = (float(e_major[0]), float(e_major[1]))
    result.minor_axis = (float(e_minor[0]), float(e_minor[1]))
    if sd_minor > config.max_spread_m:
        result.reason = "correlation badly defined in every direction"
        return _done(result, t0)
    t = np.array([dx, dy])
    bound = (S - 0.5) * res
    if sd_major > config.max_spread_m:
        # corridor: correct across it only, defer the correction along it (paper 3.2)
        result.elongated = True
        along_minor = float(t @ e_minor)
        if abs(along_minor) >= bound:
            result.reason = "peak at the search bound"
            return _done(result, t0)
        t = along_minor * e_minor
    elif np.abs(t).max() >= bound:
        result.reason = "peak at the search bound"
        return _done(result, t0)
    gain = config.correction_gain
    result.applied = True
    result.reason = "corrected across the corridor only" if result.elongated else "corrected"
    result.applied_dx_m = float(gain * t[0])
    result.applied_dy_m = float(gain * t[1])
    result.applied_dtheta_rad = float(gain * result.dtheta_rad)
    return _done(result, t0)


def _parabola(C: FloatArray, i: int, j: int, axis: int) -> float:
    """Sub-cell offset of the maximum from a parabola through three samples (0 at edges)."""
    n = C.shape[axis]
    k = i if axis == 0 else j
    if k == 0 or k == n - 1:
        return 0.0
    if axis == 0:
        a, b, c = C[i - 1, j], C[i, j], C[i + 1, j]
    else:
        a, b, c = C[i, j - 1], C[i, j], C[i, j + 1]
    den = a - 2.0 * b + c
    if den >= 0.0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def _done(result: MatchResult, t0: float) -> MatchResult:
    result.time_s = time.perf_counter() - t0
    return result


# --- the online matcher -----------------------------------------------------------------------
@dataclass
class _Queued:
    index: int
    T_map_base: Pose2
    T_odom_base: Pose2
    scan: LaserScan
    travel_m: float


@dataclass
class _Committed:
    index: int
    T_map_base: Pose2
    T_odom_base: Pose2


class MapMatcher:
    """Online odometry re-calibration by temporary-vs-static map matching (paper 3.2).

    Call :meth:`update` with every odometry pose (and a scan when one is available); read the
    corrected pose with :meth:`pose`. ``T_map_odom`` starts at identity (map frame = odometry
    frame at start).
    """

    def __init__(self, config: MapMatchingConfig | None = None) -> None:
        self.config = config or MapMatchingConfig()
        self.T_map_odom = Pose2()
        self.travel_m = 0.0
        self.results: list[MatchResult] = []
        self._queue: deque[_Queued] = deque()
        self._committed: list[_Committed] = []
        self._static = self._new_grid()
        self._last_odom: Pose2 | None = None
        self._last_queued: Pose2 | None = None
        self._last_match_travel = 0.0
        self._last_applied_travel = 0.0
        self._last_full_travel = 0.0
        self._next_index = 0

    def _new_grid(self) -> OccupancyGrid2D:
        c = self.config
        return OccupancyGrid2D(
            resolution_m=c.resolution_m,
            log_odds_hit=c.log_odds_hit,
            log_odds_miss=c.log_odds_miss,
            log_odds_min=-c.log_odds_clamp,
            log_odds_max=c.log_odds_clamp,
            max_range_m=c.max_range_m,
        )

    # --- state --------------------------------------------------------------------------
    def pose(self, T_odom_base: Pose2 | None = None) -> Pose2:
        """Corrected ``T_map_base`` of the given (default: last) odometry pose."""
        odom = T_odom_base if T_odom_base is not None else (self._last_odom or Pose2())
        return self.T_map_odom @ odom

    @property
    def queue_length(self) -> int:
        return len(self._queue)

    def scan_poses(self) -> list[tuple[int, Pose2, Pose2]]:
        """``(key, T_map_base, T_odom_base)`` of every scan taken, static then queued."""
        out = [(c.index, c.T_map_base, c.T_odom_base) for c in self._committed]
        out += [(q.index, q.T_map_base, q.T_odom_base) for q in self._queue]
        return out

    def static_grid(self) -> GridMap:
        return self._static.to_gridmap()

    def temporary_grid(self) -> GridMap:
        grid = self._new_grid()
        if self._queue:
            grid.insert_scans([q.T_map_base for q in self._queue], [q.scan for q in self._queue])
        return grid.to_gridmap()

    # --- update -------------------------------------------------------------------------
    def update(
        self, T_odom_base: Pose2, scan: LaserScan | None = None, key: int | None = None
    ) -> MatchResult | None:
        """Advance with a new odometry pose (+ scan); returns the match attempt, if any.

        :param key: identifier stored with the scan (default: a running counter), returned by
            :meth:`scan_poses`.

        :returns: the `MatchResult` when matching was attempted at this update, else None.
        """
        c = self.config
        if self._last_odom is not None:
            self.travel_m += self._last_odom.distance_to(T_odom_base)
        self._last_odom = T_odom_base
        if scan is None:
            return None
        if self._last_queued is not None:
            moved = self._last_queued.distance_to(T_odom_base)
            turned = abs(normalize_angle(T_odom_base.theta - self._last_queued.theta))
            if moved < c.scan_min_travel_m and turned < c.scan_min_rotation_rad:
                return None
        self._last_queued = T_odom_base
        self._queue.append(
            _Queued(
                self._next_index if key is None else key,
                self.T_map_odom @ T_odom_base,
                T_odom_base,
                scan,
                self.travel_m,
            )
        )
        self._next_index += 1
        # scans the robot has moved `window_m` away from leave the queue (paper 3.2)
        leaving = []
        while self._queue and self.travel_m - self._queue[0].travel_m > c.window_m:
            leaving.append(self._queue.popleft())
        if leaving:
            self._static.insert_scans([q.T_map_base for q in leaving], [q.scan for q in leaving])
            self._committed += [_Committed(q.index, q.T_map_base, q.T_odom_base) for q in leaving]
        if self.travel_m - self._last_match_travel < c.match_interval_m or not self._committed:
            return None
        self._last_match_travel = self.travel_m
        return self.match()

    def match(self, apply: bool = True) -> MatchResult:
        """One matching attempt now; applies the correction when accepted and ``apply``."""
        here = self.pose()
        result = match_maps(
            self._static.to_gridmap(),
            self.temporary_grid(),
            (here.x, here.y),
            self.config,
            search_xy_m=self.search_xy_m(),
        )
        result.travel_m = self.travel_m
        if not apply:
            return result
        if result.applied:
            self._apply(result)
        self.results.append(result)
        log.debug("map matching at %.1f m: %s", self.travel_m, result.reason)
        return result

    def search_xy_m(self) -> float:
        """Current bound on dx, dy of the cross-correlation, metres.

        Sized to the position error odometry can have accumulated since the last correction
        in both directions (paper 3.2: "a larger error can still be compensated by using a
        larger search window, but this significantly increases computational cost as well
        as the possibility of a false match"): ``search_xy_min_m + search_xy_drift_fraction
        * travel``, capped at ``search_xy_m``. Right after a correction the window is small,
        so a periodic structure (doors along a corridor) cannot pull the pose a period away;
        after a long stretch without a match it has grown to catch the loop's drift.
        ``search_xy_drift_fraction = 0`` keeps the fixed ``search_xy_m``.
        """
        c = self.config
        if c.search_xy_drift_fraction <= 0.0:
            return c.search_xy_m
        drift = c.search_xy_drift_fraction * (self.travel_m - self._last_full_travel)
        return min(c.search_xy_m, c.search_xy_min_m + drift)

    def _apply(self, result: MatchResult) -> None:
        # pose belief: the full correction (paper 3.2)
        self.T_map_odom = result.correction() @ self.T_map_odom
        # queued scans: a factor decreasing with their distance to the current position
        # (paper 3.2), measured along the travelled path (Euclidean distance did worse on
        # ACES). The offset is the drift accumulated since the last applied correction, so
        # the factor falls to 0 over that travel (linear drift), but over at least
        # `queue_falloff_m`: after a long stretch without a match (a loop closed through an
        # unmapped area) every queued scan carries nearly the whole offset
        falloff = max(self.config.queue_falloff_m, self.travel_m - self._last_applied_travel)
        self._last_applied_travel = self.travel_m
        if not result.elongated:  # along a corridor the error keeps growing
            self._last_full_travel = self.travel_m
        for q in self._queue:
            f = max(0.0, 1.0 - (self.travel_m - q.travel_m) / falloff)
            C = correction_transform(
                f * result.applied_dx_m,
                f * result.applied_dy_m,
                f * result.applied_dtheta_rad,
                result.pivot_xy,
            )
            q.T_map_base = C @ q.T_map_base


@dataclass
class MapMatchingRun:
    """Summary of an offline map-matching run."""

    scans: int
    queued: int
    attempts: int
    corrections: int
    corridor_corrections: int
    time_s: float
    mean_match_time_s: float
    reasons: dict[str, int] = field(default_factory=dict)


def build_map_matching(
    log_: CarmenLog,
    config: MapMatchingConfig | None = None,
    mapping: MappingConfig | None = None,
) -> tuple[FloatArray, GridMap]:
    """Offline map-matching front-end over a CARMEN log (paper 3.2).

    The log's laser poses (``LaserRecord.pose``, raw odometry in a raw log) are the odometry;
    every scan is fed to a `MapMatcher`.

    :param mapping: when given, the output grid uses its ``grid_resolution_m`` / log-odds;
        otherwise the map-matching resolution.
    :returns: ``(poses, grid)``: (N, 3) corrected laser poses ``[x, y, theta]`` of every
        record (same order as ``log_.scans``) and the occupancy grid at those poses.
    """
    poses, grid, _ = map_matching_run(log_, config, mapping)
    return poses, grid


def map_matching_run(
    log_: CarmenLog,
    config: MapMatchingConfig | None = None,
    mapping: MappingConfig | None = None,
) -> tuple[FloatArray, GridMap, MapMatchingRun]:
    """:func:`build_map_matching` plus a `MapMatchingRun` summary (counts, timing)."""
    t0 = time.perf_counter()
    cfg = config or MapMatchingConfig()
    matcher = MapMatcher(cfg)
    for i, rec in enumerate(log_.scans):
        matcher.update(rec.pose, rec.scan, key=i)
    kept = matcher.scan_poses()
    poses = _poses_for_records([r.pose for r in log_.scans], kept)
    grid_builder = (
        OccupancyGrid2D.from_config(mapping) if mapping is not None else matcher._new_grid()
    )
    grid_builder.insert_scans([p for _, p, _ in kept], [log_.scans[i].scan for i, _, _ in kept])
    grid = grid_builder.to_gridmap()
    applied = [r for r in matcher.results if r.applied]
    reasons: dict[str, int] = {}
    for r in matcher.results:
        reasons[r.reason] = reasons.get(r.reason, 0) + 1
    times = [r.time_s for r in matcher.results]
    run = MapMatchingRun(
        scans=len(log_.scans),
        queued=len(kept),
        attempts=len(matcher.results),
        corrections=len(applied),
        corridor_corrections=sum(r.elongated for r in applied),
        time_s=time.perf_counter() - t0,
        mean_match_time_s=float(np.mean(times)) if times else 0.0,
        reasons=reasons,
    )
    return poses, grid, run


def match_sequence(
    odometry: Sequence[Pose2],
    scans: Sequence[LaserScan | None],
    config: MapMatchingConfig | None = None,
    calibration: OdometryCalibration | None = None,
) -> tuple[FloatArray, MapMatcher]:
    """Calibrated odometry (paper 3.1) + map matching (paper 3.2) over a recorded sequence.

    :param odometry: raw ``T_odom_base`` of every step, in order.
    :param scans: the scan of every step (``None`` where no scan arrived), base frame.
    :param calibration: arc model applied to the odometry first (None: raw odometry).
    :returns: ``(poses (N, 3), matcher)``: the final ``T_map_base`` of every step (queued
        scans with the corrections they received while in the queue; steps in between
        chained by odometry) and the matcher (results, grids).
    """
    if len(odometry) != len(scans):
        raise ValueError(f"{len(odometry)} odometry poses but {len(scans)} scans")
    odo = [*odometry]
    if calibration is not None:
        from perception.odometry import CorrectedOdometry

        odo = CorrectedOdometry(calibration).correct_trajectory(odo)
    matcher = MapMatcher(config)
    for i, (o, scan) in enumerate(zip(odo, scans, strict=True)):
        matcher.update(o, scan, key=i)
    return _poses_for_records(odo, matcher.scan_poses()), matcher


def _poses_for_records(
    odom: Sequence[Pose2], kept: Sequence[tuple[int, Pose2, Pose2]]
) -> FloatArray:
    """Corrected pose of every record: kept scans as matched, the others chained by odometry
    from the nearest earlier kept scan (``P_k @ odom_k^-1 @ odom_i``)."""
    out = np.zeros((len(odom), 3))
    by_index = sorted(kept, key=lambda t: t[0])
    if not by_index:
        return np.array([p.as_array() for p in odom]).reshape(-1, 3)
    j = 0
    for i, o in enumerate(odom):
        while j + 1 < len(by_index) and by_index[j + 1][0] <= i:
            j += 1
        _k, P_k, O_k = by_index[j]
        out[i] = (P_k @ O_k.between(o)).as_array()
    return out
