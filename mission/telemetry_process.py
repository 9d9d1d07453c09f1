"""A telemetry observer run in a child process: the mission's thread only hands data over.

`ProcessObserver` starts ``python -m mission.telemetry_process`` when the mission starts and
feeds it the telemetry stream through a pipe; the child makes the observer (``factory``, a
``"module:attribute"`` name, called with ``kwargs``) and calls it in order. What the
mission's thread pays: appending each message to a list, and every ``batch_s`` of wall time
one ``queue.put`` of that list. A sender thread pickles each batch once (the objects a batch
shares, such as the tree's unchanged `NodeStatus` entries, are pickled once) and writes it
to the pipe (the write releases the GIL). The child has its own interpreter and GIL: its
imports (Rerun, pyarrow: ~0.5 s of CPU) and its work run on another core, never between
two ticks.

Robustness (what a mission relies on):

- the child is never critical: a child that fails to start, raises, or dies is reported in
  one warning line (with the reason the child gave, or its exit status) and the mission
  goes on; what the child already wrote stays;
- mission end (`on_end`) waits for the child to handle everything and exit, at most
  ``join_timeout_s``; a child still running then is killed (warning). The child exits with
  ``os._exit`` once the observer's ``on_end`` (or ``close``) returned: an observer must
  have finished its output there, nothing is flushed at interpreter exit;
- the child runs in a session of its own, so a Ctrl-C on the terminal reaches only the
  mission, which ends in order and sends `MissionEnd` (the child then finishes its file);
  a mission process that dies closes the pipe, and the child finishes its file on EOF;
- when the child falls ``max_batches`` batches behind, snapshots are dropped (counted,
  warned at the end), events never are (as `mission.telemetry.ThreadedObserver`).

Frames on the pipe: an 8-byte little-endian length, then a pickle (protocol 5) of a list of
``(method, argument)`` pairs; the first frame's single pair is ``("init", (factory,
kwargs))``. The child prints one status line on its stdout at the end: ``ok`` or
``error: <reason>``.
"""

from __future__ import annotations

import copyreg
import dataclasses
import importlib
import io
import logging
import operator
import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import IO, Any, NoReturn

from mission.telemetry import BaseObserver, MissionEnd, MissionStart, TelemetryEvent, TickSnapshot

log = logging.getLogger(__name__)

_HEADER = struct.Struct("<Q")


