"""Issue 7 acceptance: in `office` with the sonar ring only, the map built with calibrated
odometry + map matching tests consistent where the raw-odometry map does not, on several
seeds (the full seed sweep is scripts/sonar_office_sweep.py).

The robot (synchro drive, sonar ring only) is driven around the office loop and back into
the known bottom corridor by a path follower fed with the ground truth (like the paper's
human-steered robot); estimation sees only odometry and sonar. Keyframe scans (every 0.5 m)
merge the sonar rings of +-6 readings around them by raw odometry (single 24-beam rings are
too sparse for the consistency test; the paper, too, does not trust single sonar scans), so
all variants test the same scans at different poses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mission.trials.sonar import CALIBRATION, drive_office_loop, keyframe_scans, sonar_matching
from perception.config import ConsistencyConfig
from perception.consistency import check_consistency
from perception.geometry import poses_to_array
from perception.map_matching import match_sequence
from perception.odometry import CorrectedOdometry

pytestmark = pytest.mark.slow

SONAR_MATCHING = sonar_matching(Path(__file__).resolve().parents[2] / "configs")


# seed 1 (the former single seed), 2 (a false 4-degree rotation at the first corner broke it
# before), 5 (the largest loop drift, 1.4 m), 7 (0.75 m drift, beyond a fixed 0.6 m window).
# All of seeds 1-10 (and 19 of 1-20) pass: scripts/sonar_office_sweep.py
@pytest.mark.parametrize("seed", [1, 2, 5, 7])
def test_office_sonar_map_is_consistent_with_calibration_and_map_matching(seed: int) -> None:
    odom, sonar, truth = drive_office_loop(seed=seed)
    steps, scans = keyframe_scans(odom, sonar)
    assert len(scans) > 150
    calibrated = CorrectedOdometry(CALIBRATION).correct_trajectory(odom)
    matched, matcher = match_sequence(odom, sonar, SONAR_MATCHING, CALIBRATION)
    raw_k = poses_to_array([odom[i] for i in steps])
    cal_k = poses_to_array([calibrated[i] for i in steps])
    cc = ConsistencyConfig()

    def check(poses_map: np.ndarray, poses_odom: np.ndarray):
        return check_consistency(poses_map, scans, poses_odom, cc)

    truth_r = check(poses_to_array([truth[i] for i in steps]), cal_k)
    raw_r = check(raw_k, raw_k)
    mm_r = check(matched[steps], cal_k)
    # measured (scripts/sonar_office_sweep.py, seeds 1-10): raw 54-65 inconsistent scans,
    # calibrated alone 2-129, calibrated + matching 0 on every seed (before: 0 on 4 seeds)
    assert truth_r.consistent
    assert not raw_r.consistent and len(raw_r.inconsistent_scans) > 20
    assert mm_r.consistent, mm_r.inconsistent_scans
    assert mm_r.pairs_tested > 1000
    assert sum(r.applied for r in matcher.results) > 20
    # pose error against the ground truth over the whole run (measured: calibrated max
    # 0.35-1.70 m, matching max 0.29-1.45 m — the loop drift before re-entry — final
    # 0.14-0.69 m; raw final 4-5 m)
    tr = poses_to_array(truth)
    err_mm = np.hypot(*(matched[:, :2] - tr[:, :2]).T)
    err_cal = np.hypot(*(poses_to_array(calibrated)[:, :2] - tr[:, :2]).T)
    assert err_mm.max() <= err_cal.max() + 0.05
    assert err_mm.mean() < err_cal.mean() + 0.02
    final_err = float(err_mm[-1])
    assert final_err < 1.0 < odom[-1].distance_to(truth[-1])
