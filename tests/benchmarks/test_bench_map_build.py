"""Offline SLAM speed on the shared logs (issue 16): ``map build`` of ACES and FR079 in one
process, CPU time (the machine is shared), and the time per scan over the log.

Targets (issue 16): ACES <= 20 s, FR079 <= 20 s; the time per scan in the last 10 % of a log
within 1.5x of the first 10 % (per-scan cost bounded whatever the map size). The benchmark
reports, in ``extra_info``: total CPU s, the feed (SLAM per scan) and the finish (final batch,
global loop closures, transient filter, registration of the scans between keyframes, files)
apart, CPU ms per scan in each tenth of the log against the graph's size at the end of that
tenth (keyframes; the per-scan cost should not follow it) and the last/first ratio. It asserts
only that the build is right (a speed target is a figure, not a test).

    .venv/bin/python -m pytest tests/benchmarks/test_bench_map_build.py --benchmark-enable \\
        --benchmark-only -p no:xdist -s

In the normal suite (``--benchmark-disable``) each log's first 1,200 lines are built instead
(a few seconds), so the benchmark's code path stays tested.

Start-up is not per-scan cost: before the timed build, the log's first 1,200 lines are built
once, untimed, so the compiled kernels (numba's cache: ICP, the correlative search, the
occupancy tracing) are loaded. Timed cold, their loading fell inside the first tenth and
made it look more expensive than the scans are (ACES: the ICP kernels loaded at scan 130,
40 ms, the correlative search's at scan 272, 12 ms, against ~450 ms for the tenth's 737
scans; FR079: 45 ms at scan 19 and 13 ms at scan 161, against ~550 ms), and with the other
first uses (imports, allocations) more: main's SLAM at 8581cee, one back-to-back run, ACES's
first tenth 0.71 ms per scan cold against 0.42 warm (last/first 1.41 against 3.33), FR079's
1.21 against 0.82 (1.81 against 2.45).

Machine noise (issue 16: one configuration's first tenth measured 0.39-0.84 ms a scan in
different runs on the shared 2-core machine): the log is built ``ARIADNE_BENCH_ROUNDS`` times
(default 3) in the one process, and each tenth's figure is the **minimum** of its rounds'
process CPU (load from other processes inflates a tenth, never deflates it; the median is
reported too). The claim does not rest on timing alone: every tenth also reports the SLAM's
**work counts** (`perception.slam.SlamStats`: ICP runs, correlative searches, iSAM2 updates and
the variables they relinearized and re-eliminated, whole-estimate reads, loop closures
tried and accepted, localization attempts in held places, keyframes), which are the same in
every round (asserted: the build is deterministic), and what one registration costs by
tenth (``per_run_by_tenth``: ICP iterations per run, points of the local maps a loop-closure
verification registers, of the held place a localization registers against): whether a
late ICP run costs more than an early one, or there are only more of them.
"""

from __future__ import annotations

import bz2
import itertools
import json
import os
import statistics
import time
from dataclasses import asdict
from pathlib import Path

import pytest

LOGS = ("aces.clf.bz2", "fr079.clf.bz2")
SUITE_LINES = 1200  # the suite's run: the head of the log
#: `SlamStats` counters reported per tenth (work, deterministic)
WORK = (
    "keyframes",
    "icp_runs",
    "correlative_searches",
    "loop_closures_tried",
    "loop_closures_accepted",
    "loop_closures_prechecked",
    "revisit_tries",
    "isam2_updates",
    "isam2_relinearized",
    "isam2_reeliminated",
    "estimate_reads_full",
    "updates_deferred",
    "icp_iterations",
    "loop_source_points",
    "loop_target_points",
    "held_target_points",
)


