"""Issue 7 acceptance sweep: `office`, sonar ring only, map consistency over many seeds.

Usage: .venv/bin/python scripts/sonar_office_sweep.py [--seeds 1-10] [--set KEY=VALUE ...]
       [--cache DIR] [--verbose]

Drives exactly what tests/mission/test_calibrate_office_sonar.py drives (synchro drive, sonar
ring only, path follower on the ground truth around the office loop and back into the known
bottom corridor) and prints per seed: the inconsistent keyframe scans (Mazuran consistency
test, default `ConsistencyConfig`) of the map built with raw odometry, calibrated odometry
and calibrated odometry + map matching (the shipped `configs/sonar-map-matching.yaml`, overridable with
``--set``, e.g. ``--set search_xy_m=1.0``), the position error against the ground truth
(mean / max over all steps, final) of calibrated odometry and of map matching, the final
heading error, and the corrections applied. Acceptance (issue 7): calibrated + matching
consistent, raw inconsistent. ``--cache DIR`` keeps the simulated drives (pickles) so
parameter sweeps do not re-simulate.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.trials.sonar import CALIBRATION, drive_office_loop, keyframe_scans, sonar_matching
from perception.config import ConsistencyConfig
from perception.consistency import check_consistency
from perception.geometry import normalize_angle, poses_to_array
from perception.map_matching import match_sequence
from perception.odometry import CorrectedOdometry

SONAR_MATCHING = sonar_matching(Path(__file__).resolve().parents[1] / "configs")


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def _drive(seed: int, cache: Path | None):  # type: ignore[no-untyped-def]
    if cache is None:
        return drive_office_loop(seed)
    path = cache / f"office_sonar_seed{seed}.pkl"
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    data = drive_office_loop(seed)
    cache.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        pickle.dump(data, f)
    return data


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="MapMatchingConfig override, e.g. search_xy_m=1.0")  # fmt: skip
    ap.add_argument("--cache", type=Path, default=None, help="keep simulated drives here")
    ap.add_argument("--verbose", action="store_true", help="print the match reasons")
    args = ap.parse_args()
    over = {k: yaml.safe_load(v) for k, _, v in (s.partition("=") for s in args.set)}
    cfg = SONAR_MATCHING.model_copy(update=over) if over else SONAR_MATCHING
    cc = ConsistencyConfig()
    print(f"calibration A = {CALIBRATION.amplitude_per_m} 1/m, B = {CALIBRATION.phase_rad} rad;"
          f" map matching overrides {over or 'none'}")  # fmt: skip
    print(f"{'seed':>4s} {'raw':>4s} {'cal':>4s} {'mm':>4s} | {'cal err mean/max/final m':>24s}"
          f" | {'mm err mean/max/final m':>23s} {'mm dth deg':>10s} | {'applied':>7s}"
          f" {'mm cpu s':>8s}")  # fmt: skip
    ok = 0
    rows = []
    for seed in _seeds(args.seeds):
        odom, sonar, truth = _drive(seed, args.cache)
        steps, scans = keyframe_scans(odom, sonar)
        calibrated = CorrectedOdometry(CALIBRATION).correct_trajectory(odom)
        t0 = time.process_time()
        matched, matcher = match_sequence(odom, sonar, cfg, CALIBRATION)
        cpu = time.process_time() - t0
        raw_k = poses_to_array([odom[i] for i in steps])
        cal_k = poses_to_array([calibrated[i] for i in steps])
        n_raw = len(check_consistency(raw_k, scans, raw_k, cc).inconsistent_scans)
        n_cal = len(check_consistency(cal_k, scans, cal_k, cc).inconsistent_scans)
        mm = check_consistency(matched[steps], scans, cal_k, cc)
        n_mm = len(mm.inconsistent_scans)
        tr = poses_to_array(truth)
        e_cal = np.hypot(*(poses_to_array(calibrated)[:, :2] - tr[:, :2]).T)
        e_mm = np.hypot(*(matched[:, :2] - tr[:, :2]).T)
        dth = math.degrees(normalize_angle(matched[-1, 2] - tr[-1, 2]))
        applied = sum(r.applied for r in matcher.results)
        ok += mm.consistent
        rows.append((n_raw, n_cal, n_mm, e_mm.max()))
        print(f"{seed:4d} {n_raw:4d} {n_cal:4d} {n_mm:4d} | {e_cal.mean():7.2f} {e_cal.max():7.2f}"
              f" {e_cal[-1]:8.2f} | {e_mm.mean():7.2f} {e_mm.max():7.2f} {e_mm[-1]:7.2f}"
              f" {dth:+10.1f} | {applied:3d}/{len(matcher.results):3d} {cpu:8.1f}",
              flush=True)  # fmt: skip
        if args.verbose:
            reasons: dict[str, int] = {}
            for r in matcher.results:
                reasons[r.reason] = reasons.get(r.reason, 0) + 1
            print("     ", reasons)
    n = len(rows)
    print(f"calibrated + map matching consistent on {ok}/{n} seeds; raw inconsistent on "
          f"{sum(r[0] > 0 for r in rows)}/{n}; calibrated alone consistent on "
          f"{sum(r[1] == 0 for r in rows)}/{n}; worst map-matching position error "
          f"{max(r[3] for r in rows):.2f} m")  # fmt: skip


if __name__ == "__main__":
    main()
