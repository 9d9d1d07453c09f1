#!/usr/bin/env python
"""Issue 9 throughput report: missions per hour of ``ariadne campaign`` with N jobs vs 1.

Runs the same small campaign twice into fresh output directories, once with ``--jobs 1``
and once with ``--jobs N`` (default: the number of cores), and prints missions per hour of
each and their ratio. Each mission is its own process pinned to one thread (the campaign
sets ``OMP_NUM_THREADS`` etc. to 1), so the ratio shows how well the pool uses the cores.
Run it on an otherwise idle machine: anything else running takes cores from the pool.

    .venv/bin/python scripts/campaign_throughput.py --seeds 1-5 --explore-time 60
    .venv/bin/python scripts/campaign_throughput.py --fork-server-ab   # forked vs fresh

With few missions the last one often runs alone while the other worker idles (8 missions:
1.70x; 20 missions: 1.95x on this machine), so measure over a campaign-sized batch.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(
    jobs: int, out: Path, args: argparse.Namespace, fork_server: bool = True
) -> tuple[int, float, list[str]]:
    """One campaign; returns (missions, wall seconds, per-mission outcome strings by key)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [
        sys.executable,
        "-m",
        "mission.cli",
        "campaign",
        "--trees",
        args.trees,
        "--worlds",
        args.worlds,
        "--seeds",
        args.seeds,
        "--faults",
        args.faults,
        "--explore-time",
        f"{args.explore_time:g}",
        "--jobs",
        str(jobs),
        "--out",
        str(out),
        "--json",
        "--no-report",
    ]
    if not fork_server:
        cmd.append("--no-fork-server")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"campaign --jobs {jobs} failed ({proc.returncode}): {proc.stderr[-500:]}")
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    rows.sort(key=lambda r: str(r["key"]))  # results.jsonl is in completion order
    return (
        len(rows),
        wall,
        [
            f"{r['key']}:{r.get('outcome')}:{r.get('homing_mode')}:"
            f"{float(r.get('final_distance_to_start_m') or 0.0):.6f}"
            for r in rows
        ],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", default="default")
    ap.add_argument("--worlds", default="office,catacomb")
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--faults", default="none,false-loop-closure@40:1.0")
    ap.add_argument("--explore-time", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "throughput")
    ap.add_argument(
        "--fork-server-ab",
        action="store_true",
        help="instead: the same campaign (--jobs N) with each mission a new interpreter"
        " (--no-fork-server) and forked from the warmed-up server, one after the other",
    )
    args = ap.parse_args()
    if args.fork_server_ab:
        nf, wallf, outf = run(args.jobs, args.out / "fresh", args, fork_server=False)
        ns, walls, outs = run(args.jobs, args.out / "forked", args, fork_server=True)
        ratef, rates = 3600.0 * nf / wallf, 3600.0 * ns / walls
        print(f"new interpreter per mission: {nf} missions in {wallf:.1f} s = {ratef:.1f}/h")
        print(f"forked from the server:      {ns} missions in {walls:.1f} s = {rates:.1f}/h")
        print(f"ratio {rates / ratef:.2f}x (load average at the end {os.getloadavg()[0]:.2f})")
        print(f"identical outcomes: {outf == outs}")
        return
    n1, wall1, out1 = run(1, args.out / "jobs1", args)
    nN, wallN, outN = run(args.jobs, args.out / f"jobs{args.jobs}", args)
    rate1, rateN = 3600.0 * n1 / wall1, 3600.0 * nN / wallN
    load = os.getloadavg()[0]
    print(f"--jobs 1: {n1} missions in {wall1:.1f} s = {rate1:.1f} missions/h")
    print(f"--jobs {args.jobs}: {nN} missions in {wallN:.1f} s = {rateN:.1f} missions/h")
    print(f"ratio {rateN / rate1:.2f}x (load average at the end {load:.2f})")
    # outcome, homing mode and final distance (to the micrometre) per mission
    print(f"identical outcomes: {out1 == outN}")


if __name__ == "__main__":
    main()
