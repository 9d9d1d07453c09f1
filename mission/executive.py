"""The mission executive: tick a behaviour tree against a robot and a world model.

One tick (DESIGN.md "One tick")::

    obs = robot.read()          Observation (odometry, clouds, scans, extras)
    world.update(obs)           keyframes, SLAM, maps (outside the tree)
    tree.tick()                 behaviours decide and command the robot
    recorder.append(...)        trajectories, tree status changes, decisions
    robot.step(dt)              lock-step simulator: advance physics (faster than real time)

The executive owns the clock in simulation; on a real robot ``step`` waits for the next
tick. It applies false-loop-closure faults at their time through
``WorldModel.inject_false_loop_closure`` (the simulator applies the others itself), stops
the robot on every exit path (``try/finally``; Ctrl-C included) and flushes the recording.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors.context import ConsistencyRecord, MissionContext
from behaviors.loader import NodeSpec, build
from mission.recording import Recorder, pose_dict
from perception.geometry import Pose2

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
    ticks: int = 0
    tick_mean_ms: float = 0.0
    resumed: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ProgressCallback = Callable[[Progress], None]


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
    :param faults: parsed fault specs; only ``false-loop-closure`` is applied here.
    :param mission: a prepared mission context (resume); default a fresh one.
    :param progress: called every ``executive.progress_period_s`` of mission time.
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
            if f.kind == "false-loop-closure"
        ]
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
        self._nodes = list(self.root.iterate())
        self._last_status = {id(n): n.status for n in self._nodes}
        self.ticks = 0
        self._tick_time_s = 0.0
        self._gt_t: list[float] = []
        self._gt_xy: list[tuple[float, float]] = []
        self._has_gt = callable(getattr(robot, "ground_truth", None))
        self._collisions_seen = int(getattr(robot, "collisions", 0) or 0)
        self._outcome: Outcome | None = None
        self._reason = ""

    # --- events -----------------------------------------------------------------------
    def _event(self, event: str, fields: dict[str, Any]) -> None:
        t = self.mission.elapsed_s() if hasattr(self, "mission") else 0.0
        if self.recorder is not None:
            self.recorder.event(t, event, fields)
        log.debug("t=%.1f %s %s", t, event, fields)

    def _status_changes(self) -> None:
        for node in self._nodes:
            key = id(node)
            status = node.status
            prev = self._last_status[key]
            if status != prev:
                self._last_status[key] = status
                self._event(
                    "status",
                    {
                        "node": node.name,
                        "status": status.value,
                        "previous": prev.value,
                        "feedback": node.feedback_message,
                    },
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
        rewind_state = {
            k: v for k, v in m.rewind_state.items() if k not in ("keyframes", "forward_xy")
        }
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
            "consistency_checks": [c.to_dict() for c in m.consistency_checks],
            "rewind_state": rewind_state,
            "rewind_summary": m.rewind_summary,
            "rewind_pose": pose_dict(m.rewind_pose),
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

    def _progress(self) -> None:
        if self.progress is None:
            return
        tip = self.root.tip()
        m = self.mission
        try:
            d = m.distance_home_m(self.world)
        except Exception:
            d = math.nan
        self.progress(
            Progress(
                t=m.elapsed_s(),
                phase=m.phase,
                homing_mode=m.homing_mode,
                distance_home_m=d,
                keyframes=len(self.world.keyframes),
                tip=tip.name if tip is not None else "",
                feedback=tip.feedback_message if tip is not None else "",
                checks=len(m.consistency_checks),
                inconsistent=sum(not c.consistent for c in m.consistency_checks),
            )
        )

    # --- the loop ---------------------------------------------------------------------
    def tick(self) -> Status:
        """One executive cycle without the physics step (read, update, tick, record)."""
        robot, world, mission = self.robot, self.world, self.mission
        obs = robot.read()
        world.update(obs)
        mission.observation = obs
        self._apply_faults()
        t0 = time.perf_counter()
        self.root.tick_once()
        self._tick_time_s += time.perf_counter() - t0
        self.ticks += 1
        self._status_changes()
        gt = self.ground_truth()
        if gt is not None:
            self._gt_t.append(mission.elapsed_s())
            self._gt_xy.append((gt.x, gt.y))
        self._collision_events(gt)
        if self.recorder is not None:
            self.recorder.trajectory(obs.stamp_s, obs.T_odom_base, world.pose(), gt)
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
        self.root.setup_with_descendants()
        self._event(
            "mission_started" if not self.mission.resumed else "mission_resumed",
            {"tree": self.meta.get("tree"), "dt_s": self.dt_s, **self.meta},
        )
        next_state = next_flush = next_progress = -math.inf
        try:
            while True:
                if _stop_request is not None:  # Ctrl-C / SIGTERM, honoured between ticks
                    raise KeyboardInterrupt(_stop_request)
                status = self.tick()
                t = self.mission.elapsed_s()
                if t >= next_state:
                    self._write_state()
                    next_state = t + cfg.state_period_s
                if t >= next_flush:
                    self._flush_maps()
                    next_flush = t + cfg.map_flush_period_s
                if t >= next_progress:
                    self._progress()
                    next_progress = t + cfg.progress_period_s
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
            self._shutdown()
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
        try:
            self.robot.stop()
        except Exception:  # pragma: no cover
            pass
        self._event("mission_ended", {"outcome": self._outcome, "reason": self._reason})
        self._write_state()
        self._flush_maps()
        if self.recorder is not None:
            self.recorder.close()

    # --- result -----------------------------------------------------------------------
    def _rewind_result(self) -> dict[str, Any] | None:
        m = self.mission
        if m.rewind_summary is None and "started_s" not in m.rewind_state:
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
        start = m.rewind_state.get("started_s")
        if self._gt_xy and start is not None:
            t0 = float(start) - m.start_time_s
            t = np.asarray(self._gt_t)
            xy = np.asarray(self._gt_xy)
            fwd, back = xy[t < t0], xy[t >= t0]
            if "forward_xy" in m.rewind_state:  # resumed: forward path from the recording
                fwd = np.asarray(m.rewind_state["forward_xy"], dtype=float).reshape(-1, 2)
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
            ticks=self.ticks,
            tick_mean_ms=1e3 * self._tick_time_s / max(self.ticks, 1),
            resumed=m.resumed,
        )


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
