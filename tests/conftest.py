"""Shared fixtures: the location of the shared robot data, seeded generators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``../shared/data``; tests needing it skip with a reason when it is absent."""
    if not DATA_DIR.is_dir():
        pytest.skip(f"shared robot data not found at {DATA_DIR}")
    return DATA_DIR


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def default_sigint():
    """SIGINT with Python's default handler (KeyboardInterrupt) for the test, restored
    after. A process started in the background by a non-interactive shell (``make test &``,
    some CI runners) inherits SIGINT *ignored*, and Python then leaves it ignored: a test of
    Ctrl-C handling would see its signal vanish."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)
