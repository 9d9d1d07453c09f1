"""Load compiled kernels (numba cache) and heavy imports once, optionally in the background.

A leaf that needs compiled kernels loads them before its first tick (a first call inside a
tick can take seconds in a fresh checkout). Loading them in ``setup()`` delays the first
tick of the whole mission, so `Warmup.start` loads them on a daemon thread while the
mission starts, and the first real use waits for that thread (`Warmup.__call__`). The
kernels are the same either way: results do not depend on when they were loaded.

A mission's first tick loads dozens of kernels of its own (sensors, mapping, frontiers): a
background load at the same time holds numba's compiler lock (one at a time, process-wide)
and the GIL against it, and the first tick took 0.7-1.3 s instead of ~0.55 s. So the
executive holds background loads (:func:`hold`) from the behaviours' ``setup()`` until its
first tick is done (:func:`release`); a caller that needs the kernels before (``Warmup()``)
loads them at once, and a hold nobody releases lapses after ``HOLD_TIMEOUT_S``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["HOLD_TIMEOUT_S", "Warmup", "hold", "release"]

#: a :func:`hold` lapses after this long (s, wall clock) even if nobody releases it
HOLD_TIMEOUT_S = 5.0

_gate = threading.Condition()
_held_until: float | None = None  # time.monotonic() when the hold lapses; None: open


def hold(timeout_s: float = HOLD_TIMEOUT_S) -> None:
    """Delay the loads :meth:`Warmup.start` begins (now and until :func:`release`, at most
    ``timeout_s``): a thread started meanwhile waits before loading anything."""
    global _held_until
    with _gate:
        _held_until = time.monotonic() + timeout_s


def release() -> None:
    """End a :func:`hold`: the waiting background loads begin (no-op when none is held)."""
    global _held_until
    with _gate:
        if _held_until is not None:
            _held_until = None
            _gate.notify_all()


def _wait_for_gate(wanted: Callable[[], bool]) -> None:
    """Return once no hold is in force (released or lapsed) or ``wanted()`` is true."""
    with _gate:
        while _held_until is not None and not wanted():
            left = _held_until - time.monotonic()
            if left <= 0:
                break
            _gate.wait(left)


class Warmup:
    """Run ``load`` exactly once: on a background thread (:meth:`start`) or on demand.

    Calling the instance returns once ``load`` has run (joining the background thread, or
    running it here if nobody started it); an exception raised by ``load`` is re-raised to
    every caller.
    """

    def __init__(self, load: Callable[[], None]) -> None:
        self._load = load
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._done = False
        self._error: BaseException | None = None
        self._wanted = False  # a caller waits for the load: a hold no longer applies

    @property
    def done(self) -> bool:
        return self._done

    def _run(self, background: bool = False) -> None:
        try:
            if background:
                _wait_for_gate(lambda: self._wanted)
            self._load()
        except BaseException as exc:  # re-raised to whoever waits for it
            self._error = exc
        finally:
            self._done = True

    def start(self) -> None:
        """Begin loading on a daemon thread (no-op if loading began or finished).

        Open3D is imported here first, on the calling thread: its ``__init__`` iterates
        over ``sys.modules``, and a module imported meanwhile by the loading thread makes
        that raise ``RuntimeError: dictionary changed size during iteration`` (seen once in
        the suite: a mission's first depth frame imported Open3D while the kernels loaded).
        """
        import open3d  # noqa: F401

        with self._lock:
            if self._done or self._thread is not None:
                return
            self._thread = threading.Thread(
                target=self._run, args=(True,), name="warmup", daemon=True
            )
            self._thread.start()

    def __call__(self) -> None:
        """Return once loaded (wait for the background load, or load now)."""
        if not self._done:
            with self._lock:
                thread = self._thread
                if thread is None and not self._done:
                    self._run()
            if thread is not None:
                with _gate:  # a held load begins now: someone needs it
                    self._wanted = True
                    _gate.notify_all()
                thread.join()
        if self._error is not None:
            raise self._error
