"""An observer in a child process (`mission.telemetry_process`): everything arrives in order,
and a writer that fails, dies or outlives its mission never ends the mission."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from mission.telemetry import BaseObserver, MissionEnd, MissionStart, TelemetryEvent, TickSnapshot
from mission.telemetry_process import ProcessObserver
from tests.mission.test_telemetry import Collect, _run

HERE = f"{__name__}"


class Dump(BaseObserver):
    """In the child: writes what it got to ``out`` (JSON) at the end, or ``closed`` on EOF."""

    def __init__(self, out: str, fail_at_tick: int = -1, exit_at_tick: int = -1) -> None:
        self.out = Path(out)
        self.fail_at_tick, self.exit_at_tick = fail_at_tick, exit_at_tick
        self.got: dict[str, Any] = {"calls": [], "ticks": [], "events": 0, "pid": os.getpid()}

    def on_start(self, start: MissionStart) -> None:
        self.got["calls"].append("start")
        self.got["nodes"] = len(start.tree)

    def on_event(self, event: TelemetryEvent) -> None:
        self.got["events"] += 1

    def on_tick(self, snapshot: TickSnapshot) -> None:
        if snapshot.tick == self.fail_at_tick:
            raise RuntimeError("writer bug")
        if snapshot.tick == self.exit_at_tick:
            os._exit(3)  # a writer that dies (a native crash)
        self.got["ticks"].append(snapshot.tick)

    def on_end(self, end: MissionEnd) -> None:
        self.got["calls"].append("end")
        self.got["end_ticks"] = end.ticks
        self.out.write_text(json.dumps(self.got))

    def close(self) -> None:
        self.got["calls"].append("closed")
        self.out.write_text(json.dumps(self.got))


def test_the_child_gets_every_message_in_order(tmp_path: Path) -> None:
    out = tmp_path / "got.json"
    child, here = ProcessObserver(f"{HERE}:Dump", {"out": str(out)}), Collect()
    _, result = _run(tmp_path, child, here)
    assert result.outcome == "home" and child.failure is None and child.returncode == 0
    got = json.loads(out.read_text())
    assert got["pid"] != os.getpid()
    assert got["calls"] == ["start", "end"] and got["nodes"] == len(here.start.tree)
    assert got["ticks"] == [s.tick for s in here.ticks] == list(range(1, result.ticks + 1))
    assert got["events"] == len(here.events) and got["end_ticks"] == result.ticks


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"fail_at_tick": 5}, "error: RuntimeError: writer bug"),
        ({"exit_at_tick": 5}, "exited with status 3"),
    ],
)
def test_a_failing_or_dying_writer_is_one_warning_and_the_mission_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, kwargs: dict[str, int], reason: str
) -> None:
    out = tmp_path / "got.json"
    child = ProcessObserver(f"{HERE}:Dump", {"out": str(out), **kwargs}, name="the writer")
    with caplog.at_level(logging.WARNING):
        _, result = _run(tmp_path, child, Collect())
    assert result.outcome == "home" and result.ticks > 5
    assert child.failure == reason
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.getMessage() for r in warnings] == [
        f"the writer failed (the mission goes on): {reason}"
    ]
    if "fail_at_tick" in kwargs:  # it finished its file with what it had
        got = json.loads(out.read_text())
        assert got["ticks"] == [1, 2, 3, 4] and got["calls"] == ["start", "closed"]


def test_a_writer_that_cannot_be_made_is_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    child = ProcessObserver("mission.no_such_module:Writer", name="the writer")
    with caplog.at_level(logging.WARNING):
        _, result = _run(tmp_path, child)
    assert result.outcome == "home"
    assert child.failure is not None and "ModuleNotFoundError" in child.failure
    assert len([r for r in caplog.records if r.levelno >= logging.WARNING]) == 1


_KILLED = r"""
import os, sys, time
from tests.mission.test_telemetry import _run, Collect
from mission.telemetry_process import ProcessObserver

class Killed(Collect):
    def on_tick(self, snapshot):
        if snapshot.tick == 10:
            time.sleep(0.3)  # the batches so far reach the child
            os._exit(137)  # like SIGKILL: no MissionEnd, no cleanup

_run(__import__("pathlib").Path(sys.argv[2]), ProcessObserver(
    "tests.mission.test_telemetry_process:Dump", {"out": sys.argv[1]}, batch_s=0.0), Killed())
"""


def test_a_killed_mission_leaves_the_writer_to_finish_its_file(tmp_path: Path) -> None:
    out = tmp_path / "got.json"
    proc = subprocess.run(
        [sys.executable, "-c", _KILLED, str(out), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert proc.returncode == 137, proc.stderr[-2000:]
    deadline = time.monotonic() + 60.0  # the orphaned writer sees EOF and closes its file
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    got = json.loads(out.read_text())
    assert got["calls"] == ["start", "closed"]
    assert got["ticks"] == list(range(1, 11))  # every tick handed over before the kill
