"""The mission executive: tick a behaviour tree against a robot and a world model.

One tick (DESIGN.md "One tick")::

    obs = robot.read()          Observation (odometry, clouds, scans, extras)
    world.update(obs)           keyframes, SLAM, maps (outside the tree)
    tree.tick()                 behaviours decide and command the robot
    telemetry                   one TickSnapshot + the tick's events to the observers
                                (recording, terminal progress, viewer, ROS 2 publishers)
    robot.step(dt)              lock-step simulator: advance physics (faster than real time)

The executive is the only reader of the tree, the blackboard and the mission context:
everything others may see reaches them through `mission.telemetry` (DESIGN.md "Telemetry").

The executive owns the clock in simulation; on a real robot ``step`` waits for the next
tick. It applies false-loop-closure and solver-failure faults at their time through
``WorldModel.inject_false_loop_closure`` / ``inject_solver_failure`` (the simulator applies
the others itself), records the world model's events (contained SLAM solver failures), stops
the robot on every exit path (``try/finally``; Ctrl-C included) and flushes the recording.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors.context import ConsistencyRecord, MissionContext, PlanHome
from behaviors.jobs import JobRunner
from behaviors.loader import NodeSpec, build
from mission.recording import Recorder, RecordingObserver, pose_dict
from mission.telemetry import (
    BaseObserver,
    ConsistencyChecked,
    KeyframeAdded,
    KeyframePoses,
    MapUpdated,
    MissionEnd,
    MissionStart,
    NodeStatus,
    Observer,
    PlanView,
    RewindView,
    StatusChanged,
    Telemetry,
    TickSnapshot,
    event_from_log,
    flagged_ids,
    flagged_scans,
    tree_nodes,
)
from perception import warmup
from perception.geometry import Pose2
from perception.keyframes import finite_points

log = logging.getLogger(__name__)

Outcome = Literal["home", "failed", "aborted"]
STATE_VERSION = 1


@dataclass(slots=True)
class Progress:
    """What a person watching the mission sees (the CLI renders it with rich)."""

    t: float
    phase: str
    homing_mode: str | None
    distance_home_m: float
    keyframes: int
    tip: str
    feedback: str
    checks: int
    inconsistent: int


@dataclass(slots=True)
class FaultRecord:
    kind: str
    time_s: float
    value: float
    applied_at_s: float | None = None
    keyframes_at: int | None = None


@dataclass
class MissionResult:
    """The result of one mission (``ariadne run --json`` prints it).

    Distances from ground truth are in the start frame (simulator only; ``None`` on a
    robot without ground truth).
    """

    outcome: Outcome
    homing_mode: str | None
    final_distance_to_start_m: float | None
    mission_time_s: float
    wall_time_s: float
    collisions: int | None
    distance_travelled_m: float | None
    keyframes: int
    consistency_checks: list[dict[str, Any]]
    rewind: dict[str, Any] | None
    recording: str
    reason: str = ""
    tree: str = ""
    world: str = ""
    seed: int = 0
    faults: list[dict[str, Any]] = field(default_factory=list)
    fault_detected: bool | None = None
    false_alarm: bool = False
    final_estimate_distance_m: float | None = None
    homing_started_s: float | None = None
    exploration_time_s: float | None = None
    #: how Explore ended: "complete", "stuck", or None (budget, battery, monitor)
    exploration_outcome: str | None = None
    ticks: int = 0
    tick_mean_ms: float = 0.0
    #: CPU time of the executive's thread over the run, s, and of it in the telemetry
    #: (snapshots, typed events, the observers' callbacks; not the rrd writer's process)
    executive_cpu_s: float = 0.0
    telemetry_cpu_s: float = 0.0
    #: wall time of the telemetry's start and end in that thread, s (the rrd writer's
    #: spawn, the final map, the wait for the writer to finish)
    telemetry_wait_s: float = 0.0
    #: wall-clock period between tick starts (real time: the tick rate achieved), ms
    tick_period_p99_ms: float | None = None
    tick_period_max_ms: float | None = None
    #: wall time from the process start to the end of the first tick, s (None: unknown)
    startup_s: float | None = None
    resumed: bool = False
    #: arrival checks after map-based returns (`planning.arrival.ArrivalCheck.to_dict`:
    #: verdict, measured offset from the start, discrepancy with the map, ICP fitness...)
    arrival: list[dict[str, Any]] = field(default_factory=list)
    #: SLAM numerical failures contained during the mission (issue 22): each names the
    #: keyframe, the solver's error, the factors dropped or replaced and whether it recovered
    slam_failures: list[dict[str, Any]] = field(default_factory=list)
    #: worlds with height (simulator): per level its map coverage and the time spent on it
    #: (`SimRobot.level_report`), and how often the robot drove into an underpass
    levels: list[dict[str, Any]] | None = None
    underpass_entries: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ProgressCallback = Callable[[Progress], None]


class ProgressObserver(BaseObserver):
    """The terminal's view: a `Progress` every ``period_s`` of mission time, from the snapshot."""

    def __init__(self, callback: ProgressCallback, period_s: float) -> None:
        self.callback = callback
        self.period_s = float(period_s)
        self._tree: tuple[Any, ...] = ()
        self._next = -math.inf

    def on_start(self, start: MissionStart) -> None:
        self._tree = start.tree

    def on_tick(self, s: TickSnapshot) -> None:
        if s.t < self._next:
            return
        self._next = s.t + self.period_s
        tip = None if s.tip is None else s.nodes[s.tip]
        self.callback(
            Progress(
                t=s.t,
                phase=s.phase,
                homing_mode=s.homing_mode,
                distance_home_m=s.distance_home_m,
                keyframes=s.keyframes,
                tip=self._tree[tip.uid].name if tip is not None else "",
                feedback=tip.feedback if tip is not None else "",
                checks=s.checks,
                inconsistent=s.inconsistent,
            )
        )


