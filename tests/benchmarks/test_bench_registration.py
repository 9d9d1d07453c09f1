"""Registration speed: one rewind alignment on simulator depth clouds (issue 5: <= 30 ms).

Two clouds of the catacomb world 0.3 m / 4 deg apart (the two forward depth cameras, ~28k
points each). Run with ``make bench`` / ``pytest tests/benchmarks --benchmark-enable``; in
the normal suite (``--benchmark-disable``) each benchmark runs once and nothing is timed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.config import RegistrationConfig
from perception.geometry import Pose2, se2_to_se3
from perception.registration import prepare_cloud, register


@pytest.fixture(scope="module")
def sim_clouds() -> tuple[np.ndarray, np.ndarray, Pose2]:
    """(target cloud at the start, source cloud after a short drive, odometry between)."""
    pytest.importorskip("mission.hardware.sim.robot")
    from mission.config import AriadneConfig
    from mission.hardware.sim.robot import SimRobot

    cfg = AriadneConfig()
    cfg.simulator.world = "catacomb"
    cfg.simulator.seed = 1
    robot = SimRobot(cfg)

    def next_cloud() -> tuple[np.ndarray, Pose2]:
        for _ in range(100):
            obs = robot.read()
            if obs.cloud_base is not None:
                return obs.cloud_base, obs.T_odom_base
            robot.step(0.05)
        raise AssertionError("no depth frame")

    target, p0 = next_cloud()
    robot.command(0.3, math.radians(4.0))
    robot.step(1.0)
    robot.stop()
    robot.step(0.5)
    source, p1 = next_cloud()
    return target, source, p0.between(p1)


def _guess(odom: Pose2) -> np.ndarray:
    # an odometry guess a few cm / a degree off, as after one rewind waypoint
    return se2_to_se3(odom @ Pose2(0.04, -0.03, math.radians(1.0)))


def test_bench_rewind_alignment_per_step(benchmark, sim_clouds) -> None:
    """What the rewind pays per waypoint: the live cloud downsampled + normals, coarse and
    fine point-to-plane ICP against the cached stored cloud, information and guards."""
    target, source, odom = sim_clouds
    cfg = RegistrationConfig()
    tgt = prepare_cloud(target, cfg)
    res = benchmark.pedantic(
        register,
        args=(source, tgt, _guess(odom), cfg),
        rounds=30 if not benchmark.disabled else 1,
        iterations=1,
    )
    assert res.accepted, res.reason
    assert res.delta.distance_to(odom) < 0.05
    if not benchmark.disabled:
        assert benchmark.stats.stats.median <= 0.030  # issue 5: one alignment <= 30 ms


def test_bench_alignment_of_downsampled_clouds(benchmark, sim_clouds) -> None:
    """Both clouds already downsampled as configured: the alignment alone."""
    target, source, odom = sim_clouds
    cfg = RegistrationConfig()
    tgt, src = prepare_cloud(target, cfg), prepare_cloud(source, cfg)
    res = benchmark.pedantic(
        register,
        args=(src, tgt, _guess(odom), cfg),
        rounds=30 if not benchmark.disabled else 1,
        iterations=1,
    )
    assert res.accepted, res.reason
    if not benchmark.disabled:
        assert benchmark.stats.stats.median <= 0.030


def test_bench_gicp_alignment(benchmark, sim_clouds) -> None:
    """Generalized ICP on the same pair, for comparison (not part of the budget)."""
    target, source, odom = sim_clouds
    cfg = RegistrationConfig(method="gicp", max_iterations=30)
    tgt, src = prepare_cloud(target, cfg), prepare_cloud(source, cfg)
    res = benchmark.pedantic(
        register,
        args=(src, tgt, _guess(odom), cfg),
        rounds=10 if not benchmark.disabled else 1,
        iterations=1,
    )
    assert res.delta.distance_to(odom) < 0.1
