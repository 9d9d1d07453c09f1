"""Robot backends by name; heavy backends are imported only when chosen."""

from __future__ import annotations

from typing import Any, Literal

from mission.errors import ConfigError
from mission.hardware.base import Robot

RobotKind = Literal["sim", "ros2"]


def make_robot(kind: str, config: Any, world: Any | None = None) -> Robot:
    """A robot of backend ``kind``.

    :param kind: ``sim`` (the kinematic simulator, world from ``config.simulator``) or
        ``ros2`` (a real or simulated robot over ROS 2 topics, ``config.ros2``).
    :param world: a loaded simulator world (sim only; default from the configuration).
    :raises ConfigError: unknown kind.
    """
    if kind == "sim":
        from mission.hardware.sim.robot import SimRobot

        return SimRobot(config, world)  # type: ignore[return-value]
    if kind == "ros2":
        from mission.hardware.ros2 import Ros2Robot

        return Ros2Robot(config)  # type: ignore[return-value]
    raise ConfigError(f"--robot: unknown robot backend {kind!r} (use sim or ros2)")
