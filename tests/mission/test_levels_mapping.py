"""Mapping a world with height: 6D keyframes, the projection at the robot's level, the
planar pipeline's failure on the ramp (the simulator's clouds, the real world model)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.config import AriadneConfig, load_config
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import World, load_world
from perception.grid import FREE, OCCUPIED
from perception.world_model import WorldModel


@pytest.fixture(scope="module")
def world() -> World:
    return load_world("levels", 1)


def _cfg(levels: str = "auto") -> AriadneConfig:
    c = load_config(None, environ={})
    return c.model_copy(update={"mapping": c.mapping.model_copy(update={"levels": levels})})


def _drive(world: World, cfg: AriadneConfig, segments: list[tuple[float, float, float]]):
    """Drive ``segments`` (v, w, seconds) with the world model updated every 0.1 s; returns
    the robot, the model, (keyframe id, true 6D pose) pairs and the map after each segment."""
    robot, wm = SimRobot(cfg, world), WorldModel(cfg)
    truth, grids = [], []
    for v, w, secs in segments:
        robot.command(v, w)
        for _ in range(round(secs / 0.1)):
            robot.step(0.1)
            kf = wm.update(robot.read())
            if kf is not None:
                truth.append((kf.id, robot.ground_truth3()))
        grids.append(wm.obstacle_grid())
    return robot, wm, truth, grids


def _to_map(world: World, x: float, y: float) -> tuple[float, float]:
    p = world.start.inverse().transform_points(np.array([[x, y]]))[0]
    return float(p[0]), float(p[1])


def _cell(grid, xy: tuple[float, float]) -> int:
    rc = grid.world_to_cell(np.array([xy]))[0]
    assert grid.in_bounds(rc[None])[0]
    return int(grid.data[rc[0], rc[1]])


def _to_ramp(world: World) -> list[tuple[float, float, float]]:
    x0, _, x1, _ = world.features["ramps"][0]["box"]
    return [(0.5, 0.0, (0.5 * (x0 + x1) - world.start.x) / 0.5), (0.0, math.pi / 4, 2.0)]


def test_keyframes_are_6d_and_the_ramp_is_a_floor_then_the_upper_level_a_map(
    world: World,
) -> None:
    x0, y0, x1, y1 = world.features["ramps"][0]["box"]
    mid_ramp = _to_map(world, 0.5 * (x0 + x1), y0 + 0.6 * (y1 - y0))
    robot, wm, truth, grids = _drive(
        world, _cfg(), [*_to_ramp(world), (0.5, 0.0, 1.0), (0.5, 0.0, 13.0)]
    )
    assert wm.levels is not None  # 3D odometry: the multi-level pipeline
    assert _cell(grids[2], mid_ramp) == FREE  # seen from its foot: a floor, not a wall
    assert robot.level == 1 and robot.collisions == 0
    kfs = wm.keyframes
    dz = [abs(kfs[k].z_m - gt.z) for k, gt in truth]
    dpitch = [abs(kfs[k].T_map_base3.pitch - gt.pitch) for k, gt in truth]
    assert max(dz) < 0.06 and max(dpitch) < math.radians(1.0)
    assert max(gt.z for _, gt in truth) > 1.25
    assert wm.pose().distance_to(robot.ground_truth()) < 0.15
    # on the upper level: its landing is free, the ramp behind the robot too
    grid = wm.grid()
    ux0, _uy0, ux1, uy1 = world.features["ramps"][0]["box"]
    landing = _to_map(world, 0.5 * (ux0 + ux1), uy1 + 1.0)
    assert _cell(grid, landing) == FREE and _cell(grid, mid_ramp) == FREE
    assert wm.pose3().z == pytest.approx(robot.ground_truth3().z, abs=0.06)


def test_the_planar_pipeline_sees_the_ramp_as_a_wall(world: World) -> None:
    x0, y0, x1, _y1 = world.features["ramps"][0]["box"]
    up_ramp = _to_map(world, 0.5 * (x0 + x1), y0 + 1.6)
    _, wm, _, grids = _drive(world, _cfg("off"), [*_to_ramp(world), (0.5, 0.0, 1.0)])
    assert wm.levels is None
    grid = grids[-1]
    rc = grid.world_to_cell(np.array([up_ramp]))[0]
    # the lidar's plane meets the rising floor: a wall across the ramp, 1 m in front
    window = grid.data[rc[0] - 3 : rc[0] + 4, rc[1] - 3 : rc[1] + 4]
    assert (window == OCCUPIED).any()
