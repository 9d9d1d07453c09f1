"""The safety layer's compiled observation path (`planning._safety_kernel`) against the
numpy operations it replaced: `LaserScan.points`, the height band, `voxel_thin` and
`Pose2.transform_points`, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.observation import LaserScan
from perception.scan_matching import voxel_thin
from planning import _safety_kernel as k


@pytest.mark.parametrize("seed", range(5))
def test_thin_to_odom_is_voxel_thin_then_transform(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # (a scan's few hundred points in a box of ~20,000 cells are sorted by a merge sort,
    # thousands by a counting sort: both stable, the same order)
    for n in (0, 1, 7, 360, 2500):
        xy = rng.normal(0.0, 2.0, (n, 2))
        if n == 360:
            xy[:200] = rng.normal(1.0, 0.05, (200, 2))  # many points a cell
        xy[: n // 5] = np.round(xy[: n // 5] / 0.04) * 0.04  # points on cell borders
        pose = Pose2(*rng.normal(0.0, 5.0, 3))
        near = xy[np.hypot(xy[:, 0], xy[:, 1]) <= 3.0]
        want = pose.transform_points(voxel_thin(near, 0.04))
        got, ok = k.thin_to_odom(
            xy, 3.0, 0.04, math.cos(pose.theta), math.sin(pose.theta), pose.x, pose.y, 1 << 22
        )
        assert ok
        np.testing.assert_array_equal(got, want.reshape(-1, 2))
    # a box of cells beyond the bound is left to numpy
    _, ok = k.thin_to_odom(np.array([[0.0, 0.0], [2.0, 2.0]]), 3.0, 0.001, 1.0, 0.0, 0.0, 0.0, 100)
    assert not ok


def test_scan_and_band_points_are_numpys() -> None:
    rng = np.random.default_rng(7)
    a = -np.pi + (np.arange(360) + 0.5) * (2 * np.pi / 360)
    r = rng.uniform(0.0, 12.0, 360)
    r[rng.random(360) < 0.2] = np.inf
    r[:3] = [np.nan, 0.1, 10.0]  # no return, the minimum (valid), the maximum (not)
    scan = LaserScan(a, r, 0.1, 10.0)
    np.testing.assert_array_equal(k.scan_xy(r, np.cos(a), np.sin(a), 0.1, 10.0), scan.points())
    cloud = rng.normal(0.0, 1.0, (3000, 3))
    cloud[::40, 2] = np.nan
    view = cloud[::3]  # a strided view, as the drive guard passes it
    band = (view[:, 2] >= 0.05) & (view[:, 2] <= 0.6)
    np.testing.assert_array_equal(k.band_xy(view, 0.05, 0.6), view[band, :2])


def test_arc_clearances_are_the_arcs_points_clearances() -> None:
    """`arc_clearances` (the guard's arcs sampled and measured in one compiled pass) gives
    `LocalSafety.clearance` of `LocalSafety._arc`'s points bit for bit: forwards and
    backwards, straight (|kappa| < 1e-9), turning both ways, any pose."""
    from planning.config import SafetyConfig
    from planning.footprint import Footprint
    from planning.safety import LocalSafety

    rng = np.random.default_rng(3)
    layer = LocalSafety(Footprint(0.3, 0.1), SafetyConfig(), 0.5, 0.5, 1.0)
    for trial in range(300):
        layer._points = rng.uniform(-4.0, 4.0, (int(rng.integers(1, 600)), 2))
        layer._dirty = False
        odom = Pose2(*rng.normal(0.0, 1.5, 3))
        v = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 0.6))
        w = 0.0 if trial % 5 == 0 else float(rng.uniform(-1.5, 1.5))
        if trial % 7 == 0:
            w = 1e-12  # straight within the kernel's tolerance
        length = float(rng.uniform(0.02, 2.5))
        want = layer.clearance(layer._arc(odom, v, w, length))
        got = layer._arc_clearance(odom, v, w, length)
        np.testing.assert_array_equal(got, want)
