"""Pose2 and SE(3)<->SE(2) invariants, with hypothesis."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from perception.geometry import (
    Pose2,
    normalize_angle,
    normalize_angles,
    poses_from_array,
    se2_to_se3,
    se3_to_se2,
)

coord = st.floats(min_value=-100, max_value=100, allow_nan=False)
angle = st.floats(min_value=-10, max_value=10, allow_nan=False)
poses = st.builds(Pose2, coord, coord, angle)


@given(poses)
def test_inverse_composes_to_identity(p: Pose2) -> None:
    assert (p @ p.inverse()).is_close(Pose2.identity(), 1e-9, 1e-9)
    assert (p.inverse() @ p).is_close(Pose2.identity(), 1e-9, 1e-9)
    assert np.allclose(p.inverse().as_matrix() @ p.as_matrix(), np.eye(3), atol=1e-9)


@given(poses, poses, poses)
def test_composition_is_associative(a: Pose2, b: Pose2, c: Pose2) -> None:
    assert ((a @ b) @ c).is_close(a @ (b @ c), 1e-7, 1e-9)


@given(poses, poses)
def test_compose_matches_matrix_product(a: Pose2, b: Pose2) -> None:
    assert np.allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-7)


@given(poses, st.floats(min_value=-5, max_value=5, allow_nan=False))
def test_se2_se3_round_trip(p: Pose2, z: float) -> None:
    assert se3_to_se2(se2_to_se3(p, z)).is_close(p, 1e-9, 1e-9)
    assert se2_to_se3(p, z)[2, 3] == pytest.approx(z)


@given(poses)
def test_matrix_round_trip(p: Pose2) -> None:
    assert Pose2.from_matrix(p.as_matrix()).is_close(p, 1e-9, 1e-9)
    assert Pose2.from_array(p.as_array()).is_close(p, 0, 0)


@given(poses, poses)
def test_between_recovers_relative(a: Pose2, b: Pose2) -> None:
    assert (a @ a.between(b)).is_close(b, 1e-7, 1e-9)


@given(poses)
def test_transform_points_matches_matrix(p: Pose2) -> None:
    pts = np.array([[1.0, 2.0, 0.5], [-3.0, 0.25, -1.0], [0.0, 0.0, 0.0]])
    homog = np.column_stack([pts[:, :2], np.ones(3)])
    expected = (p.as_matrix() @ homog.T).T[:, :2]
    out = p.transform_points(pts)
    assert np.allclose(out[:, :2], expected, atol=1e-9)
    assert np.array_equal(out[:, 2], pts[:, 2])


def test_known_composition() -> None:
    # A quarter turn then one metre forward ends at (0, 1) facing +y.
    p = Pose2(0, 0, math.pi / 2) @ Pose2(1, 0, 0)
    assert p.is_close(Pose2(0, 1, math.pi / 2), 1e-12, 1e-12)


@given(angle)
def test_normalize_angle_range(a: float) -> None:
    w = normalize_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert float(normalize_angles(np.array([a]))[0]) == pytest.approx(w, abs=1e-9)


def test_pi_maps_to_pi() -> None:
    assert normalize_angle(-math.pi) == pytest.approx(math.pi)
    assert normalize_angle(math.pi) == pytest.approx(math.pi)
    assert float(normalize_angles(np.array([-math.pi]))[0]) == pytest.approx(math.pi)


def test_non_finite_pose_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        Pose2(float("nan"), 0, 0)


@given(poses, poses)
def test_composed_poses_equal_validated_ones_bit_for_bit(a: Pose2, b: Pose2) -> None:
    """Composition and inversion skip the constructor's checks, not its normalisation:
    the fields are those of a Pose2 built from the same arithmetic (frozen, hashable)."""
    c, s = math.cos(a.theta), math.sin(a.theta)
    ab = Pose2(a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, a.theta + b.theta)
    assert (a @ b) == ab and hash(a @ b) == hash(ab)
    inv = Pose2(-c * a.x - s * a.y, s * a.x - c * a.y, -a.theta)
    assert a.inverse() == inv
    assert -math.pi < (a @ b).theta <= math.pi
    assert Pose2.identity() == Pose2(0.0, 0.0, 0.0)


def test_poses_from_array_equal_from_array_and_reject_non_finite_rows() -> None:
    rng = np.random.default_rng(3)
    P = rng.uniform(-50, 50, (40, 3))
    P[::7, 2] = [math.pi, -math.pi, 7.0, -7.0, 3 * math.pi, 0.0]
    got = poses_from_array(P)
    assert got == [Pose2.from_array(row) for row in P]
    assert all(type(p.x) is float and type(p.theta) is float for p in got)
    assert poses_from_array(np.empty((0, 3))) == []
    P[5, 1] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        poses_from_array(P)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        poses_from_array(np.zeros((3, 2)))


def test_se3_projection_of_tilted_transform() -> None:
    # Small roll must not disturb the yaw recovered from the rotated x axis.
    yaw, roll = 0.3, 0.05
    Rz = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    Rx = np.array(
        [[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]]
    )
    T = np.eye(4)
    T[:3, :3] = Rz @ Rx
    T[:3, 3] = [1.0, 2.0, 0.1]
    assert se3_to_se2(T).is_close(Pose2(1.0, 2.0, yaw), 1e-12, 1e-12)


def test_projection_on_segments_and_polyline_distance() -> None:
    from perception.geometry import distance_to_polyline, project_on_segments

    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    pts = np.array([[5.0, 3.0], [-4.0, 3.0], [12.0, 0.0], [11.0, 4.0], [10.0, 9.0]])
    np.testing.assert_allclose(distance_to_polyline(pts, path), [3.0, 5.0, 2.0, 1.0, 4.0])
    near = project_on_segments(pts, path[:-1], path[1:])
    np.testing.assert_array_equal(near.segment, [0, 0, 0, 1, 1])
    np.testing.assert_allclose(near.t, [0.5, 0.0, 1.0, 0.8, 1.0])
    np.testing.assert_allclose(near.along_m, [5.0, 0.0, 10.0, 4.0, 5.0])
    assert distance_to_polyline(pts[:2], path[:1]).tolist() == [pytest.approx(34**0.5), 5.0]
    assert np.isinf(distance_to_polyline(pts, np.zeros((0, 2)))).all()
    # a zero-length segment is its point; many points (several chunks) as one by one
    rng = np.random.default_rng(4)
    many = rng.uniform(-5, 15, (3000, 2))
    zig = np.r_[path, path[-1:], rng.uniform(0, 10, (700, 2))]
    whole = distance_to_polyline(many, zig)
    one = np.array([distance_to_polyline(q, zig)[0] for q in many[:50]])
    np.testing.assert_array_equal(whole[:50], one)
    brute = np.min([np.hypot(*(many - v).T) for v in zig], axis=0)  # vertices only: an upper bound
    assert (whole <= brute + 1e-12).all()


def test_pose3_matrix_round_trip_and_group_operations() -> None:
    from perception.geometry import Pose3, rotation_rpy, rpy_from_rotation

    rng = np.random.default_rng(3)
    for _ in range(50):
        a = Pose3(*rng.uniform(-3, 3, 3), *rng.uniform(-1.2, 1.2, 3))
        b = Pose3(*rng.uniform(-3, 3, 3), *rng.uniform(-1.2, 1.2, 3))
        assert np.allclose(Pose3.from_matrix(a.as_matrix()).as_array(), a.as_array(), atol=1e-9)
        assert np.allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-9)
        assert np.allclose((a @ a.inverse()).as_matrix(), np.eye(4), atol=1e-9)
        p = rng.normal(size=(5, 3))
        assert np.allclose(a.between(b).transform_points(p), a.inverse().transform_points(
            b.transform_points(p)), atol=1e-9)  # fmt: skip
        r = rotation_rpy(a.roll, a.pitch, a.yaw)
        assert np.allclose(rpy_from_rotation(r), (a.roll, a.pitch, a.yaw), atol=1e-9)


def test_pose3_conventions_and_the_flat_case() -> None:
    from perception.geometry import Pose3

    # nose up is negative pitch: the forward axis then points up
    up = Pose3(pitch=-0.3).rotation() @ np.array([1.0, 0.0, 0.0])
    assert up[2] == pytest.approx(np.sin(0.3))
    # positive roll lowers the right side: the left axis (+y) rises
    left = Pose3(roll=0.2).rotation() @ np.array([0.0, 1.0, 0.0])
    assert left[2] == pytest.approx(np.sin(0.2))
    # z = roll = pitch = 0: the same as the planar pose
    a2, b2 = Pose2(1.0, -2.0, 0.7), Pose2(-0.5, 0.3, -2.9)
    a3, b3 = Pose3.from_pose2(a2), Pose3.from_pose2(b2)
    assert (a3 @ b3).planar.is_close(a2 @ b2)
    assert a3.inverse().planar.is_close(a2.inverse())
    assert np.allclose(a3.as_matrix(), a2.as_matrix3d())
