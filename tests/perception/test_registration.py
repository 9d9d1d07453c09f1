"""Guarded ICP (perception.registration) on synthetic scenes and real PCL / Kinect data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from perception.config import RegistrationConfig
from perception.errors import DataError
from perception.geometry import Pose2, se2_to_se3
from perception.registration import prepare_cloud, read_point_cloud, register


def _wall(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, n: int, h: float = 1.5):
    """n points on the vertical wall from a to b (x, y), heights in [0, h]."""
    t = rng.uniform(0, 1, n)[:, None]
    xy = a + t * (b - a)
    return np.column_stack([xy, rng.uniform(0.0, h, n)])


def _floor(rng: np.random.Generator, x0: float, x1: float, y0: float, y1: float, n: int):
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), np.zeros(n)])


def _room(rng: np.random.Generator) -> np.ndarray:
    """A room seen from the origin: back wall, two side walls, a box, the floor."""
    parts = [
        _wall(rng, np.array([4.0, -2.0]), np.array([4.0, 2.0]), 1500),
        _wall(rng, np.array([0.5, 2.0]), np.array([4.0, 2.0]), 1200),
        _wall(rng, np.array([0.5, -2.0]), np.array([4.0, -2.0]), 1200),
        _wall(rng, np.array([2.0, 0.5]), np.array([2.5, 0.9]), 300, h=0.6),
        _floor(rng, 0.5, 4.0, -2.0, 2.0, 1500),
    ]
    return np.vstack(parts)


def _corridor(rng: np.random.Generator) -> np.ndarray:
    """Two long parallel walls along x and the floor: x is unconstrained."""
    return np.vstack(
        [
            _wall(rng, np.array([0.5, 0.8]), np.array([4.5, 0.8]), 2000),
            _wall(rng, np.array([0.5, -0.8]), np.array([4.5, -0.8]), 2000),
            _floor(rng, 0.5, 4.5, -0.8, 0.8, 1500),
        ]
    )


def _view(points_world: np.ndarray, T_world_base: Pose2, rng, noise_m=0.005) -> np.ndarray:
    """The world points as seen from a base pose (base frame), with Gaussian noise."""
    p = T_world_base.inverse().transform_points(points_world)
    return p + rng.normal(0.0, noise_m, p.shape)


@pytest.mark.parametrize("method", ["point_to_plane", "gicp", "point_to_point"])
def test_recovers_known_planar_offset_from_odometry_guess(method: str) -> None:
    rng = np.random.default_rng(3)
    world = _room(rng)
    target_pose = Pose2(0.0, 0.0, 0.0)
    true_pose = Pose2(0.12, -0.07, math.radians(4.0))  # where the robot really is
    target = _view(world, target_pose, rng)
    source = _view(world, true_pose, rng)
    cfg = RegistrationConfig(method=method, max_iterations=50)  # GICP converges slower
    guess = Pose2(0.0, 0.0, 0.0)  # odometry thinks it arrived exactly
    res = register(source, target, se2_to_se3(guess), cfg)
    assert res.accepted, res.reason
    # within 1 cm and 0.3 deg of the true planar offset
    assert res.delta.distance_to(true_pose) < 0.01
    assert abs(res.delta.theta - true_pose.theta) < math.radians(0.3)
    assert res.fitness > 0.9 and res.inlier_rmse_m < 0.04  # 10 cm voxels: centroid offsets
    assert res.min_eigenvalue > cfg.min_information_eigenvalue
    assert res.correction.is_close(res.delta, 1e-9, 1e-9)  # guess was identity
    assert res.T_target_source.shape == (4, 4) and res.information.shape == (6, 6)


def test_featureless_corridor_is_rejected_by_information_check() -> None:
    rng = np.random.default_rng(4)
    world = _corridor(rng)
    target = _view(world, Pose2(), rng)
    source = _view(world, Pose2(0.2, 0.02, 0.01), rng)
    res = register(source, target, np.eye(4), RegistrationConfig())
    assert not res.accepted
    assert res.reason.startswith("degenerate")
    # fitness and RMSE alone would have let it through
    assert res.fitness > 0.9 and res.inlier_rmse_m < 0.05
    # the weak direction is the translation along the corridor (x)
    assert res.information[3, 3] < 0.01 * res.information[4, 4]


def test_corridor_partial_correction_fixes_lateral_and_heading_only() -> None:
    rng = np.random.default_rng(5)
    world = _corridor(rng)
    true_pose = Pose2(0.0, 0.06, math.radians(3.0))  # off-centre and turned, in the corridor
    target = _view(world, Pose2(), rng)
    source = _view(world, true_pose, rng)
    guess = Pose2(0.15, 0.0, 0.0)  # odometry: 15 cm further along, centred, straight
    res = register(source, target, se2_to_se3(guess), RegistrationConfig())
    assert res.reason.startswith("degenerate") and not res.accepted
    assert res.constrained_dofs == 2 and res.partial_delta is not None
    p = res.partial_delta
    # across the corridor and the heading come from the clouds (within 1 cm / 0.3 deg) ...
    assert p.y == pytest.approx(true_pose.y, abs=0.01)
    assert p.theta == pytest.approx(true_pose.theta, abs=math.radians(0.3))
    # ... the along-corridor position stays at the guess, whatever ICP slid to
    assert p.x == pytest.approx(guess.x, abs=0.01)


def test_partial_correction_is_the_full_one_in_a_room() -> None:
    from perception.registration import constrained_correction

    rng = np.random.default_rng(6)
    world = _room(rng)
    source = _view(world, Pose2(0.1, -0.05, 0.03), rng)
    target = _view(world, Pose2(), rng)
    res = register(source, target, np.eye(4), RegistrationConfig())
    assert res.accepted and res.constrained_dofs == 3 and res.partial_delta is None
    full, k = constrained_correction(
        Pose2(), res.delta, res.information, res.correspondences, 0.005
    )
    assert k == 3 and full.is_close(res.delta, 1e-9, 1e-9)


def test_large_correction_and_poor_overlap_are_rejected() -> None:
    rng = np.random.default_rng(5)
    world = _room(rng)
    target = _view(world, Pose2(), rng)
    source = _view(world, Pose2(0.3, 0.0, 0.0), rng)
    tight = RegistrationConfig(max_correction_m=0.1)
    res = register(source, target, np.eye(4), tight)
    assert not res.accepted and res.reason.startswith("correction")
    assert res.delta.x == pytest.approx(0.3, abs=0.02)  # result still reported
    # an unrelated cloud: nothing matches
    other = _view(_corridor(rng), Pose2(10.0, 10.0, 1.0), rng)
    res2 = register(other, target, np.eye(4), RegistrationConfig())
    assert not res2.accepted and "fitness" in res2.reason


def test_bad_input_is_rejected_or_skipped_with_reason() -> None:
    cfg = RegistrationConfig()
    with pytest.raises(DataError, match=r"shape \(N, 3\)"):
        register(np.zeros((10, 2)), np.zeros((10, 3)), np.eye(4), cfg)
    with pytest.raises(DataError, match="T_init"):
        register(np.zeros((10, 3)), np.zeros((10, 3)), np.full((4, 4), np.nan), cfg)
    res = register(np.zeros((0, 3)), np.ones((100, 3)), np.eye(4), cfg)
    assert not res.accepted and res.reason.startswith("too few points")
    rng = np.random.default_rng(6)
    room = _room(rng)
    dirty = np.vstack([room, np.full((50, 3), np.nan), np.full((5, 3), np.inf)])
    prepared = prepare_cloud(dirty, cfg)
    assert prepared.dropped_points == 55 and np.isfinite(prepared.points).all()


# --- real data ------------------------------------------------------------------------------


def _rot_deg(T: np.ndarray) -> float:
    c = np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return math.degrees(math.acos(c))


def test_kinect_consecutive_registrations_compose(data_dir: Path) -> None:
    """PCL's three consecutive Kinect frames (camera frame as recorded: z forward).

    T_21 ∘ T_10 must equal T_20 within 1 cm and 0.5 deg (issue 5 acceptance). Each pair
    starts from a perturbed guess (3 cm, 2 deg) so the test is not won by the identity.
    """
    frames = sorted((data_dir / "pointclouds").glob("frame_*.pcd"))
    assert len(frames) == 3
    cfg = RegistrationConfig(
        voxel_size_m=0.02,
        normal_radius_m=0.06,
        max_correspondence_m=0.06,
        kernel_scale_m=0.04,
        max_iterations=60,
        min_information_eigenvalue=0.0,
    )
    clouds = [prepare_cloud(read_point_cloud(f), cfg) for f in frames]
    assert all(c.dropped_points > 30_000 for c in clouds)  # organized: NaN where no depth
    c, s = math.cos(math.radians(2.0)), math.sin(math.radians(2.0))
    guess = np.array([[c, -s, 0, 0.03], [s, c, 0, -0.02], [0, 0, 1, 0.01], [0, 0, 0, 1.0]])
    r10 = register(clouds[0], clouds[1], guess, cfg)
    r21 = register(clouds[1], clouds[2], guess, cfg)
    r20 = register(clouds[0], clouds[2], guess, cfg)
    for r in (r10, r21, r20):
        assert r.accepted, r.reason
        assert r.fitness > 0.95 and r.inlier_rmse_m < 0.02
    E = np.linalg.inv(r20.T_target_source) @ r21.T_target_source @ r10.T_target_source
    assert np.linalg.norm(E[:3, 3]) < 0.01
    assert _rot_deg(E) < 0.5


def _pcl_fitness_score(source: np.ndarray, target: np.ndarray, T: np.ndarray) -> float:
    """PCL's Registration::getFitnessScore: mean squared nearest-neighbour distance, m^2."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(target).query(source @ T[:3, :3].T + T[:3, 3])
    return float(np.mean(d**2))


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane", "gicp"])
def test_bunny_pair_aligns_within_pcl_tolerance(data_dir: Path, method: str) -> None:
    """bun0 -> bun4 from the identity, as PCL's test/registration/test_registration.cpp.

    PCL asserts ``getFitnessScore() < 0.0001`` (m^2) for GeneralizedIterativeClosestPoint
    (0.001 / 0.005 for its other variants); we hold every method to the strictest, 1e-4.
    Its IterativeClosestPoint reference transform (kept in that file, tolerance 1e-3 per
    element) is reproduced by point-to-point ICP.
    """
    src = read_point_cloud(data_dir / "pointclouds" / "bun0.pcd")
    tgt = read_point_cloud(data_dir / "pointclouds" / "bun4.pcd")
    cfg = RegistrationConfig(
        method=method,
        voxel_size_m=0.0,
        normal_radius_m=0.02,
        normal_max_nn=10,
        max_correspondence_m=0.05,
        max_iterations=50,
        relative_fitness=1e-8,
        relative_rmse=1e-8,
        robust_kernel="none",
        min_information_eigenvalue=0.0,
        max_correction_m=1.0,
        max_correction_rad=math.pi,
    )
    assert _pcl_fitness_score(src, tgt, np.eye(4)) > 5e-4  # unaligned it fails the bound
    res = register(src, tgt, np.eye(4), cfg)
    assert res.accepted, res.reason
    assert _pcl_fitness_score(src, tgt, res.T_target_source) < 1e-4
    if method == "point_to_point":
        pcl_reference = np.array(
            [
                [0.8806, 0.036481287330389023, -0.4724, 0.03453],
                [-0.02354, 0.9992, 0.03326, -0.001519],
                [0.4732, -0.01817, 0.8808, 0.04116],
            ]
        )
        np.testing.assert_allclose(res.T_target_source[:3], pcl_reference, atol=1e-3)


def test_alignment_is_bit_identical_run_to_run() -> None:
    """Open3D's parallel sums vary in the last bits; `deterministic` (default) pins them."""
    import open3d as o3d

    rng = np.random.default_rng(8)
    world = _room(rng)
    source = _view(world, Pose2(0.1, -0.05, 0.03), rng)
    target = prepare_cloud(_view(world, Pose2(), rng), RegistrationConfig())
    threads = o3d.utility.get_max_threads()
    runs = [register(source, target, np.eye(4), RegistrationConfig()) for _ in range(4)]
    assert all(np.array_equal(r.T_target_source, runs[0].T_target_source) for r in runs)
    assert o3d.utility.get_max_threads() == threads  # restored for the ray casting
