"""The mission in Rerun: a telemetry observer that logs it to a Rerun recording stream.

Timelines: ``mission_time`` (duration, s since the mission started; the mission clock, so a
lock-step simulation replays at mission speed) and ``tick`` (executive ticks).

Entities (map frame == start frame, metres, z up; `ENTITIES` lists them):

- ``world/map``: the 2D occupancy grid (``GridMap``, RViz map colours), each `MapUpdated`;
- ``world/robot``: the best pose estimate, one transform per tick, with the footprint
  (``world/robot/footprint``, the robot's disc) and its heading (``world/robot/heading``);
- ``world/trajectory/{odometry,slam,ground_truth}/NNN``: the trajectories as line strips,
  in segments of ``SEGMENT_TICKS`` ticks so that each row is small, a row every
  ``TRAJECTORY_PERIOD_S``;
- ``world/keyframes/NNNNN``: each keyframe's cloud (voxel-downsampled, base frame) under
  its SLAM pose, moved when SLAM moves it;
- ``world/plan``: the current plan home; ``world/consistency/{path,flagged,flagged_poses}``:
  the last path-local check (homing paper III-B), the path tested (green: consistent, red:
  not) and the scans it flagged, highlighted in red;
- ``world/rewind/{route,corrections,reached}``: the rewind's waypoints p_n..p_0 (homing
  paper III-C), each step's ICP correction as an arrow from the predicted to the corrected
  pose (green accepted, yellow partial, red rejected);
- ``tree``: the tree as text (status and feedback of every node), whenever it changes;
- ``plots/...``: distance home, consistency statistics; ``log/events``: the event log.

For a mission, `rerun_observer` runs the logger in a child process
(`mission.telemetry_process`): the executive's thread only appends each message to a list
(and every 0.1 s of wall time hands the list to a sender thread that pickles it into a pipe),
so neither the import of Rerun (with pyarrow, ~0.5 s of CPU) nor its calls and encoding
(each call releases and re-takes the GIL, which Rerun's own threads also take) stall a tick
or compete for the mission's GIL; they run on another core. A writer that fails is one
warning line, never the mission's end. Per-tick data (the
pose of every tick, the trajectories' rows, the tree, the plots) is buffered and sent in
columns (`rerun.send_columns`), one call per entity every ``batch_period_s`` of mission
time: each Rerun call costs tens of microseconds whatever it carries. The map is logged
when the executive sends a new one (`MapUpdated`: a new map version, at most every
``telemetry.map_period_s``; to a file only at most every `FILE_MAP_PERIOD_S`, and the last), the tree text when a status changes (feedback-only changes at
most every ``TREE_PERIOD_S``), keyframe transforms only when SLAM really moved them.
"""

from __future__ import annotations

import logging
import math
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from mission.telemetry import (
    BaseObserver,
    ConsistencyChecked,
    KeyframeAdded,
    KeyframePoses,
    LogEntry,
    MapUpdated,
    MissionEnd,
    MissionStart,
    NodeStatus,
    RewindStarted,
    RewindStepped,
    TelemetryEvent,
    TickSnapshot,
    TreeNode,
    downsample_cloud,
)
from mission.telemetry_process import ProcessObserver
from perception.geometry import FloatArray, Pose2

log = logging.getLogger(__name__)

APPLICATION_ID = "ariadne"
TIMELINE = "mission_time"
TICKS = "tick"
SEGMENT_TICKS = 100  # trajectory points per line-strip segment entity
TRAJECTORY_PERIOD_S = 1.0  # a trajectory row this often, mission s
TREE_PERIOD_S = 1.0  # the tree text at least this often while only feedback changes
LIVE_BATCH_PERIOD_S = 1.0  # per-tick data to a live viewer this often, mission s
FILE_BATCH_PERIOD_S = 10.0  # ... and to a file only (nobody waits for it), mission s
FILE_MAP_PERIOD_S = 5.0  # a map to a file only at most this often (and the last), mission s
TRAJECTORIES = ("odometry", "slam", "ground_truth")
ENTITIES = (
    "world/map",
    "world/robot",
    "world/robot/footprint",
    "world/robot/heading",
    "world/trajectory/odometry",
    "world/trajectory/slam",
    "world/trajectory/ground_truth",
    "world/keyframes",
    "world/plan",
    "world/consistency/path",
    "world/consistency/flagged",
    "world/consistency/flagged_poses",
    "world/rewind/route",
    "world/rewind/corrections",
    "world/rewind/reached",
    "tree",
    "plots/distance_home_m",
    "plots/consistency/inconsistent_scans",
    "log/events",
)

