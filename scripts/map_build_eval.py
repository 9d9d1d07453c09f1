"""Offline SLAM on the real CARMEN logs with the figures the mapping issue asks for.

ACES: ``ariadne map build`` + ``ariadne map evaluate`` against ``aces.relations`` (Kümmerle
et al. 2009), for the SLAM trajectory and for the raw odometry.
FR079: build; there is no ``.relations`` file in ../shared/data, so relations are derived
from the published corrected log (scan pairs ~1 s and ~10 s apart, matched by timestamp)
and used as the reference, for SLAM and raw odometry alike.

    .venv/bin/python scripts/map_build_eval.py --out runs/carmen [--only aces|fr079]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data" / "carmen"


def ariadne(*args: str) -> dict:
    out = subprocess.run(
        [str(ROOT / ".venv" / "bin" / "ariadne"), *args], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out)


def corrected_relations(corrected_log: Path, raw_dir: Path, out: Path) -> Path:
    """Relations between raw-log IPC stamps from the corrected log's poses."""
    from perception.evaluation import match_stamps
    from perception.logs import read_carmen
    from perception.trajectory_io import read_tum
    from perception.world_model import ipc_stamps

    cor = read_carmen(corrected_log)
    raw_path = DATA / "fr079.clf.bz2"
    raw = read_carmen(raw_path)
    ipc = ipc_stamps(raw_path, [r.line for r in raw.scans])
    raw_logger = np.array([r.stamp_s for r in raw.scans])
    # corrected stamps are the raw logger stamps, rounded: match within 0.06 s
    idx = match_stamps(raw_logger, np.array([r.stamp_s for r in cor.scans]), 0.06)
    ok = idx >= 0
    poses = cor.poses_array()[ok]
    stamps = ipc[idx[ok]] if ipc is not None else raw_logger[idx[ok]]
    traj = read_tum(raw_dir / "trajectory.tum")  # only to check the stamps exist
    assert (match_stamps(traj.stamps_s, stamps, 1e-3) >= 0).all()
    from perception.geometry import Pose2

    lines = []
    for step_s in (1.0, 10.0):
        j = np.searchsorted(stamps, stamps + step_s)
        for i in range(0, len(stamps), 5):
            if j[i] >= len(stamps):
                break
            d = Pose2.from_array(poses[i]).between(Pose2.from_array(poses[j[i]]))
            lines.append(
                f"{stamps[i]:.6f} {stamps[j[i]]:.6f} {d.x:.6f} {d.y:.6f} 0 0 0 {d.theta:.6f}"
            )
    out.write_text("\n".join(lines) + "\n")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "carmen")
    ap.add_argument("--only", choices=["aces", "fr079"])
    args = ap.parse_args()
    report = {}
    if args.only in (None, "aces"):
        d = args.out / "aces"
        built = ariadne("map", "build", str(DATA / "aces.clf.bz2"), "--out", str(d), "--json")
        rel = str(DATA / "aces.relations")
        report["aces"] = {
            "build": built,
            "slam": ariadne("map", "evaluate", str(d / "trajectory.tum"), rel, "--json"),
            "odometry": ariadne("map", "evaluate", str(d / "odometry.tum"), rel, "--json"),
        }
        print(json.dumps(report["aces"], indent=1), flush=True)
    if args.only in (None, "fr079"):
        d = args.out / "fr079"
        built = ariadne("map", "build", str(DATA / "fr079.clf.bz2"), "--out", str(d), "--json")
        rel = corrected_relations(DATA / "freiburg-079-corrected.log.gz", d, d / "fr079.relations")
        report["fr079"] = {
            "build": built,
            "reference": "relations from freiburg-079-corrected.log.gz (1 s and 10 s pairs)",
            "slam": ariadne("map", "evaluate", str(d / "trajectory.tum"), str(rel), "--json"),
            "odometry": ariadne("map", "evaluate", str(d / "odometry.tum"), str(rel), "--json"),
        }
        print(json.dumps(report["fr079"], indent=1), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
