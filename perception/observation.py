"""What a robot delivers each tick, in the frames named by the fields.

Defined in `perception` (not `mission.hardware`) so perception code can consume it without
depending on a robot backend; `mission.hardware` re-exports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.geometry import FloatArray, Pose2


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
    """

    stamp_s: float
    T_odom_base: Pose2
    cloud_base: FloatArray | None = None
    scan: LaserScan | None = None
    sonar: LaserScan | None = None
    extras: dict[str, Any] = field(default_factory=dict)
