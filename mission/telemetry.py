"""The mission's telemetry: one typed snapshot per tick, typed events, and their observers.

DESIGN.md "Second wave: Telemetry": the executive (`mission.executive.Executive`) is the only
reader of the tree, the blackboard and the mission context. It pushes what others may see:

- `MissionStart` once, before the first tick: the tree's static structure (`TreeNode`, one
  per node, ``uid`` = position in pre-order, root 0 — the same order as the validated
  `behaviors.loader.NodeSpec`), the configuration, the recording directory;
- `TelemetryEvent` as things happen, in the executive's thread: `KeyframeAdded` (with its
  cloud), `MapUpdated` (the 2D occupancy grid), `ConsistencyChecked` (with the flagged scans),
  `RewindStarted` / `RewindStepped` (waypoints, corrections), `StatusChanged` (one tree node),
  and `LogEntry` for every other event-log entry (homing decisions, faults, ...);
- `TickSnapshot` after every tick: time, odometry / SLAM / best-estimate poses, the status and
  feedback of every node, phase, homing mode, the last consistency result, the current plan
  home and the rewind progress;
- `MissionEnd` once, after the robot was stopped: outcome and reason. It is the last call.

How to subscribe
----------------
Write a class with the four methods of `Observer` (or derive from `BaseObserver` and override
what you need), and pass it to the executive before the mission starts::

    class Monitor(BaseObserver):
        def on_tick(self, snapshot: TickSnapshot) -> None:
            tip = snapshot.tip_node
            print(f"{snapshot.t:6.1f} s {snapshot.phase} {tip.name if tip else '-'}")

    Executive(config, spec, robot, world, recorder, observers=[Monitor()])
    # or: executive.telemetry.subscribe(Monitor()); from the CLI's side:
    # mission.runner.RunOptions(observers=[Monitor()])

The contract, for every observer:

- calls come from the executive's thread, between (events: during) ticks; the tick waits for
  you, so return within a fraction of a millisecond and hand slow work (network, disk,
  rendering) to a thread of your own;
- what you receive is read-only and may be shared with the mission (the plan's array, a
  keyframe's cloud): copy what you keep and never modify it;
- never call back into behaviours, the tree, the blackboard, the world model or the robot,
  and never read them from another thread: everything an observer may know is in these
  messages. An observer holding a reference to the executive is a bug.
- an exception in an observer is logged and that observer is detached (monitoring must never
  end a mission), unless it sets ``critical = True`` (the recording): then the mission aborts
  as it would on any other failure, the robot stopped.

`events.jsonl` is this stream on disk: every event with a log representation
(`TelemetryEvent.log_record`) is one line, so `event_from_log` rebuilds the typed events
of a recording (``ariadne view DIR``).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from behaviors.context import ConsistencyRecord
from perception.geometry import FloatArray, Pose2
from perception.grid import GridMap
from perception.observation import LaserScan

log = logging.getLogger(__name__)

NodeCategory = Literal["composite", "decorator", "behaviour"]


# --- the tree -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TreeNode:
    """One node of the running tree (static for the whole mission).

    :param uid: position in pre-order (root 0); equal to the node's position in a pre-order
        walk of the validated `NodeSpec`, so exports of the spec can use it as node id.
    :param parent: the parent's uid, ``None`` for the root.
    :param children: the children's uids, in order.
    :param name: the node's name (what ``feedback`` and the event log call it).
    :param kind: the YAML kind: ``sequence``, ``rate_limit``, ``Explore``, ...
    :param category: ``composite``, ``decorator`` or ``behaviour``.
    :param params: the node's parameters as in the tree file (JSON-serialisable).
    """

    uid: int
    parent: int | None
    children: tuple[int, ...]
    name: str
    kind: str
    category: NodeCategory
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class NodeStatus:
    """The state of one node after a tick.

    :param uid: the node's `TreeNode.uid`.
    :param status: py_trees status value: ``SUCCESS``, ``FAILURE``, ``RUNNING``, ``INVALID``.
    :param feedback: the node's ``feedback_message``.
    """

    uid: int
    status: str
    feedback: str


# --- the mission's views ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PlanView:
    """The current plan home (A* on the current map, homing paper III).

    :param path_xy: (N, 2) waypoints from the robot to home, metres, map frame (read-only).
    :param length_m: path length, m.
    :param t: mission time at which it was planned, s.
    :param map_version: the world model's map version it was planned on.
    """

    path_xy: FloatArray
    length_m: float
    t: float
    map_version: int


@dataclass(frozen=True, slots=True)
class RewindView:
    """Progress of the trajectory rewind (homing paper III-C), odometry (start) frame.

    :param steps: waypoints reached so far; ``accepted`` of them ICP-corrected (``partial``
        of those only along the constrained directions), ``rejected`` kept odometry,
        ``dropouts`` had no cloud.
    :param waypoints: number of waypoints p_n..p_0 of the rewind.
    :param pose: the rewinder's corrected pose estimate, or ``None`` before the first step.
    :param correction: ``T_est_odom``, raw odometry -> corrected estimate, or ``None``.
    :param distance_to_home_m: estimate's distance to p_0, m (NaN when unknown).
    :param done: home reached; ``failure`` is the failure message when the rewind gave up.
    """

    steps: int
    accepted: int
    rejected: int
    partial: int
    dropouts: int
    waypoints: int
    pose: Pose2 | None
    correction: Pose2 | None
    distance_to_home_m: float
    done: bool
    failure: str | None = None


@dataclass(frozen=True, slots=True)
class TickSnapshot:
    """Everything an observer may know after one executive tick.

    Frames: ``odometry`` is ``T_odom_base``; ``slam`` is ``T_map_base`` from the pose graph;
    ``T_map_odom`` maps the odometry frame into the map frame (``slam == T_map_odom @
    odometry``); ``estimate`` is the mission's best pose in the start frame (the rewinder's
    ICP-corrected pose while rewinding, else ``slam``); ``ground_truth`` only in simulation
    (evaluation; never used by the mission). Map == odom == start frame at the start.

    :param tick: ticks done, 1 after the first.
    :param t: mission time (since the mission started), s.
    :param stamp_s: the observation's stamp on the robot's clock, s.
    :param exploration_complete: no frontier left (exploration ended by itself).
    :param distance_home_m: ``estimate``'s distance to the start, m.
    :param nodes: status of every node, indexed by uid (``nodes[i].uid == i``).
    :param tip: uid of the tree's tip (the deepest running or last ticked node), or ``None``.
    :param consistency: the last path-local consistency check, or ``None`` (read-only).
    :param checks: consistency checks so far; ``inconsistent`` of them failed.
    :param plan: the current plan home, or ``None``.
    :param rewind: rewind progress, ``None`` until a rewind started.
    """

    tick: int
    t: float
    stamp_s: float
    odometry: Pose2
    slam: Pose2
    T_map_odom: Pose2
    estimate: Pose2
    ground_truth: Pose2 | None
    phase: str
    homing_mode: str | None
    exploration_complete: bool
    distance_home_m: float
    keyframes: int
    map_version: int
    nodes: tuple[NodeStatus, ...]
    tip: int | None
    consistency: ConsistencyRecord | None
    checks: int
    inconsistent: int
    plan: PlanView | None
    rewind: RewindView | None


# --- events -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TelemetryEvent:
    """Base of all events. :param t: mission time, s."""

    t: float

    def log_record(self) -> tuple[str, dict[str, Any]] | None:
        """``(event name, fields)`` of this event's ``events.jsonl`` line, or ``None``."""
        return None