class ProcessObserver(BaseObserver):
    """Runs ``factory(**kwargs)`` (an `Observer`) in a child process fed by a pipe.

    :param factory: ``"module:attribute"`` of a callable returning the observer (in the
        child); ``kwargs`` must pickle.
    :param prepare: called in the mission's thread on each message before it is queued
        (returns what the child gets, ``None``: nothing): drops what the child does not
        need (e.g. the configuration of `MissionStart`, a keyframe's scan).
    :param batch_s: messages are handed to the sender at most this often, wall s (a live
        viewer's latency).
    :param max_batches: batches waiting for the child before snapshots are dropped.
    :param join_timeout_s: how long mission end waits for the child, wall s.
    :param name: what the warnings call it.
    """

    critical = False

    def __init__(
        self,
        factory: str,
        kwargs: dict[str, Any] | None = None,
        *,
        prepare: Callable[[str, Any], Any] | None = None,
        batch_s: float = 0.1,
        max_batches: int = 600,
        join_timeout_s: float = 60.0,
        name: str | None = None,
    ) -> None:
        self.factory = factory
        self.kwargs = dict(kwargs or {})
        self.prepare = prepare
        self.batch_s = float(batch_s)
        self.join_timeout_s = float(join_timeout_s)
        self.name = name or factory
        self.dropped = 0
        #: why the child failed (``None``: it did not, or has not yet)
        self.failure: str | None = None
        #: the child's exit status once it ended
        self.returncode: int | None = None
        self._pending: list[tuple[str, Any]] = []
        self._last_put = 0.0
        self._queue: queue.Queue[list[tuple[str, Any]] | None] = queue.Queue(maxsize=max_batches)
        self._proc: subprocess.Popen[bytes] | None = None
        self._sender: threading.Thread | None = None
        self._broken = False

    def __repr__(self) -> str:
        return f"ProcessObserver({self.name})"

    # --- the mission's side -------------------------------------------------------------
    def on_start(self, start: MissionStart) -> None:
        try:
            self._proc = subprocess.Popen(
                # the name in argv: which mission's writer it is, for ps
                [sys.executable, "-m", "mission.telemetry_process", self.name],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                start_new_session=True,  # a terminal's Ctrl-C is the mission's to handle
            )
        except OSError as exc:
            self._fail(f"cannot start: {exc}")
            return
        self._sender = threading.Thread(target=self._send, name="telemetry-sender", daemon=True)
        self._sender.start()
        self._pending.append(("init", (self.factory, self.kwargs)))
        self._add("on_start", start)
        self._hand_over()

    def on_event(self, event: TelemetryEvent) -> None:
        self._add("on_event", event)

    def on_tick(self, snapshot: TickSnapshot) -> None:
        self._add("on_tick", snapshot)
        if time.monotonic() - self._last_put >= self.batch_s:
            self._hand_over()

    def on_end(self, end: MissionEnd) -> None:
        if self._proc is None:
            return
        self._add("on_end", end)
        self._hand_over()
        self._queue.put(None)
        deadline = time.monotonic() + self.join_timeout_s
        if self._sender is not None:
            self._sender.join(timeout=self.join_timeout_s)
        try:
            self.returncode = self._proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self.returncode = self._proc.wait()
            self._fail(f"did not finish within {self.join_timeout_s:.0f} s; killed")
        status = self._status_line()
        if self.failure is None and (self.returncode != 0 or status != "ok"):
            self._fail(status or f"exited with status {self.returncode}")
        if self.dropped:
            log.warning("%s fell behind: %d snapshots dropped", self.name, self.dropped)

    def _add(self, method: str, item: Any) -> None:
        if self._broken:
            return
        if self.prepare is not None:
            item = self.prepare(method, item)
            if item is None:
                return
        self._pending.append((method, item))

    def _hand_over(self) -> None:
        self._last_put = time.monotonic()
        if not self._pending or self._broken:
            self._pending = []
            return
        batch, self._pending = self._pending, []
        try:
            self._queue.put_nowait(batch)
        except queue.Full:  # the child is behind: keep the events, drop the snapshots
            events = [m for m in batch if m[0] != "on_tick"]
            self.dropped += len(batch) - len(events)
            if events:
                self._queue.put(events)

    # --- the sender thread --------------------------------------------------------------
    def _send(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdin is not None
        pipe = proc.stdin
        while True:
            batch = self._queue.get()
            if batch is None:
                break
            if self._broken:
                continue
            try:
                data = _dumps(batch)
                pipe.write(_HEADER.pack(len(data)))
                pipe.write(data)
                pipe.flush()
            except (OSError, ValueError):  # the child died: its status says why
                self._broken = True
            except Exception as exc:  # e.g. something that does not pickle
                self._broken = True
                self._fail(f"cannot send the telemetry: {type(exc).__name__}: {exc}")
        try:
            pipe.close()
        except OSError:
            pass

    def _status_line(self) -> str:
        out = self._proc.stdout if self._proc is not None else None
        if out is None:
            return ""
        try:
            lines = out.read().decode(errors="replace").strip().splitlines()
        except OSError:
            return ""
        finally:
            out.close()
        return lines[-1] if lines else ""

    def _fail(self, reason: str) -> None:
        if self.failure is None:
            self.failure = reason
            log.warning("%s failed (the mission goes on): %s", self.name, reason)
        self._broken = True


# --- pickling ----------------------------------------------------------------------------


def _rebuild(cls: type, values: tuple[Any, ...]) -> Any:
    """A frozen slotted dataclass from its field values, as they were (no ``__post_init__``:
    a `Pose2`'s angle is not normalised again)."""
    obj: Any = object.__new__(cls)
    for f, value in zip(dataclasses.fields(cls), values, strict=True):
        object.__setattr__(obj, f.name, value)
    return obj


def _field_reducer(cls: type) -> Callable[[Any], tuple[Any, ...]]:
    # C: one call for all the fields
    values = operator.attrgetter(*(f.name for f in dataclasses.fields(cls)))
    return lambda obj: (_rebuild, (cls, values(obj)))


_DISPATCH: dict[type, Any] | None = None


def _dumps(batch: list[tuple[str, Any]]) -> bytes:
    """A batch as a pickle. Per tick, a snapshot with a dozen poses and node statuses: the
    default reduction of a frozen slotted dataclass (``__reduce_ex__``, a Python-level
    ``__getstate__``) costs a few microseconds an object; these take one C call each."""
    global _DISPATCH
    if _DISPATCH is None:
        from mission.telemetry import NodeStatus, TickSnapshot
        from perception.geometry import Pose2

        _DISPATCH = dict(copyreg.dispatch_table)
        _DISPATCH.update({c: _field_reducer(c) for c in (TickSnapshot, NodeStatus, Pose2)})
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=5)
    pickler.dispatch_table = _DISPATCH
    pickler.dump(batch)
    return buf.getvalue()


# --- the child's side -----------------------------------------------------------------


def _frames(stream: IO[bytes]) -> Iterator[list[tuple[str, Any]]]:
    """The batches on ``stream`` until EOF (a truncated last frame: the parent died)."""
    while True:
        head = stream.read(_HEADER.size)
        if len(head) < _HEADER.size:
            return
        (n,) = _HEADER.unpack(head)
        data = stream.read(n)
        if len(data) < n:
            return
        batch: list[tuple[str, Any]] = pickle.loads(data)
        yield batch


def _make(factory: str, kwargs: dict[str, Any]) -> Any:
    module, _, attr = factory.partition(":")
    return getattr(importlib.import_module(module), attr)(**kwargs)


def child_main(stdin: IO[bytes], status: IO[str]) -> int:
    """Read frames from ``stdin``, call the observer; one status line to ``status``."""
    observer: Any = None
    ended = False
    try:
        for batch in _frames(stdin):
            for method, item in batch:
                if method == "init":
                    observer = _make(*item)
                else:
                    getattr(observer, method)(item)
                    ended = ended or method == "on_end"
        if observer is not None and not ended:  # the mission died: finish what there is
            close = getattr(observer, "close", None)
            if callable(close):
                close()
    except Exception as exc:
        status.write(f"error: {type(exc).__name__}: {exc}\n")
        status.flush()
        close = getattr(observer, "close", None)
        if callable(close):
            try:
                close()  # what was written stays readable
            except Exception:
                pass
        return 1
    status.write("ok\n")
    status.flush()
    return 0


def main() -> NoReturn:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the mission ends us, by EOF
    # the status line gets the pipe; whatever else writes to stdout (Python or native code)
    # goes to stderr, so it can neither fill the pipe nor be taken for the status
    status = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    rc = child_main(sys.stdin.buffer, status)
    # The observer has finished its output (on_end or close) and the status line is out:
    # skip the interpreter's teardown. With Rerun and pyarrow loaded it takes ~0.3 s of wall
    # time, which the mission would wait for at its end (on_end joins this process).
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    main()
