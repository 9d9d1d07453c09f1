"""The offline pipeline's trajectory (`perception.offline_slam.OfflineSlam`) where the graph
already holds the place: the observations localized against older nodes (the revisit rule,
`PoseGraphSlam.localize`) make no keyframe, and their rows follow the node they were
localized against, not the odometry since the last keyframe."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.config import MappingConfig, SlamConfig
from perception.evaluation import absolute_trajectory_error
from perception.geometry import poses_to_array
from perception.offline_slam import OfflineSlam
from tests.perception.synthetic_world import drive


def test_rows_of_a_held_place_follow_the_node(tmp_path: Path) -> None:
    truth, obs = drive(np.random.default_rng(3), laps=2.2)
    run = OfflineSlam(
        tmp_path,
        MappingConfig(use_octomap=False),
        SlamConfig(revisit_skip=True, revisit_min_keyframes=0),
    )
    for o in obs:
        run.add(o, o.stamp_s)
    run.finish()
    assert run.world.stats.revisits > 20  # the second lap is mostly held
    held = np.array([h is not None for h in run._held])
    assert held.sum() > 0.3 * len(obs)
    T = poses_to_array(truth)
    for register in (False, True):
        est = run.corrected(register=register)
        ate = absolute_trajectory_error(est, T)
        err_held = absolute_trajectory_error(est[held], T[held])
        # measured 0.004 m (0.002 m registered); composing the odometry since the last
        # keyframe instead, as before: 1.2 m (1.6 m on the held rows)
        assert ate.rmse_m <= 0.03 and err_held.rmse_m <= 0.03, (register, ate, err_held)
