#!/usr/bin/env python
"""Acceptance sweep of issue 6: seeds x worlds x {no fault, false loop closure}.

Runs every mission as its own ``ariadne run --json`` process (two at a time by default,
through `mission.campaign`), streams the rows to ``OUT/results.jsonl`` (an interrupted
sweep resumes) and prints the table: home rate, fault detection, false alarms, homing
modes, collisions, final distance to the start (ground truth), wall time.

    .venv/bin/python scripts/mission_sweep.py --seeds 1-20 --worlds office,catacomb \
        --explore-time 150 --out runs/sweep

The false loop closure is injected at ``--fault-at`` (default 80 % of the exploration
budget): it bends the map around the robot's position late in the exploration, so the
way home starts through the corrupted part.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.campaign import (
    CampaignSettings,
    expand,
    fault_detected,
    parse_list,
    parse_seeds,
    run_campaign,
)


def table(rows: list[dict[str, Any]], verify_m: float) -> str:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        cells[(r["world"], "fault" if r["fault"] != "none" else "none")].append(r)
    head = (
        f"{'world':<10}{'fault':<7}{'n':>3}{'home':>7}{'detect':>8}{'false':>7}"
        f"{'map':>5}{'rewind':>7}{'coll':>5}{'d_med_m':>9}{'d_max_m':>9}{'wall_s':>8}"
    )
    lines = [head, "-" * len(head)]
    totals = defaultdict(int)
    for (world, fault), rs in sorted(cells.items()):
        n = len(rs)
        home = sum(
            r.get("outcome") == "home" and (r.get("final_distance_to_start_m") or 0.0) <= verify_m
            for r in rs
        )
        det = sum(fault_detected(r) for r in rs)
        modes = defaultdict(int)
        for r in rs:
            modes[r.get("homing_mode") or "none"] += 1
        coll = sum(int(r.get("collisions") or 0) for r in rs)
        d = sorted(
            float(r["final_distance_to_start_m"])
            for r in rs
            if r.get("final_distance_to_start_m") is not None
        )
        wall = [float(r.get("campaign_wall_time_s") or r.get("wall_time_s") or 0.0) for r in rs]
        det_s = f"{det / n:>7.0%}" if fault == "fault" else f"{'-':>7}"
        fa_s = f"{det / n:>6.0%}" if fault == "none" else f"{'-':>6}"
        lines.append(
            f"{world:<10}{fault:<7}{n:>3}{home / n:>7.0%} {det_s}{fa_s}"
            f"{modes['map']:>5}{modes['rewind']:>7}{coll:>5}"
            f"{(d[len(d) // 2] if d else float('nan')):>9.2f}{(d[-1] if d else float('nan')):>9.2f}"
            f"{sum(wall) / max(n, 1):>8.1f}"
        )
        totals["n"] += n
        totals["home"] += home
        totals["coll"] += coll
        if fault == "fault":
            totals["fault_n"] += n
            totals["det"] += det
        else:
            totals["clean_n"] += n
            totals["fa"] += det
    lines.append("-" * len(head))
    lines.append(
        f"all: home {totals['home']}/{totals['n']} ({totals['home'] / max(totals['n'], 1):.0%}), "
        f"faults detected {totals['det']}/{totals['fault_n']} "
        f"({totals['det'] / max(totals['fault_n'], 1):.0%}), false alarms "
        f"{totals['fa']}/{totals['clean_n']} ({totals['fa'] / max(totals['clean_n'], 1):.0%}), "
        f"collisions {totals['coll']}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-20")
    ap.add_argument("--worlds", default="office,catacomb")
    ap.add_argument("--tree", default="default")
    ap.add_argument("--explore-time", type=float, default=150.0)
    ap.add_argument("--fault-at", type=float, default=None, help="fault time, s")
    ap.add_argument("--fault-offset", type=float, default=1.0, help="false loop closure, m")
    ap.add_argument("--no-fault-runs", action="store_true", help="only the fault runs")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=900.0, help="per mission, wall s")
    ap.add_argument("--verify-m", type=float, default=1.0, help="truly home within this, m")
    ap.add_argument("--out", type=Path, default=Path("runs/sweep"))
    ap.add_argument("--keep-recordings", action="store_true")
    ap.add_argument("--config", type=Path, default=None, help="configuration for every mission")
    args = ap.parse_args(argv)

    t_fault = args.fault_at if args.fault_at is not None else 0.8 * args.explore_time
    fault = f"false-loop-closure@{t_fault:g}:{args.fault_offset:g}"
    faults = [fault] if args.no_fault_runs else ["none", fault]
    specs = expand(
        [args.tree], parse_list(args.worlds, "--worlds"), parse_seeds(args.seeds), faults
    )
    # seed-major order: an interrupted sweep still has balanced cells
    specs.sort(key=lambda s: (s.seed, s.world, s.fault))
    settings = CampaignSettings(
        explore_time_s=args.explore_time,
        timeout_s=args.timeout,
        keep_recordings=args.keep_recordings,
        config=args.config.resolve() if args.config else None,
    )
    t0 = time.perf_counter()

    def progress(row: dict[str, Any], done: int, total: int) -> None:
        print(
            f"[{done}/{total}] {row['key']}: {row.get('outcome')} {row.get('homing_mode')} "
            f"d={row.get('final_distance_to_start_m')} checks="
            f"{[c['consistent'] for c in row.get('consistency_checks') or []]} "
            f"wall={row.get('campaign_wall_time_s', 0):.0f}s {row.get('error', '')}",
            flush=True,
        )

    rows = run_campaign(specs, settings, args.out, jobs=args.jobs, on_result=progress)
    text = table(rows, args.verify_m)
    print(text)
    print(
        f"sweep wall time: {time.perf_counter() - t0:.0f} s; rows in {args.out / 'results.jsonl'}"
    )
    (args.out / "table.txt").write_text(text + "\n")
    (args.out / "settings.json").write_text(
        json.dumps({**vars(args), "out": str(args.out), "fault": fault}, indent=1, default=str)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