@dataclass(frozen=True, slots=True)
class LogEntry(TelemetryEvent):
    """An event-log entry without a typed form of its own (homing decision, fault, ...).

    :param name: the entry's ``event`` name; :param fields: its fields (JSON-serialisable).
    """

    name: str
    fields: Mapping[str, Any]

    def log_record(self) -> tuple[str, dict[str, Any]]:
        return self.name, dict(self.fields)


@dataclass(frozen=True, slots=True)
class StatusChanged(TelemetryEvent):
    """A tree node changed status during the tick.

    :param uid: the node's uid; ``name`` its name.
    :param status: new py_trees status value; ``previous`` the one before.
    :param feedback: the node's feedback message now.
    """

    uid: int
    name: str
    status: str
    previous: str
    feedback: str

    def log_record(self) -> tuple[str, dict[str, Any]]:
        return "status", {
            "node": self.name,
            "status": self.status,
            "previous": self.previous,
            "feedback": self.feedback,
        }


@dataclass(frozen=True, slots=True)
class KeyframeAdded(TelemetryEvent):
    """The world model made a keyframe (perception.world_model, DESIGN "Keyframes").

    :param id: the keyframe's id (dense, = pose-graph key).
    :param stamp_s: observation stamp, s.
    :param T_odom_base: raw odometry pose; ``T_map_base`` the SLAM pose when it was added
        (SLAM moves it later: the snapshots' ``T_map_odom`` and later `MapUpdated` follow).
    :param scan: the 2D scan used for mapping, base frame.
    :param cloud_base: (N, 3) finite depth points in the base frame, m, or ``None``.
    :param cloud_voxel_m: ``cloud_base`` is already one point per voxel of this size (the
        keyframe's cloud as stored, `perception.keyframes.compact_cloud`), m; 0: the full
        depth cloud. `downsample_cloud` does not downsample it again.
    """

    id: int
    stamp_s: float
    T_odom_base: Pose2
    T_map_base: Pose2
    scan: LaserScan | None
    cloud_base: FloatArray | None
    cloud_voxel_m: float = 0.0


