"""Telemetry overhead: a mission's CPU time with the whole telemetry vs with none.

Issue 17: the telemetry (snapshot per tick, typed events, the recording's events and
trajectories, ``mission.rrd``) adds at most 5 % to a mission with the viewer off.

Each run is a fresh process (so Rerun's import, made by the telemetry, is counted) that runs
the acceptance mission (office, seed 1, 60 s of exploration, default tree, home by map);
its CPU time (all threads: the Rerun worker's and Rerun's own included) from just before
`run_mission` to its end is compared. ``none`` detaches every observer (no snapshot is
built); ``recording`` is what the recording writes (events.jsonl, TUM files); ``full`` adds
``mission.rrd``.

How it is compared, on a shared machine: the configurations are interleaved, ``ROUNDS``
rounds each, the order rotated every round, and **the minimum over rounds** of each
configuration is compared (``min(full) / min(none) - 1``, asserted). Other processes only
ever add CPU time to a run (cache and core sharing, frequency), never take it away, so the
least-disturbed run is the best estimate of a configuration's own cost; medians of a few
runs stay dominated by the load. The median of the per-round ratios (``full_i / none_i``)
is reported beside it, and so is the CPU time of ``import rerun`` alone (after the
mission's own imports, in a fresh process; minimum over rounds): a fixed cost per process,
part of ``full``. The issue words its target in wall time: the median of the per-round wall
ratios is reported too (noisier; the Rerun worker and Rerun's own threads run beside the
mission on the other core, so wall time shows less of them than CPU time). In the normal suite (``--benchmark-disable``) one short round runs,
without the assertion.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROUNDS = 5
MODES = ("none", "recording", "full")

_SCRIPT = r"""
import json, sys, time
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
t0 = time.process_time()
r = run_mission(
    RunOptions(world="office", seed=1, explore_time_s=explore, config_path=cfg, record_dir=out)
)
cpu = time.process_time() - t0
print(json.dumps({"cpu_s": cpu, "ticks": r.ticks, "outcome": r.outcome, "wall_s": r.wall_time_s}))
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
    cpu = {m: [r["cpu_s"] for r in rs] for m, rs in runs.items()}
    ticks = {m: {int(r["ticks"]) for r in rs} for m, rs in runs.items()}
    # the telemetry never changes the mission: the same ticks in every configuration
    assert ticks["none"] == ticks["recording"] == ticks["full"] and len(ticks["none"]) == 1
    assert (tmp_path / "full-0" / "mission.rrd").is_file()
    assert not (tmp_path / "recording-0" / "mission.rrd").exists()
    least = {m: min(v) for m, v in cpu.items()}
    overhead = {m: least[m] / least["none"] - 1.0 for m in ("recording", "full")}
    paired = {
        m: statistics.median(a / b - 1.0 for a, b in zip(cpu[m], cpu["none"], strict=True))
        for m in ("recording", "full")
    }
    rrd = least["full"] / least["recording"] - 1.0  # mission.rrd's own share
    # the issue states the target in wall time: reported beside (noisier on a shared machine;
    # the Rerun worker's and Rerun's own threads run beside the mission's on another core)
    wall = {m: [r["wall_s"] for r in rs] for m, rs in runs.items()}
    wall_paired = {
        m: statistics.median(a / b - 1.0 for a, b in zip(wall[m], wall["none"], strict=True))
        for m in ("recording", "full")
    }
    benchmark.extra_info.update(
        cpu_s_min=least,
        overhead_min=overhead,
        overhead_paired_median=paired,
        rrd_overhead_min=rrd,
        import_rerun_cpu_s_min=min(imports) if imports else None,
        ticks=next(iter(ticks["none"])),
        runs=cpu,
        wall_overhead_paired_median=wall_paired,
        wall_runs=wall,
    )
    print(
        f"telemetry CPU s (min over {rounds} rounds) {least}; overhead vs none: min {overhead},"
        f" median of round pairs {paired}; mission.rrd vs recording {rrd:.1%};"
        f" import rerun {min(imports) if imports else float('nan'):.2f} s; runs {cpu};"
        f" wall overhead, median of round pairs {wall_paired}; wall s {wall}"
    )
    if full:
        assert overhead["full"] <= 0.05, f"telemetry adds {overhead['full']:.1%} CPU ({least})"
