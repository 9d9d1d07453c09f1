"""Recording: lines reach the disk within the flush period; readers survive a killed writer."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.recording import FLUSH_PERIOD_S, Recorder, pose_from, read_events, read_state
from perception.errors import InputError
from perception.geometry import Pose2
from perception.trajectory_io import read_tum


def test_lines_are_visible_before_close(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r")
    rec.event(1.5, "status", {"node": "Explore", "status": "RUNNING"})
    rec.trajectory(1.5, Pose2(1.0, 2.0, 0.5), Pose2(1.1, 2.0, 0.5), Pose2(1.0, 2.1, 0.4))
    time.sleep(FLUSH_PERIOD_S + 0.05)
    rec.trajectory(1.6, Pose2(1.1, 2.0, -3.0), None, None)  # the period passed: to the OS
    # another process (or a crash) sees the data without close()
    (ev,) = list(read_events(tmp_path / "r"))
    assert ev["event"] == "status" and ev["t"] == 1.5 and ev["node"] == "Explore"
    odo = read_tum(tmp_path / "r" / "odometry.tum")
    assert len(odo.stamps_s) == 2
    assert odo.poses[1][2] == pytest.approx(-3.0, abs=1e-6)
    assert len(read_tum(tmp_path / "r" / "slam.tum").stamps_s) == 1
    rec.trajectory(1.7, Pose2(1.2, 2.0, -3.0), None, None)
    rec.flush()  # at once
    assert len(read_tum(tmp_path / "r" / "odometry.tum").stamps_s) == 3
    rec.close()
    rec.event(2.0, "ignored", {})  # after close: no-op, no exception


_KILLED = r"""
import os, sys, time
from mission.recording import Recorder
from perception.geometry import Pose2
rec = Recorder(sys.argv[1])
t0 = time.monotonic()
i = 0
while time.monotonic() - t0 < 1.5:  # a mission writing 20 ticks a second
    rec.event(i * 0.05, "tick", {"i": i})
    rec.trajectory(i * 0.05, Pose2(i, 0.0, 0.0), Pose2(i, 0.0, 0.0), None)
    i += 1
    time.sleep(0.05)
os.write(1, f"{i}".encode())
os._exit(137)  # killed: no close, no flush
"""


def test_a_killed_process_loses_at_most_the_flush_period(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED, str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 137, proc.stderr[-2000:]
    written = int(proc.stdout)
    events = list(read_events(tmp_path / "r"))
    kept = len(events)
    assert [e["i"] for e in events] == list(range(kept))  # nothing in between is lost
    poses = len(read_tum(tmp_path / "r" / "odometry.tum").stamps_s)
    assert kept - 1 <= poses <= kept  # a flush may fall between a tick's event and its pose
    # lost: at most the lines of the last FLUSH_PERIOD_S (20 a second; a loaded machine
    # writes fewer, never more)
    assert 0 <= written - poses <= math.ceil(FLUSH_PERIOD_S / 0.05) + 1


def test_truncated_event_line_is_skipped(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    rec.event(0.0, "mission_started", {})
    rec.close()
    with (tmp_path / "events.jsonl").open("a") as fh:
        fh.write('{"t": 3.0, "event": "stat')  # the process died mid-line
    assert [e["event"] for e in read_events(tmp_path)] == ["mission_started"]


def test_state_is_replaced_atomically_and_numpy_safe(tmp_path: Path) -> None:
    import numpy as np

    rec = Recorder(tmp_path)
    rec.write_state({"tick": np.int64(3), "pose": np.array([1.0, 2.0]), "bad": math.inf})
    rec.write_state({"tick": 4})
    assert read_state(tmp_path) == {"tick": 4}
    assert not list(tmp_path.glob("*.tmp"))
    (tmp_path / "state.json").write_text("{")
    with pytest.raises(InputError, match="corrupt"):
        read_state(tmp_path)
    with pytest.raises(InputError, match="cannot read"):
        read_state(tmp_path / "nowhere")


def test_pose_helpers() -> None:
    assert pose_from([1, 2, 3]) == Pose2(1.0, 2.0, 3.0)
    assert pose_from(None) is None and pose_from([math.nan, 0, 0]) is None
    assert json.dumps(pose_from([0, 0, 0]).as_array().tolist())
