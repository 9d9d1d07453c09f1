"""Per-scan work bounded where the graph already holds the place (issue 16): a failed
localization is not retried until the robot has moved on (`SlamConfig.revisit_retry_m`), and a
loop-closure pair whose verification found little overlap is not verified again from the next
keyframes while the estimate stands (`SlamConfig.loop_closure_retry_fitness`). Both skip work
whose answer is known; the graph and the estimate must stay as good (ground truth)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from perception.config import MappingConfig, SlamConfig
from perception.evaluation import absolute_trajectory_error
from perception.geometry import poses_to_array
from perception.world_model import WorldModel
from tests.perception.test_revisits import LAPS, _door_drive


def _door_run(**slam: Any) -> tuple[WorldModel, float, float]:
    truth, obs = _door_drive(LAPS)
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False),
        slam=SlamConfig(revisit_min_keyframes=0, **slam),
    )
    est = []
    for o in obs:
        wm.update(o)
        est.append(wm.pose())
    e = absolute_trajectory_error(poses_to_array(est), poses_to_array(truth))
    return wm, e.mean_m, e.max_m


@pytest.fixture(scope="module")
def door_retry() -> tuple[WorldModel, float, float]:
    return _door_run()  # revisit_retry_m at its default (1 m)


@pytest.fixture(scope="module")
def door_every_keyframe() -> tuple[WorldModel, float, float]:
    return _door_run(revisit_retry_m=0.0)


def test_a_failed_localization_is_not_retried_until_the_robot_moved_on(
    door_retry: Any, door_every_keyframe: Any
) -> None:
    """The ring with a door opened after the first lap: the scans that see through the door
    cannot be held (`test_revisits`). Tried at every keyframe, 64 of 210 attempts fail there
    (measured); with the 1 m budget 16 of 162 fail and 48 are not tried. The same places are
    held (146 localizations, 155 keyframes either way) and the estimate is the same against
    ground truth (ATE 0.004 m mean, 0.017 m max, both)."""
    wm, mean_m, max_m = door_retry
    wm0, mean0_m, max0_m = door_every_keyframe
    st, st0 = wm.slam.stats, wm0.slam.stats
    failed = st.revisit_tries - st.revisits
    failed0 = st0.revisit_tries - st0.revisits
    assert st.revisit_rejections.get("retry", 0) > 30 and "retry" not in st0.revisit_rejections
    assert failed0 > 50 and failed < 0.4 * failed0
    assert st.revisits >= st0.revisits - 2
    assert abs(len(wm.keyframes) - len(wm0.keyframes)) <= 2
    assert mean_m < 0.01 and max_m < 0.05
    assert mean_m <= mean0_m + 0.002 and max_m <= max0_m + 0.01


@pytest.mark.slow
def test_a_place_pair_that_barely_overlapped_is_not_verified_again(
    data_dir: Path, tmp_path: Path
) -> None:
    """ACES (Kümmerle et al. 2009 data), the first 8,000 log lines (3,993 scans, 752
    keyframes, the start of its revisits): with the budget the online pass skips the
    verifications of pairs next to one that held less than 35 % of the scan (measured 64 ->
    49 rejected) and closes the same loops (21), at the same relative-pose error against
    the published relations (0.0317 m both)."""
    from perception.evaluation import relative_pose_error
    from perception.offline_slam import build_map_from_log
    from perception.trajectory_io import read_relations, read_tum
    from tests.perception.test_slam import _log_head

    carmen = data_dir / "carmen"
    head = _log_head(carmen / "aces.clf.bz2", 8000, tmp_path)
    rels = read_relations(carmen / "aces.relations")
    out = {}
    for fitness in (0.0, SlamConfig().loop_closure_retry_fitness):
        built = build_map_from_log(
            head, tmp_path / str(fitness), slam=SlamConfig(loop_closure_retry_fitness=fitness)
        )
        rpe = relative_pose_error(read_tum(tmp_path / str(fitness) / "trajectory.tum"), rels)
        assert rpe.relations_used > 500
        out[fitness] = (built, rpe.translational_error_mean_m)
    (every, every_m), (budget, budget_m) = out.values()
    assert budget.loop_closures_rejected <= every.loop_closures_rejected - 10
    assert budget.loop_closures_accepted >= every.loop_closures_accepted - 1
    assert budget.keyframes == every.keyframes
    assert every_m <= 0.04 and budget_m <= every_m + 0.002
