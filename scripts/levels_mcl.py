"""6D Monte Carlo localization on the upper level's loop of the ``levels`` world (the
depth-camera paper's Scenario 3, section IV-A: the robot walks circles on the top level,
localized in the known 3D model); prints one JSON object per seed and their summary.

Usage: .venv/bin/python scripts/levels_mcl.py [--seeds 1-5] [--laps 2] [--particles 500]

Per seed (`mission.trials.levels.run_mcl_upper_loop`): up the ramp, ``laps`` laps of the
upper loop steered by the MCL estimate (depth beams cast in the OctoMap of the world's
true geometry, lidar beams, IMU roll/pitch and the height above the floor as Gaussian
observations), errors against ground truth at every 0.1 s tick on the upper level: the
planar error (mean, std, max; the paper's "better than 1 decimeter"), the height error and
the roll and pitch errors (mean absolute), and odometry's final error for comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.trials.levels import run_mcl_upper_loop


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--particles", type=int, default=500)
    args = ap.parse_args()
    rows = []
    for seed in _seeds(args.seeds):
        s = run_mcl_upper_loop(seed=seed, laps=args.laps, particles=args.particles).summary()
        s["seed"] = seed
        rows.append(s)
        print(json.dumps(s), flush=True)
    means = np.array([r["mean_m"] for r in rows])
    print(
        json.dumps(
            {
                "seeds": len(rows),
                "laps_completed": [r["laps"] for r in rows],
                "collisions": int(sum(r["collisions"] for r in rows)),
                "mean_error_m_per_seed": [r["mean_m"] for r in rows],
                "mean_error_m_worst": float(means.max()),
                "mean_error_m_mean": round(float(means.mean()), 4),
                "max_error_m_worst": max(r["max_m"] for r in rows),
                "roll_mean_abs_deg_worst": max(r["roll_mean_abs_deg"] for r in rows),
                "pitch_mean_abs_deg_worst": max(r["pitch_mean_abs_deg"] for r in rows),
                "z_mean_abs_m_worst": max(r["z_mean_abs_m"] for r in rows),
                "odometry_final_m": [r["odometry_final_m"] for r in rows],
            }
        )
    )


if __name__ == "__main__":
    main()
