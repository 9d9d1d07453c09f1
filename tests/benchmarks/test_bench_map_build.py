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
"""

from __future__ import annotations

import bz2
import itertools
import json
import time
from pathlib import Path

import pytest

LOGS = ("aces.clf.bz2", "fr079.clf.bz2")
SUITE_LINES = 1200  # the suite's run: the head of the log


@pytest.mark.timeout(3600)  # a full log on a loaded machine: minutes of wall time
@pytest.mark.parametrize("name", LOGS)
def test_bench_map_build(benchmark, data_dir: Path, tmp_path: Path, name: str) -> None:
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
    marks: list[tuple[int, float]] = []  # (scans done, CPU s) at each tenth of the log
    stamps: dict[str, float] = {}

    def progress(done: int, total: int) -> None:
        if done == 1:
            stamps["feed0"] = time.process_time()
        if done * 10 // total > (marks[-1][0] * 10 // total if marks else -1) or done == total:
            marks.append((done, time.process_time()))
        if done == total:
            stamps["feed1"] = time.process_time()

    results = []

    def run() -> None:
        marks.clear()
        t0 = time.process_time()
        results.append(build_map_from_log(log, tmp_path / "out", progress=progress))
        stamps["total"] = time.process_time() - t0

    benchmark.pedantic(run, rounds=1, iterations=1)
    res = results[-1]
    assert res.completed and res.keyframes > 20
    if full:
        assert res.keyframes > 500 and res.loop_closures_accepted > 50
    per_tenth = []
    for (n0, c0), (n1, c1) in itertools.pairwise(marks):
        per_tenth.append(round(1e3 * (c1 - c0) / max(n1 - n0, 1), 2))
    # the graph's size at the end of each tenth: keyframes made up to that scan's stamp
    from perception.logs import read_carmen

    scan_stamps = [r.stamp_s for r in read_carmen(log).scans]
    kf_stamps = sorted(
        rec["stamp_s"]
        for rec in map(
            json.loads, (tmp_path / "out" / "keyframes" / "index.jsonl").read_text().splitlines()
        )
        if "stamp_s" in rec
    )
    kf_by_tenth = [sum(1 for t in kf_stamps if t <= scan_stamps[n1 - 1]) for (n1, _) in marks[1:]]
    assert 0 < kf_by_tenth[-1] <= res.keyframes
    info = benchmark.extra_info
    info["cpu_s"] = round(stamps["total"], 1)
    info["feed_cpu_s"] = round(stamps["feed1"] - stamps["feed0"], 1)
    info["finish_cpu_s"] = round(stamps["total"] - (stamps["feed1"] - stamps["feed0"]), 1)
    info["scans"] = res.scans_total
    info["keyframes"] = res.keyframes
    info["cpu_ms_per_scan_by_tenth"] = per_tenth
    info["keyframes_by_tenth"] = kf_by_tenth
    info["last_over_first_tenth"] = round(per_tenth[-1] / per_tenth[0], 2) if per_tenth else None
    print(name, dict(info))