@dataclass(frozen=True, slots=True)
class KeyframePoses(TelemetryEvent):
    """SLAM moved keyframes: their current ``T_map_base``.

    :param poses_map: (N, 3) ``x, y, theta`` of keyframes 0..N-1, map frame.
    """

    poses_map: FloatArray


@dataclass(frozen=True, slots=True)
class MapUpdated(TelemetryEvent):
    """A newer 2D occupancy grid (map frame) is available.

    :param map_version: the world model's map version it renders.
    :param grid: the grid (-1 unknown, 0 free, 100 occupied; read-only).
    """

    map_version: int
    grid: GridMap


@dataclass(frozen=True, slots=True)
class FlaggedScan:
    """A scan the consistency test found inconsistent.

    :param id: keyframe id; ``T_map_base`` its pose in the check; ``points_map`` (M, 2) its
        endpoints in the map frame, m.
    """

    id: int
    T_map_base: Pose2
    points_map: FloatArray


@dataclass(frozen=True, slots=True)
class ConsistencyChecked(TelemetryEvent):
    """A path-local consistency check finished (homing paper III-B).

    :param record: the result (verdict, scans tested, pairs, inconsistent keyframe ids).
    :param path_xy: (N, 2) the plan home it was tested along, map frame, or ``None``.
    :param flagged: geometry of the inconsistent scans (empty when consistent, and when the
        keyframes are not at hand, e.g. rebuilt from an event log without keyframes).
    :param fields: the event-log fields (default: the record's).
    """

    record: ConsistencyRecord
    path_xy: FloatArray | None = None
    flagged: tuple[FlaggedScan, ...] = ()
    fields: Mapping[str, Any] | None = None

    def log_record(self) -> tuple[str, dict[str, Any]]:
        return "consistency_check", dict(self.fields or self.record.to_dict())


@dataclass(frozen=True, slots=True)
class RewindStarted(TelemetryEvent):
    """The rewind started (or resumed).

    :param waypoints: the poses p_n..p_0 it will drive to, in order, odometry frame (empty
        for recordings made before waypoints were logged).
    :param fields: the event-log fields.
    """

    waypoints: tuple[Pose2, ...]
    fields: Mapping[str, Any]

    def log_record(self) -> tuple[str, dict[str, Any]]:
        return "rewind_started", dict(self.fields)


@dataclass(frozen=True, slots=True)
class RewindStepped(TelemetryEvent):
    """The rewind reached a waypoint and (maybe) corrected its pose by ICP (eq. 2).

    :param waypoint: position in the rewind sequence (0 = p_n).
    :param keyframe_id: the keyframe whose pose/cloud is the waypoint.
    :param accepted: the correction was applied (``partial``: only along the constrained
        directions); ``reason`` says why not otherwise.
    :param correction: ``predicted⁻¹ ∘ corrected`` (identity when not accepted).
    :param expected: p_j, the recorded pose driven to; ``corrected``: the estimate after the
        step; both odometry frame, ``None`` in recordings made before they were logged.
    :param fitness: ICP fitness [0, 1]; ``rmse_m`` inlier RMSE, m (NaN when not attempted).
    :param fields: the event-log fields.
    """

    waypoint: int
    keyframe_id: int
    accepted: bool
    partial: bool
    reason: str
    correction: Pose2
    expected: Pose2 | None
    corrected: Pose2 | None
    fitness: float
    rmse_m: float
    fields: Mapping[str, Any]

    def log_record(self) -> tuple[str, dict[str, Any]]:
        return "rewind_step", dict(self.fields)


