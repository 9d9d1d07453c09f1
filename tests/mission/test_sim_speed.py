"""The simulator's start-up shortcuts give what the straightforward code gives (issue 19)."""

from __future__ import annotations

import numpy as np

from mission.config import AriadneConfig
from mission.hardware.sim.raycast import column_groups
from mission.hardware.sim.sensors import DepthCameraRig


def _unique_groups(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference: ``np.unique`` of the rows, groups renumbered by their first ray."""
    key = np.column_stack([origins, dirs[:, :2]])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inverse.ravel()].astype(np.int64), first[order].astype(np.int64)


def test_column_groups_match_unique_on_the_default_rig() -> None:
    rig = DepthCameraRig(AriadneConfig().sensors.depth_cameras)
    group, first = column_groups(rig.origins_base, rig.dirs_base)
    ref_group, ref_first = _unique_groups(rig.origins_base, rig.dirs_base)
    assert group.dtype == np.int64 and first.dtype == np.int64
    np.testing.assert_array_equal(group, ref_group)
    np.testing.assert_array_equal(first, ref_first)
    assert first.size == 320  # two 160-column level cameras


def test_column_groups_match_unique_on_shuffled_duplicates() -> None:
    # few distinct rows in random order, with -0.0 next to 0.0 (equal by value, as in
    # np.unique) and rows that differ in one column only
    rng = np.random.default_rng(3)
    base = rng.integers(-2, 3, size=(7, 6)).astype(np.float64)
    base[0, 2] = -0.0
    base[1] = base[0]
    base[1, 2] = 0.0
    base[2] = base[0]
    base[2, 4] = 5.0
    rows = base[rng.integers(0, len(base), size=500)]
    group, first = column_groups(rows[:, :3], rows[:, 3:])
    ref_group, ref_first = _unique_groups(rows[:, :3], rows[:, 3:])
    np.testing.assert_array_equal(group, ref_group)
    np.testing.assert_array_equal(first, ref_first)
    # every ray's group starts at a ray equal to it, and the first rays are increasing
    key = np.column_stack([rows[:, :3], rows[:, 3:5]])
    assert (key[first[group]] == key).all() and (np.diff(first) > 0).all()


def test_column_groups_of_no_rays() -> None:
    group, first = column_groups(np.zeros((0, 3)), np.zeros((0, 3)))
    assert group.shape == (0,) and first.shape == (0,)


def test_lidar_ranges_equal_the_numpy_expression() -> None:
    """`Lidar.scan`'s compiled ranges: ``t_hit + noise * sigma``, inf where not finite or
    outside [min, max), as the numpy expression it replaced gives them, bit for bit (no
    hits, ranges at and around both limits, the configured lidar's draws)."""
    from mission.hardware.sim.sensors import Lidar, _lidar_ranges

    cfg = AriadneConfig().sensors.lidar
    rng = np.random.default_rng(29)
    for k in range(200):
        n = int(rng.integers(0, 800))
        t = (rng.random(n) * (cfg.max_range_m + 1.0)).astype(np.float32)
        t[rng.random(n) < 0.2] = np.inf
        if n > 4:
            t[:4] = np.array([cfg.min_range_m, cfg.max_range_m, 0.0, np.nan], dtype=np.float32)
        noise = rng.standard_normal(n)
        sigma = cfg.noise_sigma_m if k % 2 else 0.0
        r = t.astype(np.float64)
        r = r + noise * sigma
        with np.errstate(invalid="ignore"):
            r[~np.isfinite(r) | (r >= cfg.max_range_m) | (r < cfg.min_range_m)] = np.inf
        got = _lidar_ranges(t, noise, sigma, cfg.min_range_m, cfg.max_range_m)
        assert np.array_equal(got.view(np.uint64), r.view(np.uint64))
    lidar = Lidar(cfg)
    t = np.full(lidar.n_rays, 2.5, dtype=np.float32)
    a, b = lidar.scan(t, np.random.default_rng(1)), np.random.default_rng(1)
    want = t.astype(np.float64) + b.standard_normal(t.size) * cfg.noise_sigma_m
    assert np.array_equal(a.ranges_m, want)
