"""Conversions between ROS messages and Ariadne's numpy types.

The readers are duck-typed: they work on rclpy messages and on ``rosbags`` deserialised
messages alike (same field names), so the live backend and the bag replay share them. The
writers build rclpy messages and import the message packages only when called.

Frames: a ``T_base_sensor`` 4x4 matrix maps points from a sensor frame into the base frame
(x forward, y left, z up, origin on the floor under the robot centre).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.geometry import FloatArray, Pose2
from perception.observation import LaserScan

# sensor_msgs/PointField datatypes -> numpy scalar types (REP/sensor_msgs definition).
_POINTFIELD_DTYPES: dict[int, str] = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}
FLOAT32 = 7


# --- time ----------------------------------------------------------------------------------
def stamp_to_s(stamp: Any) -> float:
    """``builtin_interfaces/Time`` (or ROS 1 ``time`` with secs/nsecs) -> seconds."""
    if hasattr(stamp, "sec"):
        return float(stamp.sec) + 1e-9 * float(stamp.nanosec)
    return float(stamp.secs) + 1e-9 * float(stamp.nsecs)  # ROS 1 via rosbags


def s_to_sec_nanosec(t_s: float) -> tuple[int, int]:
    """Seconds -> (sec, nanosec) with 0 <= nanosec < 1e9."""
    ns = round(t_s * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


# --- rotations -------------------------------------------------------------------------------
def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a unit quaternion, radians in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw_rad`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> FloatArray:
    """3x3 rotation matrix of a quaternion (normalised first)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("zero-length quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def xyzrpy_to_matrix(values: Sequence[float]) -> FloatArray:
    """``[x, y, z, roll, pitch, yaw]`` (metres, radians; R = Rz(yaw) Ry(pitch) Rx(roll)) -> 4x4."""
    if len(values) != 6:
        raise ValueError(f"expected [x, y, z, roll, pitch, yaw], got {len(values)} values")
    x, y, z, roll, pitch, yaw = (float(v) for v in values)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    T[:3, 3] = (x, y, z)
    return T


def transform_msg_to_matrix(transform: Any) -> FloatArray:
    """``geometry_msgs/Transform`` -> 4x4 matrix."""
    t, q = transform.translation, transform.rotation
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q.x, q.y, q.z, q.w)
    T[:3, 3] = (t.x, t.y, t.z)
    return T


# --- odometry / twist --------------------------------------------------------------------------
def odometry_to_pose2(msg: Any) -> Pose2:
    """``nav_msgs/Odometry`` -> planar pose of the child (base) frame in the odometry frame."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return Pose2(float(p.x), float(p.y), quaternion_to_yaw(q.x, q.y, q.z, q.w))


def odometry_twist(msg: Any) -> tuple[float, float]:
    """(forward m/s, yaw rate rad/s) from ``nav_msgs/Odometry`` (twist in the child frame)."""
    t = msg.twist.twist
    return float(t.linear.x), float(t.angular.z)


def twist_to_velocity(msg: Any) -> tuple[float, float]:
    """``geometry_msgs/Twist`` -> (forward m/s, yaw rate rad/s); non-finite values -> 0."""
    v, w = float(msg.linear.x), float(msg.angular.z)
    return (v if math.isfinite(v) else 0.0), (w if math.isfinite(w) else 0.0)


# --- point clouds ------------------------------------------------------------------------------
def pointcloud2_to_xyz(msg: Any) -> FloatArray:
    """``sensor_msgs/PointCloud2`` -> (N, 3) float64 x, y, z in the message's frame.

    Any layout with float32/float64 ``x``, ``y``, ``z`` fields is accepted (organised or
    not, padded rows, big-endian); points with a NaN/inf coordinate are dropped.
    :raises ValueError: no x/y/z field, or a data buffer shorter than the header says.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise ValueError(f"PointCloud2 has no field(s) {', '.join(missing)}")
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for n in ("x", "y", "z"):
        f = fields[n]
        if f.datatype not in _POINTFIELD_DTYPES:
            raise ValueError(f"PointCloud2 field {n} has unknown datatype {f.datatype}")
        names.append(n)
        formats.append(endian + _POINTFIELD_DTYPES[f.datatype])
        offsets.append(int(f.offset))
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    height, width = int(msg.height), int(msg.width)
    n_points = height * width
    if n_points == 0:
        return np.zeros((0, 3))
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    buf = np.frombuffer(_as_bytes(msg.data), dtype=np.uint8)
    if buf.size < (height - 1) * row_step + width * point_step:
        raise ValueError(
            f"PointCloud2 data has {buf.size} bytes, header needs "
            f"{(height - 1) * row_step + width * point_step}"
        )
    if row_step == width * point_step:
        records = buf[: n_points * point_step].view(dtype)
    else:  # padded rows
        rows = [
            buf[r * row_step : r * row_step + width * point_step].view(dtype) for r in range(height)
        ]
        records = np.concatenate(rows)
    xyz = np.column_stack([records["x"], records["y"], records["z"]]).astype(np.float64)
    return xyz[np.isfinite(xyz).all(axis=1)]