# --- start and end ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MissionStart:
    """What observers get before the first tick.

    :param t: mission time, s (0, or where a resumed mission continues).
    :param dt_s: executive tick period, s.
    :param tree: every node, indexed by uid.
    :param spec: the validated tree (`behaviors.loader.NodeSpec`), pre-order = uid order.
    :param config: the effective `mission.config.AriadneConfig` (read-only).
    :param recording: the recording directory, or ``None``.
    :param robot: backend kind (``sim``, ``ros2``); ``resumed`` for `ariadne resume`.
    :param meta: tree / world / seed names.
    """

    t: float
    dt_s: float
    tree: tuple[TreeNode, ...]
    spec: Any
    config: Any
    recording: Path | None
    robot: str
    resumed: bool
    meta: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class MissionEnd:
    """The last call: the mission ended (robot stopped). ``outcome``: home/failed/aborted."""

    t: float
    ticks: int
    outcome: str
    reason: str


# --- observers --------------------------------------------------------------------------------


@runtime_checkable
class Observer(Protocol):
    """What the executive calls (see the module docstring for the contract)."""

    def on_start(self, start: MissionStart) -> None: ...

    def on_event(self, event: TelemetryEvent) -> None: ...

    def on_tick(self, snapshot: TickSnapshot) -> None: ...

    def on_end(self, end: MissionEnd) -> None: ...


class BaseObserver:
    """An `Observer` that ignores everything; override what you need.

    :cvar critical: an exception aborts the mission instead of detaching the observer.
    """

    critical: ClassVar[bool] = False

    def on_start(self, start: MissionStart) -> None:
        return None

    def on_event(self, event: TelemetryEvent) -> None:
        return None

    def on_tick(self, snapshot: TickSnapshot) -> None:
        return None

    def on_end(self, end: MissionEnd) -> None:
        return None


class ThreadedObserver(BaseObserver):
    """Runs another observer in a worker thread of its own.

    The executive's calls only queue the message (microseconds); the worker calls ``inner``
    in order. When the worker falls ``max_queue`` messages behind, snapshots are dropped
    (counted in `dropped`; events never are) rather than stalling the mission. An exception
    in ``inner`` stops its calls and is raised again by `on_end`, in the executive's thread.
    `on_end` waits up to ``join_timeout_s`` for the worker to finish.

    :param poll_s: ``None``: the worker wakes for every message. Else, after a message it
        sleeps ``poll_s`` (wall s) and then handles all that queued meanwhile, so it wakes at
        most ``1 / poll_s`` times a second: each wake-up (and the GIL hand-over that comes
        with it) costs tens of microseconds in both threads, more than queueing a tick's
        snapshot. Messages then wait up to ``poll_s`` (a viewer's latency).
    """

    def __init__(
        self,
        inner: Observer,
        *,
        max_queue: int = 20000,
        join_timeout_s: float = 120.0,
        poll_s: float | None = None,
    ) -> None:
        self.inner = inner
        self.poll_s = poll_s
        self.critical = bool(getattr(inner, "critical", False))  # type: ignore[misc]
        self.dropped = 0
        self.error: BaseException | None = None
        self.join_timeout_s = join_timeout_s
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=max_queue)
        self._thread: threading.Thread | None = None

    def __repr__(self) -> str:
        return f"ThreadedObserver({self.inner!r})"

    def on_start(self, start: MissionStart) -> None:
        name = f"telemetry-{type(self.inner).__name__}"
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()
        self._queue.put(("on_start", start))

    def on_event(self, event: TelemetryEvent) -> None:
        self._queue.put(("on_event", event))

    def on_tick(self, snapshot: TickSnapshot) -> None:
        try:
            self._queue.put_nowait(("on_tick", snapshot))
        except queue.Full:
            self.dropped += 1

    def on_end(self, end: MissionEnd) -> None:
        self._queue.put(("on_end", end))
        if self._thread is not None:
            self._thread.join(timeout=self.join_timeout_s)
            if self._thread.is_alive():
                log.warning("%r did not finish in %.0f s", self.inner, self.join_timeout_s)
        if self.dropped:
            log.warning("%r fell behind: %d snapshots dropped", self.inner, self.dropped)
        if self.error is not None:
            raise RuntimeError(f"{self.inner!r} failed: {self.error}") from self.error

    def _work(self) -> None:
        while True:
            if self._handle(*self._queue.get()):
                return
            if self.poll_s is not None:
                time.sleep(self.poll_s)
                while True:
                    try:
                        message = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if self._handle(*message):
                        return

    def _handle(self, method: str, item: Any) -> bool:
        """Call ``inner``; True after ``on_end``."""
        if self.error is None:
            call: Callable[[Any], None] = getattr(self.inner, method)
            try:
                call(item)
            except Exception as exc:  # raised again by on_end, in the executive's thread
                log.exception("%r failed in %s", self.inner, method)
                self.error = exc
        return method == "on_end"