_stop_request: str | None = None  # set by a signal handler; read between ticks


def request_stop(reason: str) -> bool:
    """Ask the running mission to stop at the next tick boundary (signal-handler safe).

    :returns: False when a stop was already requested (the caller may then interrupt).
    """
    global _stop_request
    if _stop_request is not None:
        return False
    _stop_request = reason
    return True


class Executive:
    """Runs one mission; `run()` returns the `MissionResult`.

    :param config: the `AriadneConfig`.
    :param spec: the validated tree (`behaviors.loader.NodeSpec`).
    :param robot: a `Robot`; may implement ``ground_truth()``, ``collisions``,
        ``distance_travelled_m``, ``get_state()`` (simulator).
    :param world: the `WorldModel` (or a fake with the same methods).
    :param recorder: the recording (``None``: nothing written).
    :param faults: parsed fault specs; ``false-loop-closure`` and ``solver-failure`` are
        applied here, the others by the simulator.
    :param mission: a prepared mission context (resume); default a fresh one.
    :param progress: called every ``executive.progress_period_s`` of mission time (through a
        `ProgressObserver`).
    :param observers: telemetry observers (`mission.telemetry`); the recorder's and the
        progress callback's are added here.
    :param crash_at_s: test hook simulating a killed process: ``os._exit(137)`` at this
        mission time, without any cleanup.
    :param leaf_factory: build leaves with this instead of the registry (tests/benchmarks).
    """

    def __init__(
        self,
        config: Any,
        spec: NodeSpec,
        robot: Any,
        world: Any,
        recorder: Recorder | None = None,
        faults: list[Any] | None = None,
        mission: MissionContext | None = None,
        progress: ProgressCallback | None = None,
        crash_at_s: float | None = None,
        leaf_factory: Callable[[NodeSpec], py_trees.behaviour.Behaviour] | None = None,
        robot_kind: str = "sim",
        meta: dict[str, Any] | None = None,
        observers: Iterable[Observer] = (),
    ) -> None:
        self.config = config
        self.spec = spec
        self.robot = robot
        self.world = world
        self.recorder = recorder
        self.progress = progress
        self.crash_at_s = crash_at_s
        self.robot_kind = robot_kind
        self.meta = dict(meta or {})
        self.dt_s = 1.0 / float(config.executive.tick_hz)
        self.faults = [
            FaultRecord(f.kind, float(f.time_s), float(f.value))
            for f in (faults or [])
            if f.kind in ("false-loop-closure", "solver-failure")
        ]
        self._fresh = mission is None
        self.slam_failures: list[dict[str, Any]] = []
        if mission is None:
            seed = int(getattr(config.simulator, "seed", 0))
            mission = MissionContext(
                clock=robot.clock,
                dt_s=self.dt_s,
                start_time_s=float(robot.clock.now()),
                rng=np.random.default_rng(seed + 7919),
            )
        mission.clock = robot.clock
        mission.dt_s = self.dt_s
        mission.events = self._event
        mission.jobs = self._job_runner(config.executive, robot_kind)
        self.mission = mission
        py_trees.blackboard.Blackboard.clear()
        self._bb = py_trees.blackboard.Client(name="executive")
        for key, value in (
            ("robot", robot),
            ("world", world),
            ("config", config),
            ("mission", mission),
        ):
            self._bb.register_key(key, access=Access.WRITE)
            self._bb.set(key, value)
        self.root = build(spec, leaf_factory)
        self._nodes, self.tree = tree_nodes(self.root, spec)  # by uid (pre-order)
        self._node_status = [NodeStatus(i, n.status.value, "") for i, n in enumerate(self._nodes)]
        self._uid = {id(n): i for i, n in enumerate(self._nodes)}
        # status changes are reported children first (a leaf's result, then its parent's)
        self._post_order = [self._uid[id(n)] for n in self.root.iterate()]
        self.telemetry = Telemetry()
        if recorder is not None:
            self.telemetry.subscribe(RecordingObserver(recorder))
        if progress is not None:
            self.telemetry.subscribe(ProgressObserver(progress, config.executive.progress_period_s))
        for o in observers:
            self.telemetry.subscribe(o)
        self._plan_src: PlanHome | None = None
        self._plan_view: PlanView | None = None
        self._map_sent = -1
        self._next_map = -math.inf
        self._slam_sent = -1
        self._checks_seen = 0
        self._inconsistent = 0
        self.ticks = 0
        self._tick_starts: list[float] = []  # wall clock (monotonic) of every tick, s
        self._tick_time_s = 0.0
        # CPU of the executive's thread spent on the telemetry (snapshots, typed events,
        # the observers' callbacks) and over the whole run: their ratio is the telemetry's
        # share of the mission's own thread, robust to a machine whose speed varies
        self._telemetry_cpu_s = 0.0
        self._telemetry_depth = 0
        self._telemetry_wait_s = 0.0  # wall: the start and end of the telemetry
        self._run_cpu_s = 0.0
        self._startup_s: float | None = None
        self._gt_t: list[float] = []
        self._gt_xy: list[tuple[float, float]] = []
        self._has_gt = callable(getattr(robot, "ground_truth", None))
        self._collisions_seen = int(getattr(robot, "collisions", 0) or 0)
        self._outcome: Outcome | None = None
        self._reason = ""

    @staticmethod
    def _job_runner(settings: Any, robot_kind: str) -> JobRunner:
        """The leaves' job runner: in lock-step with the simulator a job's result is due at
        a fixed tick (``lockstep_job_ticks`` after submission: a seed fixes the mission);
        on a robot, jobs run on a worker thread while the tree keeps ticking."""
        mode = settings.jobs
        if mode == "auto":
            mode = "lockstep" if robot_kind == "sim" else "threads"
        return JobRunner(mode, delay_ticks=settings.lockstep_job_ticks if mode == "lockstep" else 0)

    # --- events -----------------------------------------------------------------------
    def _event(self, event: str, fields: dict[str, Any]) -> None:
        """The mission's event sink (`MissionContext.log`): a typed event to the observers."""
        t = self.mission.elapsed_s() if hasattr(self, "mission") else 0.0
        log.debug("t=%.1f %s %s", t, event, fields)
        if not self.telemetry.active:
            return
        with self._telemetry_timer():
            typed = event_from_log(t, event, fields)
            if isinstance(typed, ConsistencyChecked):
                typed = self._consistency_event(typed)
            self.telemetry.event(typed)

    @contextmanager
    def _telemetry_timer(self) -> Iterator[None]:
        """Adds the executive thread's CPU time inside to the telemetry's (outermost only)."""
        if self._telemetry_depth:
            yield
            return
        self._telemetry_depth += 1
        c0 = time.thread_time()
        try:
            yield
        finally:
            self._telemetry_cpu_s += time.thread_time() - c0
            self._telemetry_depth -= 1

    def _consistency_event(self, event: ConsistencyChecked) -> ConsistencyChecked:
        """The live check: its own record, the plan it tested, the flagged scans' geometry."""
        m = self.mission
        record = m.consistency_checks[-1] if m.consistency_checks else event.record
        plan = m.plan_home
        try:
            flagged = flagged_scans(flagged_ids(record), self.world.keyframes)
        except Exception as exc:  # monitoring must not end the mission
            log.warning("flagged scans unavailable: %s", exc)
            flagged = ()
        return ConsistencyChecked(
            event.t,
            record,
            path_xy=None if plan is None else plan.path_xy,
            flagged=flagged,
            fields=event.fields,
        )

    def _status_changes(self) -> None:
        statuses = self._node_status
        emit = self.telemetry.active
        for uid in self._post_order:
            node = self._nodes[uid]
            status = node.status.value
            old = statuses[uid]
            if status != old.status or (emit and node.feedback_message != old.feedback):
                statuses[uid] = NodeStatus(uid, status, node.feedback_message)
                if status != old.status:
                    self._event_status(uid, node, status, old.status)

    def _event_status(self, uid: int, node: Any, status: str, previous: str) -> None:
        log.debug("%s: %s -> %s", node.name, previous, status)
        if self.telemetry.active:
            self.telemetry.event(
                StatusChanged(
                    self.mission.elapsed_s(),
                    uid,
                    node.name,
                    status,
                    previous,
                    node.feedback_message,
                )
            )

    # --- helpers ----------------------------------------------------------------------
    def ground_truth(self) -> Pose2 | None:
        if not self._has_gt:
            return None
        gt: Pose2 | None = self.robot.ground_truth()
        return gt

    def _apply_faults(self) -> None:
        t = self.mission.elapsed_s()
        for f in self.faults:
            if f.applied_at_s is None and t >= f.time_s:
                if f.kind == "solver-failure":
                    self.world.inject_solver_failure()  # issue 22: SLAM must contain it
                else:
                    # homing paper IV: a wrong loop closure added on purpose
                    self.world.inject_false_loop_closure(f.value)
                f.applied_at_s = t
                f.keyframes_at = len(self.world.keyframes)
                self._event(
                    "fault_injected",
                    {
                        "kind": f.kind,
                        "time_s": f.time_s,
                        "value": f.value,
                        "keyframes": f.keyframes_at,
                    },
                )

    def state(self) -> dict[str, Any]:
        """What `ariadne resume` needs, JSON-serialisable."""
        m = self.mission
        state: dict[str, Any] = {
            "version": STATE_VERSION,
            "robot": self.robot_kind,
            "tick": self.ticks,
            "mission_time_s": m.elapsed_s(),
            "clock_s": m.now(),
            "start_time_s": m.start_time_s,
            "phase": m.phase,
            "homing_mode": m.homing_mode,
            "homing_started_s": m.homing_started_s,
            "exploration_complete": m.exploration_complete,
            "exploration_outcome": m.exploration_outcome,
            "consistency_checks": [c.to_dict() for c in m.consistency_checks],
            "rewind_state": m.rewind_progress.to_state(),
            "rewind_summary": m.rewind_summary,
            "rewind_pose": pose_dict(m.rewind_pose),
            "arrival_checks": [c.to_dict() for c in m.arrival_checks],
            "slam_failures": list(self.slam_failures),
            "faults": [asdict(f) for f in self.faults],
            "keyframes": len(self.world.keyframes),
            "slam_pose": pose_dict(self.world.pose()),
            "outcome": self._outcome,
            "meta": self.meta,
        }
        get_state = getattr(self.robot, "get_state", None)
        if callable(get_state):
            state["sim"] = get_state()
        return state

    def _write_state(self) -> None:
        if self.recorder is not None:
            self.recorder.write_state(self.state())

    def _flush_maps(self) -> None:
        if self.recorder is None or not hasattr(self.world, "flush"):
            return
        try:
            self.world.flush(self.recorder.directory)
        except Exception as exc:  # a failed map export must not end the mission
            log.warning("map flush failed: %s", exc)
        if self.telemetry.active:
            self._maps_to_telemetry(force=True)

    # --- telemetry ----------------------------------------------------------------------
    def _maps_to_telemetry(self, force: bool = False, render: bool = False) -> None:
        """`MapUpdated` (+ `KeyframePoses` when SLAM moved poses) at most every
        ``telemetry.map_period_s``, and only with a grid the mission already rendered: a
        telemetry-triggered render could rebuild the maps at another moment than the mission
        would have, and change it (``render`` only once the mission is over)."""
        world = self.world
        version = int(world.map_version)
        t = self.mission.elapsed_s()
        if version == self._map_sent or not (force or t >= self._next_map):
            return
        grid = world.grid() if render else world.current_grid()
        if grid is None:
            return
        self._map_sent = version
        self._next_map = t + self.config.telemetry.map_period_s
        self.telemetry.event(MapUpdated(t, version, grid))
        slam_version = world.slam_version
        if slam_version != self._slam_sent:
            self._slam_sent = slam_version
            self.telemetry.event(KeyframePoses(t, world.keyframe_poses()))

    def _keyframe_to_telemetry(self, kf: Any, obs: Any) -> None:
        cloud, voxel = None, 0.0
        if obs.cloud_base is not None and getattr(kf, "cloud_path", None) is not None:
            # the cloud as the store just wrote it (compact: already downsampled at the
            # registration voxel) rather than the full depth frame every observer would
            # downsample again (~2 ms a keyframe for 28,000 points)
            stored_cloud = getattr(self.world.keyframes, "stored_cloud", None)
            stored = stored_cloud(int(kf.id)) if callable(stored_cloud) else None
            if stored is not None:
                cloud, voxel = stored, float(getattr(kf, "cloud_voxel_m", 0.0))
            else:
                cloud = finite_points(obs.cloud_base)
        self.telemetry.event(
            KeyframeAdded(
                self.mission.elapsed_s(),
                int(kf.id),
                float(kf.stamp_s),
                kf.T_odom_base,
                kf.T_map_base,
                kf.scan,
                cloud,
                voxel,
            )
        )

    def _plan(self) -> PlanView | None:
        plan = self.mission.plan_home
        if plan is not self._plan_src:  # a new plan: one view per plan, not per tick
            self._plan_src = plan
            self._plan_view = (
                None
                if plan is None
                else PlanView(
                    plan.path_xy,
                    float(plan.length_m),
                    float(plan.t - self.mission.start_time_s),
                    int(plan.map_version),
                )
            )
        return self._plan_view

    def _rewind(self) -> RewindView | None:
        m = self.mission
        s = m.rewind_summary
        if s is None:
            return None
        c = m.rewind_progress.correction
        return RewindView(
            steps=int(s.get("steps", 0)),
            accepted=int(s.get("accepted", 0)),
            rejected=int(s.get("rejected", 0)),
            partial=int(s.get("partial", 0)),
            dropouts=int(s.get("dropouts", 0)),
            waypoints=int(s.get("waypoints", 0)),
            pose=m.rewind_pose,
            correction=None if c is None else Pose2(*c),
            distance_to_home_m=float(s.get("distance_to_home_m", math.nan)),
            done=bool(s.get("done", False)),
            failure=s.get("failed"),
        )

    def _snapshot(self, obs: Any, slam: Pose2, gt: Pose2 | None) -> TickSnapshot:
        m, world = self.mission, self.world
        estimate = m.pose_estimate(world, slam)
        checks = m.consistency_checks
        if len(checks) != self._checks_seen:
            self._checks_seen = len(checks)
            self._inconsistent = sum(not c.consistent for c in checks)
        tip = self.root.tip()
        return TickSnapshot(
            tick=self.ticks,
            t=m.elapsed_s(),
            stamp_s=float(obs.stamp_s),
            odometry=obs.T_odom_base,
            slam=slam,
            T_map_odom=world.T_map_odom,
            estimate=estimate,
            ground_truth=gt,
            phase=m.phase,
            homing_mode=m.homing_mode,
            exploration_complete=bool(m.exploration_complete),
            distance_home_m=math.hypot(estimate.x - m.start_pose.x, estimate.y - m.start_pose.y),
            keyframes=len(world.keyframes),
            map_version=int(world.map_version),
            nodes=tuple(self._node_status),
            tip=None if tip is None else self._uid.get(id(tip)),
            consistency=checks[-1] if checks else None,
            checks=len(checks),
            inconsistent=self._inconsistent,
            plan=self._plan(),
            rewind=self._rewind(),
        )

    def _start_telemetry(self) -> None:
        start = MissionStart(
            t=self.mission.elapsed_s(),
            dt_s=self.dt_s,
            tree=self.tree,
            spec=self.spec,
            config=self.config,
            recording=None if self.recorder is None else self.recorder.directory,
            robot=self.robot_kind,
            resumed=self.mission.resumed,
            meta=dict(self.meta),
        )
        w0 = time.perf_counter()
        try:
            self.telemetry.start(start)  # the rrd writer's process is spawned here
        finally:
            self._telemetry_wait_s += time.perf_counter() - w0

    # --- the loop ---------------------------------------------------------------------
    def tick(self) -> Status:
        """One executive cycle without the physics step (read, update, tick, record)."""
        robot, world, mission = self.robot, self.world, self.mission
        obs = robot.read()
        kf = world.update(obs)
        mission.observation = obs
        telemetry = self.telemetry.active
        if kf is not None and telemetry:
            with self._telemetry_timer():
                self._keyframe_to_telemetry(kf, obs)
        self._apply_faults()
        pop = getattr(world, "pop_events", None)
        for ev in pop() if callable(pop) else ():
            fields = {k: v for k, v in ev.items() if k != "event"}
            self.slam_failures.append({"t": mission.elapsed_s(), **fields})
            self._event(str(ev.get("event", "world_event")), fields)
        t0 = time.perf_counter()
        self._tick_starts.append(time.monotonic())
        mission.jobs.advance()
        self.root.tick_once()
        self._tick_time_s += time.perf_counter() - t0
        self.ticks += 1
        self._status_changes()
        gt = self.ground_truth()
        if gt is not None:
            self._gt_t.append(mission.elapsed_s())
            self._gt_xy.append((gt.x, gt.y))
        self._collision_events(gt)
        if telemetry:
            with self._telemetry_timer():
                self._maps_to_telemetry()
                self.telemetry.tick(self._snapshot(obs, world.pose(), gt))
        return self.root.status

    def _collision_events(self, gt: Pose2 | None) -> None:
        """A ``collision`` event for each new contact the robot counted since the last tick,
        at the ground-truth pose (start frame, m) where it stopped against the wall; the
        campaign report marks them on the map."""
        count = getattr(self.robot, "collisions", None)
        if not isinstance(count, int) or count <= self._collisions_seen:
            return
        self._collisions_seen = count
        where = {} if gt is None else {"x": gt.x, "y": gt.y, "theta": gt.theta}
        self._event("collision", {"count": count, **where})

    def run(self) -> MissionResult:
        global _stop_request
        cfg = self.config.executive
        wall0 = time.perf_counter()
        cpu0 = time.thread_time()
        # the leaves' background loads (`perception.warmup`, begun in their setup()) wait
        # until the first tick is done: it loads dozens of kernels of its own
        warmup.hold()
        self.root.setup_with_descendants()
        if self._fresh:
            # the mission (and its exploration budget) starts when the tree is ready: on a
            # real robot loading the compiled kernels takes seconds of wall-clock time
            self.mission.start_time_s = float(self.robot.clock.now())
        self._start_telemetry()
        self._event(
            "mission_started" if not self.mission.resumed else "mission_resumed",
            {"tree": self.meta.get("tree"), "dt_s": self.dt_s, **self.meta},
        )
        next_state = next_flush = -math.inf
        try:
            while True:
                if _stop_request is not None:  # Ctrl-C / SIGTERM, honoured between ticks
                    raise KeyboardInterrupt(_stop_request)
                status = self.tick()
                if self._startup_s is None:
                    self._startup_s = process_age_s()
                    warmup.release()
                t = self.mission.elapsed_s()
                if t >= next_state:
                    self._write_state()
                    next_state = t + cfg.state_period_s
                if t >= next_flush:
                    self._flush_maps()
                    next_flush = t + cfg.map_flush_period_s
                if status == Status.SUCCESS:
                    self._finish("home", "tree succeeded")
                    break
                if status == Status.FAILURE:
                    self._finish("failed", self._failure_reason())
                    break
                if t >= cfg.mission_time_limit_s:
                    self._finish("failed", f"mission time limit {cfg.mission_time_limit_s:.0f} s")
                    break
                if self.crash_at_s is not None and t >= self.crash_at_s:
                    self._write_state()
                    if self.recorder is not None:
                        self.recorder.flush()
                    os._exit(137)  # simulated SIGKILL: no cleanup on purpose
                self.robot.step(self.dt_s)
        except KeyboardInterrupt as exc:
            how = str(exc) if str(exc) not in ("", "SIGINT") else "Ctrl-C"
            self._finish("aborted", f"interrupted ({how})")
        except BaseException as exc:
            self._finish("aborted", f"error: {type(exc).__name__}: {exc}")
            raise
        finally:
            _stop_request = None
            warmup.release()  # a run that ended in its first tick
            self._shutdown()
            self._run_cpu_s = time.thread_time() - cpu0
        return self.result(time.perf_counter() - wall0)

    def _failure_reason(self) -> str:
        """The last failing leaf (tree order) that says why, or "tree failed"."""
        failing = [
            node
            for node in self._nodes
            if node.status == Status.FAILURE and not node.children and node.feedback_message
        ]
        if not failing:
            return "tree failed"
        return f"{failing[-1].name}: {failing[-1].feedback_message}"

    def _finish(self, outcome: Outcome, reason: str) -> None:
        self._outcome, self._reason = outcome, reason

    def _shutdown(self) -> None:
        # stop first, whatever happens after
        try:
            self.robot.stop()
        except Exception as exc:  # pragma: no cover - a dead backend
            log.error("robot.stop() failed: %s", exc)
        try:
            self.root.stop(Status.INVALID)  # terminate() of running leaves cancels motion
        except Exception as exc:  # pragma: no cover
            log.error("stopping the tree failed: %s", exc)
        self.mission.jobs.shutdown()  # what is still running is cancelled, results dropped
        try:
            self.robot.stop()
        except Exception:  # pragma: no cover
            pass
        self._event("mission_ended", {"outcome": self._outcome, "reason": self._reason})
        self._write_state()
        self._flush_maps()
        w0 = time.perf_counter()
        try:
            if self.telemetry.active:
                try:
                    self._maps_to_telemetry(force=True, render=True)  # the final map
                except Exception as exc:
                    log.warning("final map for telemetry failed: %s", exc)
            # observers finish here: the rrd writer's process is waited for
            self.telemetry.end(
                MissionEnd(
                    self.mission.elapsed_s(), self.ticks, self._outcome or "aborted", self._reason
                )
            )
        finally:
            self._telemetry_wait_s += time.perf_counter() - w0
            if self.recorder is not None:
                self.recorder.close()

    # --- result -----------------------------------------------------------------------
    def _tick_periods(self) -> dict[str, float | None]:
        periods = np.diff(np.asarray(self._tick_starts)) * 1e3
        if len(periods) == 0:
            return {"tick_period_p99_ms": None, "tick_period_max_ms": None}
        return {
            "tick_period_p99_ms": float(np.percentile(periods, 99)),
            "tick_period_max_ms": float(periods.max()),
        }

    def _rewind_result(self) -> dict[str, Any] | None:
        m = self.mission
        progress = m.rewind_progress
        if m.rewind_summary is None and progress.started_s is None:
            return None
        s = dict(m.rewind_summary or {})
        out: dict[str, Any] = {
            "steps": int(s.get("steps", 0)),
            "accepted": int(s.get("accepted", 0)),
            "rejected": int(s.get("rejected", 0)),
            "mean_deviation_m": None,
            "max_deviation_m": None,
        }
        for k, v in s.items():
            out.setdefault(k, v)
        start = progress.started_s
        if self._gt_xy and start is not None:
            t0 = float(start) - m.start_time_s
            t = np.asarray(self._gt_t)
            xy = np.asarray(self._gt_xy)
            fwd, back = xy[t < t0], xy[t >= t0]
            if progress.forward_xy is not None:  # resumed: forward path from the recording
                fwd = progress.forward_xy
            if len(fwd) and len(back):
                from scipy.spatial import cKDTree

                d, _ = cKDTree(fwd).query(back)
                out["mean_deviation_m"] = float(np.mean(d))
                out["max_deviation_m"] = float(np.max(d))
        return out

    def result(self, wall_time_s: float) -> MissionResult:
        m = self.mission
        gt = self.ground_truth()
        final_gt = None if gt is None else math.hypot(gt.x - 0.0, gt.y - 0.0)
        try:
            est = m.distance_home_m(self.world)
        except Exception:
            est = None
        outcome: Outcome = self._outcome or "aborted"
        reason = self._reason
        verify = self.config.executive.verify_home_m
        if outcome == "home" and final_gt is not None and final_gt > verify:
            outcome = "failed"
            reason = f"believed home but truly {final_gt:.2f} m from the start (> {verify:.2f} m)"
        checks: list[ConsistencyRecord] = m.consistency_checks
        applied = [f.applied_at_s for f in self.faults if f.applied_at_s is not None]
        t_fault = min(applied) if applied else None
        rel = [(c.t - m.start_time_s, c.consistent) for c in checks]
        if t_fault is None:
            false_alarm = any(not ok for _, ok in rel)
            detected = None if not self.faults else False
        else:
            false_alarm = any(not ok for t, ok in rel if t < t_fault)
            detected = any(not ok for t, ok in rel if t >= t_fault)
        levels, underpass_entries = self._levels_result()
        return MissionResult(
            outcome=outcome,
            homing_mode=m.homing_mode,
            final_distance_to_start_m=final_gt,
            mission_time_s=m.elapsed_s(),
            wall_time_s=wall_time_s,
            collisions=getattr(self.robot, "collisions", None),
            distance_travelled_m=getattr(self.robot, "distance_travelled_m", None),
            keyframes=len(self.world.keyframes),
            consistency_checks=[
                {
                    "t": c.t - m.start_time_s,
                    "consistent": c.consistent,
                    "scans": c.scans,
                    "time_s": c.time_s,
                }
                for c in checks
            ],
            rewind=self._rewind_result(),
            recording=str(self.recorder.directory) if self.recorder is not None else "",
            reason=reason,
            tree=str(self.meta.get("tree", "")),
            world=str(self.meta.get("world", "")),
            seed=int(self.meta.get("seed", 0)),
            faults=[asdict(f) for f in self.faults],
            fault_detected=detected,
            false_alarm=false_alarm,
            final_estimate_distance_m=est,
            homing_started_s=(
                None if m.homing_started_s is None else m.homing_started_s - m.start_time_s
            ),
            exploration_time_s=(
                None if m.homing_started_s is None else m.homing_started_s - m.start_time_s
            ),
            exploration_outcome=m.exploration_outcome,
            ticks=self.ticks,
            tick_mean_ms=1e3 * self._tick_time_s / max(self.ticks, 1),
            telemetry_cpu_s=self._telemetry_cpu_s,
            telemetry_wait_s=self._telemetry_wait_s,
            executive_cpu_s=self._run_cpu_s,
            **self._tick_periods(),
            startup_s=self._startup_s,
            resumed=m.resumed,
            arrival=[c.to_dict() for c in m.arrival_checks],
            slam_failures=list(self.slam_failures),
            levels=levels,
            underpass_entries=underpass_entries,
        )

    def _levels_result(self) -> tuple[list[dict[str, Any]] | None, int | None]:
        """``levels`` and ``underpass_entries`` of a simulated world with height (None, None
        elsewhere)."""
        robot = self.robot
        if getattr(robot, "terrain", None) is None or not hasattr(robot, "level_report"):
            return None, None
        mapper = getattr(self.world, "levels", None)
        try:
            if mapper is not None:
                levels = robot.level_report(mapper.map.floor_surfaces_xyz())
            else:  # a planar map of a world with height
                levels = robot.level_report(grid_map=self.world.grid())
        except Exception as exc:  # evaluation must not lose the mission's result
            log.warning("level coverage failed: %s", exc)
            levels = None
        return levels, int(robot.underpass_entries)


