"""The incremental back end's short cuts keep the estimate it would otherwise give (issue 16
speed): a leaf update reads only the new node's pose, and the map of a held place is kept
while its nodes stand.
"""

from __future__ import annotations

import numpy as np
import pytest

from perception.config import SlamConfig
from perception.geometry import Pose2
from perception.slam import PoseGraphSlam
from tests.perception.synthetic_world import ring_keyframes


@pytest.fixture(scope="module")
def keyframes() -> list[tuple[Pose2, np.ndarray]]:
    """(odometry, scan points) of the keyframes of one noisy lap and a half of the ring."""
    out = ring_keyframes(laps=1.5)
    assert len(out) > 100
    return out


def test_a_leaf_update_leaves_the_older_nodes_where_the_full_estimate_has_them(
    keyframes: list[tuple[Pose2, np.ndarray]],
) -> None:
    """After every keyframe the poses SLAM holds are iSAM2's whole estimate: where the
    update only added the new node (`PoseGraphSlam._leaf_update`), reading that node alone
    gives the others as the full read would, to iSAM2's wildfire threshold (1e-3)."""
    import gtsam

    # every keyframe updated at once (no loop-closure batching: `test_slam_batching`)
    slam = PoseGraphSlam(SlamConfig(loop_closure_batch_keyframes=0))
    worst = 0.0
    for odom, pts in keyframes:
        slam.add_keyframe(odom, pts)
        assert slam._isam is not None
        full = np.asarray(gtsam.utilities.extractPose2(slam._isam.calculateEstimate()))
        d = slam.poses() - full.reshape(-1, 3)
        worst = max(worst, float(np.abs(d).max()))
    assert slam.stats.loop_closures_accepted > 5  # the lap closes
    assert slam.stats.estimate_reads_leaf > 0.5 * len(keyframes)
    assert worst < 1e-3  # measured 0 (a leaf update moves no older node's delta)


def test_a_held_place_s_map_is_kept_while_its_nodes_stand(
    keyframes: list[tuple[Pose2, np.ndarray]],
) -> None:
    slam = PoseGraphSlam(SlamConfig(loop_closure=False))
    for odom, pts in keyframes[:40]:
        slam.add_keyframe(odom, pts)
    nodes = list(range(10, 21))
    tgt, target = slam._held_target(nodes)
    np.testing.assert_array_equal(tgt, slam._local_points(nodes, Pose2.identity()))
    assert slam._held_target(nodes)[1] is target  # unchanged poses: the same map
    slam._poses[15, 0] += 0.01  # a node moved (a loop closure would): built again
    tgt2, target2 = slam._held_target(nodes)
    assert target2 is not target
    np.testing.assert_array_equal(tgt2, slam._local_points(nodes, Pose2.identity()))