class Telemetry:
    """The executive's fan-out to its observers (in the executive's thread)."""

    def __init__(self, observers: Iterable[Observer] = ()) -> None:
        self._observers: list[Observer] = []
        for o in observers:
            self.subscribe(o)

    @property
    def active(self) -> bool:
        """Any observer attached (the executive builds snapshots only then)."""
        return bool(self._observers)

    @property
    def observers(self) -> tuple[Observer, ...]:
        return tuple(self._observers)

    def subscribe(self, observer: Observer) -> None:
        """Attach ``observer`` (before the mission starts, or it misses `MissionStart`)."""
        if not isinstance(observer, Observer):
            raise TypeError(f"{observer!r} lacks the Observer methods (on_start ... on_end)")
        self._observers.append(observer)

    def unsubscribe(self, observer: Observer) -> None:
        if observer in self._observers:
            self._observers.remove(observer)

    def _call(self, method: str, arg: Any) -> None:
        for o in list(self._observers):
            try:
                getattr(o, method)(arg)
            except Exception:
                if getattr(o, "critical", False):
                    raise
                log.exception("telemetry observer %s failed in %s; detached", o, method)
                self.unsubscribe(o)

    def start(self, start: MissionStart) -> None:
        self._call("on_start", start)

    def event(self, event: TelemetryEvent) -> None:
        self._call("on_event", event)

    def tick(self, snapshot: TickSnapshot) -> None:
        self._call("on_tick", snapshot)

    def end(self, end: MissionEnd) -> None:
        self._call("on_end", end)


# --- from the tree and the event log ----------------------------------------------------------


def spec_nodes(spec: Any) -> tuple[TreeNode, ...]:
    """`TreeNode` descriptions of a validated tree (`behaviors.loader.NodeSpec`), by uid
    (pre-order, root 0) — the same uids as the py_trees tree built from it (`tree_nodes`)."""
    specs: list[Any] = []
    parents: list[int | None] = []

    def walk(s: Any, parent: int | None) -> None:
        specs.append(s)
        parents.append(parent)
        me = len(specs) - 1
        for child in s.children:
            walk(child, me)

    walk(spec, None)
    children: list[list[int]] = [[] for _ in specs]
    for uid, p in enumerate(parents):
        if p is not None:
            children[p].append(uid)
    return tuple(
        TreeNode(
            uid,
            parents[uid],
            tuple(children[uid]),
            str(s.name),
            str(s.kind),
            s.category,
            s.fields.model_dump(mode="json", exclude_unset=True, exclude={"name"}),
        )
        for uid, s in enumerate(specs)
    )


def tree_nodes(root: Any, spec: Any) -> tuple[list[Any], tuple[TreeNode, ...]]:
    """Pre-order nodes of the py_trees tree built from ``spec`` and their descriptions.

    :param root: the py_trees root built from ``spec`` (`behaviors.loader.build`: one node
        per spec node, children in order).
    :returns: ``(py_trees nodes by uid, TreeNode by uid)``.
    :raises ValueError: the tree does not have the spec's shape.
    """
    nodes: list[Any] = []

    def walk(node: Any) -> None:
        nodes.append(node)
        for child in node.children:
            walk(child)

    walk(root)
    described = spec_nodes(spec)
    if len(nodes) != len(described) or any(
        len(n.children) != len(d.children) for n, d in zip(nodes, described, strict=True)
    ):
        raise ValueError("the py_trees tree does not have the shape of its spec")
    return nodes, described


def _pose(value: Any) -> Pose2 | None:
    try:
        x, y, th = (float(v) for v in value)
    except (TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (x, y, th)):
        return None
    return Pose2(x, y, th)


