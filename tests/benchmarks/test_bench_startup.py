"""Start-up: a new ``ariadne run`` process from its start to the end of its first tick.

Issue 19's target is 2 s of wall time on an idle machine. The mission is one tick of
exploration in the office (``explore_only``, a 0.1 s time limit), so the process does
all of a mission's start-up (imports, configuration, tree, simulator, world model, the
first observation, keyframe and tick) and little else. ``startup_s`` comes from the
mission's own JSON result (`mission.executive.process_age_s`); the children's CPU time is
recorded next to it (on a loaded machine the wall time is not the figure)::

    .venv/bin/pytest tests/benchmarks/test_bench_startup.py --benchmark-enable -p no:xdist
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest


def test_bench_start_up_to_first_tick(benchmark, tmp_path: Path) -> None:
    if not Path("/proc/self/stat").exists():
        pytest.skip("start-up time is read from /proc")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("executive:\n  mission_time_limit_s: 0.1\n  explore_time_s: 0.1\n")
    startups: list[float] = []
    cpus: list[float] = []

    def start() -> None:
        rec = tmp_path / f"rec{len(startups)}"
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run(
            [sys.executable, "-m", "mission.cli", "run", "--world", "office", "--seed", "1",
             "--tree", "explore_only", "--config", str(cfg), "--record", str(rec), "--json"],
            capture_output=True, text=True, check=False, timeout=300,
        )  # fmt: skip
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        assert out.returncode in (0, 1), out.stderr[-2000:]  # 1: the time limit ends it
        startups.append(float(json.loads(out.stdout)["startup_s"]))
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)

    benchmark.pedantic(start, rounds=3 if not benchmark.disabled else 1, iterations=1)
    benchmark.extra_info.update(startup_s=min(startups), process_cpu_s=min(cpus))
    assert 0.0 < min(startups) < 120.0
