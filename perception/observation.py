"""What a robot delivers each tick, in the frames named by the fields.

Defined in `perception` (not `mission.hardware`) so perception code can consume it without
depending on a robot backend; `mission.hardware` re-exports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.geometry import FloatArray, Pose2, Pose3


@dataclass(slots=True)
class LaserScan:
    """A planar range scan in the sensor frame (x forward, y left).

    :param angles_rad: (N,) bearings of the beams, radians, counter-clockwise from x.
    :param ranges_m: (N,) ranges in metres; ``inf`` or ``nan`` means no return.
    :param range_min_m: readings below this are invalid.
    :param range_max_m: the sensor's maximum range; readings at or beyond it are "no return".
    """

    angles_rad: FloatArray
    ranges_m: FloatArray
    range_min_m: float
    range_max_m: float

    def valid_mask(self) -> np.ndarray:
        r = self.ranges_m
        return np.isfinite(r) & (r >= self.range_min_m) & (r < self.range_max_m)

    def points(self) -> FloatArray:
        """The valid endpoints as an (M, 2) array in the sensor frame, metres."""
        m = self.valid_mask()
        a, r = self.angles_rad[m], self.ranges_m[m]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])


@dataclass(frozen=True, slots=True)
class ImuReading:
    """Gravity-referenced attitude of the base frame from an IMU (an AHRS output).

    :param roll_rad, pitch_rad: per `perception.geometry.rotation_rpy` (nose up is
        negative pitch), radians.
    """

    roll_rad: float
    pitch_rad: float


@dataclass(slots=True)
class Observation:
    """One reading of the robot at ``stamp_s``.

    :param stamp_s: time in seconds (simulated clock in the simulator, ROS time on a robot).
    :param T_odom_base: the raw odometry pose (base frame in the odometry frame).
    :param cloud_base: (N, 3) float64 depth points in the base frame, metres, or ``None``
        when no depth frame arrived this tick (sensors run at their own rates).
    :param scan: planar lidar scan in the base frame, or ``None``.
    :param sonar: planar sonar ring scan in the base frame (one beam per transducer), or ``None``.
    :param extras: backend-specific values (e.g. ``battery_fraction``); never ground truth.
    :param odom_z_m: height of the base in the odometry frame when the odometry is 3D
        (a robot on ramps and levels), m; ``None`` for planar odometry. ``T_odom_base`` is
        then the planar part (x, y, yaw) of the same 3D odometry.
    :param imu: roll and pitch from the IMU, or ``None``.
    """

    stamp_s: float
    T_odom_base: Pose2
    cloud_base: FloatArray | None = None
    scan: LaserScan | None = None
    sonar: LaserScan | None = None
    extras: dict[str, Any] = field(default_factory=dict)
    odom_z_m: float | None = None
    imu: ImuReading | None = None

    def T_odom_base3(self) -> Pose3:
        """The odometry pose in 6D: planar odometry, its height (0 when planar) and the
        IMU's roll and pitch (0 without an IMU)."""
        roll = pitch = 0.0
        if self.imu is not None:
            roll, pitch = self.imu.roll_rad, self.imu.pitch_rad
        z = 0.0 if self.odom_z_m is None else self.odom_z_m
        return Pose3.from_pose2(self.T_odom_base, z, roll, pitch)
