"""The depth rig cast by filling one ray a plan-view column (`SimRobot._cast_depth_at`)
against filling every ray (`SimRobot._cast_depth_columns`): the same distances, bit for
bit, on the mission worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.config import load_config
from mission.hardware.sim.robot import SimRobot
from perception.geometry import Pose2


@pytest.mark.parametrize("world", ["office", "catacomb"])
def test_depth_by_column_rays_equals_all_rays(world: str) -> None:
    c = load_config(None, environ={})
    robot = SimRobot(
        c.model_copy(
            update={"simulator": c.simulator.model_copy(update={"world": world, "seed": 2})}
        )
    )
    assert robot._columns_castable()
    g = robot.world.grid
    free = np.argwhere(robot.world.clearance_m() > 0.35)
    rng = np.random.default_rng(4)
    rays = np.zeros((robot._depth.n_rays, 6), dtype=np.float32)
    for _ in range(15):
        xy = g.cell_to_world(free[rng.integers(len(free))][None])[0]
        pose = Pose2(float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
        robot._depth.fill_rays(pose, rays)
        want = robot._cast_depth_columns(rays)
        got = robot._cast_depth_at(pose)
        np.testing.assert_array_equal(got, want)
        assert np.isfinite(got).any()