def _as_bytes(data: Any) -> Any:
    """A buffer over a message's ``uint8[]`` data (bytes, array.array or numpy array)."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data, dtype=np.uint8)
    if isinstance(data, bytes | bytearray | memoryview):
        return data
    return memoryview(data)  # array.array('B') from rclpy


def transform_points(T: NDArray[np.float64], points: FloatArray) -> FloatArray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def xyz_to_pointcloud2(points: FloatArray, frame_id: str, stamp_s: float) -> Any:
    """(N, 3) points -> an unorganised float32 ``sensor_msgs/PointCloud2`` (rclpy)."""
    from sensor_msgs.msg import PointCloud2, PointField

    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    msg = PointCloud2()
    set_header(msg.header, frame_id, stamp_s)
    msg.height = 1
    msg.width = int(pts.shape[0])
    msg.fields = [
        PointField(name=n, offset=4 * i, datatype=FLOAT32, count=1)
        for i, n in enumerate(("x", "y", "z"))
    ]
    msg.is_bigendian = False
    msg.point_step = 12
    msg.row_step = 12 * msg.width
    msg.is_dense = True
    msg.data = pts.tobytes()
    return msg


# --- laser scans -------------------------------------------------------------------------------
def laserscan_msg_to_scan(msg: Any) -> LaserScan:
    """``sensor_msgs/LaserScan`` -> `LaserScan` in the message's frame.

    Beam i has bearing ``angle_min + i * angle_increment``; readings outside
    [range_min, range_max) and NaN become ``inf`` (no return).
    """
    ranges = np.asarray(msg.ranges, dtype=np.float64).copy()
    n = ranges.size
    angles = float(msg.angle_min) + float(msg.angle_increment) * np.arange(n, dtype=np.float64)
    rmin, rmax = float(msg.range_min), float(msg.range_max)
    bad = ~np.isfinite(ranges) | (ranges < rmin) | (ranges >= rmax)
    ranges[bad] = np.inf
    return LaserScan(angles_rad=angles, ranges_m=ranges, range_min_m=rmin, range_max_m=rmax)


def scan_to_laserscan_msg(
    scan: LaserScan, frame_id: str, stamp_s: float, scan_time_s: float = 0.0
) -> Any:
    """`LaserScan` with evenly spaced ascending bearings -> ``sensor_msgs/LaserScan`` (rclpy).

    No-return beams are published as ``inf`` (REP 117).
    :raises ValueError: the bearings are not evenly spaced.
    """
    from sensor_msgs.msg import LaserScan as LaserScanMsg

    a = np.asarray(scan.angles_rad, dtype=np.float64)
    msg = LaserScanMsg()
    set_header(msg.header, frame_id, stamp_s)
    if a.size >= 2:
        inc = float((a[-1] - a[0]) / (a.size - 1))
        if not np.allclose(np.diff(a), inc, atol=1e-6):
            raise ValueError("LaserScan bearings must be evenly spaced to publish")
    else:
        inc = 0.0
    msg.angle_min = float(a[0]) if a.size else 0.0
    msg.angle_max = float(a[-1]) if a.size else 0.0
    msg.angle_increment = inc
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time_s)
    msg.range_min = float(scan.range_min_m)
    msg.range_max = float(scan.range_max_m)
    r = np.asarray(scan.ranges_m, dtype=np.float32).copy()
    r[~np.isfinite(r)] = np.inf
    msg.ranges = r
    return msg


def reexpress_scan(scan: LaserScan, T_new_old: FloatArray) -> LaserScan:
    """Express a planar scan taken in frame ``old`` in frame ``new`` (4x4 or 3x3 transform).

    Valid endpoints are moved and re-polarised around the new origin; no-return beams keep
    their (rotated) bearing. The result is sorted by bearing in (-pi, pi].

    A 4x4 transform is applied in 3D to the scan plane (z = 0 of ``old``) and the result
    projected onto the ``new`` frame's x-y plane: a lidar mounted upside down (roll pi, as on
    many robots whose lidar hangs under a plate) mirrors its bearings, which a yaw alone would
    miss and the map would be mirrored scan by scan. A mount tilted out of level projects its
    beams shortened by the cosine of the tilt (:func:`scan_plane_tilt_rad` tells how much).
    """
    T = np.asarray(T_new_old, dtype=np.float64)
    A = T[:2, :2]  # the rotation's action on the scan plane, projected onto the floor plane
    last = T.shape[1] - 1
    tx, ty = float(T[0, last]), float(T[1, last])
    a = np.asarray(scan.angles_rad, dtype=np.float64)
    r = np.asarray(scan.ranges_m, dtype=np.float64)
    valid = scan.valid_mask()
    ca, sa = np.cos(a), np.sin(a)
    # bearings of the beam directions (no-return beams keep these)
    angles = np.arctan2(A[1, 0] * ca + A[1, 1] * sa, A[0, 0] * ca + A[0, 1] * sa)
    ranges = np.full_like(r, np.inf)
    if valid.any():
        px, py = r[valid] * ca[valid], r[valid] * sa[valid]
        qx = A[0, 0] * px + A[0, 1] * py + tx
        qy = A[1, 0] * px + A[1, 1] * py + ty
        angles[valid] = np.arctan2(qy, qx)
        ranges[valid] = np.hypot(qx, qy)
    order = np.argsort(angles, kind="stable")
    return LaserScan(
        angles_rad=angles[order],
        ranges_m=ranges[order],
        range_min_m=scan.range_min_m,
        range_max_m=scan.range_max_m,
    )


def scan_plane_tilt_rad(T_base_sensor: FloatArray) -> float:
    """Angle (rad, in [0, pi/2]) between a planar sensor's scan plane (its frame's x-y plane)
    and the base frame's x-y plane: 0 for a level mount, upright or upside down."""
    T = np.asarray(T_base_sensor, dtype=np.float64)
    if T.shape != (4, 4):
        return 0.0
    return float(math.acos(min(1.0, abs(float(T[2, 2])))))


