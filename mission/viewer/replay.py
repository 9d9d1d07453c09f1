"""The telemetry stream of a recording, rebuilt from its files (``ariadne view DIR``).

For recordings made before ``mission.rrd`` existed (or whose ``mission.rrd`` was lost): the
same typed messages the executive would have sent, read back from what the recording
keeps, and handed to any observer (`mission.viewer.rerun_observer.RerunLogger` writes the
``.rrd``):

- the tree (`MissionStart.tree`) from ``tree.yaml``; its statuses tick by tick from the
  ``status`` events (nodes are named there: a name used twice is resolved to the node whose
  status the event leaves);
- one `TickSnapshot` per line of ``odometry.tum`` (one line per tick), with the SLAM and
  ground-truth poses of the same tick, phase and homing mode from ``homing_decision``;
- `KeyframeAdded` per keyframe of ``keyframes/`` (at their final SLAM poses: the recording
  keeps no older ones), and the 2D map re-rendered from the keyframe scans as they come
  (`perception.occupancy`, every ``map_every`` keyframes), the last one the mission's own
  ``map.yaml``;
- every ``events.jsonl`` line as its typed event (`mission.telemetry.event_from_log`), the
  consistency checks with their flagged scans' geometry from the keyframes.

What the files do not keep is missing: the plan home of each tick, rewind waypoints and
ICP-corrected poses of recordings older than the events that carry them.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mission.recording import read_events
from mission.telemetry import (
    ConsistencyChecked,
    KeyframeAdded,
    LogEntry,
    MapUpdated,
    MissionEnd,
    MissionStart,
    NodeStatus,
    Observer,
    StatusChanged,
    TelemetryEvent,
    TickSnapshot,
    event_from_log,
    flagged_ids,
    flagged_scans,
    spec_nodes,
)
from perception.errors import InputError
from perception.geometry import Pose2

log = logging.getLogger(__name__)


def _tum(path: Path) -> list[tuple[float, Pose2]]:
    """(stamp, pose) rows of a TUM trajectory file, or none when the file is absent.

    :raises DataError: a malformed line (``file:line``).
    """
    if not path.is_file():
        return []
    from perception.trajectory_io import read_tum

    traj = read_tum(path)
    return [(float(t), Pose2.from_array(p)) for t, p in zip(traj.stamps_s, traj.poses, strict=True)]


class RecordingReplay:
    """The telemetry of a recording directory (module docstring).

    :param directory: a mission recording (``config.yaml``, ``tree.yaml``, ``odometry.tum``...).
    :param map_every: re-render the map after this many keyframes.
    :raises InputError: not a recording (names the missing file).
    """

    def __init__(self, directory: Path | str, map_every: int = 5) -> None:
        self.directory = Path(directory)
        d = self.directory
        for name in ("config.yaml", "tree.yaml", "odometry.tum"):
            if not (d / name).is_file():
                raise InputError(f"{d}: not a mission recording (no {name})")
        from behaviors.loader import tree_from_text
        from mission.config import load_config
        from mission.recording import read_state

        self.config = load_config(d / "config.yaml")
        self.spec = tree_from_text((d / "tree.yaml").read_text(), source=str(d / "tree.yaml"))
        self.tree = spec_nodes(self.spec)
        try:
            self.state: dict[str, Any] = read_state(d)
        except InputError:
            self.state = {}
        self.map_every = max(1, int(map_every))
        self.odometry = _tum(d / "odometry.tum")
        if not self.odometry:
            raise InputError(f"{d / 'odometry.tum'}: no trajectory")
        self.slam = dict(_tum(d / "slam.tum"))
        self.ground_truth = dict(_tum(d / "ground_truth.tum"))
        self.events = list(read_events(d))
        start = self.state.get("start_time_s")
        self.start_s = float(start) if start is not None else self.odometry[0][0]
        self.keyframes: Any = None
        if (d / "keyframes" / "index.jsonl").is_file():
            from perception.keyframes import KeyframeStore

            self.keyframes = KeyframeStore.open(d / "keyframes")

    @property
    def ticks(self) -> int:
        return len(self.odometry)

    def start(self) -> MissionStart:
        meta = dict(self.state.get("meta") or {})
        return MissionStart(
            t=0.0,
            dt_s=1.0 / float(self.config.executive.tick_hz),
            tree=self.tree,
            spec=self.spec,
            config=self.config,
            recording=self.directory,
            robot=str(self.state.get("robot", "sim")),
            resumed=False,
            meta=meta,
        )

    # --- the stream -------------------------------------------------------------------------
    def _timed(self) -> Iterator[tuple[float, int, Any]]:
        """Events and keyframes by mission time (ties: log order, keyframes first)."""
        items: list[tuple[float, int, Any]] = []
        for i, e in enumerate(self.events):
            try:
                items.append((float(e.get("t", 0.0)), 2 * i + 1, e))
            except (TypeError, ValueError):
                continue
        if self.keyframes is not None:
            for k in self.keyframes:
                items.append((float(k.stamp_s) - self.start_s, 2 * k.id, k))
        heapq.heapify(items)
        while items:
            yield heapq.heappop(items)

    def replay(self, observer: Observer, progress: Callable[[int, int], None] | None = None) -> int:
        """Send the whole stream to ``observer``; returns the ticks sent."""
        observer.on_start(self.start())
        statuses = [NodeStatus(n.uid, "INVALID", "") for n in self.tree]
        by_name: dict[str, list[int]] = {}
        for node in self.tree:
            by_name.setdefault(node.name, []).append(node.uid)
        phase, mode = "explore", None
        occupancy = None
        if self.keyframes is not None:
            from perception.occupancy import OccupancyGrid2D

            occupancy = OccupancyGrid2D.from_config(self.config.mapping)
        kf_count = 0
        checks: list[Any] = []
        outcome, reason = "aborted", "the recording ends here"
        timed = self._timed()
        pending = next(timed, None)
        n = len(self.odometry)
        for tick, (stamp, odom) in enumerate(self.odometry, 1):
            t = stamp - self.start_s
            while pending is not None and pending[0] <= t + 1e-9:
                te, _, item = pending
                pending = next(timed, None)
                if isinstance(item, dict):
                    event = self._event(te, item, statuses, by_name)
                    if isinstance(event, ConsistencyChecked):
                        checks.append(event.record)
                    if isinstance(event, LogEntry):
                        if event.name == "homing_decision":
                            phase, mode = "homing", event.fields.get("mode")
                        elif event.name == "mission_ended":
                            outcome = str(event.fields.get("outcome") or outcome)
                            reason = str(event.fields.get("reason") or "")
                    if event is not None:
                        observer.on_event(event)
                else:
                    kf_count += 1
                    observer.on_event(self._keyframe(te, item))
                    if occupancy is not None:
                        occupancy.insert_scan(item.T_map_base, item.scan)
                        if kf_count % self.map_every == 0:
                            observer.on_event(MapUpdated(te, kf_count, occupancy.to_gridmap()))
            slam = self.slam.get(stamp, odom)
            gt = self.ground_truth.get(stamp)
            observer.on_tick(
                TickSnapshot(
                    tick=tick,
                    t=t,
                    stamp_s=stamp,
                    odometry=odom,
                    slam=slam,
                    T_map_odom=slam @ odom.inverse(),
                    estimate=slam,
                    ground_truth=gt,
                    phase=phase,
                    homing_mode=mode,
                    exploration_complete=False,
                    distance_home_m=math.hypot(slam.x, slam.y),
                    keyframes=kf_count,
                    map_version=kf_count,
                    nodes=tuple(statuses),
                    tip=None,
                    consistency=checks[-1] if checks else None,
                    checks=len(checks),
                    inconsistent=sum(not c.consistent for c in checks),
                    plan=None,
                    rewind=None,
                )
            )
            if progress is not None and (tick % 200 == 0 or tick == n):
                progress(tick, n)
        t_end = self.odometry[-1][0] - self.start_s
        while pending is not None:  # what was logged after the last tick
            te, _, item = pending
            pending = next(timed, None)
            if isinstance(item, dict):
                event = self._event(te, item, statuses, by_name)
                if event is not None:
                    observer.on_event(event)
        final = self._final_map()
        if final is not None:  # the mission's own last map
            observer.on_event(MapUpdated(t_end, kf_count, final))
        elif occupancy is not None and kf_count:
            observer.on_event(MapUpdated(t_end, kf_count, occupancy.to_gridmap()))
        observer.on_end(MissionEnd(t_end, n, outcome, reason))
        return n

    def _final_map(self) -> Any:
        """The map the mission wrote last (``map.yaml`` + image), or ``None``."""
        path = self.directory / "map.yaml"
        if not path.is_file():
            return None
        from perception.grid import read_map_server

        try:
            return read_map_server(path)[0]
        except Exception as exc:  # a map being rewritten when the process died
            log.warning("%s: unreadable (%s): the final map is re-rendered", path, exc)
            return None

    def _event(
        self,
        t: float,
        row: dict[str, Any],
        statuses: list[NodeStatus],
        by_name: dict[str, list[int]],
    ) -> TelemetryEvent | None:
        name = str(row.get("event", ""))
        fields = {k: v for k, v in row.items() if k not in ("t", "wall", "event")}
        event = event_from_log(t, name, fields)
        if isinstance(event, StatusChanged):
            uids = by_name.get(event.name, [])
            # a name used twice: the node whose current status the event leaves
            uid = next((u for u in uids if statuses[u].status == event.previous), None)
            if uid is None:
                uid = uids[0] if uids else None
            if uid is None:
                return None
            statuses[uid] = NodeStatus(uid, event.status, event.feedback)
            return StatusChanged(t, uid, event.name, event.status, event.previous, event.feedback)
        if isinstance(event, ConsistencyChecked) and self.keyframes is not None:
            flagged = flagged_scans(flagged_ids(event.record), self.keyframes)
            return ConsistencyChecked(t, event.record, None, flagged, event.fields)
        return event

    def _keyframe(self, t: float, kf: Any) -> KeyframeAdded:
        cloud = None
        if kf.cloud_path is not None:
            try:
                cloud = kf.load_cloud()
            except Exception as exc:  # a truncated PCD of a killed mission
                log.warning("%s: cloud unreadable: %s", kf.cloud_path, exc)
        voxel = float(kf.cloud_voxel_m) if cloud is not None else 0.0  # as stored
        return KeyframeAdded(
            t, kf.id, kf.stamp_s, kf.T_odom_base, kf.T_map_base, kf.scan, cloud, voxel
        )


def write_rrd(
    directory: Path | str,
    out: Path | str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the recording's telemetry as a Rerun file (default ``DIR/mission.rrd``)."""
    from mission.viewer.rerun_observer import RerunLogger

    replay = RecordingReplay(directory)
    path = Path(out) if out is not None else replay.directory / "mission.rrd"
    tmp = path.with_name(path.name + ".tmp")
    logger = RerunLogger(tmp, cloud_voxel_m=replay.config.telemetry.cloud_voxel_m)
    replay.replay(logger, progress)
    tmp.replace(path)
    return path
