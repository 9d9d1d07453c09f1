#!/usr/bin/env python
"""Rewind acceptance sweep in the simulator (issue 5; homing paper III-C / IV).

For each world and seed: plan a forward route of ``--min-length``..``--max-length`` metres
through the world's free space (A* on the ground-truth map between the start and a random
distant free cell), drive it forwards — steered on ground truth, as the paper's operator
steered the robot — while recording keyframes (KeyframeStore: raw odometry pose + depth
cloud every 0.25 m / 10 deg), then rewind it with `TrajectoryRewinder`, once with ICP and
once odometry-only (``use_icp=False``) from the same simulator state. The rewind sees only
observations (odometry and clouds); ground truth is used for the forward route and for the
evaluation, never for the rewind's estimation.

Metrics per run: success (rewinder done, true position within ``d_max`` of the start, no
collision during the rewind), final true distance to the start, mean deviation of the
rewind's true positions from the forward true polyline, accepted/rejected alignments, mean
ICP time.

    .venv/bin/python scripts/rewind_sweep.py --seeds 20 --worlds office catacomb cave \\
        --out sweep.jsonl --plots plots/

Prints a table with ICP and odometry-only side by side.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mission.config import AriadneConfig  # noqa: E402
from mission.trials.rewind import TrialResult, drive_forward, rewind  # noqa: E402
from planning.errors import PlanningError  # noqa: E402

log = logging.getLogger("rewind_sweep")

WORLDS = ("office", "catacomb", "cave", "tunnels")


# --- table --------------------------------------------------------------------------------
def summarise(results: Sequence[TrialResult]) -> list[dict[str, Any]]:
    rows = []
    for world in sorted({r.world for r in results}):
        for use_icp in (True, False):
            rs = [r for r in results if r.world == world and r.use_icp == use_icp]
            if not rs:
                continue
            rows.append(
                {
                    "world": world,
                    "icp": use_icp,
                    "runs": len(rs),
                    "success_pct": 100.0 * sum(r.success for r in rs) / len(rs),
                    "final_err_mean_m": float(np.mean([r.final_error_m for r in rs])),
                    "final_err_max_m": float(np.max([r.final_error_m for r in rs])),
                    "deviation_mean_m": float(np.mean([r.deviation_m for r in rs])),
                    "deviation_max_m": float(np.max([r.deviation_m for r in rs])),
                    "collision_runs": sum(r.collisions > 0 for r in rs),
                    "accepted_pct": 100.0
                    * sum(r.accepted for r in rs)
                    / max(sum(r.steps for r in rs), 1),
                    "icp_ms": float(
                        np.mean([r.icp_mean_ms for r in rs if r.icp_mean_ms > 0] or [0])
                    ),
                    "route_m": float(np.mean([r.route_length_m for r in rs])),
                    "min_clearance_m": min(
                        (r.min_clearance_m for r in rs if r.min_clearance_m is not None),
                        default=math.nan,
                    ),
                    "limited": sum(r.limited for r in rs),
                    "backoffs": sum(r.backoffs for r in rs),
                }
            )
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    head = (
        "| world | ICP | runs | success % | final err mean / max (m) | deviation mean / max (m)"
        " | runs w/ collision | accepted % | ICP ms | route m | min clearance m"
        " | limited / back-offs |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        lines.append(
            f"| {r['world']} | {'yes' if r['icp'] else 'no'} | {r['runs']} | {r['success_pct']:.0f}"
            f" | {r['final_err_mean_m']:.3f} / {r['final_err_max_m']:.3f}"
            f" | {r['deviation_mean_m']:.3f} / {r['deviation_max_m']:.3f}"
            f" | {r['collision_runs']} | {r['accepted_pct']:.0f} | {r['icp_ms']:.1f}"
            f" | {r['route_m']:.0f} | {r['min_clearance_m']:.2f}"
            f" | {r['limited']} / {r['backoffs']} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS))
    ap.add_argument("--seeds", type=int, default=20, help="seeds 1..N")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--min-length", type=float, default=30.0)
    ap.add_argument("--max-length", type=float, default=60.0)
    ap.add_argument("--no-baseline", action="store_true", help="skip the odometry-only runs")
    ap.add_argument(
        "--no-safety",
        action="store_true",
        help="rewind without the local safety layer (rewind.safety.enabled: false), to compare",
    )
    ap.add_argument("--out", type=Path, default=None, help="JSON lines of every run")
    ap.add_argument("--plots", type=Path, default=None, help="directory for Fig.-4 PNGs")
    ap.add_argument(
        "--fault", action="append", default=[], help="e.g. slip-burst@10:3 (rewind time)"
    )
    ap.add_argument(
        "--cloud-voxel",
        type=float,
        default=None,
        help="store keyframe clouds at this voxel, m (default: as a mission does, the"
        " registration voxel; 0: full clouds, as recordings before issue 19)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    base_cfg = AriadneConfig()
    if args.cloud_voxel is not None:
        base_cfg.mapping.keyframe_cloud_voxel_m = args.cloud_voxel
    results: list[TrialResult] = []
    skipped: list[str] = []
    done: set[tuple[str, int, bool]] = set()
    if args.out and args.out.exists():  # resume
        for line in args.out.read_text().splitlines():
            if line.strip():
                d = json.loads(line)
                d.setdefault("rewind_truth", [])
                d.setdefault("rewind_odom", [])
                results.append(TrialResult(**d))
                done.add((d["world"], d["seed"], d["use_icp"]))
    for world in args.worlds:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            modes = [True] if args.no_baseline else [True, False]
            if all((world, seed, m) in done for m in modes):
                continue
            t = time.perf_counter()
            try:
                fwd = drive_forward(
                    world,
                    seed,
                    config=base_cfg,
                    min_length_m=args.min_length,
                    max_length_m=args.max_length,
                )
            except PlanningError as exc:  # the operator finds no route: not a rewind result
                skipped.append(f"{world} seed {seed}: {exc}")
                print(f"{world} seed {seed:2d} skipped: {exc}", flush=True)
                continue
            for use_icp in modes:
                if (world, seed, use_icp) in done:
                    continue
                plot = None
                if args.plots is not None:
                    plot = args.plots / f"{world}_{seed:02d}_{'icp' if use_icp else 'odom'}.png"
                cfg = None
                if args.no_safety:
                    cfg = fwd.config.model_copy(deep=True)
                    cfg.rewind.safety.enabled = False
                r = rewind(fwd, use_icp=use_icp, faults=args.fault, config=cfg, plot_path=plot)
                results.append(r)
                if args.out:
                    with args.out.open("a") as fh:
                        fh.write(json.dumps(asdict(r)) + "\n")
                print(
                    f"{world} seed {seed:2d} icp={use_icp!s:5} success={r.success!s:5}"
                    f" final={r.final_error_m:.3f} m dev={r.deviation_m * 100:.1f} cm"
                    f" coll={r.collisions} acc={r.accepted}/{r.steps} route={r.route_length_m:.0f} m"
                    f" {r.failed or ''} ({time.perf_counter() - t:.0f} s)",
                    flush=True,
                )
    print(format_table(summarise(results)))
    if skipped:
        print(f"{len(skipped)} world/seed pair(s) skipped (no forward route):")
        for line in skipped:
            print(f"  {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