def _float(value: Any, default: float = math.nan) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def event_from_log(t: float, name: str, fields: Mapping[str, Any]) -> TelemetryEvent:
    """The typed event of one event-log entry (live, or a line of ``events.jsonl``).

    Entries with a typed form (``consistency_check``, ``rewind_started``, ``rewind_step``)
    become it (missing or malformed fields read as NaN / ``None``); everything else, a
    `LogEntry`. ``status`` lines become a `StatusChanged` with ``uid == -1`` (the log names
    the node, not its uid).
    """
    f = dict(fields)
    if name == "consistency_check":
        record = ConsistencyRecord(
            t=_float(f.get("t")),
            consistent=bool(f.get("consistent", True)),
            scans=int(_float(f.get("scans"), 0)),
            time_s=_float(f.get("time_s")),
            pairs_tested=int(_float(f.get("pairs_tested"), 0)),
            pairs_failed=int(_float(f.get("pairs_failed"), 0)),
            inconsistent_scans=[int(i) for i in f.get("inconsistent_scans") or []],
            path_length_m=_float(f.get("path_length_m"), 0.0),
            footprint_violations=[int(i) for i in f.get("footprint_violations") or []],
        )
        return ConsistencyChecked(t, record, fields=f)
    if name == "rewind_started":
        wps = tuple(p for p in (_pose(w) for w in f.get("waypoints") or []) if p is not None)
        return RewindStarted(t, wps, f)
    if name == "rewind_step":
        return RewindStepped(
            t,
            waypoint=int(_float(f.get("waypoint"), -1)),
            keyframe_id=int(_float(f.get("keyframe"), -1)),
            accepted=bool(f.get("accepted", False)),
            partial=bool(f.get("partial", False)),
            reason=str(f.get("reason", "")),
            correction=_pose(f.get("correction")) or Pose2(),
            expected=_pose(f.get("expected")),
            corrected=_pose(f.get("corrected")),
            fitness=_float(f.get("fitness")),
            rmse_m=_float(f.get("rmse_m")),
            fields=f,
        )
    if name == "status":
        return StatusChanged(
            t,
            uid=-1,
            name=str(f.get("node", "")),
            status=str(f.get("status", "")),
            previous=str(f.get("previous", "")),
            feedback=str(f.get("feedback", "")),
        )
    return LogEntry(t, name, f)


def flagged_ids(record: ConsistencyRecord) -> list[int]:
    """The keyframes a check found fault with: its inconsistent scans and the keyframes
    with a wall inside the robot's footprint (`perception.consistency.footprint`)."""
    return sorted({*record.inconsistent_scans, *record.footprint_violations})


def flagged_scans(
    ids: Sequence[int], keyframes: Any, source: Literal["auto", "virtual", "scan"] = "auto"
) -> tuple[FlaggedScan, ...]:
    """Geometry of the scans a check flagged: pose and endpoints in the map frame.

    :param ids: inconsistent keyframe ids; :param keyframes: indexable by id, with
        ``T_map_base``, ``scan`` and ``virtual_scan`` (a `perception.keyframes.KeyframeStore`).
    :param source: which scan the test used (``auto``: the virtual scan where there is one).
    """
    out = []
    n = len(keyframes)
    for i in ids:
        if not 0 <= int(i) < n:
            continue
        kf = keyframes[int(i)]
        scan = kf.scan
        virtual = getattr(kf, "virtual_scan", None)
        if source != "scan" and virtual is not None:
            scan = virtual
        pts = np.zeros((0, 2)) if scan is None else kf.T_map_base.transform_points(scan.points())
        out.append(FlaggedScan(int(i), kf.T_map_base, pts))
    return tuple(out)


def downsample_cloud(points: FloatArray, voxel_m: float, at_voxel_m: float = 0.0) -> FloatArray:
    """The cloud for display: one point (the mean) per ``voxel_m`` cube, (N, 3) -> (M, 3), m
    (Open3D's voxel grid).

    :param at_voxel_m: ``points`` are already one per cube of this size, m (a keyframe's
        stored cloud, `KeyframeAdded.cloud_voxel_m`): returned as they are when it is at
        least ``voxel_m`` (the same grid again would give the same means).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or voxel_m <= 0 or at_voxel_m >= voxel_m:
        return pts
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    return np.asarray(cloud.voxel_down_sample(float(voxel_m)).points)
