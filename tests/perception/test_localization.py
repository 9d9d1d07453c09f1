"""Monte Carlo localization: motion model, beam sampling, tracking on a synthetic loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.trials.grids import room
from perception.config import LocalizationConfig
from perception.errors import PerceptionError
from perception.geometry import Pose2
from perception.grid import GridMap
from perception.localization import (
    KIND_FREE,
    KIND_HIT,
    MonteCarloLocalizer,
    expected_ranges,
    sample_beams,
)
from perception.observation import LaserScan, Observation

RES = 0.05


def lidar(grid: GridMap, pose: Pose2, rng: np.random.Generator, n: int = 180) -> LaserScan:
    ang = np.linspace(-math.pi, math.pi, n, endpoint=False)
    r = expected_ranges(grid, pose, ang, 8.0) + rng.normal(0, 0.01, n)
    return LaserScan(ang, np.where(np.isfinite(r), r, np.inf), 0.1, 8.0)


def depth_cloud(grid: GridMap, pose: Pose2, rng: np.random.Generator) -> np.ndarray:
    """Wall and floor points in the base frame as two forward cameras would see them."""
    ang = rng.uniform(-math.pi / 4, math.pi / 4, 400)
    r = expected_ranges(grid, pose, ang, 4.5)
    wall = np.isfinite(r)
    zw = rng.uniform(0.1, 0.9, wall.sum())
    walls = np.column_stack([r[wall] * np.cos(ang[wall]), r[wall] * np.sin(ang[wall]), zw])
    far = np.clip(np.where(wall, r, 4.5), 1.0, 4.5)
    rf = 1.0 + rng.random(400) * (far - 1.0)
    floor = np.column_stack([rf * np.cos(ang), rf * np.sin(ang), rng.normal(0, 0.005, 400)])
    pts = np.vstack([walls, floor])
    return pts + rng.normal(0, 0.01, pts.shape) * np.array([1, 1, 0])


def test_expected_ranges_exact_on_axis() -> None:
    grid = room()
    r = expected_ranges(grid, Pose2(1.0, 1.0, 0.0), np.array([0.0, math.pi / 2, math.pi]), 20.0)
    # the pillar at x 2.0..2.5 (cols 40..49), rows 60..69 = y 3.0..3.5: not on y = 1; walls
    assert r[0] == pytest.approx(9.9 - 1.0, abs=1e-9)
    assert r[1] == pytest.approx(7.9 - 1.0, abs=1e-9)
    assert r[2] == pytest.approx(1.0 - 0.1, abs=1e-9)


def test_beams_half_ground_half_non_ground() -> None:
    grid = room()
    rng = np.random.default_rng(3)
    cloud = depth_cloud(grid, Pose2(5.0, 2.0, 0.3), rng)
    cfg = LocalizationConfig(beams=100, lidar_beams=20)
    b = sample_beams(cfg, rng, cloud, lidar(grid, Pose2(5.0, 2.0, 0.3), rng))
    assert len(b) == 120
    assert (b.kinds[:100] == KIND_HIT).sum() == 50 and (b.kinds[:100] == KIND_FREE).sum() == 50
    nan_cloud = cloud.copy()
    nan_cloud[::3] = np.nan
    assert np.isfinite(sample_beams(cfg, rng, nan_cloud, None).ranges_m).all()


def test_motion_model_mean_and_spread() -> None:
    cfg = LocalizationConfig(particles=4000)
    m = MonteCarloLocalizer(cfg, np.random.default_rng(0))
    m.reset(room(), Pose2(2.0, 2.0, 0.0), 1e-9)
    for _ in range(10):
        m.predict(Pose2(0.1, 0.0, 0.05))
    est = m.estimate()
    exact = Pose2(2.0, 2.0, 0.0)
    for _ in range(10):
        exact = exact @ Pose2(0.1, 0.0, 0.05)
    assert est.distance_to(exact) < 0.02
    assert abs(est.theta - exact.theta) < 0.02
    cov = m.covariance()
    assert 1e-5 < cov[0, 0] + cov[1, 1] < 0.05
    # reversing: the same delta backwards moves the other way
    m.reset(room(), Pose2(2.0, 2.0, 0.0), 1e-9)
    m.predict(Pose2(-0.3, 0.0, 0.0))
    assert m.estimate().x == pytest.approx(1.7, abs=0.03)


def drive_loop(model: str, seconds: float, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Drive a loop with biased odometry; returns (MCL errors, odometry errors), m."""
    grid = room()
    rng = np.random.default_rng(seed)
    cfg = LocalizationConfig(model=model)
    mcl = MonteCarloLocalizer(cfg, np.random.default_rng(seed + 1))
    true = Pose2(1.5, 1.5, 0.0)
    odom = Pose2()
    mcl.reset(grid, true, (0.05, 0.05, 0.02))
    dt = 0.1
    errs, odo_errs = [], []
    waypoints = [(8.5, 1.5), (8.5, 4.0), (3.5, 4.5), (3.0, 7.0), (8.0, 6.5), (1.5, 1.5)]
    k = 0
    t = 0.0
    while t < seconds:
        gx, gy = waypoints[k % len(waypoints)]
        if math.hypot(gx - true.x, gy - true.y) < 0.3:
            k += 1
            continue
        err = math.atan2(gy - true.y, gx - true.x) - true.theta
        err = math.atan2(math.sin(err), math.cos(err))
        w = float(np.clip(2.0 * err, -1.0, 1.0))
        v = 0.4 if abs(err) < 0.5 else 0.0
        # true motion with slip; odometry over-reports distance by 2 % and drifts in heading
        d_true = Pose2(v * dt * (1 + rng.normal(0, 0.02)), 0.0, w * dt + rng.normal(0, 0.003))
        true = true @ d_true
        odom = odom @ Pose2(d_true.x * 1.02, 0.0, d_true.theta + 0.004 * d_true.x)
        t += dt
        tick = round(t / dt)
        obs = Observation(
            t,
            odom,
            cloud_base=depth_cloud(grid, true, rng) if tick % 5 == 0 else None,
            scan=lidar(grid, true, rng),
        )
        est = mcl.step(obs)
        errs.append(est.distance_to(true))
        start = Pose2(1.5, 1.5, 0.0)
        odo_errs.append((start @ odom).distance_to(true))
    return np.array(errs), np.array(odo_errs)


@pytest.mark.parametrize("model", ["raycast", "likelihood_field"])
def test_tracking_on_a_loop(model: str) -> None:
    errs, odo = drive_loop(model, 30.0)
    assert errs.mean() <= 0.10, f"mean {errs.mean():.3f} m, std {errs.std():.3f} m"
    assert errs.max() <= 0.35
    assert odo[-50:].mean() > 2 * errs[-50:].mean()  # better than dead reckoning


def test_errors_before_reset() -> None:
    m = MonteCarloLocalizer()
    with pytest.raises(PerceptionError):
        m.estimate()
    with pytest.raises(PerceptionError):
        m.predict(Pose2(0.1, 0, 0))
