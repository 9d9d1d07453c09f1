"""Homing without a map: rewind the recorded trajectory with ICP corrections.

Homing paper III-C. The forward trajectory P = {p_0 .. p_n} (the keyframes' raw odometry
poses) is subsampled to a pose every ``waypoint_distance_m`` or ``waypoint_angle_rad``
(`planning.paths.subsample_poses`). The robot drives from p_n back to p_0 — backwards, so
its forward cameras see what they recorded — on odometry between waypoints, following the
dense recorded positions with the `PathFollower`. After arriving at waypoint j, the first
cloud c_t is aligned with the stored cloud c_j (initial guess from odometry); the SE(3)
result is projected to Δp and the corrected pose is ``p_t = T_j Δp`` with
``θ_t = θ_j + Δθ`` normalised (eq. 2). The rewinder keeps an odometry correction
``T_est_odom`` so that every later command is generated from the corrected pose, and stops
within ``d_max_m`` of p_0.

Every correction is guarded: the registration guards (fitness, RMSE, planar information,
correction size; `perception.registration`) and a consistency gate against the expected
pose (the corrected pose must lie within ``max_waypoint_offset_*`` of p_j). An alignment
rejected only as degenerate (a featureless corridor) is applied along its well-constrained
directions (`perception.registration.constrained_correction`: across the corridor and the
heading; ``RewindConfig.accept_partial``). A rejected alignment keeps the odometry estimate
for that step and is counted; a waypoint that gets
no cloud before the next one is reached (sensor dropout) is reported and skipped. Each
waypoint yields one `RewindStep` in ``report``.

The local safety layer (issue 15; `planning.safety.LocalSafety`) sits between the rewind and
the robot: an accepted correction is limited to the share that keeps the way ahead clear of
what the current scan and clouds see (``RewindStep.limited``), and every command is checked
against them with the physical footprint (slowed near obstacles, stopped short of contact,
steered or held when the arc is blocked). A stall (commanded, no motion), a new contact or a
way blocked for ``SafetyConfig.stall_timeout_s`` is a `RewindIncident`: the robot backs off
along the way it came, re-aligns with the last waypoint's cloud and retries, at most
``SafetyConfig.max_retries`` times per waypoint; then the rewind fails with the typed
`RewindFailureReason`.

All poses here are in the *odometry frame* of the forward run (the start frame); ground
truth is never used.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from perception.config import RegistrationConfig
from perception.geometry import FloatArray, Pose2, Pose3, normalize_angle, se2_to_se3, se3_to_se2
from perception.observation import LaserScan, Observation
from perception.registration import (
    PreparedCloud,
    RegistrationResult,
    prepare_cloud,
    register,
    register_scan,
    scan_target,
)
from perception.scan_matching import MatchTarget
from perception.warmup import Warmup
from planning.config import ControllerConfig, RewindConfig, RobotLimits
from planning.errors import PlanningInputError
from planning.footprint import Footprint
from planning.paths import subsample_poses, subsample_poses3
from planning.safety import GuardAction, LocalSafety

logger = logging.getLogger(__name__)

_SCAN_MAX_AGE_S = 0.5  # an older scan is not moved by odometry into a cloud's frame


def _load_imports() -> None:
    # the alignments' KD-trees (`scan_strip`, `perception.scan_matching`): importing
    # scipy.spatial takes 0.3-0.8 s, which the first alignment's tick waited for
    import scipy.spatial  # noqa: F401


#: the rewind's and the arrival check's heavy imports, loaded on a thread (the leaves'
#: setup(); the executive holds it until its first tick is done: `perception.warmup.hold`)
warmup = Warmup(_load_imports)

# `_tighten`: blocked this long halves pure pursuit's look-ahead, at most this many times
# (0.5 m -> 0.125 m: still a few of the safety layer's 5 cm arc samples ahead)
_TIGHTEN_S = 1.0
_TIGHTEN_LEVELS = 2


class KeyframeLike(Protocol):
    """What the rewinder needs of a `perception.keyframes.Keyframe`."""

    @property
    def id(self) -> int: ...

    @property
    def T_odom_base(self) -> Pose2: ...

    def load_cloud(self) -> FloatArray: ...


@dataclass(frozen=True, slots=True)
class PathKeyframe:
    """A pose to rewind through that was planned, not recorded: it has no cloud.

    :param id: its id (``PATH_KEYFRAME_ID0 + i`` along the path, so ids keep increasing in
        recording order like real keyframes').
    :param T_odom_base: the pose, odometry (start) frame.
    """

    id: int
    T_odom_base: Pose2

    def load_cloud(self) -> FloatArray:
        return np.zeros((0, 3))


PATH_KEYFRAME_ID0 = 1_000_000


def rewind_waypoint_indices(keyframes: Sequence[Any], config: RewindConfig) -> list[int]:
    """Indices of the keyframes a rewind stops at (homing paper III-C: a pose every 1 m or
    10 degrees), oldest first: the rewinder's waypoints p_0..p_n.

    Keyframes with an ``attitude`` (roll, pitch on levels) are subsampled in 6D: 1 m along
    a ramp, and 10 degrees of pitch at its foot and top.
    """
    poses = [kf.T_odom_base for kf in keyframes]
    attitudes = [getattr(kf, "attitude", None) for kf in keyframes]
    if any(a is not None for a in attitudes):
        poses3 = [
            Pose3.from_pose2(p, *(a if a is not None else (0.0, 0.0, 0.0)))
            for p, a in zip(poses, attitudes, strict=True)
        ]
        return subsample_poses3(poses3, config.waypoint_distance_m, config.waypoint_angle_rad)
    return subsample_poses(poses, config.waypoint_distance_m, config.waypoint_angle_rad)


@dataclass(frozen=True, slots=True)
class RewindEstimate:
    """How long rewinding a trajectory would take, before it starts.

    :param duration_s: ``distance_m * pace_drive_factor / v_max + turn_in_place_rad *
        pace_s_per_rad_in_place``, s.
    :param waypoints: the rewind's waypoints (`rewind_waypoint_indices`).
    :param distance_m: sum of the straight distances between consecutive waypoints, m
        (plan view, odometry frame).
    :param turn_in_place_rad: sum of the absolute heading changes between consecutive
        waypoints less than ``rotation_only_m`` apart (the rewinder's rotation legs), rad.
    """

    duration_s: float
    waypoints: int
    distance_m: float
    turn_in_place_rad: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "duration_s": round(self.duration_s, 1),
            "waypoints": self.waypoints,
            "distance_m": round(self.distance_m, 2),
            "turn_in_place_rad": round(self.turn_in_place_rad, 2),
        }


def rewind_pace_terms(waypoints_xyt: FloatArray, rotation_only_m: float) -> tuple[float, float]:
    """``(distance_m, turn_in_place_rad)`` of waypoints p_0..p_n (or p_n..p_0): the two
    quantities a rewind's duration follows (`estimate_rewind`; `scripts/rewind_pace.py`).

    :param waypoints_xyt: (N, 3) x, y (m), heading (rad), odometry frame.
    """
    w = np.asarray(waypoints_xyt, dtype=float).reshape(-1, 3)
    if len(w) < 2:
        return 0.0, 0.0
    d = np.diff(w, axis=0)
    step = np.hypot(d[:, 0], d[:, 1])
    turn = np.abs(np.angle(np.exp(1j * d[:, 2])))
    return float(step.sum()), float(turn[step < rotation_only_m].sum())


def estimate_rewind(
    keyframes: Sequence[Any], config: RewindConfig, v_max_mps: float
) -> RewindEstimate:
    """Estimate the duration of rewinding ``keyframes`` (oldest first) to the first one.

    The rewinder drives between its waypoints at its top speed (``v_max_mps``, on the
    recorded positions: the straight distance between waypoints times
    ``pace_drive_factor``) and stops at each rotation waypoint to turn and align
    (``pace_s_per_rad_in_place``); heading changes while driving cost no extra time. Both
    paces are fitted to measured rewinds (`RewindConfig`; `scripts/rewind_pace.py` fits a
    robot's). Used to end an exploration while a rewind home still fits the mission's time
    (`behaviors.conditions.TurnBackDue`): the worst case of the default tree's homing.

    :param keyframes: the recorded way back (``T_odom_base``: odometry frame, metres,
        radians; optional ``attitude``), oldest first.
    :param v_max_mps: the rewind's top speed, m/s (min of the controller's and the
        robot's ``max_linear_mps``).
    """
    kept = rewind_waypoint_indices(keyframes, config)
    xyt = np.array([[p.x, p.y, p.theta] for p in (keyframes[i].T_odom_base for i in kept)])
    distance, turn = rewind_pace_terms(xyt.reshape(-1, 3), config.rotation_only_m)
    duration = distance * config.pace_drive_factor / v_max_mps
    duration += turn * config.pace_s_per_rad_in_place
    return RewindEstimate(duration, len(kept), distance, turn)


def scan_strip(
    scan_xy: FloatArray,
    height_m: float,
    half_m: float,
    voxel_m: float,
    neighbour_m: float,
) -> FloatArray:
    """A planar scan as a vertical strip of 3D points, for ICP against depth clouds.

    Point-to-plane ICP needs normals, and a single ring of points has none (every direction
    across the ring fits); extruded to ``height_m - half_m .. height_m + half_m`` the ring
    becomes a strip of wall whose normal is horizontal, as the wall's is.

    A scan point without another within ``neighbour_m`` in the scan plane is dropped: its
    strip would be a vertical line, whose "normal" is any horizontal direction. Such points
    are where the beams graze a wall far away (1 degree apart at 8 m along a 1 m gallery's
    wall: 1.7 m apart); with arbitrary normals they made a featureless gallery look
    constrained along its axis, and ICP slid the estimate along it (tunnels seed 5: 1.3 m
    short of home).

    :param scan_xy: (N, 2) scan endpoints in the base frame, m.
    :param height_m: the scan plane's height above the floor (base frame z), m.
    :param half_m: half-height of the strip, m.
    :param voxel_m: the points are thinned to one per cell of this size first and the
        strip's layers are this far apart (the registration voxel: a stored keyframe cloud
        is already at it and is not downsampled again), m.
    :param neighbour_m: the normal estimation's search radius
        (`RegistrationConfig.normal_radius_m`), m.
    :returns: (M, 3) base-frame points.
    """
    from scipy.spatial import cKDTree

    from perception.scan_matching import voxel_thin  # numba: imported when first used

    xy = np.asarray(scan_xy, dtype=np.float64).reshape(-1, 2)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if voxel_m > 0:
        xy = voxel_thin(xy, voxel_m)
    if len(xy) >= 2:
        d, _ = cKDTree(xy).query(xy, k=2)
        xy = xy[d[:, 1] <= neighbour_m]
    else:
        xy = xy[:0]
    step = voxel_m if voxel_m > 0 else half_m
    n = max(round(half_m / step), 0)
    zs = height_m + step * np.arange(-n, n + 1)
    out = np.empty((len(xy) * len(zs), 3))
    out[:, :2] = np.tile(xy, (len(zs), 1))
    out[:, 2] = np.repeat(zs, len(xy))
    return out


def _lidar_scan_of(kf: Any) -> Any | None:
    """The keyframe's lidar scan, or ``None`` (no scan, or its scan is the virtual scan of
    its own depth cloud: nothing the cloud does not already hold)."""
    scan = getattr(kf, "scan", None)
    if scan is None:
        return None
    virtual = getattr(kf, "virtual_scan", None)
    if virtual is not None and np.array_equal(scan.ranges_m, virtual.ranges_m, equal_nan=True):
        return None
    return scan


def path_keyframes(first: KeyframeLike, path_xy: FloatArray, spacing_m: float = 0.25) -> list[Any]:
    """Keyframes to rewind a planned way home: ``first`` (the real keyframe at its end, with
    its cloud) then `PathKeyframe` poses every ``spacing_m`` back along ``path_xy``.

    :param path_xy: (N, 2) from the robot to ``first`` (start frame), e.g.
        `planning.arrival.local_path_home`; the poses face from ``first`` along it (the way
        out), so the rewind drives it backwards like a recorded trajectory.
    """
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)[::-1]  # recording order
    if len(p) < 2:
        return [first]
    seg = np.hypot(*np.diff(p, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = [*np.arange(spacing_m, cum[-1], spacing_m).tolist(), float(cum[-1])]
    out: list[Any] = [first]
    for i, si in enumerate(s):
        x, y = np.interp(si, cum, p[:, 0]), np.interp(si, cum, p[:, 1])
        back = max(si - spacing_m, 0.0)
        bx, by = np.interp(back, cum, p[:, 0]), np.interp(back, cum, p[:, 1])
        heading = math.atan2(y - by, x - bx)
        out.append(PathKeyframe(PATH_KEYFRAME_ID0 + i, Pose2(float(x), float(y), heading)))
    return out


class FollowerLike(Protocol):
    """The `planning.controller.PathFollower` surface the rewinder drives."""

    def set_path(self, path_xy: FloatArray, backwards: bool = False) -> None: ...

    def compute(
        self, pose: Pose2, dt_s: float, *, lookahead_m: float | None = None
    ) -> tuple[float, float]: ...

    @property
    def done(self) -> bool: ...

    def reset(self) -> None: ...


class JobLike(Protocol):
    """A submitted computation (`behaviors.jobs.Job`): polled with ``done``, then read."""

    def done(self) -> bool: ...

    def result(self) -> Any: ...


#: ``submit(name, fn)``: run ``fn()`` as a job (`behaviors.jobs.JobRunner.submit`)
Submit = Callable[[str, Callable[[], Any]], JobLike]
#: an alignment in steps (`TrajectoryRewinder._try_align_steps`): yields registrations to
#: compute, is sent their results
_AlignSteps = Generator[Callable[[], Any], Any, None]


class RewindFailureReason(enum.StrEnum):
    """Why a rewind gave up (`RewindFailure.reason`); the values are stable identifiers for
    event logs and results."""

    #: ``RewindConfig.max_duration_s`` passed before p_0 was reached.
    TIMED_OUT = "timed_out"
    #: at p_0's position the verified estimate stayed farther than ``d_max_m`` from p_0
    #: after ``RewindConfig.home_attempts`` re-approaches.
    NOT_HOME = "not_home"
    #: commanded to move, the robot did not, and the bounded back-offs and retries did not
    #: get it past the place.
    STALLED = "stalled"
    #: the robot touched an obstacle (bumper / contact report) and the bounded back-offs
    #: and retries did not get it past the place.
    CONTACT = "contact"
    #: the local safety layer found no motion towards the next waypoint free of the
    #: obstacles in the current scan and clouds, after the bounded back-offs and retries.
    BLOCKED = "blocked"


@dataclass(frozen=True, slots=True)
class RewindFailure:
    """A rewind's failure: the typed reason plus a sentence for people.

    :param reason: what went wrong (branch on this, never on ``message``).
    :param message: one readable sentence with the numbers.
    :param waypoint: index (in driving order) of the waypoint the robot was heading to.
    :param retries: back-off-and-retry cycles spent before giving up.
    """

    reason: RewindFailureReason
    message: str
    waypoint: int | None = None
    retries: int = 0

    def __str__(self) -> str:
        return self.message

    def to_dict(self) -> dict[str, Any]:
        return {
            "reason": self.reason.value,
            "message": self.message,
            "waypoint": self.waypoint,
            "retries": self.retries,
        }


class StepOutcome(enum.Enum):
    """What became of one waypoint's alignment (`RewindStep.outcome`; branch on this, the
    ``reason`` is the sentence for people)."""

    ACCEPTED = "accepted"
    PARTIAL = "partial"  # accepted along the well-constrained directions only
    REJECTED = "rejected"  # a registration guard (fitness, RMSE, information, size)
    INCONSISTENT = "inconsistent"  # too far from the expected pose
    NO_CLOUD = "no_cloud"  # no live cloud before the next waypoint (dropout)
    NO_STORED_CLOUD = "no_stored_cloud"  # the keyframe has no cloud to align with
    ICP_DISABLED = "icp_disabled"


@dataclass(slots=True)
class RewindStep:
    """One waypoint of the rewind (one row of the step report).

    :param waypoint: position in the rewind sequence (0 = p_n, the first one driven to).
    :param keyframe_id: id of the keyframe whose pose / cloud is the waypoint p_j.
    :param stamp_s: time of the observation used (or of the decision to skip), s.
    :param expected: p_j, the recorded odometry pose the robot was sent to.
    :param odometry: raw odometry pose at ``stamp_s``.
    :param predicted: the estimate before this step's correction (corrected odometry).
    :param corrected: the estimate after this step (== ``predicted`` when not accepted).
    :param fitness: ICP fitness in [0, 1] (0 when not attempted).
    :param rmse_m: ICP inlier RMSE, m (inf when not attempted).
    :param min_eigenvalue: smallest planar eigenvalue of the alignment's information.
    :param accepted: the correction was applied.
    :param reason: ``"ok"``, the guard that rejected it, ``"no cloud before the next
        waypoint"`` / ``"no cloud at p0"`` (sensor dropout, or clouds slower than waypoints),
        or ``"icp disabled"``: the sentence; ``outcome`` is the same as a `StepOutcome`.
    :param correction: ``predicted⁻¹ ∘ corrected`` (identity when not accepted).
    :param icp_time_s: wall time of the alignment, s.
    :param kind: ``"drive"`` or ``"rotate"`` (an in-place rotation waypoint).
    :param attempts: clouds tried for this waypoint (a rejected alignment is retried with
        the next cloud, up to ``RewindConfig.max_attempts``, until the next waypoint).
    :param partial: the accepted correction was restricted to the well-constrained
        directions (a degenerate scene such as a corridor; ``constrained_dofs`` of 3).
    :param constrained_dofs: planar directions the alignment constrained (0-3).
    :param limited: the accepted correction was cut short by the local safety layer: with
        all of it the path ahead would have come closer than ``radius +
        SafetyConfig.correction_margin_m`` to what the current scan and clouds see.
    :param limit_fraction: share of the correction applied (1 unless ``limited``).
    :param clearance_m: clearance of the path ahead after this step (the way to the next
        waypoint, in the current scan and clouds), m; ``inf`` where nothing is seen.
    """

    waypoint: int
    keyframe_id: int
    stamp_s: float
    expected: Pose2
    odometry: Pose2
    predicted: Pose2
    corrected: Pose2
    fitness: float
    rmse_m: float
    min_eigenvalue: float
    accepted: bool
    reason: str
    correction: Pose2 = field(default_factory=Pose2)
    icp_time_s: float = 0.0
    outcome: StepOutcome = StepOutcome.REJECTED
    kind: str = "drive"
    attempts: int = 0
    partial: bool = False
    constrained_dofs: int = 0
    limited: bool = False
    limit_fraction: float = 1.0
    clearance_m: float = math.inf

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("expected", "odometry", "predicted", "corrected", "correction"):
            p: Pose2 = getattr(self, k)
            d[k] = [p.x, p.y, p.theta]
        d["outcome"] = self.outcome.value
        if not math.isfinite(self.clearance_m):
            d["clearance_m"] = None
        return d


@dataclass(frozen=True, slots=True)
class RewindIncident:
    """A stall or contact on the way, and the back-off it started.

    :param stamp_s: time of detection, s.
    :param waypoint: the waypoint the robot was heading to (driving order).
    :param cause: ``STALLED``, ``CONTACT`` or ``BLOCKED``.
    :param retry: which retry of this waypoint the back-off starts (1-based); 0 when the
        retries were exhausted and the rewind failed instead.
    :param clearance_m: clearance at the robot in the current scan and clouds, m.
    :param detail: one sentence.
    """

    stamp_s: float
    waypoint: int
    cause: RewindFailureReason
    retry: int
    clearance_m: float
    detail: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "stamp_s": self.stamp_s,
            "waypoint": self.waypoint,
            "cause": self.cause.value,
            "retry": self.retry,
            "clearance_m": self.clearance_m if math.isfinite(self.clearance_m) else None,
            "detail": self.detail,
        }


@dataclass(frozen=True, slots=True)
class RewindShortcut:
    """A loop of the recorded trajectory the rewind skipped (`TrajectoryRewinder`).

    :param stamp_s: when, s.
    :param from_waypoint: the waypoint reached (its alignment accepted).
    :param to_waypoint: the later waypoint the same cloud was aligned with; the rewind
        continues after it.
    :param loop_m: recorded driving between the two keyframes, m.
    :param fitness: the shortcut alignment's fitness [0, 1].
    :param drift_m: how far the shortcut's alignment moved the estimate, m: the odometry's
        drift over the loop plus the robot's offset from where the later cloud was taken.
    """

    stamp_s: float
    from_waypoint: int
    to_waypoint: int
    loop_m: float
    fitness: float
    drift_m: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": round(self.stamp_s, 2),
            "from_waypoint": self.from_waypoint,
            "to_waypoint": self.to_waypoint,
            "skipped": self.to_waypoint - self.from_waypoint - 1,
            "loop_m": round(self.loop_m, 2),
            "fitness": round(self.fitness, 3),
            "drift_m": round(self.drift_m, 3),
        }


@dataclass(slots=True)
class _Tight:
    """`TrajectoryRewinder._tighten`'s state: the waypoint it is for, the look-ahead's
    halvings and when blocking towards that waypoint was first seen, s."""

    waypoint: int = -1
    level: int = 0
    since: float = 0.0


@dataclass(slots=True)
class _Backoff:
    cause: RewindFailureReason
    started_s: float


@dataclass(slots=True)
class _Waypoint:
    keyframe_index: int  # index into the keyframe sequence
    pose: Pose2
    kind: Literal["drive", "rotate"]
    leg: int
    arc_m: float = 0.0  # arc length along its leg's path


@dataclass(slots=True)
class _Leg:
    kind: Literal["drive", "rotate"]
    path_xy: FloatArray  # (K, 2) positions from the leg start to its end (drive legs)
    cum_m: FloatArray  # (K,) arc length at each vertex
    waypoints: list[int]  # indices into the waypoint list, in order


def _cumulative(path_xy: FloatArray) -> FloatArray:
    if len(path_xy) < 2:
        return np.zeros(len(path_xy))
    seg = np.hypot(*np.diff(path_xy, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _project(path_xy: FloatArray, cum_m: FloatArray, xy: FloatArray, lo: int, hi: int) -> float:
    """Arc length of the projection of ``xy`` onto segments lo..hi of the path."""
    best_d, best_s = math.inf, cum_m[lo] if len(cum_m) else 0.0
    for k in range(max(lo, 0), min(hi, len(path_xy) - 1)):
        a, b = path_xy[k], path_xy[k + 1]
        ab = b - a
        L2 = float(ab @ ab)
        t = 0.0 if L2 == 0.0 else float(np.clip((xy - a) @ ab / L2, 0.0, 1.0))
        d = float(np.hypot(*(a + t * ab - xy)))
        if d < best_d:
            best_d, best_s = d, float(cum_m[k] + t * math.sqrt(L2))
    return best_s


class TrajectoryRewinder:
    """Drive the recorded trajectory back to its start, correcting odometry with ICP.

    :param keyframes: the forward run's keyframes in recording order (``T_odom_base``,
        ``load_cloud()`` in the base frame); keyframe 0 is p_0 (home).
    :param rewind: waypoint spacing, arrival tolerances, gates, ``d_max_m``, ``use_icp``.
    :param registration: ICP method and acceptance guards.
    :param controller: path-follower parameters.
    :param robot_limits: the robot's limits (the configuration's ``robot`` section), given to
        the follower and the safety layer; None: the controller's limits alone.
    :param follower_factory: builds the path follower (default: `PathFollower`); tests may
        pass a fake.
    :param footprint: the robot's footprint for the local safety layer (default: a disc of
        ``robot_limits.radius_m``, else 0.3 m, with the default margins).
    :param submit: runs the alignments' registrations as jobs (the mission's job runner):
        on a robot off the tick thread, which keeps commanding (and the safety layer
        guarding) while ICP runs, 50-300 ms a waypoint; the result is applied at the
        observation's odometry pose when it is there. None: computed inside the tick.
    :raises PlanningInputError: fewer than one keyframe.
    """

    def __init__(
        self,
        keyframes: Sequence[KeyframeLike],
        rewind: RewindConfig,
        registration: RegistrationConfig,
        controller: ControllerConfig,
        robot_limits: RobotLimits | None,
        follower_factory: Callable[[], FollowerLike] | None = None,
        footprint: Footprint | None = None,
        submit: Submit | None = None,
    ) -> None:
        if len(keyframes) == 0:
            raise PlanningInputError("rewind: no keyframes recorded, nothing to rewind")
        self.config = rewind
        self.registration = registration
        self._keyframes = list(keyframes)
        if follower_factory is None:
            from planning.controller import PathFollower

            def follower_factory() -> FollowerLike:
                return PathFollower(controller, robot_limits)

        self._follower = follower_factory()
        self._max_w = float(
            min(
                controller.max_angular_radps,
                math.inf if robot_limits is None else robot_limits.max_angular_radps,
            )
        )
        self._cloud_cache: dict[int, PreparedCloud] = {}
        # the lidar's scans are aligned with the clouds (RewindConfig.align_scan) when the
        # scan plane's height is known (mission.config fills it in from the lidar's mount)
        self._scan_height_m = rewind.scan_height_m if rewind.align_scan else None
        self._last_scan: tuple[float, Pose2, LaserScan] | None = None  # stamp, odometry, scan
        # a robot without depth cameras aligns its scans alone (RewindConfig.scan_only)
        self._scan_only = bool(rewind.scan_only) and self._scan_height_m is not None
        self._scan_targets: dict[int, MatchTarget | None] = {}  # the pending waypoint's
        self._last_scan_align_s = -math.inf
        self.report: list[RewindStep] = []
        self.done = False
        self.failed: RewindFailure | None = None
        self._T_est_odom = Pose2()  # correction: estimate = T_est_odom ∘ odometry
        self._odom = self._keyframes[-1].T_odom_base
        self._t0: float | None = None
        self._now = 0.0
        self._build_plan()
        self._wp = 0  # next waypoint to arrive at
        self._leg = -1
        self._leg_progress_idx = 0
        self._pending: int | None = None  # arrived, waiting for an accepted alignment
        self._pending_since = 0.0
        self._last_attempt: RewindStep | None = None  # last rejected try of the pending one
        self._home_attempts = 0
        self._home_path = False
        self._initial_turn = False  # turning in place to p_n's heading before starting
        self._start_at_p_n = False  # started next to p_n: arrive there without driving
        # --- local safety layer (issue 15) and stall/contact recovery
        if footprint is None:
            footprint = Footprint(radius_m=0.3 if robot_limits is None else robot_limits.radius_m)
        self.footprint = footprint

        limits = controller if robot_limits is None else robot_limits
        self._safety = LocalSafety(
            footprint,
            rewind.safety,
            min(controller.max_linear_mps, limits.max_linear_mps),
            min(controller.max_linear_accel_mps2, limits.max_linear_accel_mps2),
            self._max_w,
        )
        self.incidents: list[RewindIncident] = []
        self.shortcuts: list[RewindShortcut] = []
        self._shortcut_tries = 0  # shortcut alignments tried (taken or not)
        self.guard_ticks: dict[str, int] = {a.value: 0 for a in GuardAction}
        self._trail: list[tuple[float, float]] = []  # positions driven, odometry frame
        self._retries = 0  # back-off-and-retry cycles towards the current waypoint
        self._backoff: _Backoff | None = None
        self._still: tuple[float, Pose2] | None = None  # (since, odometry) while not moving
        self._idle_since: float | None = None  # own command zero short of p0, since
        self._blocked_since: float | None = None
        # pure pursuit's look-ahead halvings while the way is blocked (`_tighten`)
        self._tight = _Tight()
        self._submit = submit
        # an alignment waiting for its registration job: its steps and the job
        self._inflight: tuple[_AlignSteps, JobLike] | None = None
        self._bumper = False
        self._realign = False  # the pending alignment is a re-alignment after a back-off

    # --- plan ---------------------------------------------------------------------------
    def _build_plan(self) -> None:
        """Waypoints p_n..p_0 (III-C subsampling) split into drive and rotate legs."""
        poses = [kf.T_odom_base for kf in self._keyframes]
        kept = rewind_waypoint_indices(self._keyframes, self.config)
        order = list(reversed(kept))  # p_n first
        self.waypoints: list[_Waypoint] = []
        self.legs: list[_Leg] = []
        prev_i: int | None = None
        for i in order:
            p = poses[i]
            is_rotation = prev_i is not None and (
                poses[prev_i].distance_to(p) < self.config.rotation_only_m
            )
            kind: Literal["drive", "rotate"] = "rotate" if is_rotation else "drive"
            if kind == "rotate":
                leg = _Leg("rotate", np.array([[p.x, p.y]]), np.zeros(1), [])
                self.legs.append(leg)
            else:
                if not self.legs or self.legs[-1].kind != "drive":
                    start = poses[prev_i] if prev_i is not None else p
                    self.legs.append(_Leg("drive", np.array([[start.x, start.y]]), np.zeros(1), []))
                leg = self.legs[-1]
                if prev_i is not None:
                    # dense recorded positions between the previous waypoint and this one
                    dense = [poses[k] for k in range(prev_i - 1, i - 1, -1)]
                    pts = np.array([[q.x, q.y] for q in dense]).reshape(-1, 2)
                    leg.path_xy = np.vstack([leg.path_xy, pts])
            self.waypoints.append(_Waypoint(i, p, kind, len(self.legs) - 1))
            leg.waypoints.append(len(self.waypoints) - 1)
            prev_i = i
        # for the shortcuts: each waypoint's pose, height and recorded driving so far
        travel = np.concatenate(
            [[0.0], np.cumsum([poses[k].distance_to(poses[k - 1]) for k in range(1, len(poses))])]
        )
        self._wp_xyt = np.array([[w.pose.x, w.pose.y, w.pose.theta] for w in self.waypoints])
        self._wp_xyt = self._wp_xyt.reshape(-1, 3)
        self._wp_z = np.array(
            [
                float((getattr(self._keyframes[w.keyframe_index], "attitude", None) or (0.0,))[0])
                for w in self.waypoints
            ]
        )
        self._wp_travel = travel[[w.keyframe_index for w in self.waypoints]]
        self._travel = travel
        for leg in self.legs:
            if leg.kind == "drive":
                # drop repeated vertices (keyframes taken without moving)
                keep = np.ones(len(leg.path_xy), bool)
                keep[1:] = np.hypot(*np.diff(leg.path_xy, axis=0).T) > 1e-6
                leg.path_xy = leg.path_xy[keep]
                leg.cum_m = _cumulative(leg.path_xy)
                for w in leg.waypoints:
                    wp = self.waypoints[w]
                    d = np.hypot(*(leg.path_xy - wp.pose.translation).T)
                    wp.arc_m = float(leg.cum_m[int(np.argmin(d))])

    @property
    def waypoint_poses(self) -> list[Pose2]:
        """The rewind's waypoints p_n..p_0 in driving order (odometry frame)."""
        return [w.pose for w in self.waypoints]

    # --- estimate -----------------------------------------------------------------------
    def estimate(self) -> Pose2:
        """The corrected pose now (odometry frame of the forward run)."""
        return self._T_est_odom @ self._odom

    @property
    def correction(self) -> Pose2:
        """``T_est_odom``: maps the raw odometry pose to the corrected estimate."""
        return self._T_est_odom

    @correction.setter
    def correction(self, T_est_odom: Pose2) -> None:
        """Continue from a known correction (a resumed mission's last ``T_est_odom``)."""
        self._T_est_odom = T_est_odom

    def summary(self) -> dict[str, Any]:
        """Counts for the mission log: steps, accepted, rejected (+ dropouts, state)."""
        accepted = sum(1 for s in self.report if s.accepted)
        dropouts = sum(
            1 for s in self.report if s.outcome is StepOutcome.NO_CLOUD and s.kind != "realign"
        )
        disabled = sum(1 for s in self.report if s.outcome is StepOutcome.ICP_DISABLED)
        return {
            "steps": len(self.report),
            "accepted": accepted,
            "partial": sum(1 for s in self.report if s.accepted and s.partial),
            "rejected": len(self.report) - accepted - dropouts - disabled,
            "dropouts": dropouts,
            "waypoints": len(self.waypoints),
            "done": self.done,
            "failed": None if self.failed is None else self.failed.message,
            "failure": None if self.failed is None else self.failed.to_dict(),
            "distance_to_home_m": self.estimate().distance_to(self._keyframes[0].T_odom_base),
            "limited": sum(1 for s in self.report if s.limited),
            "shortcuts": [c.to_dict() for c in self.shortcuts],
            "shortcut_tries": self._shortcut_tries,
            "skipped_waypoints": sum(c.to_waypoint - c.from_waypoint - 1 for c in self.shortcuts),
            "backoffs": len([i for i in self.incidents if i.retry > 0]),
            "incidents": [i.to_dict() for i in self.incidents],
            "min_clearance_m": (
                self._safety.min_clearance_m
                if math.isfinite(self._safety.min_clearance_m)
                else None
            ),
            "guard_ticks": dict(self.guard_ticks),
        }

    # --- control loop -------------------------------------------------------------------
    def step(self, obs: Observation, dt_s: float) -> tuple[float, float]:
        """One tick: update the estimate, align when due, return ``(v m/s, w rad/s)``.

        Every command passes the local safety layer (`planning.safety.LocalSafety.guard`)
        against the scan and clouds seen so far; a stall, a contact or a blocked way starts
        a back-off along the way the robot came and a retry (``SafetyConfig.max_retries``
        per waypoint), then the rewind fails with the typed reason.
        """
        self._now = obs.stamp_s
        self._odom = obs.T_odom_base
        if obs.scan is not None and self._scan_height_m is not None:
            # its points are made only when a cloud is aligned (2 Hz at most, not 10 Hz)
            self._last_scan = (obs.stamp_s, obs.T_odom_base, obs.scan)
        self._safety.observe(obs)
        self._record_trail(obs.T_odom_base)
        if self._t0 is None:
            self._t0 = obs.stamp_s
            self._initial_turn = self._needs_initial_turn(self.estimate())
            self._start_at_p_n = bool(self.waypoints) and (
                self.estimate().distance_to(self.waypoints[0].pose) <= self.config.start_arrival_m
            )
        if self.done or self.failed:
            return 0.0, 0.0
        if obs.stamp_s - self._t0 > self.config.max_duration_s:
            self._fail(
                RewindFailureReason.TIMED_OUT,
                f"rewind timed out after {self.config.max_duration_s:.0f} s",
            )
            return 0.0, 0.0
        if self._backoff is not None:
            cmd = self._backoff_step(obs, dt_s)
            if cmd is not None:
                return cmd
        v, w = self._plan_step(obs, dt_s)
        if self.done or self.failed:
            return 0.0, 0.0
        if self._idle(v, w):
            return 0.0, 0.0
        return self._guarded(v, w, obs)

    def _idle(self, v: float, w: float) -> bool:
        """The rewind's own command zero short of p0 for ``idle_timeout_s``: fails it
        (stalled). Nothing the rewinder waits for before p0 holds the robot still (clouds are
        awaited while driving on), so a zero command that lasts is a fault; the behaviour's
        stuck test and the safety layer's stall test both count only commanded motion."""
        if self._wp >= len(self.waypoints) or abs(v) > 1e-9 or abs(w) > 1e-9:
            self._idle_since = None
            return False
        if self._idle_since is None:
            self._idle_since = self._now
        if self._now - self._idle_since < self.config.idle_timeout_s:
            return False
        wp = self.waypoints[self._wp]
        self._fail(
            RewindFailureReason.STALLED,
            f"rewind idle: no command towards waypoint {self._wp} ({wp.kind}, at"
            f" ({wp.pose.x:.2f}, {wp.pose.y:.2f})) for {self.config.idle_timeout_s:.0f} s",
        )
        return True

    def _plan_step(self, obs: Observation, dt_s: float) -> tuple[float, float]:
        """The rewind's own command (before the safety layer) and its bookkeeping."""
        est = self.estimate()
        if self._initial_turn:
            err = normalize_angle(self.waypoints[0].pose.theta - est.theta)
            if abs(err) > self.config.rotation_tolerance_rad:
                w = float(np.clip(self.config.rotation_gain * err, -self._max_w, self._max_w))
                return 0.0, w
            self._initial_turn = False
        if self._start_at_p_n:
            self._start_at_p_n = False
            self._arrive(0)  # aligned against p_n's cloud from here: ICP absorbs the offset
        self._update_arrivals(est)
        if self._inflight is not None:
            # one alignment at a time: the next cloud waits for this one's result
            if self._resume_align():
                est = self.estimate()
                if self._wp >= len(self.waypoints):
                    self._check_home(est)
                    if self.done:
                        return 0.0, 0.0
        elif self._pending is not None and self._align_due(obs):
            self._try_align(self._pending, obs)
            est = self.estimate()
            if self._wp >= len(self.waypoints):
                self._check_home(est)
                if self.done:
                    return 0.0, 0.0
        return self._command(est, dt_s)

    def _align_due(self, obs: Observation) -> bool:
        """A cloud arrived, or (``scan_only``) a scan and the alignment period is over."""
        if not self._scan_only:
            return obs.cloud_base is not None
        if (
            obs.scan is None
            or obs.stamp_s - self._last_scan_align_s < self.config.scan_align_period_s
        ):
            return False
        self._last_scan_align_s = obs.stamp_s
        return True

    # --- local safety, stalls and back-offs (issue 15) -----------------------------------
    def _record_trail(self, odom: Pose2) -> None:
        """Positions driven (odometry frame, every 5 cm; the last ~10 m): the way back."""
        if (
            not self._trail
            or math.hypot(odom.x - self._trail[-1][0], odom.y - self._trail[-1][1]) >= 0.05
        ):
            self._trail.append((odom.x, odom.y))
            if len(self._trail) > 200:
                del self._trail[:50]

    def _guarded(self, v: float, w: float, obs: Observation) -> tuple[float, float]:
        """``(v, w)`` through the safety layer; detects stalls, contacts and blocked ways."""
        g = self._safety.guard(v, w, obs.T_odom_base)
        self.guard_ticks[g.action.value] += 1
        cfg = self.config.safety
        bumper = bool(obs.extras.get("bumper", False))
        contact = bumper and not self._bumper  # a new contact (the report stays on)
        self._bumper = bumper
        cause: RewindFailureReason | None = None
        detail = ""
        if contact and cfg.enabled:
            cause, detail = RewindFailureReason.CONTACT, "contact reported by the robot"
        if g.action == GuardAction.BLOCKED and abs(v) > 1e-9:
            self._tighten()
            if self._blocked_since is None:
                self._blocked_since = self._now
            elif self._now - self._blocked_since >= cfg.stall_timeout_s and cause is None:
                cause = RewindFailureReason.BLOCKED
                detail = (
                    f"no free motion towards the next waypoint for {cfg.stall_timeout_s:.0f} s"
                    f" (free {g.free_m:.2f} m along the commanded arc)"
                )
        else:
            self._blocked_since = None
        if cause is None and self._stalled(g.v, g.w, obs.T_odom_base):
            cause = RewindFailureReason.STALLED
            detail = f"commanded to move but no motion for {cfg.stall_timeout_s:.0f} s"
        if cause is not None and cfg.enabled:
            self._incident(cause, detail, g.clearance_m)
            return 0.0, 0.0
        return g.v, g.w

    def _stalled(self, v: float, w: float, odom: Pose2) -> bool:
        """Commanded to translate (or turn) but odometry moved < 5 cm / 3 deg for
        ``stall_timeout_s``."""
        moving = abs(v) >= 0.02 or abs(w) >= 0.1
        still = self._still
        if (
            not moving
            or still is None
            or still[1].distance_to(odom) > 0.05
            or abs(normalize_angle(odom.theta - still[1].theta)) > 0.05
        ):
            self._still = (self._now, odom) if moving else None
            return False
        return self._now - still[0] >= self.config.safety.stall_timeout_s

    def _incident(self, cause: RewindFailureReason, detail: str, clearance_m: float) -> None:
        """Back off and retry, or fail once this waypoint's retries are spent."""
        cfg = self.config.safety
        w = min(self._wp, len(self.waypoints) - 1)
        self._still, self._blocked_since = None, None
        if self._retries >= cfg.max_retries:
            self.incidents.append(RewindIncident(self._now, w, cause, 0, clearance_m, detail))
            self._fail(
                cause,
                f"rewind {cause.value} towards waypoint {w}: {detail}; {self._retries}"
                f" back-off(s) and retries did not get past",
                retries=self._retries,
            )
            return
        self._retries += 1
        self.incidents.append(
            RewindIncident(self._now, w, cause, self._retries, clearance_m, detail)
        )
        logger.info(
            "rewind: %s towards waypoint %d (%s); backing off %.2f m, retry %d of %d",
            cause.value,
            w,
            detail,
            cfg.backoff_m,
            self._retries,
            cfg.max_retries,
        )
        self._follower.reset()
        self._follower.set_path(self._backoff_path(), backwards=not self.config.drive_backwards)
        self._backoff = _Backoff(cause, self._now)

    def _backoff_path(self) -> FloatArray:
        """Back along the way driven until ``backoff_m`` from here, estimate frame (N, 2).

        The robot was there a moment ago, so it is the one way known to be free. With no
        trail yet (a stall at the very start) it is a straight line opposite to the
        direction of travel, which the safety layer still checks."""
        here = np.array([self._odom.x, self._odom.y])
        pts = [here]
        reach = 0.0
        for xy in reversed(self._trail):
            # only points farther from here than the last one kept: after a retry the
            # trail folds back on itself (out on the back-off, in again on the retry)
            p = np.asarray(xy)
            d = float(np.hypot(*(p - here)))
            if d <= reach + 0.01:
                continue
            pts.append(p)
            reach = d
            if reach >= self.config.safety.backoff_m:
                break
        if reach < 0.1:
            ahead = 1.0 if self.config.drive_backwards else -1.0  # the way the rewind came
            far = self._odom @ Pose2(ahead * self.config.safety.backoff_m, 0.0, 0.0)
            pts = [here, far.translation]
        return self._T_est_odom.transform_points(np.array(pts))

    def _backoff_step(self, obs: Observation, dt_s: float) -> tuple[float, float] | None:
        """Drive the back-off; ``None`` once it is over (the retry then starts)."""
        assert self._backoff is not None
        cfg = self.config.safety
        est = self.estimate()
        v, w = self._follower.compute(est, dt_s)
        g = self._safety.guard(v, w, obs.T_odom_base)
        self.guard_ticks[g.action.value] += 1
        over = self._follower.done or self._now - self._backoff.started_s > cfg.backoff_timeout_s
        if not over and (g.action == GuardAction.BLOCKED and abs(v) > 1e-9):
            # cannot back off either: retry from here (the retry count still bounds it)
            over = self._now - self._backoff.started_s >= cfg.stall_timeout_s
        if not over and self._stalled(g.v, g.w, obs.T_odom_base):
            over = True
        if not over:
            return g.v, g.w
        self._backoff = None
        self._still, self._blocked_since = None, None
        self._retry(est)
        return None

    def _retry(self, est: Pose2) -> None:
        """After a back-off: follow the rest of the way from where the robot is, and align
        once more with the last waypoint's cloud (the robot is back near it; a stall often
        means the estimate is off)."""
        self._follower.reset()
        if self._home_path or self._wp >= len(self.waypoints):
            self._home_path = False  # _check_home re-approaches p_0 from here
            self._home_attempts = max(self._home_attempts - 1, 0)
        elif self._leg >= 0 and self.legs[self._leg].kind == "drive":
            self._resume_leg(self._leg, est)
        if self._pending is None and self.config.use_icp and self._wp >= 1:
            self._pending = self._wp - 1
            self._pending_since = self._now
            self._last_attempt = None
            self._realign = True

    def _set_leg_path(self, leg: _Leg, path: FloatArray) -> None:
        """Give ``leg`` a new path; its waypoints not yet reached get their arc lengths on it."""
        leg.path_xy = path
        leg.cum_m = _cumulative(path)
        for w in leg.waypoints:
            if w < self._wp:
                continue
            wp = self.waypoints[w]
            d = np.hypot(*(path - wp.pose.translation).T)
            wp.arc_m = float(leg.cum_m[int(np.argmin(d[1:]) + 1)]) if len(d) > 1 else 0.0
        self._leg_progress_idx = 0

    def _resume_leg(self, leg_index: int, est: Pose2) -> None:
        """Follow the rest of drive leg ``leg_index`` from the robot's position."""
        leg = self.legs[leg_index]
        lo = max(self._leg_progress_idx - 20, 0)
        s = _project(leg.path_xy, leg.cum_m, est.translation, lo, len(leg.path_xy))
        rest = leg.path_xy[leg.cum_m > s + 1e-6]
        if len(rest) == 0:
            rest = leg.path_xy[-1:]
        self._set_leg_path(leg, np.vstack([est.translation[None, :], rest]))
        self._follower.set_path(leg.path_xy, backwards=self.config.drive_backwards)

    def _path_ahead(self, est: Pose2) -> FloatArray:
        """(K, 2) the way the robot is about to follow, estimate frame: from the path
        follower's look-ahead point along the current (or next) drive leg for
        ``SafetyConfig.path_check_m``, or p_0 once all waypoints are reached."""
        cfg = self.config.safety
        if self._wp >= len(self.waypoints):
            return self._home_target().translation[None, :]
        leg_index = self.waypoints[self._wp].leg
        for k in range(leg_index, len(self.legs)):
            leg = self.legs[k]
            if leg.kind != "drive" or len(leg.path_xy) < 2:
                continue
            if k == self._leg:
                lo = max(self._leg_progress_idx - 1, 0)
                s0 = _project(leg.path_xy, leg.cum_m, est.translation, lo, lo + 40)
            else:
                s0 = 0.0
            look = self._lookahead_m
            s = np.arange(s0 + float(look), s0 + cfg.path_check_m + 1e-9, 0.05)
            s = s[s <= leg.cum_m[-1]]
            if len(s) == 0:
                return leg.path_xy[-1:]
            x = np.interp(s, leg.cum_m, leg.path_xy[:, 0])
            y = np.interp(s, leg.cum_m, leg.path_xy[:, 1])
            return np.column_stack([x, y])
        return self.waypoints[self._wp].pose.translation[None, :]

    def _way_clearance(self, est: Pose2) -> float:
        """Clearance of the way ahead with the current estimate, m (see `_path_ahead`)."""
        return self._safety.path_clearance(est, self._odom, self._path_ahead(est))

    def _fail(self, reason: RewindFailureReason, message: str, retries: int = 0) -> None:
        self.failed = RewindFailure(
            reason, message, waypoint=min(self._wp, len(self.waypoints) - 1), retries=retries
        )
        logger.warning("rewind failed (%s): %s", reason.value, message)

    def _needs_initial_turn(self, est: Pose2) -> bool:
        """Near p_n but facing elsewhere (e.g. after part of the way home by map)?

        The first alignment is against p_n's cloud; seen from a heading tens of degrees
        off, the overlap is poor and the heading gate rejects it, so the rewind would
        start on uncorrected odometry. Turning in place first costs seconds.
        """
        if not self.waypoints:
            return False
        p_n = self.waypoints[0].pose
        near = est.distance_to(p_n) <= self.config.max_waypoint_offset_m
        off = abs(normalize_angle(p_n.theta - est.theta)) > self.config.initial_rotation_rad
        return near and off

    def _arrive(self, w: int) -> None:
        """Waypoint w reached: it now waits for the first cloud (a still-pending one lapses)."""
        if self._pending is not None:
            self._lapse("no cloud before the next waypoint")
        self._pending = w
        self._pending_since = self._now
        self._wp = w + 1
        self._retries = 0  # the retries are bounded per waypoint
        if not self.config.use_icp:
            self._skip(w, "icp disabled", StepOutcome.ICP_DISABLED)
            self._pending = None

    def _skip(self, w: int, reason: str, outcome: StepOutcome) -> None:
        wp = self.waypoints[w]
        est = self.estimate()
        self.report.append(
            RewindStep(
                waypoint=w,
                keyframe_id=int(self._keyframes[wp.keyframe_index].id),
                stamp_s=self._now,
                expected=wp.pose,
                odometry=self._odom,
                predicted=est,
                corrected=est,
                fitness=0.0,
                rmse_m=math.inf,
                min_eigenvalue=0.0,
                accepted=False,
                reason=reason,
                outcome=outcome,
                kind=wp.kind,
                clearance_m=self._way_clearance(est),
            )
        )
        if outcome is StepOutcome.NO_CLOUD:
            logger.info("rewind: waypoint %d had no cloud; continuing on odometry", w)

    def _update_arrivals(self, est: Pose2) -> None:
        cfg = self.config
        while self._wp < len(self.waypoints):
            wp = self.waypoints[self._wp]
            if wp.leg != self._leg:
                self._enter_leg(wp.leg, est)
            leg = self.legs[wp.leg]
            if wp.kind == "rotate":
                err = normalize_angle(wp.pose.theta - est.theta)
                if abs(err) > cfg.rotation_tolerance_rad:
                    return
            else:
                near = est.distance_to(wp.pose) <= cfg.waypoint_tolerance_m
                s = self._progress(leg, est)
                last = wp is self.waypoints[leg.waypoints[-1]]
                # passed it along the path (not for the last of a leg: the follower ends it)
                passed = s >= wp.arc_m - cfg.waypoint_tolerance_m and not last
                # the follower done is the leg's end reached (within its goal tolerance,
                # wider than the waypoints'): every waypoint of the leg is behind the robot.
                # Only the last counted here before, and a waypoint short of the end by more
                # than the waypoint tolerance but within the follower's held the robot
                # still, commanding nothing, until the mission's time limit (levels seed 12)
                if not (near or passed or self._follower.done):
                    return
            self._arrive(self._wp)

    def _progress(self, leg: _Leg, est: Pose2) -> float:
        """Arc length along ``leg`` of the estimate, searched forward from the last progress."""
        lo = max(self._leg_progress_idx - 1, 0)
        hi = min(lo + 40, len(leg.path_xy) - 1)
        s = _project(leg.path_xy, leg.cum_m, est.translation, lo, hi)
        self._leg_progress_idx = int(np.searchsorted(leg.cum_m, s, side="right") - 1)
        return s

    def _enter_leg(self, leg_index: int, est: Pose2) -> None:
        self._leg = leg_index
        self._leg_progress_idx = 0
        leg = self.legs[leg_index]
        if leg.kind == "drive":
            path = leg.path_xy
            if len(path) < 2 or np.hypot(*(path[0] - est.translation)) > 1e-3:
                # start the leg from where the robot is
                self._set_leg_path(leg, np.vstack([est.translation[None, :], path]))
                path = leg.path_xy
            self._follower.reset()
            self._follower.set_path(path, backwards=self.config.drive_backwards)

    def _command(self, est: Pose2, dt_s: float) -> tuple[float, float]:
        if self._wp >= len(self.waypoints):
            return self._home_command(est, dt_s)
        wp = self.waypoints[self._wp]
        if wp.kind == "rotate":
            err = normalize_angle(wp.pose.theta - est.theta)
            w = float(np.clip(self.config.rotation_gain * err, -self._max_w, self._max_w))
            return 0.0, w
        if self._tight.waypoint == self._wp and self._tight.level > 0:
            base = self._lookahead_m
            v, w = self._follower.compute(est, dt_s, lookahead_m=base / 2**self._tight.level)
        else:
            v, w = self._follower.compute(est, dt_s)
        return float(v), float(w)

    @property
    def _lookahead_m(self) -> float:
        """The follower's configured look-ahead, m (0.5 for a follower without one)."""
        return float(getattr(getattr(self._follower, "config", None), "lookahead_m", 0.5))

    def _tighten(self) -> None:
        """The commanded arc is blocked: pursue a nearer point of the path.

        Pure pursuit aims at the point ``lookahead_m`` along the path, so at a corner it
        drives the chord, inside the path that was driven. With a gallery barely wider than
        the robot the chord meets the wall: the safety layer holds the translation, the
        follower (aligned with its chord) asks for no turn, and the robot stood until the
        stall timeout, backed off and came back to the same stand-off (0.8 m galleries, a
        0.6 m robot). Each ``_TIGHTEN_S`` of blocking halves the look-ahead (at most
        ``_TIGHTEN_LEVELS`` times), so the aim walks back onto the path driven on the way
        out; the next waypoint reached restores it."""
        t = self._tight
        if t.waypoint != self._wp:
            t.waypoint, t.level, t.since = self._wp, 0, self._now
        t.level = min(int((self._now - t.since) / _TIGHTEN_S), _TIGHTEN_LEVELS)

    def _home_command(self, est: Pose2, dt_s: float) -> tuple[float, float]:
        """After p_0: wait for the verifying cloud, then stop or re-approach."""
        if self._pending is not None:
            if self._now - self._pending_since <= self.config.home_cloud_wait_s:
                return 0.0, 0.0
            self._lapse("no cloud at p0")
        self._check_home(est)
        if self.done or self.failed:
            return 0.0, 0.0
        if self._home_path:
            if self._follower.done or est.distance_to(self._home_target()) <= (
                self.config.waypoint_tolerance_m
            ):
                self._home_path = False
                self._pending = len(self.waypoints) - 1
                self._pending_since = self._now
                if not self.config.use_icp:
                    self._pending = None
                return 0.0, 0.0
            v, w = self._follower.compute(est, dt_s)
            return float(v), float(w)
        return 0.0, 0.0

    def _home_target(self) -> Pose2:
        return self._keyframes[0].T_odom_base

    def _check_home(self, est: Pose2) -> None:
        """Done within d_max of p_0; otherwise re-approach p_0 a bounded number of times."""
        if self._pending is not None:
            return
        home = self._home_target()
        if est.distance_to(home) <= self.config.d_max_m:
            self.done = True
            logger.info("rewind: home, %.3f m from p0", est.distance_to(home))
            return
        if self._home_path:
            return
        if self._home_attempts >= self.config.home_attempts:
            self._fail(
                RewindFailureReason.NOT_HOME,
                f"rewind: still {est.distance_to(home):.2f} m from p0 after"
                f" {self._home_attempts} re-approaches",
            )
            return
        self._home_attempts += 1
        path = np.array([[est.x, est.y], [home.x, home.y]])
        self._follower.reset()
        self._follower.set_path(path, backwards=self.config.drive_backwards)
        self._home_path = True

    # --- correction (paper eq. 2) -------------------------------------------------------
    def _stored_cloud(self, keyframe_index: int) -> PreparedCloud | None:
        """The waypoint's stored cloud, downsampled with normals, loaded from disk on demand.

        Only the pending waypoint's cloud is kept (its retries and the re-approaches of p_0
        reuse it): memory stays bounded however long the trajectory.
        """
        if keyframe_index not in self._cloud_cache:
            self._cloud_cache.clear()
            kf = self._keyframes[keyframe_index]
            try:
                pts = kf.load_cloud()
            except Exception as exc:  # a missing PCD must not stop the homing
                logger.warning("rewind: keyframe %s cloud unavailable: %s", kf.id, exc)
                return None
            if len(pts) == 0:  # a keyframe without a cloud (or a planned pose)
                return None
            # a stored cloud is already at the registration voxel (perception.keyframes)
            voxel = float(getattr(kf, "cloud_voxel_m", 0.0))
            scan = _lidar_scan_of(kf) if self._scan_height_m is not None else None
            if scan is not None:
                strip = self._strip(scan.points())
                if voxel < self.registration.voxel_size_m:
                    voxel = 0.0  # the strip is at the registration voxel, the cloud is not
                pts = np.vstack([np.asarray(pts, dtype=np.float64).reshape(-1, 3), strip])
            self._cloud_cache[keyframe_index] = prepare_cloud(
                pts, self.registration, downsampled_m=voxel
            )
        return self._cloud_cache[keyframe_index]

    def _stored_scan(self, keyframe_index: int) -> MatchTarget | None:
        """The waypoint's stored lidar scan with normals (``scan_only``), kept for the
        pending waypoint only, like its cloud."""
        if keyframe_index not in self._scan_targets:
            self._scan_targets.clear()
            scan = getattr(self._keyframes[keyframe_index], "scan", None)
            xy = None if scan is None else scan.points()
            self._scan_targets[keyframe_index] = (
                None if xy is None or len(xy) == 0 else scan_target(xy, self.registration)
            )
        return self._scan_targets[keyframe_index]

    def _strip(self, scan_xy: FloatArray) -> FloatArray:
        assert self._scan_height_m is not None
        return scan_strip(
            scan_xy,
            self._scan_height_m,
            self.config.scan_strip_m,
            self.registration.voxel_size_m,
            self.registration.normal_radius_m,
        )

    def _source_cloud(self, obs: Observation) -> FloatArray | None:
        """The cloud to align for ``obs``: its depth cloud, with the newest lidar scan as a
        strip (moved to this pose by odometry when it is from an earlier tick)."""
        cloud = obs.cloud_base
        if cloud is None or self._last_scan is None:
            return cloud
        stamp, odom, scan = self._last_scan
        xy = scan.points()
        if obs.stamp_s - stamp > _SCAN_MAX_AGE_S or len(xy) == 0:
            return cloud
        xy = (obs.T_odom_base.inverse() @ odom).transform_points(xy)
        return np.vstack([np.asarray(cloud, dtype=np.float64).reshape(-1, 3), self._strip(xy)])

    def _try_align(self, w: int, obs: Observation) -> None:
        """Align the cloud of ``obs`` for pending waypoint ``w``; retry later if rejected.

        With ``submit`` the registrations run as jobs: what is not done within this tick
        resumes in a later one (`_resume_align`)."""
        self._run_align(self._try_align_steps(w, obs), None)

    def _run_align(self, steps: _AlignSteps, value: Any) -> None:
        """Advance an alignment: send ``value`` (None to start), compute or submit each
        registration it asks for; keep it in flight at the first job not done yet."""
        try:
            request = steps.send(value)
            while True:
                if self._submit is None:
                    value = request()
                else:
                    job = self._submit("rewind alignment", request)
                    if not job.done():
                        self._inflight = (steps, job)
                        return
                    value = job.result()
                request = steps.send(value)
        except StopIteration:
            self._inflight = None

    def _resume_align(self) -> bool:
        """The alignment in flight goes on if its job is done; True when it did."""
        assert self._inflight is not None
        steps, job = self._inflight
        if not job.done():
            return False
        self._inflight = None
        self._run_align(steps, job.result())
        return True

    def cancel_jobs(self) -> None:
        """Forget an alignment in flight (the rewind is pre-empted; its result is dropped)."""
        if self._inflight is not None:
            self._inflight[0].close()
            self._inflight = None

    def _try_align_steps(self, w: int, obs: Observation) -> _AlignSteps:
        """`_try_align` as steps (see `_run_align`)."""
        attempts = 1 + (self._last_attempt.attempts if self._last_attempt is not None else 0)
        step = yield from self._attempt_steps(w, obs)
        if self._pending != w:
            # the robot arrived at the next waypoint while this ran (a job, on a robot):
            # the correction is applied (it holds at the observation's odometry pose);
            # the next waypoint's alignment comes with the next cloud
            if step.accepted:
                step.attempts = attempts
                self.report.append(step)
            return
        step.attempts = attempts
        if self._realign:
            step.kind = "realign"
        if (
            step.accepted
            or attempts >= self.config.max_attempts
            or step.outcome is StepOutcome.NO_STORED_CLOUD
        ):
            self.report.append(step)
            self._pending = None
            self._last_attempt = None
            realign, self._realign = self._realign, False
            if step.accepted and not realign:
                yield from self._try_shortcut_steps(w, obs)
        else:
            self._last_attempt = step

    # --- shortcuts: the loops of the recorded trajectory ---------------------------------
    def _shortcut_candidates(self, w: int) -> list[int]:
        """Later waypoints recorded at nearly waypoint ``w``'s pose, farthest along first.

        An exploration drives back and forth (a frontier, then another across the map,
        then back); its rewind would retrace every pass. A later waypoint (recorded
        earlier) within ``shortcut_radius_m``, ``shortcut_max_heading_rad`` and
        ``shortcut_max_height_m`` of ``w``, with ``shortcut_min_loop_m`` ..
        ``shortcut_max_loop_m`` of recorded driving between them, is the same place seen
        the same way; successive candidates lie at least ``shortcut_min_loop_m`` apart.
        """
        cfg = self.config
        n = len(self.waypoints)
        if not cfg.shortcuts or cfg.shortcut_tries == 0 or w + 2 >= n:
            return []
        p, later = self._wp_xyt[w], self._wp_xyt[w + 2 :]
        near = np.hypot(later[:, 0] - p[0], later[:, 1] - p[1]) <= cfg.shortcut_radius_m
        near &= np.abs(np.angle(np.exp(1j * (later[:, 2] - p[2])))) <= cfg.shortcut_max_heading_rad
        near &= np.abs(self._wp_z[w + 2 :] - self._wp_z[w]) <= cfg.shortcut_max_height_m
        loop = self._wp_travel[w] - self._wp_travel[w + 2 :]
        near &= (loop >= cfg.shortcut_min_loop_m) & (loop <= cfg.shortcut_max_loop_m)
        out: list[int] = []
        for m in (np.flatnonzero(near)[::-1] + w + 2).tolist():
            if out and self._wp_travel[m] - self._wp_travel[out[-1]] < cfg.shortcut_min_loop_m:
                continue
            out.append(m)
            if len(out) >= cfg.shortcut_tries:
                break
        return out

    def _try_shortcut_steps(self, w: int, obs: Observation) -> _AlignSteps:
        """Waypoint ``w``'s alignment was accepted: align the same observation with the
        farthest shortcut candidate's stored cloud, and continue after it if that holds.

        The alignment verifies the place (odometry alone drifts 0.2-0.5 m over a 10-40 m
        loop) and sets the estimate in the later waypoint's frame, so the rest of the way
        home follows that part of the recording with its own correction (eq. 2).
        """
        for m in self._shortcut_candidates(w):
            self._shortcut_tries += 1
            predicted = self._T_est_odom @ obs.T_odom_base
            step = yield from self._attempt_steps(m, obs, shortcut=True)
            if not step.accepted:
                logger.debug("rewind: shortcut %d -> %d not taken: %s", w, m, step.reason)
                continue
            loop = float(self._wp_travel[w] - self._wp_travel[m])
            step.kind = "shortcut"
            step.attempts = 1
            step.reason = (
                f"ok (shortcut from waypoint {w}: {m - w - 1} waypoints, {loop:.1f} m of the"
                " recording skipped)"
            )
            self.report.append(step)
            self.shortcuts.append(
                RewindShortcut(
                    obs.stamp_s, w, m, loop, step.fitness, predicted.distance_to(step.corrected)
                )
            )
            logger.info("rewind: %s", step.reason)
            self._jump_to(m)
            step.clearance_m = self._way_clearance(self.estimate())
            return

    def _multistart(
        self, align: Callable[[Pose2], RegistrationResult], guess: Pose2
    ) -> tuple[RegistrationResult, str]:
        """A shortcut's alignment from the odometry's guess and from guesses
        ``shortcut_search_m`` ahead, behind and to either side of it: the best accepted
        result, and why it is ambiguous ('' if it is not).

        The guess is off by the loop's drift. Along a corridor, ICP from a wrong guess can
        settle on the walls alone and still hold most of the cloud (a fake corridor, 0.8 m
        of drift: fitness 0.86 at the guess, the true place 0.8 m away), so the place is
        verified only when no start converges elsewhere with nearly the same fitness.
        """
        d = self.config.shortcut_search_m
        starts = [guess] + [
            guess @ Pose2(dx, dy, 0.0) for dx, dy in ((d, 0), (-d, 0), (0, d), (0, -d))
        ]
        results = [align(g) for g in starts]
        held = [r for r in results if r.accepted]
        if not held:
            return results[0], ""
        best = max(held, key=lambda r: r.fitness)
        margin = self.config.shortcut_fitness_margin
        rivals = [
            r
            for r in held
            if r.delta.distance_to(best.delta) > 0.2 and r.fitness >= best.fitness - margin
        ]
        if not rivals:
            return best, ""
        far = max(r.delta.distance_to(best.delta) for r in rivals)
        return best, (
            f"shortcut: ambiguous ({len(rivals)} other alignment(s) up to {far:.2f} m away"
            f" within {margin:.2f} of its fitness {best.fitness:.2f})"
        )

    def _shortcut_rejected(
        self,
        m: int,
        res: RegistrationResult,
        predicted: Pose2,
        corrected: Pose2,
        obs: Observation,
    ) -> str:
        """Why a shortcut alignment with waypoint ``m`` does not hold ('' if it does)."""
        cfg = self.config
        if res.fitness < cfg.shortcut_min_fitness:
            return f"shortcut: fitness {res.fitness:.2f} below {cfg.shortcut_min_fitness:.2f}"
        moved = predicted.distance_to(corrected)
        if moved > cfg.shortcut_max_correction_m:
            return (
                f"shortcut: moves the estimate {moved:.2f} m (at most"
                f" {cfg.shortcut_max_correction_m:.2f})"
            )
        if not self.config.safety.enabled:
            return ""
        # the way on from m was driven: with this alignment it must be clear of what the
        # robot sees now, or the alignment is what is wrong
        path = self._recorded_path_from(self.waypoints[m].keyframe_index)
        clearance = self._safety.path_clearance(corrected, obs.T_odom_base, path)
        required = self.footprint.radius_m + self.config.safety.correction_margin_m
        if clearance < required:
            return f"shortcut: the way on would pass {clearance:.2f} m from what is seen now"
        return ""

    def _recorded_path_from(self, keyframe_index: int) -> FloatArray:
        """(K, 2) recorded positions from keyframe ``keyframe_index`` towards the start for
        ``SafetyConfig.path_check_m``, odometry frame of the recording."""
        reach = self._travel[keyframe_index] - self.config.safety.path_check_m
        lo = int(np.searchsorted(self._travel, reach, side="left"))
        idx = range(keyframe_index, max(lo, 0) - 1, -1)
        return np.array(
            [[self._keyframes[k].T_odom_base.x, self._keyframes[k].T_odom_base.y] for k in idx]
        ).reshape(-1, 2)

    def _jump_to(self, m: int) -> None:
        """Continue the rewind after waypoint ``m`` from where the robot is (beside p_m)."""
        self._wp = m + 1
        self._retries = 0
        if self._wp >= len(self.waypoints):
            return  # p_0 itself: the home check follows
        nxt = self.waypoints[self._wp]
        leg = self.legs[nxt.leg]
        self._leg = nxt.leg
        self._leg_progress_idx = 0
        self._follower.reset()
        if leg.kind != "drive":
            return
        rest = leg.path_xy
        if self.waypoints[m].leg == nxt.leg:  # m is on this leg: the leg from m on
            rest = leg.path_xy[leg.cum_m > self.waypoints[m].arc_m + 1e-6]
        if len(rest) == 0:
            rest = leg.path_xy[-1:]
        est = self.estimate()
        self._set_leg_path(leg, np.vstack([est.translation[None, :], rest]))
        self._follower.set_path(leg.path_xy, backwards=self.config.drive_backwards)

    def _tilts(self, keyframe_index: int, obs: Observation) -> tuple[FloatArray, FloatArray] | None:
        """(4, 4) roll-pitch rotations of the stored keyframe's base frame and of the current
        one (from its attitude and the IMU) on levels; None for a planar robot."""
        att = getattr(self._keyframes[keyframe_index], "attitude", None)
        if att is None or obs.imu is None:
            return None
        G_j, G_t = np.eye(4), np.eye(4)
        G_j[:3, :3] = Pose3(roll=att[1], pitch=att[2]).rotation()
        G_t[:3, :3] = Pose3(roll=obs.imu.roll_rad, pitch=obs.imu.pitch_rad).rotation()
        return G_j, G_t

    def _lapse(self, reason_if_no_cloud: str) -> None:
        """The pending waypoint is given up: report its last rejected try, or no cloud."""
        assert self._pending is not None
        if self._last_attempt is not None:
            self.report.append(self._last_attempt)
        elif not self._realign:  # a re-alignment without a cloud is simply not made
            self._skip(self._pending, reason_if_no_cloud, StepOutcome.NO_CLOUD)
        self._pending = None
        self._last_attempt = None
        self._realign = False

    def _attempt_steps(
        self, w: int, obs: Observation, shortcut: bool = False
    ) -> Generator[Callable[[], Any], Any, RewindStep]:
        """Align ``obs`` with waypoint ``w``'s stored cloud (scan); apply it when it holds.
        Yields the registration to compute (a function of snapshots: the clouds, the
        guess), is sent its ``(result, ambiguity)``; returns the step.

        ``shortcut``: the robot is not at ``w`` by the plan but beside it, at a waypoint
        recorded earlier in the rewind (`_try_shortcut`): only a full alignment of at least
        ``shortcut_min_fitness`` holds, and it must keep the way on from ``w`` clear.
        """
        wp = self.waypoints[w]
        p_j = wp.pose
        # the estimate when ``obs`` was taken (now, unless this waits for a job)
        predicted = self._T_est_odom @ obs.T_odom_base
        target = None if self._scan_only else self._stored_cloud(wp.keyframe_index)
        step = RewindStep(
            waypoint=w,
            keyframe_id=int(self._keyframes[wp.keyframe_index].id),
            stamp_s=obs.stamp_s,
            expected=p_j,
            odometry=obs.T_odom_base,
            predicted=predicted,
            corrected=predicted,
            fitness=0.0,
            rmse_m=math.inf,
            min_eigenvalue=0.0,
            accepted=False,
            reason="no stored cloud",
            outcome=StepOutcome.NO_STORED_CLOUD,
            kind=wp.kind,
        )
        res: RegistrationResult | None = None
        # initial guess: where odometry says c_t was taken, in the frame of p_j
        guess = p_j.inverse() @ predicted
        tilt: tuple[FloatArray, FloatArray] | None = None
        align: Callable[[Pose2], RegistrationResult] | None = None
        if self._scan_only:
            stored = self._stored_scan(wp.keyframe_index)
            if stored is None:
                step.reason = "no stored scan"
            elif obs.scan is not None:
                scan_xy, scan_target_ = obs.scan.points(), stored

                def align(g: Pose2) -> RegistrationResult:
                    return register_scan(scan_xy, scan_target_, g, self.registration)

        else:
            source = self._source_cloud(obs)
            if target is not None and source is not None:
                tilt = self._tilts(wp.keyframe_index, obs)
                cloud, cloud_target = source, target

                def align(g: Pose2) -> RegistrationResult:
                    T_guess = se2_to_se3(g)
                    if tilt is not None:
                        # on levels both clouds are in tilted base frames: the planar guess
                        # holds between the levelled frames (the same place, the same floor)
                        G_j, G_t = tilt
                        T_guess = np.linalg.inv(G_j) @ T_guess @ G_t
                    return register(cloud, cloud_target, T_guess, self.registration)

        ambiguity = ""
        if align is not None:
            a = align
            if shortcut:
                res, ambiguity = yield lambda: self._multistart(a, guess)
            else:
                res, ambiguity = yield lambda: (a(guess), "")
        if res is not None:
            step.fitness, step.rmse_m = res.fitness, res.inlier_rmse_m
            step.min_eigenvalue, step.icp_time_s = res.min_eigenvalue, res.time_s
            step.reason = res.reason
            step.outcome = StepOutcome.REJECTED
            step.constrained_dofs = res.constrained_dofs
            delta: Pose2 | None = res.delta if res.accepted else None
            if delta is not None and tilt is not None:
                # the correction in the level plane, not along the tilted base frames
                delta = se3_to_se2(tilt[0] @ res.T_target_source @ np.linalg.inv(tilt[1]))
            partial = False
            if (
                delta is None
                and self.config.accept_partial
                and res.partial_delta is not None
                and not shortcut
            ):
                # A corridor constrains the lateral offset and the heading but not the
                # position along its axis: correct what the clouds determine and keep
                # odometry for the rest. Rejecting the whole alignment instead lets the
                # lateral drift of a long corridor grow until the robot meets a wall.
                delta, partial = res.partial_delta, True
            if delta is not None:
                # homing paper III-C, eq. 2: [x_t, y_t, 1]^T = T_j [Δx, Δy, 1]^T and
                # θ_t = θ_j + Δθ normalised (both done by the SE(2) composition).
                corrected = p_j @ delta
                off_m = corrected.distance_to(p_j)
                off_rad = abs(normalize_angle(corrected.theta - p_j.theta))
                if off_m > self.config.max_waypoint_offset_m:
                    step.reason = f"inconsistent: {off_m:.2f} m from the expected pose"
                    step.outcome = StepOutcome.INCONSISTENT
                elif off_rad > self.config.max_waypoint_offset_rad:
                    step.reason = (
                        f"inconsistent: {math.degrees(off_rad):.1f} deg from the expected pose"
                    )
                    step.outcome = StepOutcome.INCONSISTENT
                elif shortcut and (
                    reason := ambiguity
                    or self._shortcut_rejected(w, res, predicted, corrected, obs)
                ):
                    step.reason = reason
                else:
                    step.accepted = True
                    step.partial = partial
                    step.outcome = StepOutcome.PARTIAL if partial else StepOutcome.ACCEPTED
                    if partial:
                        step.reason = f"ok (partial: {res.constrained_dofs} of 3 DOF constrained)"
                    correction = predicted.inverse() @ corrected
                    if self.config.safety.enabled and not shortcut:
                        # issue 15: the path ahead was driven on the way out; where this
                        # correction would put it inside what the scan sees now, the
                        # correction is what is wrong: apply only what the clearance allows
                        lim = self._safety.limit_correction(
                            predicted, correction, obs.T_odom_base, self._path_ahead(corrected)
                        )
                        if lim.limited:
                            step.limited, step.limit_fraction = True, lim.fraction
                            correction = lim.applied
                            corrected = predicted @ correction
                            logger.info(
                                "rewind: waypoint %d correction limited to %.0f %% (clearance"
                                " %.2f m with all of it, %.2f m applied)",
                                w,
                                100 * lim.fraction,
                                lim.clearance_full_m,
                                lim.clearance_m,
                            )
                    step.corrected = corrected
                    step.correction = correction
                    # keep the correction so later commands start from the corrected pose
                    self._T_est_odom = corrected @ obs.T_odom_base.inverse()
        step.clearance_m = self._way_clearance(self.estimate())
        if not step.accepted and not shortcut:
            logger.info("rewind: waypoint %d alignment rejected: %s", w, step.reason)
        return step