_COLORS = {
    "odometry": (140, 140, 140),
    "slam": (40, 110, 230),
    "ground_truth": (40, 170, 60),
    "robot": (250, 140, 20),
    "plan": (0, 200, 220),
    "ok": (40, 190, 60),
    "bad": (230, 30, 30),
    "partial": (235, 200, 20),
    "route": (250, 140, 20),
}
_STATUS_MARK = {"SUCCESS": "✔", "FAILURE": "✘", "RUNNING": "▶", "INVALID": "·"}
_WARN_EVENTS = {"fault_injected", "rewind_failed", "rewind_incident", "collision", "replan_failed"}


def tree_text(tree: tuple[TreeNode, ...], nodes: tuple[NodeStatus, ...], tip: int | None) -> str:
    """The tree, one node a line, indented by depth: status mark, name, kind, feedback."""
    lines: list[str] = []

    def walk(uid: int, depth: int) -> None:
        node, st = tree[uid], nodes[uid]
        mark = _STATUS_MARK.get(st.status, "?")
        kind = "" if node.kind == node.name else f" <{node.kind}>"
        here = "  <- tip" if uid == tip else ""
        feedback = f" — {st.feedback}" if st.feedback else ""
        lines.append(f"{'    ' * depth}{mark} {node.name}{kind} {st.status}{feedback}{here}")
        for c in node.children:
            walk(c, depth + 1)

    if tree:
        walk(0, 0)
    return "\n".join(lines)


def _quat(theta: float) -> list[float]:
    """xyzw quaternion of a yaw, rad."""
    return [0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)]


def _circle(radius_m: float, n: int = 48, z_m: float = 0.02) -> FloatArray:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n + 1, z_m)])


def _xyz(xy: FloatArray, z_m: float) -> FloatArray:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), z_m)])


def _height_colors(points: FloatArray) -> np.ndarray:
    """Colours by height, blue (floor) to yellow (2 m), uint8 (N, 3)."""
    f = np.clip(points[:, 2] / 2.0, 0.0, 1.0)
    return np.column_stack([60 + 195 * f, 90 + 140 * f, 220 - 180 * f]).astype(np.uint8)


@dataclass
class _Trajectory:
    """A trajectory as line strips of at most `SEGMENT_TICKS` points each, one entity per
    segment (``world/trajectory/<name>/NNN``), so that each row is small.

    Every `TRAJECTORY_PERIOD_S` of mission time a sample is taken: a row of the current
    segment's entity with its points so far (what the viewer shows at that time). Samples
    wait in ``rows`` until the next batch sends them, one `rerun.send_columns` per segment.
    A new segment starts where the full one ends.
    """

    name: str
    index: int = 0
    points: list[tuple[float, float]] = field(default_factory=list)
    dirty: bool = False
    #: samples not sent yet: (mission time s, tick, segment index, its points, how many)
    rows: list[tuple[float, int, int, list[tuple[float, float]], int]] = field(default_factory=list)

    def add(self, x: float, y: float) -> None:
        self.points.append((x, y))
        self.dirty = True

    def sample(self, t: float, tick: int) -> None:
        """A row of the current segment at ``t``, if it grew since the last one."""
        if not self.dirty or len(self.points) < 2:
            return
        self.dirty = False
        self.rows.append((t, tick, self.index, self.points, len(self.points)))
        if len(self.points) >= SEGMENT_TICKS:  # appends go to a new list: rows keep theirs
            self.index += 1
            self.points = self.points[-1:]


def rerun_observer(rrd_path: Path | str | None = None, **kwargs: Any) -> ProcessObserver:
    """A `RerunLogger` (same parameters) for a mission, in a child process
    (`mission.telemetry_process`): the mission's thread only hands the telemetry over; the
    import of Rerun, its calls and its encoding run on another core with a GIL of their own."""
    return ProcessObserver(
        f"{__name__}:RerunLogger",
        {"rrd_path": rrd_path, **kwargs},
        prepare=for_rerun,
        name=f"Rerun writer ({rrd_path or kwargs.get('connect_url') or 'viewer'})",
    )


