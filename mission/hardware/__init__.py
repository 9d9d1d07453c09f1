"""Hardware abstraction: the `Robot` protocol and its backends (simulator, ROS 2, bag replay)."""

from mission.hardware.base import Clock, Robot
from perception.observation import LaserScan, Observation

__all__ = ["Clock", "LaserScan", "Observation", "Robot"]