def process_age_s() -> float | None:
    """Seconds since this process started (Linux ``/proc``, 10 ms resolution; a process
    forked from the campaign's server started at its fork), None where unknown."""
    try:
        with open("/proc/self/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as fh:
            uptime_s = float(fh.read().split()[0])
        return max(uptime_s - int(fields[19]) / os.sysconf("SC_CLK_TCK"), 0.0)
    except (OSError, ValueError, IndexError):
        return None


def default_record_dir(world: str, seed: int, root: Path | str = "runs") -> Path:
    """Create ``runs/<UTC timestamp>-<world>-<seed>`` (a counter is added if taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    name = "".join(c if c.isalnum() or c in "-_." else "_" for c in Path(world).stem)
    base = Path(root) / f"{stamp}-{name}-{seed}"
    base.parent.mkdir(parents=True, exist_ok=True)
    path, k = base, 1
    while True:
        try:
            path.mkdir()  # atomic: parallel missions never share a directory
            return path
        except FileExistsError:
            k += 1
            path = base.with_name(f"{base.name}.{k}")


if TYPE_CHECKING:
    import behaviors.testing
    import mission.hardware.ros2
    import mission.hardware.sim.robot
    import perception.world_model
    from behaviors import interfaces

if TYPE_CHECKING:  # mypy holds the real components to the behaviours' contracts

    def _world_contract(world: perception.world_model.WorldModel) -> interfaces.WorldModel:
        return world

    def _fake_world_contract(world: behaviors.testing.FakeWorld) -> interfaces.WorldModel:
        return world

    def _sim_contract(robot: mission.hardware.sim.robot.SimRobot) -> interfaces.Robot:
        return robot

    def _ros_contract(robot: mission.hardware.ros2.Ros2Robot) -> interfaces.Robot:
        return robot

    def _fake_contract(robot: behaviors.testing.FakeRobot) -> interfaces.Robot:
        return robot
