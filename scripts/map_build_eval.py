"""Offline SLAM on the real CARMEN logs with the figures the mapping issue asks for.

ACES: ``ariadne map build`` + ``ariadne map evaluate`` against ``aces.relations`` (Kümmerle
et al. 2009), for the SLAM trajectory and for the raw odometry.
FR079: build; there is no ``.relations`` file in ../shared/data, so relations are derived
from the published corrected log (scan pairs ~1 s and ~10 s apart, matched by timestamp)
and used as the reference, for SLAM and raw odometry alike.
Both: ``ariadne check DIR --max-range 8`` (Consist's range for laser logs) on the built map,
and the same test with every keyframe at a *reference* pose (its scan registered by ICP to
the published corrected map, from the corrected pose of the nearest corrected scan plus
odometry): a keyframe that fails there too fails because of the data (people, glass), not
because of the SLAM estimate. The build removes transient points (people) from the keyframe
scans before writing them (``perception.transients``, ``mapping.transients``; Hähnel et al.
2003, "Map building with mobile robots in dynamic environments"): an endpoint is dropped
when >= 3 scans taken > 30 s apart see through it (range > distance + 0.3 m), none of them
has an endpoint within 0.2 m, and it belongs to a run of such endpoints at most 0.8 m long (a
person, not a wall); its count is in the build's JSON. ``--transient`` also re-applies that
filter to the stored keyframes and runs the test in-process (same figures for a build with
the filter on; the filter's effect for a build made with ``mapping.transients.enabled:
false`` or an older build).

    .venv/bin/python scripts/map_build_eval.py --out runs/carmen [--only aces|fr079]
    .venv/bin/python scripts/map_build_eval.py --relation-steps   # the relations' 5 cm grid
    .venv/bin/python scripts/map_build_eval.py --perturb aces,fr079,mit-csail  # generality

``--perturb`` (issue 16's generality: logs we do not have) builds perturbed versions of the
logs in process and prints RPE and the consistency verdict of each: every other beam
(``half_beams``: 181 of 361), a 135 degree field of view cut from the log's 180
(``fov135``), odometry with extra noise (``odom_noise``: 2 cm/sqrt(m), 0.02 rad/sqrt(m) and
0.02 rad/m of heading bias on each step, seed 7) and half the scan rate (``half_rate``:
every other scan; only the relations whose stamps remain are scored). FR079's relations
come from the corrected log, as above (a build of the log first: ``--only fr079``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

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
    from perception.offline_slam import ipc_stamps
    from perception.trajectory_io import read_tum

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


def relation_steps(log: Path, relations: Path) -> dict:
    """How the published relations' translations sit against the log's own odometry:
    ``|trans(relation) - trans(odometry)|`` over each short (< 2 s) relation's two scans,
    counted by value (mm). On MIT CSAIL and ACES they are 0 or whole 5 cm grid steps
    (0.050, 0.071 = 5 cm * sqrt(2), 0.100, 0.112 m, ...): the relations' translation has a
    5 cm resolution, so an estimate that is exactly right is ~0.019 m from them on average
    (a point uniform in a 5 cm cell is 0.0191 m from its centre)."""
    from collections import Counter

    from perception.evaluation import match_stamps
    from perception.geometry import Pose2
    from perception.logs import read_carmen
    from perception.offline_slam import log_stamps
    from perception.trajectory_io import read_relations

    lg = read_carmen(log)
    stamps, _ = log_stamps(log, lg.scans)
    rel = read_relations(relations)
    i1 = match_stamps(stamps, np.array([r.stamp1_s for r in rel]), 1e-3)
    i2 = match_stamps(stamps, np.array([r.stamp2_s for r in rel]), 1e-3)
    poses = lg.poses_array()
    steps: Counter[float] = Counter()
    for r, a, b in zip(rel, i1, i2, strict=True):
        if a < 0 or b < 0 or r.stamp2_s - r.stamp1_s >= 2.0:
            continue
        o = Pose2.from_array(poses[a]).between(Pose2.from_array(poses[b]))
        steps[round(float(np.hypot(r.delta.x - o.x, r.delta.y - o.y)), 3)] += 1
    n = sum(steps.values())
    return {
        "short_relations": n,
        "odometry_translation_exactly": steps.get(0.0, 0),
        "most_common_offsets_m": [[k, v] for k, v in steps.most_common(8)],
    }


def check(directory: Path) -> dict:
    """``ariadne check`` of a built map (keyframe scans at their SLAM poses)."""
    out = ariadne("check", str(directory), "--max-range", "8", "--json")
    keys = ("consistent", "scans", "pairs_tested", "pairs_failed", "inconsistent_scans")
    return {k: out[k] for k in keys}


def reference_check(directory: Path, raw_log: Path, corrected_log: Path) -> dict:
    """The consistency test with the built map's keyframes at reference poses."""
    from scipy.spatial import cKDTree

    from perception.config import ConsistencyConfig
    from perception.consistency import check_consistency
    from perception.evaluation import match_stamps
    from perception.geometry import Pose2
    from perception.keyframes import KeyframeStore
    from perception.logs import read_carmen
    from perception.scan_matching import MatchTarget, icp_2d, scan_points, voxel_thin

    raw, cor = read_carmen(raw_log), read_carmen(corrected_log)
    rs = raw.stamps()
    ri = match_stamps(rs, cor.stamps(), 0.06)  # raw index of each corrected scan
    ok = ri >= 0
    cpose = cor.poses_array()[ok]
    ri = ri[ok]
    raw_pose = raw.poses_array()
    corrected_points = voxel_thin(
        np.concatenate([r.pose.transform_points(scan_points(r.scan, 10.0)) for r in cor.scans]),
        0.05,
    )
    tree = cKDTree(corrected_points)
    kfs = list(KeyframeStore.open(directory))
    kraw = match_stamps(rs, np.array([k.stamp_s for k in kfs]), 1e-4)
    ref = np.zeros((len(kfs), 3))
    fitness = np.zeros(len(kfs))
    for n, k in enumerate(kfs):
        m = int(np.argmin(np.abs(ri - kraw[n])))  # nearest corrected scan in the log
        start = Pose2.from_array(cpose[m]) @ Pose2.from_array(raw_pose[ri[m]]).between(
            Pose2.from_array(raw_pose[kraw[n]])
        )
        near = corrected_points[tree.query_ball_point([start.x, start.y], 12.0)]
        res = icp_2d(
            voxel_thin(scan_points(k.scan, 10.0), 0.05), MatchTarget.build(near), start,
            0.3, 30, 0.1, 0.05, gate_steps=10,
        )  # fmt: skip
        ref[n], fitness[n] = res.T_target_source.as_array(), res.fitness
    odom = np.array([k.T_odom_base.as_array() for k in kfs])
    r = check_consistency(
        ref, [k.scan for k in kfs], odom, ConsistencyConfig(max_range_m=8.0),
        ids=[k.id for k in kfs],
    )  # fmt: skip
    return {
        "consistent": r.consistent,
        "scans": r.scans,
        "pairs_tested": r.pairs_tested,
        "pairs_failed": r.pairs_failed,
        "inconsistent_scans": r.inconsistent_scans,
        "registration_fitness_median": float(np.median(fitness)),
    }


