"""The mission context: what behaviours share besides the robot and the world model.

Lives under the blackboard key ``/mission`` (interfaces.md, "Executive"). It belongs to the
behaviours layer (the executive in `mission` creates and fills it) because behaviours read
and write it and dependencies point ``behaviors <- mission``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from behaviors.jobs import JobRunner
from perception.geometry import Pose2
from perception.observation import Observation

if TYPE_CHECKING:
    from planning.arrival import ArrivalCheck

HomingMode = Literal["map", "rewind"]
Phase = Literal["explore", "homing", "done"]


class ClockLike(Protocol):
    def now(self) -> float: ...


EventSink = Callable[[str, dict[str, Any]], None]


@dataclass(slots=True)
class ConsistencyRecord:
    """One path-local consistency check (homing paper III-B) as the mission saw it.

    :param t: mission time of the check, s.
    :param consistent: the test's verdict on the scans along the planned path home.
    :param scans: number of scans tested (those near the path).
    :param time_s: CPU time of the test, s.
    :param footprint_violations: ids of the keyframes near the path where the map has an
        obstacle inside the robot's footprint (`perception.consistency.footprint`); any
        makes the check inconsistent.
    """

    t: float
    consistent: bool
    scans: int
    time_s: float
    pairs_tested: int = 0
    pairs_failed: int = 0
    inconsistent_scans: list[int] = field(default_factory=list)
    path_length_m: float = 0.0
    footprint_violations: list[int] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "consistent": self.consistent,
            "scans": self.scans,
            "time_s": self.time_s,
            "pairs_tested": self.pairs_tested,
            "pairs_failed": self.pairs_failed,
            "inconsistent_scans": list(self.inconsistent_scans),
            "path_length_m": self.path_length_m,
            "footprint_violations": list(self.footprint_violations),
        }


@dataclass(slots=True)
class RewindProgress:
    """How far a rewind got: what a re-entered or resumed `RewindTrajectory` continues from.

    Written by the rewind leaf; a resumed mission's executive fills it from ``state.json``
    (:meth:`from_state`) and writes it back there (:meth:`to_state`).

    :param started_s: mission clock when the rewind first started, s.
    :param keyframe_ids: ids of the forward trajectory being rewound (fixed at the start).
    :param last_keyframe_id: keyframe of the last waypoint reached.
    :param correction: odometry correction reached, ``(x m, y m, theta rad)`` of T_est_odom.
    :param finish_path: (N, 2) the arrival check's way home on its local map, odometry
        frame, m (`behaviors.arrival.VerifyArrival`), rewound in place of keyframes.
    :param keyframes: a resumed mission's recorded keyframes (not written to state.json).
    :param forward_xy: (N, 2) a resumed mission's forward true path, start frame, m, from
        the recording (evaluation only; not written to state.json).
    """

    started_s: float | None = None
    keyframe_ids: list[int] | None = None
    last_keyframe_id: int | None = None
    correction: tuple[float, float, float] | None = None
    finish_path: list[list[float]] | None = None
    keyframes: list[Any] | None = None
    forward_xy: np.ndarray | None = None

    def to_state(self) -> dict[str, Any]:
        """JSON-friendly (``state.json``: the same keys as before this type existed)."""
        out: dict[str, Any] = {}
        if self.started_s is not None:
            out["started_s"] = self.started_s
        if self.keyframe_ids is not None:
            out["keyframe_ids"] = list(self.keyframe_ids)
        if self.last_keyframe_id is not None:
            out["last_keyframe_id"] = self.last_keyframe_id
        if self.correction is not None:
            out["correction"] = list(self.correction)
        if self.finish_path is not None:
            out["finish_path"] = [list(p) for p in self.finish_path]
        return out

    @classmethod
    def from_state(cls, state: dict[str, Any] | None) -> RewindProgress:
        s = state or {}
        c = s.get("correction")
        ids = s.get("keyframe_ids")
        last = s.get("last_keyframe_id")
        path = s.get("finish_path")
        return cls(
            started_s=None if s.get("started_s") is None else float(s["started_s"]),
            keyframe_ids=None if ids is None else [int(i) for i in ids],
            last_keyframe_id=None if last is None else int(last),
            correction=None if c is None else (float(c[0]), float(c[1]), float(c[2])),
            finish_path=None if path is None else [[float(x), float(y)] for x, y in path],
        )


@dataclass(slots=True)
class PlanHome:
    """The latest A* plan home on the current map (map frame).

    :param path_xy: (N, 2) waypoints from the robot to home, metres, map frame.
    :param length_m: path length, metres.
    :param t: mission time of planning, s.
    :param map_version: `WorldModel.map_version` the plan was made on.
    :param result: the planner's `planning.astar.PlanResult` (what `FollowPath` executes).
    """

    path_xy: np.ndarray
    length_m: float
    t: float
    map_version: int
    result: Any = None  # the `planning.astar.PlanResult`


class _NullClock:
    def now(self) -> float:
        return 0.0


@dataclass(slots=True)
class MissionContext:
    """Shared mission state under ``/mission``.

    :param clock: mission clock (the simulator's clock in lock-step; wall clock on a robot).
    :param dt_s: period of one executive tick, s (what controllers integrate over).
    :param start_pose: home, ``Pose2(0, 0, 0)`` in the start (map == odom at start) frame.
    :param start_time_s: mission time at which the mission started, s.
    :param events: sink of event-log entries ``(type, fields)``; the recorder in a mission.
    :param rng: seeded generator for stochastic behaviours (e.g. Monte Carlo localization).
    """

    clock: ClockLike = field(default_factory=_NullClock)
    dt_s: float = 0.1
    start_pose: Pose2 = field(default_factory=Pose2)
    start_time_s: float = 0.0
    events: EventSink | None = None
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    observation: Observation | None = None
    phase: Phase = "explore"
    homing_mode: HomingMode | None = None
    homing_started_s: float | None = None
    plan_home: PlanHome | None = None
    consistency_checks: list[ConsistencyRecord] = field(default_factory=list)
    exploration_complete: bool = False
    #: how `Explore` itself ended: "complete" (nothing reachable left to explore) or
    #: "stuck" (the map cut the robot off); None while exploring or when something else
    #: (the budget, the battery, the consistency monitor) ended the exploration
    exploration_outcome: str | None = None
    exploration_ended: bool = False
    rewind_summary: dict[str, Any] | None = None
    rewind_pose: Pose2 | None = None
    rewind_progress: RewindProgress = field(default_factory=RewindProgress)
    #: arrival checks after map-based returns (`behaviors.arrival.VerifyArrival`)
    arrival_checks: list[ArrivalCheck] = field(default_factory=list)
    resumed: bool = False
    notes: dict[str, Any] = field(default_factory=dict)
    #: per-mission caches of behaviours (costmap per map version...); never recorded
    cache: dict[str, Any] = field(default_factory=dict)
    #: long work off the tick thread (`behaviors.jobs`); the executive sets its mode
    jobs: JobRunner = field(default_factory=JobRunner)

    # --- time -------------------------------------------------------------------------
    def now(self) -> float:
        """Mission clock, s."""
        return float(self.clock.now())

    def elapsed_s(self) -> float:
        """Time since the mission started, s."""
        return self.now() - self.start_time_s

    # --- events -----------------------------------------------------------------------
    def log(self, event: str, **fields: Any) -> None:
        """Append a decision or result to the event log (no-op without a sink)."""
        if self.events is not None:
            self.events(event, fields)

    # --- consistency ------------------------------------------------------------------
    @property
    def last_consistency(self) -> ConsistencyRecord | None:
        return self.consistency_checks[-1] if self.consistency_checks else None

    # --- homing -----------------------------------------------------------------------
    def start_homing(self, mode: HomingMode, reason: str) -> None:
        """Record the homing decision (event ``homing_decision``)."""
        first = self.phase != "homing"
        self.phase = "homing"
        if self.homing_started_s is None:
            self.homing_started_s = self.now()
        if self.homing_mode != mode or first:
            self.homing_mode = mode
            self.log("homing_decision", mode=mode, reason=reason)

    def pose_estimate(self, world: Any, slam: Pose2 | None = None) -> Pose2:
        """Best estimate of the robot pose in the start frame.

        While rewinding, the rewinder's ICP-corrected pose (odometry frame == start frame)
        replaces the SLAM pose, which is not trusted then (homing paper III-C).

        :param slam: ``world.pose()`` when the caller already has it (saves composing it
            again).
        """
        if self.homing_mode == "rewind" and self.rewind_pose is not None:
            return self.rewind_pose
        pose: Pose2 = world.pose() if slam is None else slam
        return pose

    def distance_home_m(self, world: Any) -> float:
        p = self.pose_estimate(world)
        return math.hypot(p.x - self.start_pose.x, p.y - self.start_pose.y)
