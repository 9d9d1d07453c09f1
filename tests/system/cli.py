"""The command line as the system tests start it: ``python -m mission.cli`` in this
interpreter (the package the tests import, not whatever ``ariadne`` is on the PATH)."""

from __future__ import annotations

import sys


def run_command(world: str, seed: int, *extra: str) -> list[str]:
    """argv of ``ariadne run --world WORLD --seed SEED EXTRA...``."""
    return [
        sys.executable,
        "-m",
        "mission.cli",
        "run",
        "--world",
        world,
        "--seed",
        str(seed),
        *extra,
    ]
