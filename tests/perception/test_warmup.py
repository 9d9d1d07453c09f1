"""Warmup: kernels load once, in the background or on demand; errors reach the caller."""

from __future__ import annotations

import threading

import pytest

from perception.warmup import Warmup


def test_background_load_runs_once_and_callers_wait_for_it() -> None:
    release = threading.Event()
    calls: list[str] = []

    def load() -> None:
        release.wait(5.0)
        calls.append(threading.current_thread().name)

    w = Warmup(load)
    w.start()
    w.start()  # no second thread
    assert not w.done
    release.set()
    w()  # waits for the background load
    assert w.done and calls == ["warmup"]
    w()
    assert calls == ["warmup"]


def test_on_demand_load_and_errors_are_reraised() -> None:
    calls = []
    w = Warmup(lambda: calls.append(1))
    w()
    w.start()  # already loaded: nothing
    assert calls == [1]

    def broken() -> None:
        raise RuntimeError("no cache")

    bad = Warmup(broken)
    bad.start()
    with pytest.raises(RuntimeError, match="no cache"):
        bad()
    with pytest.raises(RuntimeError, match="no cache"):
        bad()