def for_rerun(method: str, item: Any) -> Any:
    """What of a telemetry message a `RerunLogger` in another process needs (what is
    pickled for it): `MissionStart` without the tree spec and with only the robot's radius
    of the configuration, `KeyframeAdded` without its scan; the rest as it is."""
    if isinstance(item, MissionStart):
        robot = SimpleNamespace(radius_m=float(item.config.robot.radius_m))
        return replace(item, spec=None, config=SimpleNamespace(robot=robot))
    if isinstance(item, KeyframeAdded) and item.scan is not None:
        return replace(item, scan=None)
    return item


class RerunLogger(BaseObserver):
    """Logs the telemetry stream to Rerun (entities in the module docstring) in the calling
    thread: use `rerun_observer` for a mission (a worker thread), this for a replay.

    :param rrd_path: write the recording to this ``.rrd`` file (``None``: no file).
    :param spawn: start a Rerun viewer and stream to it live.
    :param connect_url: stream to a running viewer or relay, e.g.
        ``rerun+http://127.0.0.1:9876/proxy`` (the default when ``spawn``).
    :param cloud_voxel_m: keyframe clouds are downsampled to this voxel, m.
    :param batch_period_s: per-tick data (poses, trajectories, tree, plots) is sent in columns
        this often, mission time, s; default `LIVE_BATCH_PERIOD_S` when streaming live,
        `FILE_BATCH_PERIOD_S` to a file only. What is sent does not depend on it (one pose
        per tick, a trajectory row every `TRAJECTORY_PERIOD_S`), only how many calls carry it.
    :param map_period_s: a map is logged at most this often, mission s (a newer one that
        comes sooner waits; the last one is always logged, at its own time); default every
        `MapUpdated` (the executive's ``telemetry.map_period_s``) when streaming live,
        `FILE_MAP_PERIOD_S` to a file only: each map is the whole grid (~1.3 ms of Python
        and a compressed copy of every cell), and a recording's map growing every 5 s of
        mission time is what one scrubs through.
    :param stream: log to this `rerun.RecordingStream` instead of making one (tests).
    """

    def __init__(
        self,
        rrd_path: Path | str | None = None,
        *,
        spawn: bool = False,
        connect_url: str | None = None,
        cloud_voxel_m: float = 0.2,
        batch_period_s: float | None = None,
        map_period_s: float | None = None,
        stream: Any = None,
        recording_name: str | None = None,
    ) -> None:
        self.rrd_path = None if rrd_path is None else Path(rrd_path)
        self.spawn = spawn
        self.connect_url = connect_url
        self.cloud_voxel_m = float(cloud_voxel_m)
        live = spawn or connect_url is not None
        if batch_period_s is None:
            batch_period_s = LIVE_BATCH_PERIOD_S if live else FILE_BATCH_PERIOD_S
        self.batch_period_s = float(batch_period_s)
        if map_period_s is None:
            map_period_s = 0.0 if live else FILE_MAP_PERIOD_S
        self.map_period_s = float(map_period_s)
        self._next_map = -math.inf
        self._map_waiting: MapUpdated | None = None  # newer than the last logged, not due yet
        self.recording_name = recording_name
        self.rec: Any = stream
        self._own_stream = stream is None
        self._tree: tuple[TreeNode, ...] = ()
        self._tick = 0
        self._t = 0.0
        self._next_flush = -math.inf
        self._buf_t: list[float] = []
        self._buf_tick: list[int] = []
        self._buf_pose: list[tuple[float, float, float]] = []
        self._buf_dist: list[float] = []
        self._tree_t: list[float] = []
        self._tree_tick: list[int] = []
        self._tree_texts: list[str] = []
        self._last_status: tuple[str, ...] = ()
        self._last_tip: int | None = None
        self._next_tree = -math.inf
        self._traj = {n: _Trajectory(n) for n in TRAJECTORIES}
        self._next_traj = -math.inf
        self._plan: tuple[float, int, float] | None = None  # the last logged, by value
        # x, y, theta of each keyframe as last logged (NaN: none logged), map frame
        self._kf_pose = np.full((0, 3), np.nan)
        self._steps: list[RewindStepped] = []
        self._bounds: tuple[float, float, float, float] | None = None
        self.ticks_logged = 0

    # --- the stream ---------------------------------------------------------------------
    def _open(self, start: MissionStart) -> None:
        import rerun as rr

        if self.rec is None:
            self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
            sinks: list[Any] = []
            if self.rrd_path is not None:
                self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(self.rrd_path))
            if self.spawn:
                self.rec.spawn(connect=False, hide_welcome_screen=True)
            if self.spawn or self.connect_url:
                sinks.append(rr.GrpcSink(self.connect_url))
            self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        rec = self.rec
        name = self.recording_name or " ".join(
            str(start.meta.get(k)) for k in ("world", "seed", "tree") if start.meta.get(k)
        )
        if name:
            rec.send_recording_name(name)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        radius = float(start.config.robot.radius_m)
        rec.log(
            "world/robot/footprint",
            rr.LineStrips3D([_circle(radius)], colors=[_COLORS["robot"]], radii=0.015),
            static=True,
        )
        rec.log(
            "world/robot/heading",
            rr.Arrows3D(origins=[[0.0, 0.0, 0.02]], vectors=[[1.6 * radius, 0.0, 0.0]], radii=0.02),
            static=True,
        )
        rec.log(
            "world/home",
            rr.Points3D([[0.0, 0.0, 0.02]], radii=0.12, colors=[(255, 255, 255)], labels="home"),
            static=True,
        )

    def _at(self, t: float, tick: int | None = None) -> None:
        self.rec.set_time(TIMELINE, duration=float(t))
        self.rec.set_time(TICKS, sequence=int(self._tick + 1 if tick is None else tick))

    # --- observer ---------------------------------------------------------------------------
    def on_start(self, start: MissionStart) -> None:
        self._tree = start.tree
        self._open(start)
        import rerun as rr

        self._at(start.t, 0)
        self.rec.log("log/events", rr.TextLog(f"mission started: {dict(start.meta)}"))

    def on_tick(self, s: TickSnapshot) -> None:
        self._tick, self._t = s.tick, s.t
        self._buf_t.append(s.t)
        self._buf_tick.append(s.tick)
        e = s.estimate
        self._buf_pose.append((e.x, e.y, e.theta))
        self._buf_dist.append(s.distance_home_m)
        self._traj["odometry"].add(s.odometry.x, s.odometry.y)
        self._traj["slam"].add(s.slam.x, s.slam.y)
        if s.ground_truth is not None:
            self._traj["ground_truth"].add(s.ground_truth.x, s.ground_truth.y)
        status = tuple(n.status for n in s.nodes)
        # a status change at once; feedback-only changes (countdowns) once a second
        if status != self._last_status or s.tip != self._last_tip or s.t >= self._next_tree:
            self._last_status, self._last_tip = status, s.tip
            self._next_tree = s.t + TREE_PERIOD_S
            self._tree_t.append(s.t)
            self._tree_tick.append(s.tick)
            self._tree_texts.append(tree_text(self._tree, s.nodes, s.tip))
        # a new plan by what it is, not by identity: snapshots that crossed a process
        # boundary in different batches hold equal copies of the same plan
        plan = None if s.plan is None else (s.plan.t, s.plan.map_version, s.plan.length_m)
        if plan != self._plan:
            self._plan = plan
            self._log_plan(s)
        if s.t >= self._next_traj:
            self._next_traj = s.t + TRAJECTORY_PERIOD_S
            for traj in self._traj.values():
                traj.sample(s.t, s.tick)
        if s.t >= self._next_flush:
            self._next_flush = s.t + self.batch_period_s
            self.flush()

    def _log_plan(self, s: TickSnapshot) -> None:
        import rerun as rr

        self._at(s.t, s.tick)
        if s.plan is None:
            self.rec.log("world/plan", rr.Clear(recursive=False))
            return
        self.rec.log(
            "world/plan",
            rr.LineStrips3D(
                [_xyz(s.plan.path_xy, 0.06)],
                colors=[_COLORS["plan"]],
                radii=0.03,
                labels=[f"plan home {s.plan.length_m:.1f} m"],
            ),
        )

    def flush(self) -> None:
        """Send the buffered per-tick data (called every ``batch_period_s`` and at the end)."""
        if self.rec is None:
            return
        import rerun as rr

        if self._buf_t:
            t = np.asarray(self._buf_t)
            ticks = np.asarray(self._buf_tick)
            idx = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(TICKS, sequence=ticks)]
            p = np.asarray(self._buf_pose)
            self.rec.send_columns(
                "world/robot",
                indexes=idx,
                columns=rr.Transform3D.columns(
                    translation=np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))]),
                    quaternion=np.column_stack(
                        [
                            np.zeros(len(p)),
                            np.zeros(len(p)),
                            np.sin(p[:, 2] / 2),
                            np.cos(p[:, 2] / 2),
                        ]
                    ),
                ),
            )
            d = np.asarray(self._buf_dist)
            ok = np.isfinite(d)
            if ok.any():
                self.rec.send_columns(
                    "plots/distance_home_m",
                    indexes=[rr.TimeColumn(TIMELINE, duration=t[ok])],
                    columns=rr.Scalars.columns(scalars=d[ok]),
                )
            self.ticks_logged += len(t)
            self._buf_t, self._buf_tick, self._buf_pose, self._buf_dist = [], [], [], []
        for traj in self._traj.values():
            self._send_trajectory(traj)
        if self._tree_texts:
            self.rec.send_columns(
                "tree",
                indexes=[
                    rr.TimeColumn(TIMELINE, duration=np.asarray(self._tree_t)),
                    rr.TimeColumn(TICKS, sequence=np.asarray(self._tree_tick)),
                ],
                columns=rr.TextDocument.columns(text=self._tree_texts),
            )
            self._tree_t, self._tree_tick, self._tree_texts = [], [], []

    def _send_trajectory(self, traj: _Trajectory) -> None:
        """The trajectory's waiting rows, one `send_columns` per segment entity."""
        import rerun as rr

        rows, traj.rows = traj.rows, []
        color, start = _COLORS[traj.name], 0
        while start < len(rows):
            index = rows[start][2]
            end = start
            while end < len(rows) and rows[end][2] == index:
                end += 1
            part = rows[start:end]
            self.rec.send_columns(
                f"world/trajectory/{traj.name}/{index:03d}",
                indexes=[
                    rr.TimeColumn(TIMELINE, duration=[r[0] for r in part]),
                    rr.TimeColumn(TICKS, sequence=[r[1] for r in part]),
                ],
                columns=rr.LineStrips3D.columns(
                    strips=[_xyz(np.asarray(r[3][: r[4]]), 0.04) for r in part],
                    colors=[color] * len(part),
                    radii=[0.02] * len(part),
                ),
            )
            start = end

    def on_event(self, event: TelemetryEvent) -> None:
        if isinstance(event, KeyframeAdded):
            self._keyframe(event)
        elif isinstance(event, KeyframePoses):
            self._keyframe_poses(event)
        elif isinstance(event, MapUpdated):
            self._map(event)
        elif isinstance(event, ConsistencyChecked):
            self._check(event)
        elif isinstance(event, RewindStarted):
            self._rewind_started(event)
        elif isinstance(event, RewindStepped):
            self._rewind_step(event)
        elif isinstance(event, LogEntry):
            self._log_entry(event)

    def _keyframe(self, e: KeyframeAdded) -> None:
        import rerun as rr

        self._at(e.t)
        if e.id >= len(self._kf_pose):
            grown = np.full((max(2 * len(self._kf_pose), e.id + 1), 3), np.nan)
            grown[: len(self._kf_pose)] = self._kf_pose
            self._kf_pose = grown
        p = e.T_map_base
        self._kf_pose[e.id] = (p.x, p.y, p.theta)
        parts: list[Any] = [_transform(p)]
        if e.cloud_base is not None and len(e.cloud_base):
            pts = downsample_cloud(e.cloud_base, self.cloud_voxel_m, e.cloud_voxel_m)
            # a quarter of the voxel: the points read as surfaces, with gaps between them
            radius = 0.25 * self.cloud_voxel_m
            parts.append(rr.Points3D(pts, colors=_height_colors(pts), radii=radius))
        self.rec.log(f"world/keyframes/{e.id:05d}", *parts)

    def _keyframe_poses(self, e: KeyframePoses) -> None:
        new = np.asarray(e.poses_map, dtype=np.float64).reshape(-1, 3)
        n = min(len(new), len(self._kf_pose))
        old, new = self._kf_pose[:n], new[:n]
        turn = np.abs((new[:, 2] - old[:, 2] + math.pi) % (2.0 * math.pi) - math.pi)
        # only real moves (iSAM2 nudges every pose a little): 1 cm, 0.5 degree; a keyframe
        # not logged (NaN) compares False and stays unlogged
        moved = np.flatnonzero(
            (np.hypot(new[:, 0] - old[:, 0], new[:, 1] - old[:, 1]) > 0.01) | (turn > 0.009)
        )
        if not len(moved):
            return
        self._at(e.t)
        for i in moved:
            x, y, th = (float(v) for v in new[i])
            self._kf_pose[i] = (x, y, th)
            self.rec.log(f"world/keyframes/{int(i):05d}", _transform(Pose2(x, y, th)))

    def _map(self, e: MapUpdated) -> None:
        if e.t < self._next_map:
            self._map_waiting = e
            return
        self._map_waiting = None
        self._next_map = e.t + self.map_period_s
        self._log_map(e)

    def _log_map(self, e: MapUpdated) -> None:
        import rerun as rr

        g = e.grid
        h, w = g.data.shape
        ox, oy = float(g.origin_xy[0]), float(g.origin_xy[1])
        self._bounds = (ox, oy, ox + w * g.resolution_m, oy + h * g.resolution_m)
        self._at(e.t)
        self.rec.log(
            "world/map",
            rr.GridMap(
                # Rerun draws image row 0 at the top (+y edge); the grid's row 0 is at its
                # origin (the -y edge), as in nav_msgs/OccupancyGrid: flip the rows
                data=np.ascontiguousarray(g.data[::-1]).view(np.uint8).reshape(-1),
                format=rr.components.ImageFormat(
                    width=w, height=h, color_model="L", channel_datatype="U8"
                ),
                cell_size=float(g.resolution_m),
                translation=[float(g.origin_xy[0]), float(g.origin_xy[1]), 0.0],
                colormap=rr.components.Colormap.RvizMap,
            ),
        )

    def _check(self, e: ConsistencyChecked) -> None:
        import rerun as rr

        r = e.record
        self._at(e.t)
        color = _COLORS["ok"] if r.consistent else _COLORS["bad"]
        if e.path_xy is not None and len(e.path_xy) >= 2:
            self.rec.log(
                "world/consistency/path",
                rr.LineStrips3D([_xyz(e.path_xy, 0.08)], colors=[color], radii=0.05),
            )
        if e.flagged:
            pts = np.vstack(
                [f.points_map for f in e.flagged if len(f.points_map)] or [np.zeros((0, 2))]
            )
            self.rec.log(
                "world/consistency/flagged",
                rr.Points3D(_xyz(pts, 0.1), colors=[_COLORS["bad"]], radii=0.05),
            )
            poses = np.array([[f.T_map_base.x, f.T_map_base.y] for f in e.flagged])
            self.rec.log(
                "world/consistency/flagged_poses",
                rr.Points3D(
                    _xyz(poses, 0.1),
                    colors=[_COLORS["bad"]],
                    radii=0.12,
                    labels=[f"scan {f.id}" for f in e.flagged],
                ),
            )
        else:
            self.rec.log("world/consistency/flagged", rr.Clear(recursive=False))
            self.rec.log("world/consistency/flagged_poses", rr.Clear(recursive=False))
        self.rec.log("plots/consistency/inconsistent_scans", rr.Scalars(len(r.inconsistent_scans)))
        verdict = "consistent" if r.consistent else "INCONSISTENT"
        self.rec.log(
            "log/events",
            rr.TextLog(
                f"consistency check: {verdict}, {r.scans} scans, {r.pairs_failed}/{r.pairs_tested}"
                f" pairs failed, inconsistent scans {r.inconsistent_scans}"
                + (
                    f", walls where the robot drove at keyframes {r.footprint_violations}"
                    if r.footprint_violations
                    else ""
                ),
                level="INFO" if r.consistent else "WARN",
            ),
        )

    def _rewind_started(self, e: RewindStarted) -> None:
        import rerun as rr

        self._at(e.t)
        self._steps = []
        if not e.waypoints:
            return
        xy = np.array([[p.x, p.y] for p in e.waypoints])
        self.rec.log(
            "world/rewind/route",
            rr.LineStrips3D([_xyz(xy, 0.05)], colors=[_COLORS["route"]], radii=0.015),
            rr.Points3D(_xyz(xy, 0.05), colors=[_COLORS["route"]], radii=0.06),
        )
        self.rec.log("log/events", rr.TextLog(f"rewind started: {len(xy)} waypoints", level="WARN"))

    def _rewind_step(self, e: RewindStepped) -> None:
        import rerun as rr

        self._at(e.t)
        self._steps.append(e)
        done = [s for s in self._steps if s.corrected is not None]
        if not done:
            return
        corrected = np.array([[s.corrected.x, s.corrected.y] for s in done if s.corrected])
        predicted = np.array(
            [
                [p.x, p.y]
                for p in (s.corrected @ s.correction.inverse() for s in done if s.corrected)
            ]
        )
        colors = [
            _COLORS["partial"] if s.partial else _COLORS["ok"] if s.accepted else _COLORS["bad"]
            for s in done
        ]
        self.rec.log(
            "world/rewind/corrections",
            rr.Arrows3D(
                origins=_xyz(predicted, 0.12),
                vectors=_xyz(corrected - predicted, 0.0),
                colors=colors,
                radii=0.02,
            ),
        )
        self.rec.log(
            "world/rewind/reached",
            rr.Points3D(
                _xyz(corrected, 0.12),
                colors=colors,
                radii=0.05,
                labels=[f"wp {s.waypoint} ({s.reason})" for s in done],
            ),
        )

    def _log_entry(self, e: LogEntry) -> None:
        import rerun as rr

        if e.name in ("mission_started",):
            return
        self._at(e.t)
        fields = ", ".join(f"{k}={v}" for k, v in e.fields.items())
        level = "WARN" if e.name in _WARN_EVENTS else "INFO"
        self.rec.log("log/events", rr.TextLog(f"{e.name}: {fields}"[:400], level=level))

    def on_end(self, end: MissionEnd) -> None:
        if self.rec is None:
            return
        import rerun as rr

        for traj in self._traj.values():  # the trajectories up to the last tick
            traj.sample(self._t, self._tick)
        self.flush()
        if self._map_waiting is not None:  # the last map, at the time it was made
            self._log_map(self._map_waiting)
            self._map_waiting = None
        self._at(end.t, end.ticks)
        self.rec.log(
            "log/events",
            rr.TextLog(
                f"mission ended: {end.outcome} ({end.reason})",
                level="INFO" if end.outcome == "home" else "ERROR",
            ),
        )
        if self._own_stream and not (self.spawn or self.connect_url) and self._bounds:
            # a file only: open it looking at the whole final map (a live viewer's camera
            # is the user's and stays where it is)
            self.rec.send_blueprint(blueprint(self._bounds), make_active=True, make_default=True)
        self.close()

    def close(self) -> None:
        """Send what is still buffered (the per-tick columns, the last map), flush and
        finalise the file (its footer); a spawned viewer keeps running. Also what a mission
        that died without `MissionEnd` gets (`mission.telemetry_process`)."""
        if self.rec is None:
            return
        try:
            try:
                for traj in self._traj.values():
                    traj.sample(self._t, self._tick)
                self.flush()
                if self._map_waiting is not None:
                    self._log_map(self._map_waiting)
                    self._map_waiting = None
            finally:
                self.rec.flush()
                if self._own_stream:
                    self.rec.disconnect()
        finally:
            if self._own_stream:
                self.rec = None


