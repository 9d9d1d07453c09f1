"""Local safety layer: motions and corrections checked against what the sensors see now.

The rewind (homing paper III-C) steers by estimates: odometry corrected by ICP towards poses
recorded on the way out. In a 1.0 m corridor a 0.6 m robot has 0.2 m to either side, less
than one wrong ICP correction (issue 15: a 0.18 m sideways correction put the robot against
the wall). What the lidar and the depth cameras see *now* is not an estimate, so this layer
keeps the obstacle points of the newest scan and of the last few depth clouds and answers
two questions with the one footprint model (`planning.footprint.Footprint`: the physical
radius decides collision, the safety margin sets the speed):

- **How much of a correction does the measured clearance allow?** (`limit_correction`) The
  path ahead is placed where a candidate correction says it is; the largest fraction of the
  correction that keeps it at least ``radius + correction_margin_m`` from every obstacle
  point is applied (the path was driven on the way out, so where the scan puts it inside a
  wall, the correction is what is wrong). This keeps the robot centred in a corridor.
- **Is a command safe?** (`guard`) The commanded arc is followed for the stopping distance
  (``reaction_s``, braking at the acceleration limit, ``stop_margin_m``); the speed is cut
  to the footprint's limit near obstacles and to what stops short of the first contact; a
  blocked arc is replaced by the nearest turn rate whose arc is free; when no translation is
  free only turning in place is allowed (a disc's footprint does not change as it turns).
  A translation the current points say collides is never commanded.

Frames: points are kept in the *odometry frame* of the robot (each reading moved there with
the odometry pose of its stamp), so a reading stays put while the robot moves until the
next one; positions handed to `clearance` are in that frame too. The cameras look forwards
while the rewind drives backwards, so depth clouds are remembered for ``cloud_memory_s``;
the scan (360 degrees) is replaced by the newest one, which is kept through a sensor
dropout (the world is static) but then limits the speed (``stale_after_s``).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.geometry import FloatArray, Pose2
from perception.observation import Observation
from planning.config import SafetyConfig
from planning.footprint import Footprint

__all__ = ["CorrectionLimit", "GuardAction", "GuardResult", "LocalSafety"]

_DS_M = 0.05  # arc sampling step, m (the lidar sees a 0.1 m wall cell as >= 2 points)
_TURN_CANDIDATES = 17  # turn rates tried when the commanded arc is blocked
_NEAR_M = 0.25  # a correction's check of the approach starts this far from the robot
# queries x points above which `clearance` builds a KD-tree (kept until the points change)
# instead of the brute-force pass: ~0.1 ms to build one for ~500 points, ~5 ns a pair
_BRUTE_FORCE_PAIRS = 200_000
#: cells of the thinning's counting sort beyond which numpy's sort thins (observe)
_THIN_MAX_CELLS = 1 << 22


class GuardAction(enum.StrEnum):
    """What `LocalSafety.guard` did to a command."""

    PASSED = "passed"  # unchanged
    SLOWED = "slowed"  # same arc, lower speed (near obstacles / to stop before contact)
    STEERED = "steered"  # the commanded arc was blocked: another turn rate is free
    BLOCKED = "blocked"  # no free translation: turning in place (or standing) only


@dataclass(slots=True)
class GuardResult:
    """The guarded command and why.

    :param v: linear velocity to command, m/s (same sign as requested, or 0).
    :param w: angular velocity to command, rad/s.
    :param action: what was changed (`GuardAction`).
    :param clearance_m: distance from the robot's centre to the nearest obstacle point now,
        m (``inf`` without obstacle points); collision below the footprint radius.
    :param free_m: free distance along the commanded arc (up to the look-ahead), m.
    """

    v: float
    w: float
    action: GuardAction
    clearance_m: float
    free_m: float


@dataclass(slots=True)
class CorrectionLimit:
    """A correction limited to what the measured clearance allows.

    :param fraction: share of the correction applied, in [0, 1] (1 = all of it).
    :param applied: the body-frame correction applied (``fraction`` of the requested one).
    :param clearance_m: smallest clearance of the path ahead with the applied correction, m
        (centre to the nearest obstacle point; ``inf`` where nothing is seen).
    :param clearance_full_m: the same with the whole correction, m.
    :param clearance_none_m: the same without any correction, m.
    """

    fraction: float
    applied: Pose2
    clearance_m: float
    clearance_full_m: float
    clearance_none_m: float

    @property
    def limited(self) -> bool:
        return self.fraction < 1.0


def _arc_samples(length_m: float) -> int:
    """Samples of an arc of ``length_m`` (`LocalSafety._arc`)."""
    return max(math.ceil(length_m / _DS_M), 1)


def _scale(pose: Pose2, fraction: float) -> Pose2:
    """``fraction`` of a small body-frame motion (linear in x, y and heading)."""
    return Pose2(fraction * pose.x, fraction * pose.y, fraction * pose.theta)


class LocalSafety:
    """Obstacle points from the live scan and clouds, and the checks made with them.

    :param footprint: the robot's footprint (physical radius = collision, margin = speed).
    :param config: the layer's settings (`planning.config.SafetyConfig`).
    :param max_linear_mps: top speed, m/s (the footprint's speed limit scales it).
    :param max_linear_accel_mps2: braking deceleration for the stopping distance, m/s^2.
    :param max_angular_radps: bound of the turn rates tried when an arc is blocked, rad/s.
    """

    def __init__(
        self,
        footprint: Footprint,
        config: SafetyConfig,
        max_linear_mps: float,
        max_linear_accel_mps2: float,
        max_angular_radps: float,
    ) -> None:
        self.footprint = footprint
        self.config = config
        self.v_max = float(max_linear_mps)
        self.a_max = float(max_linear_accel_mps2)
        self.w_max = float(max_angular_radps)
        self._scan: tuple[float, FloatArray] | None = None  # (stamp, (N, 2) odom frame)
        self._clouds: deque[tuple[float, FloatArray]] = deque()
        self._tree: Any = None  # scipy cKDTree of _points, built for large queries only
        self._points: FloatArray = np.zeros((0, 2))
        self._dirty = False
        self._now = -math.inf
        self._last_v = 0.0
        self.min_clearance_m = math.inf  # smallest clearance at the robot seen so far
        # the lidar's bearings and their cosines and sines (observe)
        self._bearings: tuple[FloatArray, FloatArray, FloatArray] | None = None

    # --- sensor data --------------------------------------------------------------------
    def observe(self, obs: Observation) -> None:
        """Take the scan and the depth cloud of ``obs`` (base frame), if it has any."""
        from planning import _safety_kernel as k  # numba: imported when first used

        cfg = self.config
        self._now = obs.stamp_s
        pose = obs.T_odom_base
        if obs.scan is not None:
            scan = obs.scan
            a = scan.angles_rad
            if self._bearings is None or not np.array_equal(self._bearings[0], a):
                # a lidar's bearings are the same every scan: their cosines and sines once
                # (numpy's, elementwise the values `LaserScan.points` computes)
                self._bearings = (a.copy(), np.cos(a), np.sin(a))
            xy = k.scan_xy(
                np.ascontiguousarray(scan.ranges_m, dtype=np.float64),
                self._bearings[1], self._bearings[2], scan.range_min_m, scan.range_max_m,
            )  # fmt: skip
            self._scan = (obs.stamp_s, self._thin_to_odom(xy, pose))
            self._dirty = True
        if obs.cloud_base is not None:
            c = np.asarray(obs.cloud_base, dtype=np.float64).reshape(-1, 3)
            # no separate finiteness pass (half the cost of a cloud): a NaN or infinite z
            # fails the band, a NaN or infinite x or y the range (hypot is inf or NaN)
            xy = k.band_xy(c, cfg.min_height_m, cfg.max_height_m)
            self._clouds.append((obs.stamp_s, self._thin_to_odom(xy, pose)))
            self._dirty = True
        while self._clouds and obs.stamp_s - self._clouds[0][0] > cfg.cloud_memory_s:
            # the newest cloud stays (as the scan does) until a newer one replaces it
            if len(self._clouds) == 1:
                break
            self._clouds.popleft()
            self._dirty = True

    def _thin_to_odom(self, xy: FloatArray, pose: Pose2) -> FloatArray:
        """(K, 2) the base-frame points ``xy`` (M, 2) within ``range_m``, thinned to one per
        ``voxel_m`` cell (`voxel_thin`), in the odometry frame at ``pose``: one compiled
        pass with the same floating-point operations (numpy's path for a huge box)."""
        from perception.scan_matching import voxel_thin
        from planning import _safety_kernel as k

        cfg = self.config
        c, s = math.cos(pose.theta), math.sin(pose.theta)  # as Pose2.transform_points
        out, ok = k.thin_to_odom(
            xy, cfg.range_m, cfg.voxel_m, c, s, pose.x, pose.y, _THIN_MAX_CELLS
        )  # fmt: skip
        if ok:
            return np.asarray(out)
        xy = xy[np.hypot(xy[:, 0], xy[:, 1]) <= cfg.range_m]
        return pose.transform_points(voxel_thin(xy, cfg.voxel_m))

    @property
    def has_data(self) -> bool:
        """Any obstacle data received (a robot without scan or cloud gets no checks)."""
        return self._scan is not None or bool(self._clouds)

    @property
    def data_age_s(self) -> float:
        """Age of the newest reading, s (``inf`` without any)."""
        stamps = [s for s, _ in self._clouds]
        if self._scan is not None:
            stamps.append(self._scan[0])
        return self._now - max(stamps) if stamps else math.inf

    @property
    def points_odom(self) -> FloatArray:
        """(N, 2) obstacle points, odometry frame, m."""
        self._refresh()
        return self._points

    def _refresh(self) -> None:
        if not self._dirty:
            return
        parts = [p for _, p in self._clouds]
        if self._scan is not None:
            parts.append(self._scan[1])
        self._points = np.vstack(parts) if parts else np.zeros((0, 2))
        self._tree = None
        self._dirty = False

    def clearance(self, xy_odom: NDArray[np.float64]) -> FloatArray:
        """Distance from each position (K, 2), odometry frame, to the nearest obstacle
        point, m (``inf`` where no point is within ``range_m``).

        Exact either way: a compiled pass over all points for the few positions of a tick
        (the points change with every scan, so a KD-tree per scan cost more than the
        queries it served), a KD-tree, kept until the points change, for large queries.
        """
        self._refresh()
        q = np.ascontiguousarray(np.asarray(xy_odom, dtype=np.float64).reshape(-1, 2))
        pts = self._points
        if len(pts) == 0 or len(q) == 0:
            return np.full(len(q), math.inf)
        if len(q) * len(pts) <= _BRUTE_FORCE_PAIRS:
            from planning._safety_kernel import nearest_distances  # numba: on first use

            return np.asarray(nearest_distances(pts, q, float(self.config.range_m)))
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(pts)
        d, _ = self._tree.query(q, k=1, distance_upper_bound=self.config.range_m)
        return np.asarray(d, dtype=np.float64)

    # --- corrections --------------------------------------------------------------------
    def limit_correction(
        self,
        predicted: Pose2,
        correction: Pose2,
        odom: Pose2,
        path_est: FloatArray,
        steps: int = 10,
    ) -> CorrectionLimit:
        """The largest share of ``correction`` the measured clearance allows.

        :param predicted: the robot's estimated pose before the correction (estimate frame).
        :param correction: body-frame correction, ``predicted⁻¹ ∘ corrected``.
        :param odom: the robot's odometry pose now (where the points are kept).
        :param path_est: (K, 2) the path ahead, estimate frame (what the robot will follow).
        :param steps: fractions tried: ``1, (steps-1)/steps, ..., 0``.
        :returns: the first fraction (from 1 down) whose path keeps ``radius +
            correction_margin_m``. If none does (a gallery barely wider than the robot:
            the path driven on the way out had less), the first fraction whose clearance
            is within ``voxel_m`` of the largest: the points are thinned to one per
            ``voxel_m`` cell, so smaller differences are below what the scan resolves, and
            ranking fractions by them rejected right corrections (0.8 m galleries: 0.31 m
            with all of a correction against 0.32 m with none of it applied none, and the
            estimate drifted into the wall).
        """
        required = self.footprint.radius_m + self.config.correction_margin_m
        fractions = np.linspace(1.0, 0.0, steps + 1)
        path = np.asarray(path_est, dtype=np.float64).reshape(-1, 2)
        if not self.has_data or len(path) == 0:
            return CorrectionLimit(1.0, correction, math.inf, math.inf, math.inf)
        clear = [
            self.path_clearance(predicted @ _scale(correction, float(f)), odom, path)
            for f in fractions
        ]
        best = 0
        for i, c in enumerate(clear):
            if c >= required:
                best = i
                break
        else:
            resolved = max(clear) - self.config.voxel_m
            best = next(i for i, c in enumerate(clear) if c >= resolved)
        f = float(fractions[best])
        return CorrectionLimit(f, _scale(correction, f), clear[best], clear[0], clear[-1])

    def path_clearance(self, estimate: Pose2, odom: Pose2, path_est: FloatArray) -> float:
        """Smallest clearance of the way to and along ``path_est`` (K, 2), m.

        :param estimate: the robot's pose in the path's (estimate) frame.
        :param odom: the robot's odometry pose now (the frame the points are kept in).
        :returns: min over the path and the straight approach from the robot to
            ``path_est[0]`` (every 5 cm; the first ``_NEAR_M`` of it, where the robot already
            is whatever the estimate, excluded) of the distance to the nearest obstacle point.
        """
        path = np.asarray(path_est, dtype=np.float64).reshape(-1, 2)
        if len(path) == 0 or not self.has_data:
            return math.inf
        # estimate = T_est_odom ∘ odom, so a point of the path is at odom ∘ estimate⁻¹ p
        # in the odometry frame
        pts = (odom @ estimate.inverse()).transform_points(path)
        here = np.array([odom.x, odom.y])
        gap = float(np.hypot(*(pts[0] - here)))
        n = max(int(gap / _DS_M), 1)
        t = np.linspace(0.0, 1.0, n + 1)[1:]
        t = t[t * gap >= _NEAR_M]
        approach = here + t[:, None] * (pts[0] - here)
        return float(np.min(self.clearance(np.vstack([approach, pts]))))

    # --- commands -----------------------------------------------------------------------
    def _arc(self, odom: Pose2, v: float, w: float, length_m: float) -> FloatArray:
        """(K, 2) positions along the unicycle arc of (v, w) every ``_DS_M`` up to
        ``length_m`` of travel, odometry frame (excluding the start); K = `_arc_samples`."""
        n = _arc_samples(length_m)
        ds = math.copysign(_DS_M, v)
        kappa = w / abs(v) if abs(v) > 1e-9 else 0.0
        s = ds * np.arange(1, n + 1)
        th = kappa * np.abs(s)  # heading change after |s| of travel
        if abs(kappa) < 1e-9:
            x, y = s, np.zeros_like(s)
        else:
            # integrate (cos, sin) of the heading along the signed path length
            sign = math.copysign(1.0, v)
            x = sign * np.sin(th) / kappa
            y = sign * (1.0 - np.cos(th)) / kappa
        return odom.transform_points(np.column_stack([x, y]))

    def _arc_clearance(self, odom: Pose2, v: float, w: float, length_m: float) -> FloatArray:
        """``clearance(_arc(odom, v, w, length_m))``: for the few samples of a tick against
        the layer's points one compiled pass (`planning._safety_kernel.arc_clearances`,
        the same numbers), else through the arc's points."""
        self._refresh()
        pts = self._points
        n = _arc_samples(length_m)
        if len(pts) == 0 or n * len(pts) > _BRUTE_FORCE_PAIRS:
            return self.clearance(self._arc(odom, v, w, length_m))
        from planning._safety_kernel import arc_clearances  # numba: on first use

        return np.asarray(
            arc_clearances(
                pts,
                n,
                math.copysign(_DS_M, v),
                w / abs(v) if abs(v) > 1e-9 else 0.0,
                math.copysign(1.0, v),
                math.cos(odom.theta),
                math.sin(odom.theta),
                odom.x,
                odom.y,
                float(self.config.range_m),
            )
        )

    def _free_m(self, odom: Pose2, v: float, w: float, length_m: float, floor_m: float) -> float:
        """Free travel along the arc before the clearance drops below ``floor_m``, m."""
        return self._free_of(self._arc_clearance(odom, v, w, length_m), length_m, floor_m)

    @staticmethod
    def _free_of(d: FloatArray, length_m: float, floor_m: float) -> float:
        """:meth:`_free_m` from the clearances ``d`` of the arc's samples."""
        bad = np.flatnonzero(d < floor_m)
        if len(bad) == 0:
            return length_m
        return float(bad[0]) * _DS_M  # the last good sample's travel

    def guard(self, v: float, w: float, odom: Pose2) -> GuardResult:
        """The command to send instead of ``(v, w)`` at odometry pose ``odom``.

        Never returns a translation whose arc, within the stopping distance, brings the
        footprint closer than ``radius + contact_margin_m`` to an obstacle point (or any
        closer than it already is, when it is already inside that).
        """
        cfg = self.config
        fp = self.footprint
        d0 = float(self.clearance(np.array([[odom.x, odom.y]]))[0])
        self.min_clearance_m = min(self.min_clearance_m, d0)
        if not cfg.enabled or not self.has_data or abs(v) < 1e-9:
            self._last_v = v
            return GuardResult(v, w, GuardAction.PASSED, d0, math.inf)
        # inside the contact margin already (pushed there, or range noise): only motions
        # that do not bring the footprint any closer; no ratcheting in by a noise step a tick
        floor = min(fp.radius_m + cfg.contact_margin_m, d0)
        speed = max(abs(v), abs(self._last_v))
        stop_m = speed * cfg.reaction_s + speed**2 / (2.0 * self.a_max) + cfg.stop_margin_m
        look = max(cfg.lookahead_m, stop_m)
        d_arc = self._arc_clearance(odom, v, w, look)
        free = self._free_of(d_arc, look, floor)
        action = GuardAction.PASSED
        out_w = w
        needed = cfg.stop_margin_m + _DS_M
        if free < needed:
            # the commanded arc is blocked: the nearest turn rate whose arc is free
            best: tuple[float, float, float] | None = None  # (|w' - w|, -free, w')
            for cand in np.linspace(-self.w_max, self.w_max, _TURN_CANDIDATES):
                f = self._free_m(odom, v, float(cand), look, floor)
                key = (abs(float(cand) - w), -f, float(cand))
                if f >= needed and (best is None or key < best):
                    best = key
            if best is None:
                self._last_v = 0.0
                return GuardResult(0.0, w, GuardAction.BLOCKED, d0, free)
            out_w, free, action = best[2], -best[1], GuardAction.STEERED
        # speed: the footprint's limit at the clearance nearby, and stop before contact
        near_m = min(look, 0.3)
        if out_w == w:
            # the near arc's samples are the first of the commanded arc's (the same
            # elementwise operations on the same travel values): their clearances too
            d_near = min(d0, float(np.min(d_arc[: _arc_samples(near_m)])))
        else:
            d_near = min(d0, float(np.min(self._arc_clearance(odom, v, out_w, near_m))))
        limit = fp.speed_limit(max(d_near, fp.radius_m), self.v_max)
        # the highest speed u that stops within the free distance after the reaction time:
        # u t_r + u^2 / (2 a) + stop_margin <= free
        room = max(free - cfg.stop_margin_m, 0.0)
        t_r, a = cfg.reaction_s, self.a_max
        limit = min(limit, a * (math.sqrt(t_r**2 + 2.0 * room / a) - t_r))
        if self.data_age_s > cfg.stale_after_s:
            limit = min(limit, cfg.stale_speed_mps)
        u = abs(v)
        if u > limit + 1e-9:
            u = max(limit, 0.0)
            if action == GuardAction.PASSED:
                action = GuardAction.SLOWED
        if u < 1e-3:
            self._last_v = 0.0
            return GuardResult(0.0, out_w, GuardAction.BLOCKED, d0, free)
        # keep the arc's curvature when the speed is cut (the path, not the turn rate)
        out_w = out_w * (u / abs(v))
        out_v = math.copysign(u, v)
        self._last_v = out_v
        return GuardResult(out_v, out_w, action, d0, free)
