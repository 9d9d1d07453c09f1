"""Planar and spatial rigid transforms.

Conventions (DESIGN.md): SI units, angles normalised to (-pi, pi]. A transform is named
with both frames, ``T_odom_base`` maps points from the base frame into the odometry frame;
compose with ``@`` (``T_a_c = T_a_b @ T_b_c``) and invert with ``.inverse()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def normalize_angle(theta_rad: float) -> float:
    """Wrap an angle to (-pi, pi] (radians)."""
    wrapped = math.remainder(theta_rad, 2.0 * math.pi)  # in [-pi, pi]
    if wrapped <= -math.pi:
        wrapped += 2.0 * math.pi
    return wrapped


def normalize_angles(theta_rad: ArrayLike) -> FloatArray:
    """Vectorised :func:`normalize_angle`; returns a float64 array in (-pi, pi]."""
    a = np.asarray(theta_rad, dtype=np.float64)
    wrapped = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi  # in [-pi, pi)
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


_new_object = object.__new__
_set_field = object.__setattr__


def _finite_pose2(x: float, y: float, theta: float) -> Pose2:
    """``Pose2(x, y, theta)`` of values already known to be finite Python floats (the
    results of arithmetic on validated poses, or arrays checked as a whole), without the
    per-pose validation of :class:`Pose2`'s constructor (the API boundary keeps it): the
    same value, the heading normalised the same way. A mission composes and copies
    ~190k poses in 10 minutes (keyframe estimates, frame corrections)."""
    p = _new_object(Pose2)
    _set_field(p, "x", x)
    _set_field(p, "y", y)
    _set_field(p, "theta", normalize_angle(theta))
    return p


def poses_from_array(xyt: ArrayLike) -> list[Pose2]:
    """(N, 3) ``[x, y, theta]`` rows -> N :class:`Pose2` (``Pose2.from_array`` of each row),
    validated as a whole: one finiteness check for the array, not one per pose.

    :raises ValueError: a non-finite value, or not (N, 3).
    """
    a = np.asarray(xyt, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"expected (N, 3) poses, got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = a[~np.isfinite(a).all(axis=1)][0]
        raise ValueError(f"Pose2 must be finite, got ({bad[0]}, {bad[1]}, {bad[2]})")
    return [_finite_pose2(x, y, t) for x, y, t in a.tolist()]


@dataclass(frozen=True, slots=True)
class Pose2:
    """A planar pose / SE(2) transform: position (x, y) in metres, heading theta in radians.

    As a transform ``T_a_b`` it maps a point expressed in frame b into frame a:
    ``p_a = R(theta) @ p_b + (x, y)``.
    """

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x) and math.isfinite(self.y) and math.isfinite(self.theta)):
            raise ValueError(f"Pose2 must be finite, got ({self.x}, {self.y}, {self.theta})")
        object.__setattr__(self, "x", float(self.x))
        object.__setattr__(self, "y", float(self.y))
        object.__setattr__(self, "theta", normalize_angle(float(self.theta)))

    # --- construction -------------------------------------------------------------------
    @staticmethod
    def identity() -> Pose2:
        return _finite_pose2(0.0, 0.0, 0.0)

    @staticmethod
    def from_array(xyt: ArrayLike) -> Pose2:
        """From ``[x, y, theta]``."""
        a = np.asarray(xyt, dtype=np.float64).reshape(3)
        return Pose2(float(a[0]), float(a[1]), float(a[2]))

    @staticmethod
    def from_matrix(T: ArrayLike) -> Pose2:
        """From a 3x3 homogeneous matrix (the rotation part is re-orthogonalised via atan2)."""
        m = np.asarray(T, dtype=np.float64)
        if m.shape != (3, 3):
            raise ValueError(f"expected a 3x3 matrix, got shape {m.shape}")
        return Pose2(float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0]))

    # --- conversion ---------------------------------------------------------------------
    def as_array(self) -> FloatArray:
        """``[x, y, theta]`` as float64, shape (3,)."""
        return np.array([self.x, self.y, self.theta], dtype=np.float64)

    def as_matrix(self) -> FloatArray:
        """The 3x3 homogeneous matrix (paper eq. 2 of the homing paper, ``T_j``)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def as_matrix3d(self, z_m: float = 0.0) -> FloatArray:
        """The 4x4 SE(3) matrix of this planar pose, at height ``z_m``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3], T[2, 3] = self.x, self.y, z_m
        return T

    @property
    def translation(self) -> FloatArray:
        return np.array([self.x, self.y])

    # --- group operations ---------------------------------------------------------------
    def __matmul__(self, other: Pose2) -> Pose2:
        if not isinstance(other, Pose2):
            return NotImplemented
        c, s = math.cos(self.theta), math.sin(self.theta)
        return _finite_pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.theta + other.theta,
        )

    def inverse(self) -> Pose2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return _finite_pose2(-c * self.x - s * self.y, s * self.x - c * self.y, -self.theta)

    def between(self, other: Pose2) -> Pose2:
        """The relative transform ``self^-1 @ other`` (g2o / GTSAM ``between``)."""
        return self.inverse() @ other

    def transform_points(self, points: ArrayLike) -> FloatArray:
        """Map points from this transform's source frame into its target frame.

        :param points: (N, 2) or (N, 3) array; for (N, 3) the z column is unchanged.
        :returns: float64 array of the same shape.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] not in (2, 3):
            raise ValueError(f"points must have shape (N, 2) or (N, 3), got {p.shape}")
        c, s = math.cos(self.theta), math.sin(self.theta)
        out = p.copy()
        out[:, 0] = c * p[:, 0] - s * p[:, 1] + self.x
        out[:, 1] = s * p[:, 0] + c * p[:, 1] + self.y
        return out

    def distance_to(self, other: Pose2) -> float:
        """Euclidean distance between the positions, metres."""
        return math.hypot(self.x - other.x, self.y - other.y)

    def interpolate(self, other: Pose2, fraction: float) -> Pose2:
        """Linear in position, shortest-arc in heading; ``fraction`` in [0, 1]."""
        dtheta = normalize_angle(other.theta - self.theta)
        return Pose2(
            self.x + fraction * (other.x - self.x),
            self.y + fraction * (other.y - self.y),
            self.theta + fraction * dtheta,
        )

    def is_close(self, other: Pose2, tol_m: float = 1e-9, tol_rad: float = 1e-9) -> bool:
        return (
            self.distance_to(other) <= tol_m
            and abs(normalize_angle(self.theta - other.theta)) <= tol_rad
        )

    def __repr__(self) -> str:
        return f"Pose2(x={self.x:.4f}, y={self.y:.4f}, theta={self.theta:.4f})"


