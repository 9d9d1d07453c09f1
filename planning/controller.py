"""Pure-pursuit path follower for a tracked (skid-steer) robot, forwards or backwards.

A tracked robot turns on the spot, so when the heading error to the look-ahead point is
large the follower stops and rotates in place (with hysteresis), otherwise it follows the
pure-pursuit arc ``kappa = 2 sin(alpha) / L_d`` (Coulter 1992). Driving backwards the
robot's *tail* leads: the effective heading is ``theta + pi``, the linear velocity is
negative, and the angular velocity keeps the sign of the forward case (the body is the
same; only the leading side changes). Commands respect velocity and acceleration limits,
and the speed ramps down so the robot can stop within the goal tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.geometry import Pose2, normalize_angle
from planning._follow_kernel import project_window
from planning.config import ControllerConfig, RobotLimits
from planning.errors import PlanningInputError
from planning.footprint import Footprint

__all__ = ["PathFollower"]

_MIN_SPEED_MPS = 0.05  # creep speed near the goal, so the follower never stalls


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` of floats, without a numpy call per command: the
    same value, signed zeros and NaN included (a test compares them)."""
    x = float(x)
    if x < lo:
        x = float(lo)
    if x > hi:
        x = float(hi)
    return x


class PathFollower:
    """Follow an (N, 2) map-frame path with pure pursuit and turn-in-place.

    :param config: look-ahead, limits, tolerances.
    :param robot: the robot's limits (the configuration's ``robot`` section); the smaller of
        robot and controller limits is used. None: the controller's alone.
    :param footprint: optional `planning.footprint.Footprint`: with a clearance passed to
        :meth:`compute`, the speed is limited inside its safety margin
        (`Footprint.speed_limit`), so tight doors and pockets are driven slowly.
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        robot: RobotLimits | None = None,
        footprint: Footprint | None = None,
    ) -> None:
        self.config = config if config is not None else ControllerConfig.model_validate({})
        self.footprint = footprint
        c = self.config
        r = robot if robot is not None else c  # the controller's own limits alone
        self.v_max = min(c.max_linear_mps, float(r.max_linear_mps))
        self.w_max = min(c.max_angular_radps, float(r.max_angular_radps))
        self.a_max = min(c.max_linear_accel_mps2, float(r.max_linear_accel_mps2))
        self.aw_max = min(c.max_angular_accel_radps2, float(r.max_angular_accel_radps2))
        self._path: NDArray[np.float64] | None = None
        self._s: NDArray[np.float64] = np.zeros(0)
        self.backwards = False
        self.final_heading_rad: float | None = None
        self.reset()

    # --- state --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the path and the commanded velocities."""
        self._path = None
        self._s = np.zeros(0)
        self._seg = 0
        self._v = 0.0
        self._w = 0.0
        self._turning = False
        self.done = False
        self.feedback = "no path"
        self.cross_track_m = 0.0
        self.remaining_m = 0.0

    def set_path(
        self,
        path_xy: ArrayLike,
        backwards: bool = False,
        final_heading_rad: float | None = None,
    ) -> None:
        """Start following ``path_xy`` (N, 2), m, map frame.

        :param backwards: drive in reverse along the path (tail first; heading = tangent + pi).
        :param final_heading_rad: optionally turn in place to this heading (of the robot
            body) at the end, within ``goal_tolerance_rad``.
        :raises PlanningInputError: empty path or non-finite coordinates.
        """
        p = np.asarray(path_xy, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
            raise PlanningInputError(f"path must have shape (N >= 1, 2), got {p.shape}")
        if not np.isfinite(p).all():
            raise PlanningInputError("path contains NaN/inf coordinates")
        # drop repeated points so every segment has a direction
        keep = np.ones(len(p), dtype=bool)
        keep[1:] = np.hypot(*np.diff(p, axis=0).T) > 1e-9
        p = p[keep]
        v, w = self._v, self._w  # keep the current motion for continuity of commands
        self.reset()
        self._v, self._w = v, w
        self._path = p
        self._s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        self.backwards = bool(backwards)
        self.final_heading_rad = final_heading_rad
        self.remaining_m = float(self._s[-1])
        self.feedback = "following"

    @property
    def path_xy(self) -> NDArray[np.float64] | None:
        return self._path

    # --- control ------------------------------------------------------------------------
    def compute(
        self,
        pose: Pose2,
        dt_s: float,
        clearance_m: float | None = None,
        lookahead_m: float | None = None,
    ) -> tuple[float, float]:
        """Velocity command (v m/s, w rad/s) for the robot at ``pose`` (path frame).

        Sets ``done`` when the last point is within ``goal_tolerance_m`` (and the final
        heading, if requested, within ``goal_tolerance_rad``); then returns (0, 0).

        :param clearance_m: the robot's clearance on the map now, m; with a ``footprint``
            it limits the speed inside the safety margin. A clearance the footprint calls a
            collision (the map moved under the robot, which stands there regardless, e.g.
            backing out along its trajectory) gets the slowest margin speed.
        :param lookahead_m: pursue a point this far along the path instead of the
            configured ``lookahead_m`` (a shorter one follows the path's corners more
            tightly, cutting less of them), m.
        """
        if self._path is None or self.done:
            self._v = self._w = 0.0
            return 0.0, 0.0
        c = self.config
        dt = max(float(dt_s), 1e-3)
        p = self._path
        x, y = float(pose.x), float(pose.y)
        heading = normalize_angle(pose.theta + (math.pi if self.backwards else 0.0))
        s_proj = self._project(x, y)
        goal = p[-1]
        d_goal = float(np.hypot(goal[0] - x, goal[1] - y))
        self.remaining_m = max(float(self._s[-1]) - s_proj, 0.0)
        # Done inside the tolerance once the ramp has slowed the robot to creep speed (or
        # it is well inside / past the end), so the final stop is a small velocity step.
        slow = abs(self._v) <= 2.0 * _MIN_SPEED_MPS
        at_end = (d_goal <= c.goal_tolerance_m and slow) or d_goal <= 0.5 * c.goal_tolerance_m
        at_end = at_end or (self.remaining_m <= 1e-6 and d_goal <= 2 * c.goal_tolerance_m)
        if at_end:
            if self.final_heading_rad is None:
                return self._finish()
            err = normalize_angle(self.final_heading_rad - pose.theta)
            if abs(err) <= c.goal_tolerance_rad:
                return self._finish()
            self.feedback = f"aligning final heading ({math.degrees(err):.0f} deg)"
            return self._apply(0.0, c.heading_gain * err, dt)

        la = c.lookahead_m if lookahead_m is None else float(lookahead_m)
        target = self._point_at(s_proj + la) if d_goal > la else goal
        tx, ty = float(target[0] - x), float(target[1] - y)
        l_d = max(float(np.hypot(tx, ty)), 1e-6)
        alpha = normalize_angle(math.atan2(ty, tx) - heading)
        # Hysteresis: enter turn-in-place above turn_in_place_rad, leave below the exit angle.
        if abs(alpha) > c.turn_in_place_rad:
            self._turning = True
        elif abs(alpha) < c.turn_in_place_exit_rad:
            self._turning = False
        if self._turning:
            self.feedback = f"turning in place ({math.degrees(alpha):.0f} deg)"
            return self._apply(0.0, c.heading_gain * alpha, dt)
        kappa = 2.0 * math.sin(alpha) / l_d  # pure pursuit arc through the look-ahead point
        u = self.v_max
        if abs(kappa) > 1e-9:
            u = min(u, self.w_max / abs(kappa))
        # ramp down to stop at the goal: v^2 = 2 a d
        u = min(u, math.sqrt(2.0 * self.a_max * max(d_goal - 0.75 * c.goal_tolerance_m, 0.0)))
        fp = self.footprint
        if fp is not None and clearance_m is not None and math.isfinite(clearance_m):
            u = min(u, fp.speed_limit(max(clearance_m, fp.radius_m), self.v_max))
        u = max(u, _MIN_SPEED_MPS)
        self.feedback = "driving backwards" if self.backwards else "driving"
        v = -u if self.backwards else u
        return self._apply(v, u * kappa, dt)

    # --- helpers ------------------------------------------------------------------------
    def _finish(self) -> tuple[float, float]:
        self.done = True
        self.feedback = "goal reached"
        self._v = self._w = 0.0
        return 0.0, 0.0

    def _apply(self, v: float, w: float, dt: float) -> tuple[float, float]:
        v = _clip(v, -self.v_max, self.v_max)
        w = _clip(w, -self.w_max, self.w_max)
        dv, dw = self.a_max * dt, self.aw_max * dt
        self._v = _clip(v, self._v - dv, self._v + dv)
        self._w = _clip(w, self._w - dw, self._w + dw)
        return self._v, self._w

    def _project(self, x: float, y: float) -> float:
        """Arc length of the robot's projection on the path; progress never goes back."""
        p, s = self._path, self._s
        assert p is not None
        if len(p) == 1:
            self.cross_track_m = float(np.hypot(p[0, 0] - x, p[0, 1] - y))
            return 0.0
        # search the segments within a window ahead of the current one (the compiled
        # project_on_segments of that window: the same values, without its temporaries)
        seg = self._seg
        hi = int(np.searchsorted(s, s[seg] + 3.0 * self.config.lookahead_m + 1.0))
        hi = min(max(hi, seg + 1), len(p) - 1)
        k, d, along = project_window(p, seg, hi, x, y)
        self._seg = seg = seg + int(k)
        self.cross_track_m = float(d)
        return float(s[seg] + along)

    def _point_at(self, s_query: float) -> NDArray[np.float64]:
        p, s = self._path, self._s
        assert p is not None
        if s_query >= s[-1]:
            return np.asarray(p[-1])
        i = int(np.searchsorted(s, s_query, side="right")) - 1
        i = min(max(i, 0), len(p) - 2)
        seg = s[i + 1] - s[i]
        t = 0.0 if seg <= 0 else (s_query - s[i]) / seg
        return np.asarray(p[i] + t * (p[i + 1] - p[i]))