@pytest.mark.timeout(3600)  # full logs on a loaded machine: minutes of wall time
@pytest.mark.parametrize("name", LOGS)
def test_bench_map_build(
    benchmark, data_dir: Path, tmp_path: Path, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from perception import offline_slam
    from perception.offline_slam import build_map_from_log

    log = data_dir / "carmen" / name
    full = not benchmark.disabled
    lines = bz2.decompress(log.read_bytes()).decode("ascii", "replace").splitlines()
    head = tmp_path / name.replace(".bz2", "")
    head.write_text("\n".join(lines[:SUITE_LINES]) + "\n")
    if full:
        # start-up (the compiled kernels' loading) out of the first tenth (module docstring)
        build_map_from_log(head, tmp_path / "warmup")
    else:
        log = head
    rounds = int(os.environ.get("ARIADNE_BENCH_ROUNDS", "3")) if full else 1
    # the pipeline of the build, to read its SLAM's work counters at each tenth
    runs: list[offline_slam.OfflineSlam] = []
    real_init = offline_slam.OfflineSlam.__init__

    def init(self: offline_slam.OfflineSlam, *args: object, **kwargs: object) -> None:
        real_init(self, *args, **kwargs)  # type: ignore[arg-type]
        runs.append(self)

    monkeypatch.setattr(offline_slam.OfflineSlam, "__init__", init)
    # per round: (scans done, CPU s, work counters) at each tenth of the log
    marks: list[tuple[int, float, dict[str, int]]] = []
    stamps: dict[str, float] = {}

    def counters() -> dict[str, int]:
        st = asdict(runs[-1].world.slam.stats)
        return {k: int(st[k]) for k in WORK}

    def progress(done: int, total: int) -> None:
        if done == 1:
            stamps["feed0"] = time.process_time()
            marks.append((1, stamps["feed0"], counters()))
        if done * 10 // total > marks[-1][0] * 10 // total or done == total:
            marks.append((done, time.process_time(), counters()))
        if done == total:
            stamps["feed1"] = time.process_time()

    results: list[offline_slam.MapBuildResult] = []
    rounds_tenths: list[list[float]] = []
    rounds_work: list[list[dict[str, int]]] = []
    totals: list[tuple[float, float]] = []  # (total CPU s, feed CPU s) per round

    def run() -> None:
        marks.clear()
        t0 = time.process_time()
        out = tmp_path / f"out{len(results)}"
        results.append(build_map_from_log(log, out, progress=progress))
        total = time.process_time() - t0
        totals.append((total, stamps["feed1"] - stamps["feed0"]))
        ms, work = [], []
        for (n0, c0, w0), (n1, c1, w1) in itertools.pairwise(marks):
            ms.append(1e3 * (c1 - c0) / max(n1 - n0, 1))
            work.append({k: w1[k] - w0[k] for k in WORK})
        rounds_tenths.append(ms)
        rounds_work.append(work)

    benchmark.pedantic(run, rounds=rounds, iterations=1)
    res = results[-1]
    assert res.completed and res.keyframes > 20
    if full:
        assert res.keyframes > 500 and res.loop_closures_accepted > 50
    # the same work in every round: the figures below are of one build
    assert all(w == rounds_work[0] for w in rounds_work), "the build is not deterministic"
    per_tenth = [round(min(t), 2) for t in zip(*rounds_tenths, strict=True)]
    median = [round(statistics.median(t), 2) for t in zip(*rounds_tenths, strict=True)]
    # the graph's size at the end of each tenth: keyframes made up to that scan's stamp
    from perception.logs import read_carmen

    scan_stamps = [r.stamp_s for r in read_carmen(log).scans]
    kf_stamps = sorted(
        rec["stamp_s"]
        for rec in map(
            json.loads, (Path(res.out_dir) / "keyframes" / "index.jsonl").read_text().splitlines()
        )
        if "stamp_s" in rec
    )
    kf_by_tenth = [
        sum(1 for t in kf_stamps if t <= scan_stamps[n1 - 1]) for (n1, _, _) in marks[1:]
    ]
    assert 0 < kf_by_tenth[-1] <= res.keyframes
    info = benchmark.extra_info
    info["rounds"] = rounds
    info["cpu_s"] = [round(t, 1) for t, _ in totals]
    info["feed_cpu_s"] = [round(f, 1) for _, f in totals]
    info["finish_cpu_s"] = [round(t - f, 1) for t, f in totals]
    info["scans"] = res.scans_total
    info["keyframes"] = res.keyframes
    info["cpu_ms_per_scan_by_tenth"] = per_tenth  # min over the rounds
    info["cpu_ms_per_scan_by_tenth_median"] = median
    info["cpu_ms_per_scan_by_tenth_rounds"] = [[round(v, 2) for v in t] for t in rounds_tenths]
    info["keyframes_by_tenth"] = kf_by_tenth
    info["last_over_first_tenth"] = round(per_tenth[-1] / per_tenth[0], 2) if per_tenth else None
    info["last_over_first_tenth_median"] = round(median[-1] / median[0], 2) if median else None
    info["last_over_first_tenth_rounds"] = [round(t[-1] / t[0], 2) for t in rounds_tenths]
    info["work_by_tenth"] = {k: [w[k] for w in rounds_work[0]] for k in WORK}
    # one registration's size by tenth: does a late ICP run register more (larger local maps)?
    per = {
        "loop_target_points": "loop_closures_tried",
        "loop_source_points": "loop_closures_tried",
        "held_target_points": "revisit_tries",
        "icp_iterations": "icp_runs",
    }
    info["per_run_by_tenth"] = {
        f"{k}/{n}": [round(w[k] / w[n], 1) if w[n] else None for w in rounds_work[0]]
        for k, n in per.items()
    }
    print(name, json.dumps(dict(info)))