def _transform(pose: Pose2) -> Any:
    import rerun as rr

    return rr.Transform3D(
        translation=[pose.x, pose.y, 0.0], quaternion=rr.Quaternion(xyzw=_quat(pose.theta))
    )


def blueprint(bounds_xy: tuple[float, float, float, float] | None = None) -> Any:
    """The default layout: the map view from above, the tree, plots and the event log.

    :param bounds_xy: ``(x_min, y_min, x_max, y_max)`` of the map, m: the eye looks down on
        its centre from high enough to see all of it; default 30 m above the start.
    """
    import rerun.blueprint as rrb

    cx, cy, height = 0.0, 0.0, 30.0
    if bounds_xy is not None:
        x0, y0, x1, y1 = bounds_xy
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        # the view is ~1.3x wider than high and the default field of view ~55 degrees
        height = max(5.0, 1.05 * max((x1 - x0) / 1.3, y1 - y0))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="mission",
                origin="world",
                background=[28, 30, 36],
                eye_controls=rrb.EyeControls3D(
                    position=(cx, cy - 0.01, height),
                    look_target=(cx, cy, 0.0),
                    eye_up=(0.0, 1.0, 0.0),
                ),
            ),
            rrb.Vertical(
                rrb.TextDocumentView(name="tree", origin="tree"),
                rrb.TimeSeriesView(name="plots", origin="plots"),
                rrb.TextLogView(name="events", origin="log"),
                row_shares=[3, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
