"""Long planning acceptance runs in the simulator; prints one JSON object.

Usage: .venv/bin/python scripts/planning_acceptance.py [--only explore,mcl,replan]
                                                       [--world office] [--seed 1]

- explore: frontier exploration to completion (lidar; mapping at the true pose), coverage
  of the reachable free space over time;
- mcl: 5-minute drive controlled by the MCL estimate in the true map (depth beams half
  ground / half non-ground + lidar), mean and std of the position error;
- replan: a box placed on the planned path; replans, arrival, collisions.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.trials.exploration import run_exploration
from mission.trials.navigation import run_dynamic_obstacle, run_mcl_drive


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="explore,mcl,replan")
    ap.add_argument("--world", default="office")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--mcl-seconds", type=float, default=300.0)
    ap.add_argument("--mcl-model", default="raycast")
    ap.add_argument("--mcl-lidar-beams", type=int, default=None, help="0 = depth beams only")
    args = ap.parse_args()
    todo = set(args.only.split(","))
    out: dict = {"world": args.world, "seed": args.seed}
    if "explore" in todo:
        r = run_exploration(args.world, args.seed, max_time_s=2000.0)
        d = asdict(r)
        d["coverage_over_time"] = [(round(t, 1), round(c, 4)) for t, c in r.coverage_over_time]
        first90 = next((t for t, c in r.coverage_over_time if c >= 0.9), None)
        d["time_to_90_percent_s"] = first90
        out["explore"] = d
    if "mcl" in todo:
        m = run_mcl_drive(
            args.world,
            args.seed,
            duration_s=args.mcl_seconds,
            model=args.mcl_model,
            lidar_beams=args.mcl_lidar_beams,
        )
        out["mcl"] = {
            "model": args.mcl_model,
            "lidar_beams": args.mcl_lidar_beams,
            "duration_s": m.sim_time_s,
            "distance_m": m.distance_m,
            "mean_error_m": m.mean_m,
            "std_error_m": m.std_m,
            "max_error_m": float(m.errors_m.max()),
            "odometry_final_error_m": float(m.odometry_errors_m[-1]),
            "odometry_mean_error_m": float(m.odometry_errors_m.mean()),
            "updates": m.updates,
            "collisions": m.collisions,
            "wall_time_s": m.wall_time_s,
        }
    if "replan" in todo:
        out["replan"] = asdict(run_dynamic_obstacle(args.world, args.seed))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
