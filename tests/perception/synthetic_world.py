"""A tiny 2D world for SLAM tests: wall segments, a vectorised ray caster, a noisy drive.

Ground truth is exact, so tests can assert errors with stated tolerances.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from perception.geometry import Pose2
from perception.observation import LaserScan, Observation


def ring_world() -> np.ndarray:
    """Segments (S, 4) ``[x0, y0, x1, y1]`` of a corridor ring around a 6 x 4 m block, with
    niches and pillars so no stretch is perfectly degenerate. Outer box 10 x 8 m from (-2, -2)."""
    segs = [
        # outer walls
        (-2, -2, 8, -2),
        (8, -2, 8, 6),
        (8, 6, -2, 6),
        (-2, 6, -2, -2),
        # inner block
        (0, 0, 6, 0),
        (6, 0, 6, 4),
        (6, 4, 0, 4),
        (0, 4, 0, 0),
        # niches / bumps on the outer walls
        (2, -2, 2, -1.6),
        (2, -1.6, 2.6, -1.6),
        (2.6, -1.6, 2.6, -2),
        (8, 1, 7.5, 1),
        (7.5, 1, 7.5, 1.5),
        (7.5, 1.5, 8, 1.5),
        (4, 6, 4, 5.5),
        (4, 5.5, 4.8, 5.5),
        (4.8, 5.5, 4.8, 6),
        (-2, 3, -1.5, 3),
        (-1.5, 3, -1.5, 3.7),
        (-1.5, 3.7, -2, 3.7),
        # bumps on the inner block
        (3, 0, 3, -0.3),
        (3, -0.3, 3.4, -0.3),
        (3.4, -0.3, 3.4, 0),
        (1, 4, 1, 4.3),
        (1, 4.3, 1.5, 4.3),
        (1.5, 4.3, 1.5, 4),
    ]
    return np.array(segs, dtype=np.float64)


def raycast(segs: np.ndarray, pose: Pose2, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Ranges (N,) from ``pose`` along base-frame ``angles``; ``inf`` when nothing within range."""
    a = angles + pose.theta
    d = np.column_stack([np.cos(a), np.sin(a)])  # (N, 2)
    p0 = segs[:, :2]
    e = segs[:, 2:] - p0  # (S, 2)
    o = np.array([pose.x, pose.y])
    # solve o + t d = p0 + u e for t, u
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (N, S)
    w = p0[None] - o  # (1, S, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    return np.where(r <= max_range, r, np.inf)


def ring_route(step_m: float = 0.1, laps: float = 1.2) -> list[Pose2]:
    """True poses along the middle of the ring corridor, counter-clockwise from (-1, -1)."""
    corners = [(-1.0, -1.0), (7.0, -1.0), (7.0, 5.0), (-1.0, 5.0)]
    pts = []
    per = 2 * (8 + 6)
    n = int(laps * per / step_m)
    for i in range(n):
        s = (i * step_m) % per
        for c in range(4):
            a, b = np.array(corners[c]), np.array(corners[(c + 1) % 4])
            seg = float(np.linalg.norm(b - a))
            if s <= seg:
                p = a + (b - a) * (s / seg)
                th = math.atan2(b[1] - a[1], b[0] - a[0])
                pts.append(Pose2(float(p[0]), float(p[1]), th))
                break
            s -= seg
    return pts


def noisy_odometry(
    truth: list[Pose2],
    rng: np.random.Generator,
    sigma_xy: float = 0.01,
    sigma_th: float = 0.01,
    bias_th_per_m: float = 0.02,
) -> list[Pose2]:
    """Odometry integrating the true increments with Gaussian noise and a curvature bias."""
    odom = [truth[0]]
    for a, b in itertools.pairwise(truth):
        d = a.between(b)
        dist = math.hypot(d.x, d.y)
        noisy = Pose2(
            d.x + rng.normal(0, sigma_xy * max(dist, 1e-3) ** 0.5),
            d.y + rng.normal(0, sigma_xy * max(dist, 1e-3) ** 0.5),
            d.theta + rng.normal(0, sigma_th * max(dist, 1e-3) ** 0.5) + bias_th_per_m * dist,
        )
        odom.append(odom[-1] @ noisy)
    return odom


def make_scan(
    segs: np.ndarray,
    pose: Pose2,
    rng: np.random.Generator,
    beams: int = 360,
    max_range: float = 8.0,
    noise: float = 0.01,
) -> LaserScan:
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    r = raycast(segs, pose, angles, max_range)
    r = np.where(np.isfinite(r), r + rng.normal(0, noise, r.shape), np.inf)
    return LaserScan(angles, r, 0.05, max_range)


def drive(
    rng: np.random.Generator, laps: float = 1.2, step_m: float = 0.1
) -> tuple[list[Pose2], list[Observation]]:
    """Ground truth and observations (odometry + lidar) of a noisy drive around the ring."""
    segs = ring_world()
    truth = ring_route(step_m, laps)
    odom = noisy_odometry(truth, rng)
    obs = [
        Observation(0.1 * i, o, scan=make_scan(segs, t, rng))
        for i, (t, o) in enumerate(zip(truth, odom, strict=True))
    ]
    return truth, obs


def ring_keyframes(laps: float, seed: int = 5) -> list[tuple[Pose2, np.ndarray]]:
    """(raw odometry pose, scan points in the base frame) of every keyframe a world model
    takes driving ``laps`` noisy laps of the ring (2D only: no OctoMap)."""
    from perception.config import MappingConfig, SlamConfig
    from perception.scan_matching import scan_points
    from perception.world_model import WorldModel

    _, obs = drive(np.random.default_rng(seed), laps=laps)
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    out = []
    for o in obs:
        kf = wm.update(o)
        if kf is not None:
            assert kf.scan is not None
            out.append((kf.T_odom_base, scan_points(kf.scan)))
    return out
