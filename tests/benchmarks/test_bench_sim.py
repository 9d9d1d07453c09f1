"""Simulator speed: one depth frame of both cameras, and the real-time factor.

Targets (issue 2): one frame of both 160x120 depth cameras within 10 ms (and its Open3D
peer, every ray through Embree, side by side); real-time factor
at least 30x with the lidar at 10 Hz and the depth cameras at 2 Hz (control ticks at 10 Hz).
Run: ``.venv/bin/pytest tests/benchmarks/test_bench_sim.py --benchmark-enable -p no:xdist``.
"""

from __future__ import annotations

import time

import pytest

from mission.config import load_config
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import load_world


@pytest.fixture(scope="module")
def office_robot_parts():
    cfg = load_config(None, environ={})
    world = load_world("office", 1)
    world.raycasting_scene()  # build once, outside the timing
    return cfg, world


def test_bench_depth_frame(benchmark, office_robot_parts) -> None:
    cfg, world = office_robot_parts
    robot = SimRobot(cfg, world)
    assert [c.width_px * c.height_px for c in cfg.sensors.depth_cameras] == [19200, 19200]
    cloud, _, _ = benchmark(robot.cast_sensors, True, False, False)
    assert cloud is not None and len(cloud) > 10000


def test_bench_depth_frame_open3d_peer(benchmark, office_robot_parts) -> None:
    """The same frame with every ray through Open3D (Embree), as before the plan-view
    columns (`mission.hardware.sim.raycast`): the peer of `test_bench_depth_frame`."""
    cfg, world = office_robot_parts
    robot = SimRobot(cfg, world)
    robot.column_casting = False
    assert not robot._columns_castable()
    cloud, _, _ = benchmark(robot.cast_sensors, True, False, False)
    assert cloud is not None and len(cloud) > 10000


def test_bench_real_time_factor(benchmark, office_robot_parts) -> None:
    cfg, world = office_robot_parts
    assert cfg.sensors.lidar.rate_hz == 10.0 and cfg.sensors.depth_rate_hz == 2.0
    sim_s = 20.0
    factors: list[float] = []

    def mission() -> int:
        robot = SimRobot(cfg, world)
        robot.command(0.3, 0.05)
        clouds = 0
        t0 = time.perf_counter()
        for _ in range(round(sim_s * 10)):
            robot.step(0.1)
            clouds += robot.read().cloud_base is not None
        factors.append(sim_s / (time.perf_counter() - t0))
        return clouds

    clouds = benchmark.pedantic(mission, rounds=3, iterations=1)
    assert clouds == 41  # t = 0.1 (first read), 0.5, 1.0, ..., 20.0
    benchmark.extra_info["real_time_factor"] = max(factors)
    benchmark.extra_info["real_time_factor_median"] = sorted(factors)[len(factors) // 2]
