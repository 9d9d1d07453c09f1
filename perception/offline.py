"""Long offline runs over recorded data (``ariadne map build``, ``ariadne replay``): stop
requests, periodic flushes and the reason a run ended early (issue 22).

Partial results are results: a run that fails half-way (an error escaping SLAM or the
reader, a truncated file) or that is stopped (Ctrl-C, SIGTERM) still writes everything it
computed for the frames it read, and says how far it got (``completed: false``, ``reason``,
frames processed). While it runs the files are rewritten every ``flush_period_s`` of wall
time, so even a run killed outright (SIGKILL, power) leaves the last flush.

No typer/rich here: the commands install `stop_on_signals` and the library functions poll
the callable it yields once per frame.
"""

from __future__ import annotations

import contextlib
import signal
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from perception.errors import InputError

T = TypeVar("T")

#: polled once per frame: a non-empty reason stops the run there (partial results written)
StopCallback = Callable[[], str | None]


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopCallback]:
    """Ctrl-C (SIGINT) and SIGTERM ask a long offline run to stop at the next frame; a
    second signal interrupts at once (KeyboardInterrupt, which the runs also turn into
    partial results).

    Yields the callable the run polls: ``"interrupted (SIGINT)"`` once a signal came, else
    ``None``. The previous handlers are restored on exit. Outside the main thread (where
    Python cannot install handlers) it yields a callable that never stops.
    """
    requested: list[str] = []

    def handler(signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if requested:
            raise KeyboardInterrupt(name)
        requested.append(f"interrupted ({name})")

    try:
        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        yield lambda: None
        return
    try:
        yield lambda: requested[0] if requested else None
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def failure_reason(exc: BaseException, where: str) -> str:
    """One line for the JSON's ``reason``: ``"<where>: <Type>: <first line of message>"``;
    a KeyboardInterrupt reads ``"interrupted (...)"``."""
    if isinstance(exc, KeyboardInterrupt):
        return f"interrupted ({exc or 'KeyboardInterrupt'})"
    text = str(exc).strip()
    first = " ".join(text.split("\n\n")[0].split()) if text else ""
    return f"{where}: {type(exc).__name__}" + (f": {first}" if first else "")


def traceback_lines(exc: BaseException) -> list[str]:
    """The exception's traceback as lines (for ``events.jsonl``: an error escaping the
    pipeline is a bug, and the partial result must not hide where it came from)."""
    return "".join(traceback.format_exception(exc)).rstrip().splitlines()


class PeriodicFlush:
    """Calls ``write()`` when ``period_s`` of wall time passed since the last call
    (``period_s <= 0``: never)."""

    def __init__(self, write: Callable[[], object], period_s: float) -> None:
        self._write = write
        self.period_s = float(period_s)
        self._next = time.perf_counter() + self.period_s
        self.flushes = 0

    def __call__(self) -> None:
        if self.period_s <= 0 or time.perf_counter() < self._next:
            return
        self._write()
        self.flushes += 1
        self._next = time.perf_counter() + self.period_s


@dataclass
class RunEnd:
    """How `feed` ended: ``reason`` is empty when every item was fed; ``error`` is the
    exception that ended it (None when stopped on request or completed)."""

    reason: str = ""
    error: BaseException | None = None

    @property
    def completed(self) -> bool:
        return not self.reason

    @property
    def input_error(self) -> bool:
        """Bad input (a truncated file...): the commands exit 2, else 1."""
        return isinstance(self.error, InputError)


def feed(
    items: Iterable[T],
    step: Callable[[T], object],
    where: Callable[[], str],
    stop: StopCallback | None = None,
    flush: Callable[[], object] | None = None,
    progress: Callable[[int], object] | None = None,
) -> RunEnd:
    """``step(item)`` for every item until the items run out, ``stop()`` gives a reason or
    something raises (KeyboardInterrupt included): the loop of a long offline run whose
    partial results are results. ``flush()`` after every item (e.g. a `PeriodicFlush`);
    ``progress(items done)`` after every item; ``where()`` names the current item for an
    error's reason (file and line, message...).
    """
    end = RunEnd()
    try:
        for done, item in enumerate(items, start=1):
            step(item)
            if flush is not None:
                flush()
            if progress is not None:
                progress(done)
            why = stop() if stop is not None else None
            if why:
                end.reason = why
                break
    except (Exception, KeyboardInterrupt) as exc:
        end.reason, end.error = failure_reason(exc, where()), exc
    return end
