"""The compiled voxel downsampling gives Open3D's ``voxel_down_sample`` points bit for bit:
as a set (`voxel_means`) and in Open3D's own order (`voxel_down_sample`)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.voxels import voxel_down_sample, voxel_means


def _open3d(points: np.ndarray, voxel_m: float) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pc.voxel_down_sample(voxel_m).points)


def _cloud(seed: int, n: int) -> np.ndarray:
    # a depth-like cloud at 0.1 m voxels: spread points, points exactly on voxel faces,
    # signed zeros, and minima of the three axes in one voxel or in different ones
    rng = np.random.default_rng(seed)
    return np.vstack(
        [
            rng.uniform([-4.0, -4.0, -0.02], [4.0, 4.0, 1.5], (n, 3)),
            np.round(rng.uniform(-2.0, 2.0, (n // 10, 3)), 1),
            [[-0.0, 0.0, -0.0], [0.0, -0.0, 0.0]],
            [[-4.5, -4.49, -0.05]] if seed % 2 else [[-4.5, 0.0, 0.0], [0.0, -4.6, 0.0]],
        ]
    )


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


@pytest.mark.parametrize(("seed", "n"), [(0, 5000), (1, 5000), (2, 300), (3, 30000)])
def test_voxel_downsampling_is_open3ds_bit_for_bit(seed: int, n: int) -> None:
    pts = _cloud(seed, n)
    for voxel in (0.1, 0.05, 0.25):
        ref = _open3d(pts, voxel)
        ours = voxel_means(pts, voxel)
        assert ours.shape == ref.shape
        assert np.array_equal(np.unique(_bits(ours), axis=0), np.unique(_bits(ref), axis=0))
        # ... and in Open3D's order, as a stored cloud needs it
        assert np.array_equal(_bits(voxel_down_sample(pts, voxel)), _bits(ref))
    f32 = pts.astype(np.float32).astype(np.float64)  # as the keyframe store stores them
    assert np.array_equal(_bits(voxel_down_sample(f32, 0.1)), _bits(_open3d(f32, 0.1)))
    assert np.array_equal(
        _bits(voxel_down_sample(pts, 0.1, float32=True)), _bits(_open3d(f32, 0.1))
    )


def test_edge_cases() -> None:
    assert voxel_means(np.zeros((0, 3)), 0.1).shape == (0, 3)
    assert voxel_down_sample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    one = np.array([[1.0, 2.0, 3.0]])
    assert np.array_equal(voxel_down_sample(one, 0.1), _open3d(one, 0.1))
    # a box of more voxels than the dense index holds: Open3D itself
    far = np.array([[0.0, 0.0, 0.0], [3000.0, 3000.0, 3000.0], [0.01, 0.0, 0.0]])
    assert np.array_equal(_bits(voxel_down_sample(far, 0.1)), _bits(_open3d(far, 0.1)))
    assert voxel_means(far, 0.1).shape == (2, 3)
    f32 = far.astype(np.float32).astype(np.float64)
    assert np.array_equal(_bits(voxel_down_sample(far, 0.1, True)), _bits(_open3d(f32, 0.1)))
