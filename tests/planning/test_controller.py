"""PathFollower: pure pursuit + turn in place, forwards and backwards, limits, tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.geometry import Pose2, normalize_angle
from planning.config import ControllerConfig, RobotLimits
from planning.controller import PathFollower


def drive(follower: PathFollower, pose: Pose2, dt: float = 0.05, t_max: float = 120.0):
    """Integrate a unicycle under the follower; returns the final pose and the commands."""
    cmds = []
    t = 0.0
    while not follower.done and t < t_max:
        v, w = follower.compute(pose, dt)
        cmds.append((v, w))
        th = pose.theta + 0.5 * w * dt
        pose = Pose2(
            pose.x + v * dt * math.cos(th), pose.y + v * dt * math.sin(th), pose.theta + w * dt
        )
        t += dt
    return pose, np.array(cmds)


def l_path() -> np.ndarray:
    a = np.column_stack([np.linspace(0, 4, 41), np.zeros(41)])
    b = np.column_stack([np.full(30, 4.0), np.linspace(0.1, 3.0, 30)])
    return np.vstack([a, b])


def test_forward_follow_reaches_goal_within_tolerance_and_limits() -> None:
    cfg = ControllerConfig()
    f = PathFollower(cfg)
    f.set_path(l_path())
    end, cmds = drive(f, Pose2(0.0, 0.0, 0.0))
    assert f.done
    assert math.hypot(end.x - 4.0, end.y - 3.0) <= cfg.goal_tolerance_m
    assert np.abs(cmds[:, 0]).max() <= cfg.max_linear_mps + 1e-9
    assert np.abs(cmds[:, 1]).max() <= cfg.max_angular_radps + 1e-9
    assert (cmds[:, 0] >= 0).all()
    # acceleration limits hold up to the final stop, which comes from creep speed
    assert abs(cmds[-2, 0]) <= 0.1 and cmds[-1, 0] == 0.0
    dv = np.abs(np.diff(cmds[:-1, 0])) / 0.05
    assert dv.max() <= cfg.max_linear_accel_mps2 + 1e-6
    dw = np.abs(np.diff(cmds[:-1, 1])) / 0.05
    assert dw.max() <= cfg.max_angular_accel_radps2 + 1e-6


def test_turns_in_place_when_heading_error_is_large() -> None:
    f = PathFollower(ControllerConfig())
    f.set_path(np.array([[0.0, 0.0], [-3.0, 0.0]]))  # the path goes behind the robot
    _, cmds = drive(f, Pose2(0.0, 0.0, 0.0), t_max=1.0)
    assert np.abs(cmds[:, 0]).max() == 0.0  # rotating on the spot, no translation
    assert np.abs(cmds[:, 1]).max() > 0.5


def test_backwards_follows_path_tail_first() -> None:
    cfg = ControllerConfig()
    f = PathFollower(cfg)
    f.set_path(l_path()[::-1], backwards=True)
    # robot at the path start (4, 3) facing +y: backwards along the path means driving -y
    end, cmds = drive(f, Pose2(4.0, 3.0, math.pi / 2))
    assert f.done
    assert math.hypot(end.x, end.y) <= cfg.goal_tolerance_m
    moving = np.abs(cmds[:, 0]) > 1e-6
    assert (cmds[moving, 0] < 0).all()  # never drove forwards
    # tail first: the heading at the end is opposite to the path tangent (-x)
    assert abs(normalize_angle(end.theta - 0.0)) < math.radians(30)


def test_limits_from_robot_and_final_heading() -> None:
    f = PathFollower(ControllerConfig(), RobotLimits(max_linear_mps=0.2, max_angular_radps=0.5))
    f.set_path(np.array([[0.0, 0.0], [2.0, 0.0]]), final_heading_rad=math.pi / 2)
    end, cmds = drive(f, Pose2(0.0, 0.0, 0.0))
    assert f.done
    assert np.abs(cmds[:, 0]).max() <= 0.2 + 1e-9
    assert np.abs(cmds[:, 1]).max() <= 0.5 + 1e-9
    assert abs(normalize_angle(end.theta - math.pi / 2)) <= ControllerConfig().goal_tolerance_rad


def test_no_path_and_bad_path() -> None:
    f = PathFollower()
    assert f.compute(Pose2(), 0.1) == (0.0, 0.0)
    with pytest.raises(Exception, match="shape"):
        f.set_path(np.zeros((0, 2)))


def test_window_projection_equals_project_on_segments_bit_for_bit() -> None:
    """The follower's compiled projection (`planning._follow_kernel.project_window`) gives
    `project_on_segments`'s values exactly, on random paths and points (degenerate
    segments, points past the ends and exactly on vertices included)."""
    from perception.geometry import project_on_segments
    from planning._follow_kernel import project_window

    rng = np.random.default_rng(19)
    for trial in range(400):
        n = int(rng.integers(2, 40))
        path = np.cumsum(rng.normal(0.0, 0.3, (n, 2)), axis=0) + rng.uniform(-50, 50, 2)
        if trial % 5 == 0:  # repeated points: zero-length segments
            path[rng.integers(1, n)] = path[rng.integers(0, n - 1)]
        lo = int(rng.integers(0, n - 1))
        hi = int(rng.integers(lo + 1, n))
        if trial % 7 == 0:
            q = path[int(rng.integers(lo, hi + 1))].copy()  # on a vertex: ties
        else:
            q = path[lo] + rng.normal(0.0, 2.0, 2)
        ref = project_on_segments(q, path[lo:hi], path[lo + 1 : hi + 1])
        k, d, along = project_window(path, lo, hi, float(q[0]), float(q[1]))
        assert k == int(ref.segment[0])
        assert d == float(ref.distance_m[0])  # exact: the same operations in the same order
        assert along == float(ref.along_m[0])


def test_follower_clip_matches_numpy() -> None:
    """The follower's scalar clip is ``np.clip`` of floats (signed zeros and NaN too)."""
    from planning.controller import _clip

    vals = [-2.0, -1.0, -0.0, 0.0, 0.3, 1.0, 5.0, math.nan, math.inf, -math.inf]
    bounds = [(-1.0, 1.0), (0.0, 1.0), (-0.0, 0.0), (0.0, -0.0), (0.0, 0.0), (-0.0, -0.0)]
    for x in vals:
        for lo, hi in [*bounds, (0.5, 0.25)]:
            ref = float(np.clip(x, lo, hi))
            got = _clip(x, lo, hi)
            assert (math.isnan(ref) and math.isnan(got)) or (
                got == ref and math.copysign(1.0, got) == math.copysign(1.0, ref)
            ), (x, lo, hi, got, ref)
