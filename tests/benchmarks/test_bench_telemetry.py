"""Telemetry overhead: a mission's wall time (the issue's measure) and CPU time with the
whole telemetry vs with none.

Issue 17: the telemetry (snapshot per tick, typed events, the recording's events and
trajectories, ``mission.rrd``) adds at most 5 % to a mission's wall time with the viewer off.

Each run is a fresh process that runs the acceptance mission (office, seed 1, 60 s of
exploration, default tree, home by map). ``none`` detaches every observer (no snapshot is
built); ``recording`` is what the recording writes (events.jsonl, TUM files); ``full`` adds
``mission.rrd``, written by a child process (`mission.telemetry_process`: Rerun's import, its
calls and encoding run there, on another core). Measured from just before `run_mission` to its
end: the wall time, the mission process's CPU time (all its threads, the telemetry's sender
included) and, beside it, the CPU time of its children (the rrd writer, waited for at mission
end): the total CPU is what the telemetry costs the machine, the wall time what it costs the
mission.

Asserted: the telemetry's share of the executive thread, measured inside each run
(``MissionResult.telemetry_cpu_s``, the thread's CPU in snapshots, typed events and the
observers' callbacks, the recording's writes and the pipe to the rrd writer included, plus
``telemetry_wait_s``, the wall time of the telemetry's start and end: the writer's spawn,
the final map, the wait for the writer to finish; over ``executive_cpu_s`` plus that wait),
median over the rounds, at most 5 % in ``full``. The mission runs in that one lock-step
thread, so the share is the wall time the telemetry adds to it; a ratio inside one run is
immune to the machine's speed changing between runs (on this VM the runs of one
configuration differ up to 2x within one benchmark, far more than the target). The rrd
writer's CPU (another process, another core) is reported beside it.

Reported, not asserted, the A/B comparison of the configurations: interleaved, ``ROUNDS``
rounds each, the order rotated every round, **the minimum over rounds** of each compared
(``min(full) / min(none) - 1``): other processes only ever add time to a run, so the
least-disturbed run is the best estimate of a configuration's own cost. The median of the
per-round ratios (``full_i / none_i``) is reported beside it, and so is the CPU time of
``import rerun`` alone (after the mission's own imports, in a fresh process; minimum over
rounds): part of the writer's CPU. On a machine whose other core is busy the writer's CPU
competes with the mission for a core, and the wall overhead approaches the total CPU's. In
the normal suite (``--benchmark-disable``) one short round runs, without the assertion.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

ROUNDS = 5
MODES = ("none", "recording", "full")

_SCRIPT = r"""
import json, resource, sys, time
from pathlib import Path
mode, out, explore, limit = sys.argv[1], Path(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
if mode == "none":
    import mission.telemetry as telemetry

    telemetry.Telemetry.subscribe = lambda self, observer: None  # no observer at all
from mission.runner import RunOptions, run_mission

cfg = out.with_suffix(".yaml")
cfg.write_text(
    f"executive:\n  mission_time_limit_s: {limit}\n"
    f"telemetry:\n  record_rrd: {'true' if mode == 'full' else 'false'}\n"
)
def children_cpu():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime

t0, c0, w0 = time.process_time(), children_cpu(), time.perf_counter()
r = run_mission(
    RunOptions(world="office", seed=1, explore_time_s=explore, config_path=cfg, record_dir=out)
)
cpu, wall = time.process_time() - t0, time.perf_counter() - w0
child = children_cpu() - c0
print(json.dumps({"cpu_s": cpu, "child_cpu_s": child, "total_cpu_s": cpu + child,
                  "ticks": r.ticks, "outcome": r.outcome, "wall_s": wall,
                  "telemetry_cpu_s": r.telemetry_cpu_s, "executive_cpu_s": r.executive_cpu_s,
                  "telemetry_wait_s": r.telemetry_wait_s}))
"""


_IMPORT_SCRIPT = r"""
import json, time
import mission.runner, mission.executive, perception.world_model, open3d  # the mission's
t0 = time.process_time()
import rerun
print(json.dumps({"cpu_s": time.process_time() - t0}))
"""


def _import_cpu_s() -> float:
    """CPU time of ``import rerun`` in a fresh process after the mission's imports, s."""
    proc = subprocess.run(
        [sys.executable, "-c", _IMPORT_SCRIPT], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return float(json.loads(proc.stdout.strip().splitlines()[-1])["cpu_s"])


def _run(mode: str, out: Path, explore_s: float, limit_s: float) -> dict[str, float]:
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, mode, str(out), str(explore_s), str(limit_s)],
        capture_output=True,
        text=True,
        timeout=1800,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.timeout(3600)  # 15 missions of ~10-20 s CPU each, in fresh processes
def test_bench_telemetry_overhead(benchmark, tmp_path: Path) -> None:
    full = not benchmark.disabled
    explore_s, limit_s, rounds = (60.0, 1800.0, ROUNDS) if full else (5.0, 8.0, 1)
    runs: dict[str, list[dict[str, float]]] = {m: [] for m in MODES}
    imports: list[float] = []

    def measure() -> None:
        for i in range(rounds):
            for mode in MODES[i % len(MODES) :] + MODES[: i % len(MODES)]:
                runs[mode].append(_run(mode, tmp_path / f"{mode}-{i}", explore_s, limit_s))
            if full:
                imports.append(_import_cpu_s())

    benchmark.pedantic(measure, rounds=1, iterations=1)
    ticks = {m: {int(r["ticks"]) for r in rs} for m, rs in runs.items()}
    # the telemetry never changes the mission: the same ticks in every configuration
    assert ticks["none"] == ticks["recording"] == ticks["full"] and len(ticks["none"]) == 1
    assert (tmp_path / "full-0" / "mission.rrd").is_file()
    assert not (tmp_path / "recording-0" / "mission.rrd").exists()
    report: dict[str, Any] = {"ticks": next(iter(ticks["none"]))}
    for key in ("wall_s", "cpu_s", "total_cpu_s", "child_cpu_s"):
        values = {m: [r[key] for r in rs] for m, rs in runs.items()}
        least = {m: min(v) for m, v in values.items()}
        report[key] = {"runs": values, "min": least}
        if key == "child_cpu_s":
            continue
        report[key]["overhead_min"] = {
            m: least[m] / least["none"] - 1.0 for m in ("recording", "full")
        }
        report[key]["overhead_paired_median"] = {
            m: statistics.median(
                a / b - 1.0 for a, b in zip(values[m], values["none"], strict=True)
            )
            for m in ("recording", "full")
        }
    # the asserted share (module docstring): the start and end count as the wall time they
    # take, spawning the writer and waiting for it are time the mission's thread stands still
    report["thread_share"] = {
        m: [
            (r["telemetry_cpu_s"] + r["telemetry_wait_s"])
            / (r["executive_cpu_s"] + r["telemetry_wait_s"])
            for r in runs[m]
        ]
        for m in ("recording", "full")
    }
    report["telemetry_wait_s"] = {m: [r["telemetry_wait_s"] for r in runs[m]] for m in MODES}
    spread = [r["wall_s"] for r in runs["none"]]
    report["none_wall_spread"] = max(spread) / min(spread) - 1.0
    report["import_rerun_cpu_s_min"] = min(imports) if imports else None
    benchmark.extra_info.update(report)
    for key, what in (
        ("wall_s", "wall s"),
        ("cpu_s", "mission process CPU s"),
        ("total_cpu_s", "total CPU s (with the rrd writer)"),
    ):
        r = report[key]
        print(
            f"{what}: min over {rounds} rounds {_fmt(r['min'])}; overhead vs none: least-disturbed"
            f" {_fmt(r['overhead_min'], pct=True)}, median of round pairs"
            f" {_fmt(r['overhead_paired_median'], pct=True)}; runs {_fmt(r['runs'])}"
        )
    print(
        f"rrd writer CPU s: min {_fmt(report['child_cpu_s']['min'])};"
        f" import rerun {report['import_rerun_cpu_s_min'] or float('nan'):.2f} s; ticks {report['ticks']}"
    )
    share = {m: statistics.median(v) for m, v in report["thread_share"].items()}
    print(
        f"telemetry's share of the executive thread's CPU: median {_fmt(share, pct=True)};"
        f" runs {_fmt(report['thread_share'], pct=True)}; the same configuration (none) spread"
        f" {report['none_wall_spread']:+.1%} in wall time between its runs; start + end wall s"
        f" {_fmt(report['telemetry_wait_s'])}"
    )
    if full:
        # the 5 %: the work the telemetry adds to the mission's (single, lock-step)
        # thread is wall time the mission waits; the rrd writer runs in its own process
        assert share["full"] <= 0.05, f"telemetry takes {share['full']:.1%} of the mission thread"


def _fmt(value: Any, pct: bool = False) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_fmt(v, pct)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v, pct) for v in value) + "]"
    return f"{value:+.1%}" if pct else f"{value:.2f}"
