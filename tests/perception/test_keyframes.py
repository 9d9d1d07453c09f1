"""Keyframes: virtual scans (homing III-B), disk-backed clouds, index.jsonl round trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from perception.errors import DataError
from perception.geometry import Pose2
from perception.keyframes import KeyframeStore, virtual_scan
from perception.observation import LaserScan


def _wall_cloud(x_m: float, rng: np.random.Generator, n: int = 20000) -> np.ndarray:
    """Points on a wall x = x_m, y in [-3, 3], z in [0, 2] (base frame)."""
    return np.column_stack([np.full(n, x_m), rng.uniform(-3, 3, n), rng.uniform(0, 2, n)])


def test_virtual_scan_of_a_wall_gives_planar_ranges(rng: np.random.Generator) -> None:
    cloud = _wall_cloud(2.0, rng)
    s = virtual_scan(cloud, height_m=0.3, band_m=0.05, bins=90, max_range_m=4.5)
    assert s.angles_rad.shape == (90,)
    assert s.angles_rad.min() > -math.pi / 4 and s.angles_rad.max() < math.pi / 4
    m = np.isfinite(s.ranges_m)
    assert m.sum() >= 85
    # nearest point of a bin lies within the bin: range >= 2 / cos(bin edge nearest 0)
    expected = 2.0 / np.cos(s.angles_rad[m])
    assert np.allclose(s.ranges_m[m], expected, atol=0.05)


def test_virtual_scan_uses_only_the_height_band(rng: np.random.Generator) -> None:
    wall_far = _wall_cloud(3.0, rng)
    # a box face at x = 1 below the band (z < 0.2): must not appear in the scan at 0.3 m
    low = np.column_stack([np.full(5000, 1.0), rng.uniform(-3, 3, 5000), rng.uniform(0, 0.2, 5000)])
    s = virtual_scan(np.vstack([wall_far, low]), 0.3, 0.05, 45, 4.5)
    m = np.isfinite(s.ranges_m)
    assert np.all(s.ranges_m[m] >= 2.99)


def test_virtual_scan_drops_nan_and_inf_points(rng: np.random.Generator) -> None:
    cloud = _wall_cloud(2.0, rng, 2000)
    cloud[::7] = np.nan
    cloud[1::7, 0] = np.inf
    s = virtual_scan(cloud, 0.3, 0.1, 30, 4.5)
    assert np.all(np.isfinite(s.ranges_m) | np.isinf(s.ranges_m))
    assert np.nanmin(s.ranges_m) >= 2.0 - 1e-9


def _scan() -> LaserScan:
    a = np.linspace(-1, 1, 5)
    return LaserScan(a, np.array([1.0, np.inf, 2.0, np.nan, 3.0]), 0.1, 8.0)


def test_store_writes_clouds_to_disk_and_reads_them_back(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    cloud = rng.normal(size=(100, 3))
    cloud[0] = np.nan  # dropped
    kf = store.add(1.5, Pose2(1, 2, 0.3), Pose2(1.1, 2, 0.3), _scan(), cloud, None)
    kf2 = store.add(2.0, Pose2(2, 2, 0.3), Pose2(2.1, 2, 0.3), _scan(), None, None)
    assert kf.cloud_path == tmp_path / "keyframes" / "000000.pcd" and kf.cloud_path.is_file()
    assert kf2.cloud_path is None and kf2.load_cloud().shape == (0, 3)
    back = kf.load_cloud()
    assert back.shape == (99, 3)
    assert np.allclose(back, cloud[1:], atol=1e-6)  # float32 on disk
    lines = (tmp_path / "keyframes" / "index.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    assert set(rec) >= {"id", "stamp_s", "odom", "slam", "scan", "cloud"}
    assert rec["scan"]["ranges_m"][1] is None  # no inf in JSON


def test_store_open_round_trip_with_updated_poses(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    for i in range(3):
        store.add(i, Pose2(i, 0, 0), Pose2(i, 0, 0), _scan(), rng.normal(size=(10, 3)), _scan())
    store.set_map_poses({1: Pose2(1.0, 0.5, 0.1)})
    store.flush()
    back = KeyframeStore.open(tmp_path)  # DIR or DIR/keyframes
    assert len(back) == 3
    assert back[1].T_map_base.is_close(Pose2(1.0, 0.5, 0.1), 1e-9, 1e-9)
    assert back[2].virtual_scan is not None
    r = back[0].scan.ranges_m
    assert np.isinf(r[1]) and np.isinf(r[3]) and r[4] == 3.0
    assert back[2].load_cloud().shape == (10, 3)


def test_open_skips_truncated_last_line_and_rejects_garbage(tmp_path: Path, rng) -> None:
    store = KeyframeStore(tmp_path / "keyframes")
    store.add(0.0, Pose2(), Pose2(), _scan())
    idx = tmp_path / "keyframes" / "index.jsonl"
    idx.write_text(idx.read_text() + '{"id": 1, "stamp_')
    assert len(KeyframeStore.open(tmp_path)) == 1
    idx.write_text('garbage\n{"id": 0}\n')
    with pytest.raises(DataError, match=r"index\.jsonl:1"):
        KeyframeStore.open(tmp_path)


def test_memory_store_uses_a_temporary_directory(rng) -> None:
    store = KeyframeStore(None)
    kf = store.add(0.0, Pose2(), Pose2(), _scan(), rng.normal(size=(50, 3)))
    assert kf.cloud_path is not None and kf.cloud_path.is_file()
    assert kf.load_cloud().shape == (50, 3)
