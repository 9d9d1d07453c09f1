"""Message <-> numpy conversions (no DDS needed; the rclpy message classes only)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("sensor_msgs")

from mission.hardware.ros2_convert import (
    laserscan_msg_to_scan,
    make_odometry_msg,
    make_twist_msg,
    odometry_to_pose2,
    pointcloud2_to_xyz,
    quaternion_to_matrix,
    reexpress_scan,
    s_to_sec_nanosec,
    scan_plane_tilt_rad,
    scan_to_laserscan_msg,
    stamp_to_s,
    twist_to_velocity,
    xyz_to_pointcloud2,
    xyzrpy_to_matrix,
)
from perception.geometry import Pose2
from perception.observation import LaserScan


def test_pointcloud_round_trip_drops_non_finite(rng) -> None:
    pts = rng.uniform(-5, 5, (1000, 3))
    pts[10] = [np.nan, 0, 0]
    msg = xyz_to_pointcloud2(pts, "base_link", 12.25)
    assert msg.header.frame_id == "base_link" and stamp_to_s(msg.header.stamp) == 12.25
    out = pointcloud2_to_xyz(msg)
    assert out.shape == (999, 3)
    np.testing.assert_allclose(out, np.delete(pts, 10, axis=0), atol=1e-5)  # float32 on the wire


def _field(name: str, offset: int, datatype: int) -> SimpleNamespace:
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1)


def test_pointcloud_padded_organised_big_endian_float64() -> None:
    # 2 x 3 organised cloud, float64 big-endian x/y/z after an intensity field, rows padded.
    pts = np.arange(18, dtype=np.float64).reshape(6, 3)
    rec = np.zeros(6, dtype=[("i", ">f4"), ("pad", "V4"), ("x", ">f8"), ("y", ">f8"), ("z", ">f8")])
    rec["x"], rec["y"], rec["z"] = pts.T
    point_step = rec.dtype.itemsize  # 32
    rows = [rec[r * 3 : (r + 1) * 3].tobytes() + b"\0" * 8 for r in range(2)]
    msg = SimpleNamespace(
        fields=[
            _field("intensity", 0, 7),
            _field("x", 8, 8),
            _field("y", 16, 8),
            _field("z", 24, 8),
        ],
        is_bigendian=True,
        point_step=point_step,
        row_step=3 * point_step + 8,
        height=2,
        width=3,
        data=np.frombuffer(b"".join(rows), dtype=np.uint8),  # rosbags gives numpy arrays
    )
    np.testing.assert_array_equal(pointcloud2_to_xyz(msg), pts)


def test_pointcloud_errors() -> None:
    msg = xyz_to_pointcloud2(np.zeros((4, 3)), "b", 0.0)
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match="no field"):
        pointcloud2_to_xyz(msg)
    msg = xyz_to_pointcloud2(np.zeros((4, 3)), "b", 0.0)
    msg.width = 10
    with pytest.raises(ValueError, match="bytes"):
        pointcloud2_to_xyz(msg)


def test_laserscan_round_trip_and_no_returns() -> None:
    a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    r = np.full(360, 2.0)
    r[::7] = np.inf
    r[3] = 0.05  # below range_min
    scan = LaserScan(a, r, 0.1, 8.0)
    msg = scan_to_laserscan_msg(scan, "base_link", 3.5)
    back = laserscan_msg_to_scan(msg)
    np.testing.assert_allclose(back.angles_rad, a, atol=1e-6)
    assert np.array_equal(np.isinf(back.ranges_m), ~scan.valid_mask())
    np.testing.assert_allclose(back.ranges_m[scan.valid_mask()], 2.0)
    with pytest.raises(ValueError, match="evenly spaced"):
        scan_to_laserscan_msg(LaserScan(np.array([0.0, 0.1, 0.5]), np.ones(3), 0.1, 8.0), "b", 0.0)


def test_reexpress_scan_moves_endpoints() -> None:
    scan = LaserScan(np.array([0.0, math.pi / 2]), np.array([2.0, np.inf]), 0.1, 8.0)
    # Sensor 0.5 m ahead of the base, yawed +90 deg.
    T = xyzrpy_to_matrix([0.5, 0.0, 0.3, 0.0, 0.0, math.pi / 2])
    out = reexpress_scan(scan, T)
    pts = out.points()
    np.testing.assert_allclose(pts, [[0.5, 2.0]], atol=1e-12)
    # the no-return beam keeps its rotated bearing (pi/2 + pi/2 = pi)
    assert np.isinf(out.ranges_m).sum() == 1
    assert out.angles_rad[np.isinf(out.ranges_m)][0] == pytest.approx(math.pi)
    assert np.all(np.diff(out.angles_rad) >= 0)


def test_reexpress_scan_of_an_upside_down_or_tilted_lidar() -> None:
    scan = LaserScan(np.array([-0.5, 0.3, 1.2]), np.array([2.0, 3.0, np.inf]), 0.1, 8.0)
    # Hung upside down (roll pi) under the base, 0.2 m ahead: the laser's +y is the base's -y.
    T = xyzrpy_to_matrix([0.2, 0.0, -0.1, math.pi, 0.0, 0.0])
    out = reexpress_scan(scan, T)
    np.testing.assert_allclose(
        out.points(),
        [
            [0.2 + 3.0 * math.cos(0.3), -3.0 * math.sin(0.3)],
            [0.2 + 2.0 * math.cos(0.5), 2.0 * math.sin(0.5)],
        ],
        atol=1e-12,
    )
    assert out.angles_rad[np.isinf(out.ranges_m)][0] == pytest.approx(-1.2)
    assert np.all(np.diff(out.angles_rad) >= 0)
    assert scan_plane_tilt_rad(T) == pytest.approx(0.0, abs=1e-9)
    # Pitched 10 deg: a beam straight ahead is shortened by cos(10 deg) in the floor plane.
    T = xyzrpy_to_matrix([0.0, 0.0, 0.3, 0.0, math.radians(10.0), 0.0])
    out = reexpress_scan(LaserScan(np.array([0.0]), np.array([4.0]), 0.1, 8.0), T)
    assert out.ranges_m[0] == pytest.approx(4.0 * math.cos(math.radians(10.0)))
    assert math.degrees(scan_plane_tilt_rad(T)) == pytest.approx(10.0)


def test_odometry_twist_and_time() -> None:
    msg = make_odometry_msg(Pose2(1.0, -2.0, 2.5), 0.3, -0.1, "odom", "base_link", 100.000000001)
    assert odometry_to_pose2(msg).is_close(Pose2(1.0, -2.0, 2.5), 1e-12, 1e-12)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (100, 1)
    assert s_to_sec_nanosec(-0.5) == (-1, 500_000_000)
    assert twist_to_velocity(make_twist_msg(0.25, -1.0)) == (0.25, -1.0)
    assert twist_to_velocity(make_twist_msg(float("nan"), 1.0)) == (0.0, 1.0)


def test_rotation_helpers_agree() -> None:
    T = xyzrpy_to_matrix([0, 0, 0, 0.1, -0.2, 0.3])
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)

    # Rz(0.3) Ry(-0.2) Rx(0.1) as a quaternion product, compared through the matrix.
    def q_axis(axis: int, a: float) -> np.ndarray:
        q = np.zeros(4)
        q[axis] = math.sin(a / 2)
        q[3] = math.cos(a / 2)
        return q

    def q_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        x1, y1, z1, w1 = p
        x2, y2, z2, w2 = q
        return np.array(
            [
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            ]
        )

    q = q_mul(q_mul(q_axis(2, 0.3), q_axis(1, -0.2)), q_axis(0, 0.1))
    np.testing.assert_allclose(quaternion_to_matrix(*q), R, atol=1e-12)


def test_static_transforms_chain_to_the_base_and_report_gaps() -> None:
    from mission.hardware.ros2_convert import StaticTransforms, xyzrpy_to_matrix

    tf = StaticTransforms()
    tf.add("base_link", "mast", xyzrpy_to_matrix([0, 0, 0.3, 0, 0, 0]))
    tf.add("/mast", "cam", xyzrpy_to_matrix([0.1, 0, 0, 0, 0, math.pi / 2]))
    T = tf.to_base("cam", "base_link")
    np.testing.assert_allclose(T @ [1.0, 0.0, 0.0, 1.0], [0.1, 1.0, 0.3, 1.0], atol=1e-12)
    np.testing.assert_allclose(tf.to_base("base_link", "base_link"), np.eye(4))
    with pytest.raises(LookupError, match="'lidar'"):
        tf.to_base("lidar", "base_link")
    tf.add("cam", "mast", np.eye(4))  # a cycle (mast's parent replaced) never loops forever
    with pytest.raises(LookupError):
        tf.to_base("cam", "base_link")


def test_quaternions_of_rotation_matrices_round_trip() -> None:
    from mission.hardware.ros2_convert import (
        matrix_to_quaternion,
        matrix_to_xyzrpy,
        quaternion_to_matrix,
        xyzrpy_to_matrix,
    )

    rng = np.random.default_rng(3)
    for _ in range(200):
        values = [*rng.uniform(-2, 2, 3), *rng.uniform(-3.1, 3.1, 3)]
        values[4] = float(np.clip(values[4], -1.5, 1.5))  # pitch away from gimbal lock
        T = xyzrpy_to_matrix(values)
        q = matrix_to_quaternion(T[:3, :3])
        assert math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix(*q), T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(xyzrpy_to_matrix(matrix_to_xyzrpy(T)), T, atol=1e-9)


def test_occupancy_grid_and_path_messages() -> None:
    pytest.importorskip("nav_msgs")
    from mission.hardware.ros2_convert import occupancy_grid_msg, path_msg
    from perception.grid import GridMap

    data = np.full((3, 4), -1, dtype=np.int8)
    data[0, 1] = 100  # row 0 is at the origin (y = -1.0 .. -0.9)
    data[2, 3] = 0
    msg = occupancy_grid_msg(GridMap(data, 0.1, (-2.0, -1.0)), "map", 12.5)
    assert msg.header.frame_id == "map" and msg.header.stamp.sec == 12
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (4, 3, pytest.approx(0.1))
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-2.0, -1.0)
    # nav_msgs/OccupancyGrid: row-major from the origin, as the grid keeps it
    assert list(msg.data) == data.ravel().tolist()
    path = path_msg(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), "map", 1.0)
    assert [p.pose.position.x for p in path.poses] == [0.0, 1.0, 1.0]
    yaws = [2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in path.poses]
    np.testing.assert_allclose(yaws, [0.0, math.pi / 2, math.pi / 2], atol=1e-12)
