"""SLAM acceptance in the simulator: a frontier exploration of a world with SLAM in the loop,
with and without an injected false loop closure; error against ground truth and a plot of
the trajectories over the SLAM map (saved under runs/).

    .venv/bin/python scripts/slam_sim_eval.py --world catacomb --seed 1 --duration 600 \
        --fault-at 300 --offset 1.0 --out runs/slam_sim
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.trials.exploration import SlamRun, run_slam_exploration
from perception.evaluation import absolute_trajectory_error


def summarise(run: SlamRun, label: str) -> dict:
    d = {
        "label": label,
        "keyframes": run.keyframes,
        "loop_closures_accepted": run.loop_closures_accepted,
        "loop_closures_rejected": run.loop_closures_rejected,
        "distance_m": run.distance_m,
        "collisions": run.collisions,
        "wall_time_s": run.wall_time_s,
        "keyframe_time_s": run.extras["keyframe_time_s"],
        "grid_time_s": run.extras["grid_time_s"],
        "grid_rebuilds": run.extras["grid_rebuilds"],
    }
    d["slam_error"] = asdict(run.error())
    d["odometry_error"] = asdict(absolute_trajectory_error(run.odometry, run.truth))
    if run.fault_time_s is not None:
        d["fault_time_s"] = run.fault_time_s
        d["slam_error_before_fault"] = asdict(run.error(t1=run.fault_time_s))
        d["slam_error_after_fault"] = asdict(run.error(t0=run.fault_time_s + 1.0))
    return d


def plot(runs: list[tuple[SlamRun, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(8 * len(runs), 8))
    axes = np.atleast_1d(axes)
    for ax, (run, label) in zip(axes, runs, strict=True):
        g = run.grid
        ext = [
            g.origin_xy[0],
            g.origin_xy[0] + g.width_m,
            g.origin_xy[1],
            g.origin_xy[1] + g.height_m,
        ]
        img = np.where(g.data < 0, 0.75, np.where(g.data >= 50, 0.0, 1.0))
        ax.imshow(img, origin="lower", extent=ext, cmap="gray", vmin=0, vmax=1)
        ax.plot(run.truth[:, 0], run.truth[:, 1], "g-", lw=1.2, label="ground truth")
        ax.plot(run.odometry[:, 0], run.odometry[:, 1], "k:", lw=0.8, label="raw odometry")
        ax.plot(run.estimate[:, 0], run.estimate[:, 1], "r-", lw=0.8, label="SLAM estimate")
        if run.fault_time_s is not None:
            i = int(np.searchsorted(run.stamps_s, run.fault_time_s))
            ax.plot(*run.truth[i, :2], "bx", ms=12, mew=2, label="false loop closure")
        e = run.error()
        ax.set_title(f"{label}: SLAM mean error {e.mean_m:.3f} m (max {e.max_m:.2f} m)")
        ax.set_aspect("equal")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--world", default="catacomb")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--fault-at", type=float, default=300.0)
    ap.add_argument("--offset", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=Path("runs/slam_sim"))
    ap.add_argument("--skip-clean", action="store_true")
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    report = []
    if not args.skip_clean:
        clean = run_slam_exploration(args.world, args.seed, args.duration)
        runs.append((clean, "no fault"))
        report.append(summarise(clean, "no fault"))
        print(json.dumps(report[-1], indent=1), flush=True)
    faulty = run_slam_exploration(
        args.world, args.seed, args.duration, fault_at_s=args.fault_at, fault_offset_m=args.offset
    )
    label = f"false loop closure {args.offset:.1f} m at {args.fault_at:.0f} s"
    runs.append((faulty, label))
    report.append(summarise(faulty, label))
    print(json.dumps(report[-1], indent=1), flush=True)
    plot(runs, out / f"slam_{args.world}_{args.seed}.png")
    (out / f"slam_{args.world}_{args.seed}.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
