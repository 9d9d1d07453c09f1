"""Loop closures batched into one iSAM2 update (issue 16 speed, `PoseGraphSlam._may_defer`):
a closure the estimate satisfies within its noise waits, with the keyframes after it, for one
update; one that pulls the estimate goes in at once; the estimate comes out as without
batching.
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
    """(odometry, scan points) of the keyframes of two noisy laps of the ring."""
    out = ring_keyframes(laps=2.0)
    assert len(out) > 150
    return out


def _run(keyframes: list[tuple[Pose2, np.ndarray]], batch: int) -> PoseGraphSlam:
    slam = PoseGraphSlam(SlamConfig(loop_closure_batch_keyframes=batch))
    for n, (odom, pts) in enumerate(keyframes):
        slam.add_keyframe(odom, pts)
        waiting = len(slam) - slam._n_good
        # at most `batch` keyframes wait, and only behind closures within their noise
        assert waiting < max(batch, 1), n
        pending = slam.edges[slam._n_committed :]
        assert all(slam._within_noise(e) for e in pending if e.kind == "loop_closure"), n
    return slam


def test_closures_within_their_noise_wait_for_one_update(
    keyframes: list[tuple[Pose2, np.ndarray]],
) -> None:
    at_once, batched = _run(keyframes, 0), _run(keyframes, 10)
    assert at_once.stats.updates_deferred == 0
    # the second lap closes the loop again and again, mostly where the estimate holds
    assert batched.stats.loop_closures_accepted > 10
    assert batched.stats.updates_deferred > 10
    # measured: 98 updates against 188, 11 whole-estimate reads against 50, 1,038 variables
    # re-eliminated against 2,122 (49 closures either way)
    assert batched.stats.isam2_updates < 0.7 * at_once.stats.isam2_updates
    assert batched.stats.estimate_reads_full < 0.5 * at_once.stats.estimate_reads_full
    # what is left waiting goes in with the final batch optimisation
    for slam in (at_once, batched):
        slam.optimize_batch()
        assert slam._n_committed == len(slam.edges) and slam._n_good == len(slam)
    # the same map: the same closures found (the decisions were made on an estimate off by
    # less than the closures' noise), the same optimum to millimetres
    assert batched.stats.loop_closures_accepted == pytest.approx(
        at_once.stats.loop_closures_accepted, abs=3
    )
    d = batched.poses() - at_once.poses()
    assert float(np.hypot(d[:, 0], d[:, 1]).max()) < 0.01  # measured 1.9 mm