# --- message builders --------------------------------------------------------------------------
def set_header(header: Any, frame_id: str, stamp_s: float) -> None:
    sec, nsec = s_to_sec_nanosec(stamp_s)
    header.stamp.sec = int(sec)
    header.stamp.nanosec = int(nsec)
    header.frame_id = frame_id


def make_odometry_msg(
    pose: Pose2,
    linear_mps: float,
    angular_radps: float,
    frame_id: str,
    child_frame_id: str,
    stamp_s: float,
) -> Any:
    """A planar ``nav_msgs/Odometry`` (rclpy)."""
    from nav_msgs.msg import Odometry

    msg = Odometry()
    set_header(msg.header, frame_id, stamp_s)
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = pose.x
    msg.pose.pose.position.y = pose.y
    qx, qy, qz, qw = yaw_to_quaternion(pose.theta)
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    msg.twist.twist.linear.x = float(linear_mps)
    msg.twist.twist.angular.z = float(angular_radps)
    return msg


def make_twist_msg(linear_mps: float, angular_radps: float) -> Any:
    """``geometry_msgs/Twist`` (rclpy) with only forward speed and yaw rate set."""
    from geometry_msgs.msg import Twist

    msg = Twist()
    msg.linear.x = float(linear_mps)
    msg.angular.z = float(angular_radps)
    return msg


def matrix_to_xyzrpy(T: FloatArray) -> list[float]:
    """4x4 -> ``[x, y, z, roll, pitch, yaw]`` (the inverse of `xyzrpy_to_matrix`)."""
    R = T[:3, :3]
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return [float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), roll, pitch, yaw]


