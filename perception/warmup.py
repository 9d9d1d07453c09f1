"""Load compiled kernels (numba cache) and heavy imports once, optionally in the background.

A leaf that needs compiled kernels loads them before its first tick (a first call inside a
tick can take seconds in a fresh checkout). Loading them in ``setup()`` delays the first
tick of the whole mission, so `Warmup.start` loads them on a daemon thread while the
mission starts, and the first real use waits for that thread (`Warmup.__call__`). The
kernels are the same either way: results do not depend on when they were loaded.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["Warmup"]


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

    @property
    def done(self) -> bool:
        return self._done

    def _run(self) -> None:
        try:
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
            self._thread = threading.Thread(target=self._run, name="warmup", daemon=True)
            self._thread.start()

    def __call__(self) -> None:
        """Return once loaded (wait for the background load, or load now)."""
        if not self._done:
            with self._lock:
                thread = self._thread
                if thread is None and not self._done:
                    self._run()
            if thread is not None:
                thread.join()
        if self._error is not None:
            raise self._error