def transient_filter_check(directory: Path) -> dict:
    """The consistency test after ``perception.transients`` on the stored keyframe scans."""
    from perception.config import ConsistencyConfig, TransientFilterConfig
    from perception.consistency import check_consistency
    from perception.keyframes import KeyframeStore
    from perception.transients import remove_transient_points

    kfs = list(KeyframeStore.open(directory))
    P = np.array([k.T_map_base.as_array() for k in kfs])
    cfg = TransientFilterConfig()
    scans, removed = remove_transient_points(
        P, [k.scan for k in kfs], np.array([k.stamp_s for k in kfs]), cfg
    )
    odom = np.array([k.T_odom_base.as_array() for k in kfs])
    res = check_consistency(
        P, scans, odom, ConsistencyConfig(max_range_m=cfg.max_range_m), ids=[k.id for k in kfs]
    )
    return {
        "points_removed": int(removed.sum()),
        "consistent": res.consistent,
        "scans": res.scans,
        "pairs_tested": res.pairs_tested,
        "pairs_failed": res.pairs_failed,
        "inconsistent_scans": res.inconsistent_scans,
    }


PERTURBATIONS = ("half_beams", "fov135", "odom_noise", "half_rate")


def perturbed_build(name: str, kind: str, relations: Path, out: Path) -> dict[str, Any]:
    """Map build of ``DATA/name.clf.bz2`` perturbed by ``kind`` (module docstring): RPE
    against ``relations`` and the consistency test, as `OfflineSlam` (map build) runs them."""
    import math
    import time

    from perception.config import ConsistencyConfig, MappingConfig, SlamConfig
    from perception.evaluation import relative_pose_error
    from perception.geometry import Pose2
    from perception.logs import read_carmen
    from perception.observation import LaserScan, Observation
    from perception.offline_slam import OfflineSlam, log_stamps
    from perception.trajectory_io import read_relations, read_tum

    path = DATA / f"{name}.clf.bz2"
    recs = read_carmen(path).scans
    stamps, _ = log_stamps(path, recs)
    rng = np.random.default_rng(7)
    run = OfflineSlam(out, MappingConfig(use_octomap=False), SlamConfig())
    t0 = time.process_time()
    odo: Pose2 | None = None
    prev: Pose2 | None = None
    for i in range(0, len(recs), 2 if kind == "half_rate" else 1):
        r = recs[i]
        scan, pose = r.scan, r.pose
        if kind == "half_beams":
            scan = LaserScan(
                scan.angles_rad[::2].copy(), scan.ranges_m[::2].copy(),
                scan.range_min_m, scan.range_max_m,
            )  # fmt: skip
        elif kind == "fov135":
            keep = np.abs(scan.angles_rad) <= math.radians(67.5)
            scan = LaserScan(
                scan.angles_rad[keep].copy(), scan.ranges_m[keep].copy(),
                scan.range_min_m, scan.range_max_m,
            )  # fmt: skip
        elif kind == "odom_noise":
            if prev is None or odo is None:
                odo = pose
            else:
                d = prev.between(pose)
                dist = math.hypot(d.x, d.y)
                s = max(dist, 1e-3) ** 0.5
                odo = odo @ Pose2(
                    d.x + rng.normal(0, 0.02 * s),
                    d.y + rng.normal(0, 0.02 * s),
                    d.theta + rng.normal(0, 0.02 * s) + 0.02 * dist,
                )
            prev, pose = pose, odo
        run.add(Observation(r.stamp_s, pose, scan=scan), float(stamps[i]))
    run.finish()
    run.write(final=True)
    checked = run.consistency(ConsistencyConfig())
    rpe = relative_pose_error(read_tum(out / "trajectory.tum"), read_relations(relations))
    return {
        "log": name,
        "perturbation": kind,
        "rpe_m": round(rpe.translational_error_mean_m, 4),
        "relations_used": rpe.relations_used,
        "consistent": checked.consistent,
        "pairs_failed": checked.pairs_failed,
        "pairs_tested": checked.pairs_tested,
        "inconsistent_scans": checked.inconsistent_scans,
        "keyframes": len(run.world.keyframes),
        "loop_closures": run.world.slam.stats.loop_closures_accepted,
        "cpu_s": round(time.process_time() - t0, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "carmen")
    ap.add_argument("--only", choices=["aces", "fr079"])
    ap.add_argument("--transient", action="store_true", help="also re-apply the transient filter")
    ap.add_argument(
        "--relation-steps",
        action="store_true",
        help="only: the published relations against the logs' odometry (relation_steps)",
    )
    ap.add_argument(
        "--perturb",
        metavar="LOGS",
        help="only: perturbed builds of these logs (comma-separated: aces, fr079, mit-csail)",
    )
    args = ap.parse_args()
    report: dict[str, dict[str, Any]] = {}
    if args.perturb:
        rows = []
        for name in args.perturb.split(","):
            rel = DATA / f"{name}.relations"
            if name == "fr079":
                rel = args.out / "fr079" / "fr079.relations"
                if not rel.exists():
                    sys.exit(f"{rel} missing: run --only fr079 --out {args.out} first")
            for kind in PERTURBATIONS:
                row = perturbed_build(name, kind, rel, args.out / "perturbed" / f"{name}_{kind}")
                print(json.dumps(row), flush=True)
                rows.append(row)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "perturbed.json").write_text(json.dumps(rows, indent=1))
        return
    if args.relation_steps:
        for name in ("mit-csail", "aces"):
            report[name] = relation_steps(DATA / f"{name}.clf.bz2", DATA / f"{name}.relations")
        print(json.dumps(report, indent=1))
        return
    if args.only in (None, "aces"):
        d = args.out / "aces"
        built = ariadne("map", "build", str(DATA / "aces.clf.bz2"), "--out", str(d), "--json")
        rel = str(DATA / "aces.relations")
        report["aces"] = {
            "build": built,
            "slam": ariadne("map", "evaluate", str(d / "trajectory.tum"), rel, "--json"),
            "odometry": ariadne("map", "evaluate", str(d / "odometry.tum"), rel, "--json"),
            "consistency": check(d),
            "consistency_at_reference_poses": reference_check(
                d, DATA / "aces.clf.bz2", DATA / "aces-corrected.log.gz"
            ),
        }
        if args.transient:
            report["aces"]["consistency_transient_filter"] = transient_filter_check(d)
        print(json.dumps(report["aces"], indent=1), flush=True)
    if args.only in (None, "fr079"):
        d = args.out / "fr079"
        built = ariadne("map", "build", str(DATA / "fr079.clf.bz2"), "--out", str(d), "--json")
        rel_fr = corrected_relations(
            DATA / "freiburg-079-corrected.log.gz", d, d / "fr079.relations"
        )
        report["fr079"] = {
            "build": built,
            "reference": "relations from freiburg-079-corrected.log.gz (1 s and 10 s pairs)",
            "slam": ariadne("map", "evaluate", str(d / "trajectory.tum"), str(rel_fr), "--json"),
            "odometry": ariadne("map", "evaluate", str(d / "odometry.tum"), str(rel_fr), "--json"),
            "consistency": check(d),
            "consistency_at_reference_poses": reference_check(
                d, DATA / "fr079.clf.bz2", DATA / "freiburg-079-corrected.log.gz"
            ),
        }
        if args.transient:
            report["fr079"]["consistency_transient_filter"] = transient_filter_check(d)
        print(json.dumps(report["fr079"], indent=1), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
