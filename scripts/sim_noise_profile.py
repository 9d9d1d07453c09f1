"""Odometry drift of the default noise profile over many seeds (issue 2: 1-5 % on 50 m).

Usage: .venv/bin/python scripts/sim_noise_profile.py [--seeds 20]
Drives (a) 50 m straight in an empty hall and (b) a 50 m path with two 90-degree turns, and
prints the median / 10th / 90th percentile of the final position error (% of distance) and
heading error (degrees), odometry against ground truth.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.config import load_config
from mission.hardware.sim.drive import drive, parse_commands
from mission.hardware.sim.world import World
from perception.geometry import Pose2
from perception.grid import OCCUPIED, GridMap

PATHS = {
    "straight 50 m": "0.5,0,101",
    "50 m, two 90 deg turns": "0.5,0,41;0,0.5,3.14;0.5,0,20;0,-0.5,3.14;0.5,0,41",
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    data = np.zeros((1200, 1200), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    hall = World("hall", GridMap(data, 0.1), 2.0, Pose2(20.0, 40.0, 0.0))
    base = load_config(None, environ={})
    for label, commands in PATHS.items():
        pos, head, dist = [], [], []
        for seed in range(args.seeds):
            cfg = base.model_copy(
                update={"simulator": base.simulator.model_copy(update={"seed": seed})}
            )
            r = drive(cfg, parse_commands(commands), world=hall)
            pos.append(100.0 * r.odometry_error_m / r.distance_m)
            head.append(math.degrees(r.heading_error_rad))
            dist.append(r.distance_m)
        p, h = np.array(pos), np.array(head)
        print(
            f"{label} ({np.mean(dist):.1f} m, {args.seeds} seeds): position error "
            f"median {np.median(p):.2f} % [p10 {np.percentile(p, 10):.2f}, p90 "
            f"{np.percentile(p, 90):.2f}]; heading error median {np.median(h):.2f} deg "
            f"[p10 {np.percentile(h, 10):.2f}, p90 {np.percentile(h, 90):.2f}]"
        )


if __name__ == "__main__":
    main()
