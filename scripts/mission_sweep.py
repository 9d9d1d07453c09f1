#!/usr/bin/env python
"""Acceptance sweep of issue 6: seeds x worlds x {no fault, false loop closure}.

Runs every mission as its own ``ariadne run --json`` process (two at a time by default,
through `mission.campaign`), streams the rows to ``OUT/results.jsonl`` (an interrupted
sweep resumes) and prints the table: home rate, fault detection, false alarms, homing
modes, collisions, final distance to the start (ground truth), wall time.

    .venv/bin/python scripts/mission_sweep.py --seeds 1-20 --worlds office,catacomb \
        --explore-time 150 --out runs/sweep

Fault placement ("so that the way home crosses the corrupted part"): missions are
deterministic for a seed, so each seed's fault-free mission runs first and its recording
places the fault. A false loop closure links the newest keyframe to the nearest old one
(perception.slam); it makes the map inconsistent only where the two places overlap, i.e.
at a revisit. So: (1) "revisit": the latest moment in [0.5, 0.95] of the exploration budget
at which the robot is back within ``--revisit-m`` of where it was ``--revisit-gap-s``
earlier; else (2) "way-home": ``--homing-delay-s`` after the fault-free mission started
homing by map (driving back along its outbound path is the revisit, and the corrupted part
is exactly the rest of the way home); else (3) "fallback": ``--fault-at`` (default 80 % of
the budget). The placement is in each row (``fault_placement``).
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
    MissionSpec,
    fault_detected,
    load_results,
    parse_list,
    parse_seeds,
    run_mission,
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


def revisit_time(recording: Path, explore_s: float, radius_m: float, gap_s: float) -> float | None:
    """Latest t in [0.5, 0.95] * explore_s where the true position is within ``radius_m``
    of the true position at some time <= t - gap_s (from ``ground_truth.tum``)."""
    import numpy as np

    path = recording / "ground_truth.tum"
    if not path.is_file():
        return None
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    data = np.array([[float(r[0]), float(r[1]), float(r[2])] for r in rows if len(r) >= 3])
    if len(data) == 0:
        return None
    t, xy = data[:, 0] - data[0, 0], data[:, 1:3]
    best = None
    for i in np.flatnonzero((t >= 0.5 * explore_s) & (t <= 0.95 * explore_s)):
        old = t <= t[i] - gap_s
        if old.any() and np.min(np.hypot(*(xy[old] - xy[i]).T)) <= radius_m:
            best = float(t[i])
    return best


def run_pair(
    world: str, seed: int, args: argparse.Namespace, settings: CampaignSettings
) -> list[dict[str, Any]]:
    """The fault-free mission of (world, seed), then the fault mission placed from it."""
    out = str(args.out)
    clean = run_mission(MissionSpec(args.tree, world, seed, "none"), settings, out)
    t_fault = revisit_time(
        args.out / "missions" / MissionSpec(args.tree, world, seed, "none").key,
        args.explore_time,
        args.revisit_m,
        args.revisit_gap_s,
    )
    placement = "revisit"
    homing_s = clean.get("homing_started_s")
    if (
        t_fault is None
        and clean.get("homing_mode") == "map"
        and homing_s is not None
        and float(clean.get("mission_time_s") or 0.0) - float(homing_s) > args.homing_delay_s + 15
    ):
        # no revisit while exploring: the map-based way home is the revisit; the wrong loop
        # closure then bends the map where the robot drives home
        placement = "way-home"
        t_fault = float(homing_s) + args.homing_delay_s
    if t_fault is None:
        placement = "fallback"
        t_fault = args.fault_at if args.fault_at is not None else 0.8 * args.explore_time
    fault = f"false-loop-closure@{t_fault:.1f}:{args.fault_offset:g}"
    faulty = run_mission(MissionSpec(args.tree, world, seed, fault), settings, out)
    faulty["fault_placement"] = placement
    return [clean, faulty]


def rerun_faults(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    previous = load_results(args.faults_from)
    clean = [r for r in previous if r.get("fault") == "none"]
    faulty = [r for r in previous if r.get("fault") != "none"]
    settings = CampaignSettings(
        explore_time_s=args.explore_time,
        timeout_s=args.timeout,
        keep_recordings=True,
        config=args.config.resolve() if args.config else None,
    )
    args.out.mkdir(parents=True, exist_ok=True)

    def one(r: dict[str, Any]) -> dict[str, Any]:
        row = run_mission(
            MissionSpec(args.tree, r["world"], int(r["seed"]), r["fault"]), settings, str(args.out)
        )
        row["fault_placement"] = r.get("fault_placement", "")
        print(
            f"{row['key']}: {row.get('outcome')} {row.get('homing_mode')} detected={fault_detected(row)}",
            flush=True,
        )
        return row

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        rows = clean + list(pool.map(one, faulty))
    with (args.out / "results.jsonl").open("w") as fh:
        for row in rows:
            fh.write(json.dumps(row) + "\n")
    text = table(rows, args.verify_m)
    print(text)
    (args.out / "table.txt").write_text(text + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    from concurrent.futures import ThreadPoolExecutor, as_completed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-20")
    ap.add_argument("--worlds", default="office,catacomb")
    ap.add_argument("--tree", default="default")
    ap.add_argument("--explore-time", type=float, default=60.0)
    ap.add_argument("--fault-at", type=float, default=None, help="fallback fault time, s")
    ap.add_argument("--fault-offset", type=float, default=1.0, help="false loop closure, m")
    ap.add_argument("--revisit-m", type=float, default=3.0)
    ap.add_argument("--revisit-gap-s", type=float, default=20.0)
    ap.add_argument("--homing-delay-s", type=float, default=15.0, help="way-home placement")
    ap.add_argument("--jobs", type=int, default=2, help="missions in parallel")
    ap.add_argument("--timeout", type=float, default=900.0, help="per mission, wall s")
    ap.add_argument("--verify-m", type=float, default=1.0, help="truly home within this, m")
    ap.add_argument("--out", type=Path, default=Path("runs/sweep"))
    ap.add_argument("--config", type=Path, default=None, help="configuration for every mission")
    ap.add_argument(
        "--faults-from",
        type=Path,
        default=None,
        help="results.jsonl of an earlier sweep: re-run only its fault missions (same fault "
        "times) and keep its fault-free rows (valid while they never fell back to a rewind)",
    )
    args = ap.parse_args(argv)
    if args.faults_from is not None:
        return rerun_faults(args)

    settings = CampaignSettings(
        explore_time_s=args.explore_time,
        timeout_s=args.timeout,
        keep_recordings=True,  # the fault placement reads the clean mission's recording
        config=args.config.resolve() if args.config else None,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    rows = load_results(results)
    done = {(r["world"], int(r["seed"])) for r in rows if r.get("fault") != "none"}
    pairs = [
        (w, s)
        for s in parse_seeds(args.seeds)
        for w in parse_list(args.worlds, "--worlds")
        if (w, s) not in done
    ]
    rows = [r for r in rows if (r["world"], int(r["seed"])) in done]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max(1, args.jobs)) as pool, results.open("a") as fh:
        futures = [pool.submit(run_pair, w, s, args, settings) for w, s in pairs]
        for fut in as_completed(futures):
            for row in fut.result():
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                rows.append(row)
                print(
                    f"[{len(rows)}/{2 * (len(pairs) + len(done))}] {row['key']}: "
                    f"{row.get('outcome')} {row.get('homing_mode')} "
                    f"d={row.get('final_distance_to_start_m')} checks="
                    f"{[c['consistent'] for c in row.get('consistency_checks') or []]} "
                    f"{row.get('fault_placement', '')} "
                    f"wall={row.get('campaign_wall_time_s', 0):.0f}s {row.get('error', '')}",
                    flush=True,
                )
    text = table(rows, args.verify_m)
    print(text)
    print(f"sweep wall time: {time.perf_counter() - t0:.0f} s; rows in {results}")
    (args.out / "table.txt").write_text(text + "\n")
    (args.out / "settings.json").write_text(json.dumps(vars(args), indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
