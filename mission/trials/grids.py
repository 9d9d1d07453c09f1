"""Small worlds for trials that must finish in seconds."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perception.geometry import Pose2
from perception.grid import GridMap

if TYPE_CHECKING:
    from mission.hardware.sim.world import World


def mini_office() -> World:
    """A small office (16 x 10 m at 0.1 m): a corridor, three rooms with doors, one of them
    through another, for exploration tests that must finish in seconds."""
    from mission.hardware.sim.world import World

    free = np.zeros((100, 160), dtype=bool)

    def rect(x0: float, y0: float, x1: float, y1: float) -> None:
        free[round(y0 * 10) : round(y1 * 10), round(x0 * 10) : round(x1 * 10)] = True

    rect(1.0, 1.0, 15.0, 3.2)  # corridor
    for x0 in (1.0, 5.7, 10.4):  # rooms north of the corridor, 0.2 m walls
        rect(x0, 3.4, x0 + 4.5, 8.6)
        rect(x0 + 1.5, 3.1, x0 + 2.7, 3.5)  # 1.2 m door
    rect(5.4, 6.0, 5.8, 7.2)  # inner door between the first two rooms
    data = np.where(free, 0, 100).astype(np.int8)
    return World("mini_office", GridMap(data, 0.1), 2.0, Pose2(2.0, 2.1, 0.0), 0, "test")
