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


def test_a_hold_delays_background_loads_until_released_or_wanted() -> None:
    from perception import warmup

    calls: list[str] = []
    try:
        warmup.hold(30.0)
        w = Warmup(lambda: calls.append("a"))
        w.start()
        w._thread.join(0.2)  # type: ignore[union-attr]
        assert not w.done and calls == []  # held
        warmup.release()
        w()
        assert calls == ["a"]

        warmup.hold(30.0)
        v = Warmup(lambda: calls.append("b"))
        v.start()
        v()  # someone needs the kernels now: the held load begins at once
        assert calls == ["a", "b"]

        warmup.hold(0.1)  # nobody releases: the hold lapses
        u = Warmup(lambda: calls.append("c"))
        u.start()
        u._thread.join(10.0)  # type: ignore[union-attr]
        assert u.done and calls == ["a", "b", "c"]
    finally:
        warmup.release()