def rotation_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """3x3 rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ZYX / aerospace, REP-103 axes:
    x forward, y left, z up; positive pitch points the nose down, positive roll lowers the
    right side)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_rotation(R: ArrayLike) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` of a 3x3 rotation, the inverse of :func:`rotation_rpy`
    (pitch in [-pi/2, pi/2]; at the singularity roll is 0)."""
    m = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -float(m[2, 0]))))
    if abs(m[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(float(m[2, 1]), float(m[2, 2]))
        yaw = math.atan2(float(m[1, 0]), float(m[0, 0]))
    else:  # gimbal lock: yaw and roll share one axis
        roll = 0.0
        yaw = math.atan2(-float(m[0, 1]), float(m[1, 1]))
    return roll, pitch, yaw


@dataclass(frozen=True, slots=True)
class Pose3:
    """A spatial pose / SE(3) transform: position (x, y, z) in metres, attitude as roll,
    pitch, yaw in radians (:func:`rotation_rpy`; depth-camera paper III-C: "the pose
    x = (x, y, z, phi, theta, psi)").

    The planar pose of a ground robot is its projection (:attr:`planar`: x, y, yaw); a
    flat world is the case z = roll = pitch = 0, where every operation agrees with `Pose2`.
    """

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        vals = (self.x, self.y, self.z, self.roll, self.pitch, self.yaw)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"Pose3 must be finite, got {vals}")
        for name in ("x", "y", "z"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("roll", "pitch", "yaw"):
            object.__setattr__(self, name, normalize_angle(float(getattr(self, name))))

    @staticmethod
    def from_pose2(
        pose: Pose2, z_m: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0
    ) -> Pose3:
        """Lift a planar pose: its x, y, heading (as yaw) plus height and attitude."""
        return Pose3(pose.x, pose.y, z_m, roll_rad, pitch_rad, pose.theta)

    @staticmethod
    def from_matrix(T: ArrayLike) -> Pose3:
        """From a 4x4 homogeneous matrix."""
        m = np.asarray(T, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"expected a 4x4 matrix, got shape {m.shape}")
        roll, pitch, yaw = rpy_from_rotation(m[:3, :3])
        return Pose3(float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), roll, pitch, yaw)

    @staticmethod
    def from_array(a: ArrayLike) -> Pose3:
        """From ``[x, y, z, roll, pitch, yaw]``."""
        v = np.asarray(a, dtype=np.float64).reshape(6)
        return Pose3(*(float(t) for t in v))

    def as_array(self) -> FloatArray:
        """``[x, y, z, roll, pitch, yaw]`` float64, shape (6,)."""
        return np.array([self.x, self.y, self.z, self.roll, self.pitch, self.yaw])

    def rotation(self) -> FloatArray:
        return rotation_rpy(self.roll, self.pitch, self.yaw)

    def as_matrix(self) -> FloatArray:
        """The 4x4 SE(3) matrix."""
        T = np.eye(4)
        T[:3, :3] = self.rotation()
        T[:3, 3] = (self.x, self.y, self.z)
        return T

    @property
    def planar(self) -> Pose2:
        """The projection onto the plane: ``Pose2(x, y, yaw)``."""
        return Pose2(self.x, self.y, self.yaw)

    @property
    def translation(self) -> FloatArray:
        return np.array([self.x, self.y, self.z])

    def __matmul__(self, other: Pose3) -> Pose3:
        if not isinstance(other, Pose3):
            return NotImplemented
        return Pose3.from_matrix(self.as_matrix() @ other.as_matrix())

    def inverse(self) -> Pose3:
        R = self.rotation()
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ self.translation
        return Pose3.from_matrix(T)

    def between(self, other: Pose3) -> Pose3:
        """The relative transform ``self^-1 @ other``."""
        return self.inverse() @ other

    def transform_points(self, points: ArrayLike) -> FloatArray:
        """Map (N, 3) points from the source frame into the target frame."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {p.shape}")
        return np.asarray(p @ self.rotation().T + self.translation, dtype=np.float64)

    def distance_to(self, other: Pose3) -> float:
        """Euclidean distance between the positions (3D), metres."""
        return math.dist((self.x, self.y, self.z), (other.x, other.y, other.z))

    def __repr__(self) -> str:
        return (
            f"Pose3(x={self.x:.4f}, y={self.y:.4f}, z={self.z:.4f}, roll={self.roll:.4f}, "
            f"pitch={self.pitch:.4f}, yaw={self.yaw:.4f})"
        )


def se3_to_se2(T: ArrayLike) -> Pose2:
    """Project a 4x4 SE(3) transform onto the plane: keep (x, y) and the yaw.

    The yaw is taken from the rotated x axis (``atan2(R[1,0], R[0,0])``), which is the
    right projection for a planar robot whose roll and pitch are small (homing paper III-C:
    the 3D alignment is projected to a 2D pose correction).
    """
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {m.shape}")
    return Pose2(float(m[0, 3]), float(m[1, 3]), math.atan2(m[1, 0], m[0, 0]))


def se2_to_se3(pose: Pose2, z_m: float = 0.0) -> FloatArray:
    """Lift a planar pose to a 4x4 SE(3) matrix at height ``z_m``."""
    return pose.as_matrix3d(z_m)


def poses_to_array(poses: list[Pose2]) -> FloatArray:
    """Stack poses into an (N, 3) array of ``[x, y, theta]``."""
    if not poses:
        return np.zeros((0, 3))
    return np.array([[p.x, p.y, p.theta] for p in poses], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class SegmentProjection:
    """Nearest points of K query points on a set of M segments ``a[m] -> b[m]``.

    :param distance_m: (K,) distance to the nearest segment, m.
    :param segment: (K,) index of that segment (the first of equally near ones).
    :param t: (K,) position of the nearest point along it, in [0, 1].
    :param along_m: (K,) the same as a distance from the segment's start, m.
    """

    distance_m: FloatArray
    segment: NDArray[np.int64]
    t: FloatArray
    along_m: FloatArray


def project_on_segments(
    points_xy: ArrayLike, a_xy: ArrayLike, b_xy: ArrayLike
) -> SegmentProjection:
    """Project points (K, 2) on the segments ``a_xy[m] -> b_xy[m]`` (M, 2), M >= 1.

    Clamped projection t = clip((p - a) . (b - a) / |b - a|^2, 0, 1) (a zero-length segment
    is its point); work is chunked to ~2M point-segment pairs at a time.
    """
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(a_xy, dtype=np.float64).reshape(-1, 2)
    ab = np.asarray(b_xy, dtype=np.float64).reshape(-1, 2) - a
    if len(a) == 0:
        raise ValueError("project_on_segments: no segments")
    denom = np.maximum((ab**2).sum(axis=1), 1e-12)
    k_all = np.zeros(len(p), dtype=np.int64)
    d_all = np.empty(len(p))
    t_all = np.empty(len(p))
    chunk = max(1, 2_000_000 // len(a))
    rows = np.arange(min(chunk, len(p)))
    for s in range(0, len(p), chunk):
        q = p[s : s + chunk, None, :]
        t = np.clip(((q - a) * ab).sum(axis=2) / denom, 0.0, 1.0)
        d = np.hypot(*np.moveaxis(a + t[..., None] * ab - q, -1, 0))
        k = np.argmin(d, axis=1)
        r = rows[: len(k)]
        k_all[s : s + chunk], d_all[s : s + chunk], t_all[s : s + chunk] = k, d[r, k], t[r, k]
    return SegmentProjection(d_all, k_all, t_all, t_all * np.sqrt(denom[k_all]))


def distance_to_polyline(points_xy: ArrayLike, polyline_xy: ArrayLike) -> FloatArray:
    """Distance (m) of each point (K, 2) to the polyline (N, 2); a single vertex is a point,
    an empty polyline is infinitely far."""
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    path = np.asarray(polyline_xy, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0:
        return np.full(len(p), np.inf)
    if len(path) == 1:
        return np.asarray(np.hypot(*(p - path[0]).T))
    return project_on_segments(p, path[:-1], path[1:]).distance_m