def matrix_to_quaternion(R: FloatArray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, numerically stable)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = (
            0.25 * s,
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (
            (m[2, 1] - m[1, 2]) / s,
            0.25 * s,
            (m[0, 1] + m[1, 0]) / s,
            (m[0, 2] + m[2, 0]) / s,
        )
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (
            (m[0, 2] - m[2, 0]) / s,
            (m[0, 1] + m[1, 0]) / s,
            0.25 * s,
            (m[1, 2] + m[2, 1]) / s,
        )
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (
            (m[1, 0] - m[0, 1]) / s,
            (m[0, 2] + m[2, 0]) / s,
            (m[1, 2] + m[2, 1]) / s,
            0.25 * s,
        )
    return float(x), float(y), float(z), float(w)


class StaticTransforms:
    """Static transforms as ``/tf_static`` carries them, chained into a base frame.

    Each ``geometry_msgs/TransformStamped`` gives ``T_parent_child`` (header.frame_id ->
    child_frame_id); a newer one for the same child replaces the older (REP 105: a frame has
    one parent). Works on rclpy and rosbags messages alike. Not thread-safe: callers lock.
    """

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, FloatArray]] = {}

    def __len__(self) -> int:
        return len(self._parent)

    def add(self, parent: str, child: str, T_parent_child: FloatArray) -> None:
        self._parent[child.lstrip("/")] = (parent.lstrip("/"), np.asarray(T_parent_child))

    def add_message(self, msg: Any) -> list[str]:
        """Add every transform of a ``tf2_msgs/TFMessage``; returns the child frames."""
        children = []
        for tr in msg.transforms:
            child = str(tr.child_frame_id)
            self.add(str(tr.header.frame_id), child, transform_msg_to_matrix(tr.transform))
            children.append(child.lstrip("/"))
        return children

    def to_base(self, frame: str, base: str) -> FloatArray:
        """``T_base_frame`` (4x4) by chaining parents from ``frame`` up to ``base``.

        :raises LookupError: no chain of static transforms leads from ``frame`` to ``base``.
        """
        frame, base = frame.lstrip("/"), base.lstrip("/")
        T = np.eye(4)
        node = frame
        seen: set[str] = set()
        while node != base:
            if node not in self._parent or node in seen:
                raise LookupError(
                    f"no static transform from frame {frame!r} to base frame {base!r}"
                )
            seen.add(node)
            parent, T_parent_node = self._parent[node]
            T = T_parent_node @ T
            node = parent
        return T


def make_transform_stamped(
    parent: str, child: str, T_parent_child: FloatArray | Pose2, stamp_s: float
) -> Any:
    """``geometry_msgs/TransformStamped`` (rclpy) from a 4x4 matrix or a planar pose."""
    from geometry_msgs.msg import TransformStamped

    T = T_parent_child.as_matrix3d() if isinstance(T_parent_child, Pose2) else T_parent_child
    msg = TransformStamped()
    set_header(msg.header, parent, stamp_s)
    msg.child_frame_id = child
    t = msg.transform.translation
    t.x, t.y, t.z = (float(v) for v in T[:3, 3])
    q = msg.transform.rotation
    q.x, q.y, q.z, q.w = matrix_to_quaternion(T[:3, :3])
    return msg


def occupancy_grid_msg(grid: Any, frame_id: str, stamp_s: float) -> Any:
    """``nav_msgs/OccupancyGrid`` (rclpy) of a `perception.grid.GridMap`.

    Both keep cell (0, 0) at the origin (lower-left corner) and rows along +y, with -1
    unknown, 0 free and 100 occupied, so the data is copied as it is.
    """
    import array

    from nav_msgs.msg import OccupancyGrid

    h, w = grid.data.shape
    msg = OccupancyGrid()
    set_header(msg.header, frame_id, stamp_s)
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(grid.resolution_m)
    msg.info.width, msg.info.height = int(w), int(h)
    msg.info.origin.position.x = float(grid.origin_xy[0])
    msg.info.origin.position.y = float(grid.origin_xy[1])
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", np.ascontiguousarray(grid.data, dtype=np.int8).tobytes())
    return msg


def path_msg(poses: Sequence[Pose2] | FloatArray, frame_id: str, stamp_s: float) -> Any:
    """``nav_msgs/Path`` (rclpy) from poses, or from (N, 2) points (headings along the path)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg

    if isinstance(poses, np.ndarray):
        xy = np.asarray(poses, dtype=np.float64).reshape(-1, 2)
        d = np.diff(xy, axis=0)
        th = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        th = np.append(th, th[-1] if len(th) else 0.0)
        items = [Pose2(float(x), float(y), float(t)) for (x, y), t in zip(xy, th, strict=True)]
    else:
        items = list(poses)
    msg = PathMsg()
    set_header(msg.header, frame_id, stamp_s)
    out = []
    for p in items:
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = p.x, p.y
        o = ps.pose.orientation
        o.x, o.y, o.z, o.w = yaw_to_quaternion(p.theta)
        out.append(ps)
    msg.poses = out
    return msg
