"""A mission recording, written while the mission runs (DESIGN.md "Recording").

Layout (TEAM.md): ``config.yaml``, ``tree.yaml`` (includes expanded), ``events.jsonl``,
``odometry.tum`` / ``slam.tum`` / ``ground_truth.tum``, ``keyframes/`` (written by the
world model: ``<id:06d>.pcd`` + ``index.jsonl``), ``graph.g2o``, ``map.pgm`` + ``map.yaml``
(rewritten periodically by `WorldModel.flush`), ``state.json`` (rewritten atomically:
mission context, simulator physical state — what `ariadne resume` needs).

The streams (events, trajectories) are buffered and reach the OS at least every
`FLUSH_PERIOD_S` of wall time (checked at each line; `Recorder.flush` and `close` at once), so
a process that dies leaves a readable directory that lacks at most the last
`FLUSH_PERIOD_S` of lines; a truncated last line is skipped by the readers. (A write call per
line — three TUM lines a tick — cost more than the line itself.)
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mission.telemetry import BaseObserver, TelemetryEvent, TickSnapshot
from perception.geometry import Pose2
from perception.trajectory_io import append_tum_line

log = logging.getLogger(__name__)

STATE_NAME = "state.json"
#: buffered lines reach the OS at least this often, wall s (what a killed process may lose)
FLUSH_PERIOD_S = 0.5
EVENTS_NAME = "events.jsonl"


def _jsonable(value: Any) -> Any:
    from mission.commands.common import to_jsonable

    return to_jsonable(value)


class Recorder:
    """Appends the mission's trajectories and events to ``directory``.

    :param directory: created if missing; existing files are appended to (resume).
    """

    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, IO[str]] = {}
        for name in (EVENTS_NAME, "odometry.tum", "slam.tum", "ground_truth.tum"):
            self._files[name] = (self.directory / name).open("a", buffering=1 << 16)
        self._next_flush = time.monotonic() + FLUSH_PERIOD_S
        self.events_written = 0
        self.closed = False

    # --- one-off files ----------------------------------------------------------------
    def write_text(self, name: str, text: str) -> Path:
        path = self.directory / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        return path

    def write_state(self, state: dict[str, Any]) -> Path:
        """Atomically replace ``state.json``."""
        # compact: the C encoder (indent would switch to the slow pure-Python one)
        return self.write_text(STATE_NAME, json.dumps(_jsonable(state), separators=(",", ":")))

    # --- streams ----------------------------------------------------------------------
    def event(self, t: float, event: str, fields: dict[str, Any] | None = None) -> None:
        """One event-log line: ``{"t": mission time, "wall": unix time, "event": ..., ...}``."""
        if self.closed:
            return
        row = {"t": round(float(t), 4), "wall": round(time.time(), 3), "event": event}
        row.update(_jsonable(fields or {}))
        self._files[EVENTS_NAME].write(json.dumps(row, allow_nan=False, default=str) + "\n")
        self.events_written += 1
        self._flush_due()

    def trajectory(
        self, stamp_s: float, odom: Pose2, slam: Pose2 | None, ground_truth: Pose2 | None
    ) -> None:
        """One line per estimate; ``None`` estimates are skipped."""
        if self.closed:
            return
        append_tum_line(self._files["odometry.tum"], stamp_s, odom)
        if slam is not None:
            append_tum_line(self._files["slam.tum"], stamp_s, slam)
        if ground_truth is not None:
            append_tum_line(self._files["ground_truth.tum"], stamp_s, ground_truth)
        self._flush_due()

    def _flush_due(self) -> None:
        """Hand the buffered lines to the OS when `FLUSH_PERIOD_S` has passed (no fsync:
        what reached the OS survives the process)."""
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + FLUSH_PERIOD_S
            for f in self._files.values():
                f.flush()

    def flush(self) -> None:
        """Every buffered line to the OS and the disk (fsync)."""
        for f in self._files.values():
            if not f.closed:
                f.flush()
                try:
                    os.fsync(f.fileno())
                except OSError:  # pragma: no cover - e.g. pipes
                    pass

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        for f in self._files.values():
            f.close()
        self.closed = True


class RecordingObserver(BaseObserver):
    """The recording's share of the telemetry stream: every event with a log form becomes an
    ``events.jsonl`` line, every snapshot one line per estimate in the TUM trajectories.

    Critical: a recording that cannot be written aborts the mission (robot stopped) rather
    than running on without a record.
    """

    critical = True

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder

    def on_event(self, event: TelemetryEvent) -> None:
        record = event.log_record()
        if record is not None:
            self.recorder.event(event.t, record[0], record[1])

    def on_tick(self, s: TickSnapshot) -> None:
        self.recorder.trajectory(s.stamp_s, s.odometry, s.slam, s.ground_truth)


# --- reading ----------------------------------------------------------------------------


def read_events(directory: Path | str) -> Iterator[dict[str, Any]]:
    """Events of a recording; a truncated or corrupt line (killed process) is skipped."""
    path = Path(directory) / EVENTS_NAME
    if not path.is_file():
        return
    with path.open() as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError:
                log.warning("%s: skipped a truncated event line", path)


def read_state(directory: Path | str) -> dict[str, Any]:
    """``state.json`` of a recording. :raises InputError: missing or unreadable."""
    from perception.errors import InputError

    path = Path(directory) / STATE_NAME
    try:
        state: dict[str, Any] = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the mission state: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: corrupt mission state: {exc.msg}") from None
    return state


def pose_dict(pose: Pose2 | None) -> list[float] | None:
    return None if pose is None else [pose.x, pose.y, pose.theta]


def pose_from(value: Any) -> Pose2 | None:
    if value is None:
        return None
    x, y, th = (float(v) for v in value)
    if not all(math.isfinite(v) for v in (x, y, th)):
        return None
    return Pose2(x, y, th)
