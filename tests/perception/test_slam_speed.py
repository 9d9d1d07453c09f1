"""Speed changes of the SLAM front end that must not change a bit of its results (issue 16:
FR079's late tenths, where revisits gather 60-node maps and loop closures try 4-5
candidates a keyframe): the local maps composed without a `Pose2` per node, and the voxel
keys sorted by a radix sort instead of NumPy's timsort."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import SlamConfig
from perception.geometry import Pose2
from perception.scan_matching import _stable_argsort, voxel_thin
from perception.slam import PoseGraphSlam


@pytest.mark.parametrize("n", [0, 1, 2, 7, 300, 20_000])
@pytest.mark.parametrize("top", [1, 2, 2047, 2048, 4_000_000, 2**40, 2**62])
def test_stable_argsort_is_numpys(rng: np.random.Generator, n: int, top: int) -> None:
    """The one stable order (ties by index), for every key range: one digit of 11 bits,
    a key just past it, the 2-3 digits of a local map's voxel keys, and 63-bit keys."""
    keys = rng.integers(0, top, n).astype(np.int64)
    np.testing.assert_array_equal(_stable_argsort(keys), np.argsort(keys, kind="stable"))


def test_voxel_thin_keeps_timsorts_cell_order(rng: np.random.Generator) -> None:
    """A 60-scan local map's worth of points (many per 5 cm cell): the cell means in
    the order NumPy's stable argsort put them, to the bit."""
    pts = np.cumsum(rng.normal(0.0, 0.03, size=(18_000, 2)), axis=0)
    keys = np.floor(pts / 0.05).astype(np.int64)
    span = int(keys[:, 1].max() - keys[:, 1].min()) + 1
    flat = (keys[:, 0] - keys[:, 0].min()) * span + (keys[:, 1] - keys[:, 1].min())
    order = np.argsort(flat, kind="stable")
    cells, first = np.unique(flat[order], return_index=True)
    ends = [*first[1:], len(flat)]
    want = np.array([pts[order[a:b]].sum(axis=0) for a, b in zip(first, ends, strict=True)])
    want /= np.diff([*first, len(flat)])[:, None]
    got = voxel_thin(pts, 0.05)
    assert got.shape == (len(cells), 2) and len(cells) > 2_000
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)  # sums in another order: ulps


def test_local_points_are_the_per_node_transforms(rng: np.random.Generator) -> None:
    """`PoseGraphSlam._local_points` is the nodes' points moved by ``frame^-1 @ pose(n)``
    (`Pose2`'s composition and heading normalisation, node by node) and thinned, to the
    bit, with headings beyond +-pi in the estimate and a frame turned past pi."""
    slam = PoseGraphSlam(SlamConfig())
    n = 60
    slam._poses = np.column_stack(
        [rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-7.0, 7.0, n)]
    )
    slam._points = [rng.uniform(-8, 8, size=(int(m), 2)).astype(np.float32) for m in
                    rng.integers(50, 400, n)]  # fmt: skip
    nodes = sorted(rng.choice(n, size=40, replace=False).tolist())
    for frame in (Pose2.identity(), Pose2(3.0, -1.5, 3.1), Pose2(-0.2, 4.0, -2.9)):
        inv = frame.inverse()
        moved = [
            (inv @ Pose2.from_array(slam._poses[k])).transform_points(
                slam._points[k].astype(np.float64)
            )
            for k in nodes
        ]
        want = voxel_thin(np.concatenate(moved), slam.config.scan_voxel_m)
        got = slam._local_points(nodes, frame)
        assert got.shape == want.shape and got.shape[0] > 1_000
        np.testing.assert_array_equal(got, want)
    assert slam._local_points([], Pose2.identity()).shape == (0, 2)
    assert math.isfinite(float(slam._local_points(range(3), Pose2.identity()).sum()))
