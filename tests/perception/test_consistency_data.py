"""Acceptance of the consistency test on the shared real logs (issue 10).

Corrected ACES / FR079 maps test consistent; the same buildings at raw odometry poses test
inconsistent with many scans; a 0.5 m shift or a 2 degree rotation injected mid-trajectory is
caught; a path-local check (homing paper III-B, Fig. 2) through a good part of a corrupted map
is consistent and one through the broken part is not. Laser logs use Consist's 8 m maximum
range (the CLI default for logs) unless stated.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from perception.config import ConsistencyConfig
from perception.consistency import check_consistency
from perception.logs import ScanDataset, load_scan_dataset

pytestmark = pytest.mark.data

CFG = ConsistencyConfig(max_range_m=8.0)


@pytest.fixture(scope="module")
def aces(data_dir: Path) -> ScanDataset:
    return load_scan_dataset(data_dir / "carmen" / "aces-corrected.log.gz")


def _run(d: ScanDataset, poses_map: np.ndarray | None = None, cfg=CFG, path=None):
    pm = d.poses_map if poses_map is None else poses_map
    return check_consistency(pm, d.scans, d.poses_odom, cfg, path_xy=path, ids=d.ids)


def test_aces_corrected_is_consistent_and_raw_is_not(aces: ScanDataset, data_dir: Path) -> None:
    assert aces.kind == "carmen-corrected"
    res = _run(aces)
    assert res.consistent
    assert res.scans == 437  # 440 scans subsampled at 0.5 m / 10 deg
    assert res.pairs_tested > 7000
    assert res.inconsistent_scans == []
    raw = load_scan_dataset(data_dir / "carmen" / "aces.clf.bz2")
    assert raw.kind == "carmen-raw"
    bad = _run(raw)
    assert not bad.consistent
    assert bad.scans == 930
    assert len(bad.inconsistent_scans) >= 200  # measured 365


def test_aces_odometry_from_the_raw_log_agrees(aces: ScanDataset, data_dir: Path) -> None:
    """The odometry rebuilt from the corrected log's ODOM lines equals the raw log's."""
    matched = load_scan_dataset(
        data_dir / "carmen" / "aces-corrected.log.gz",
        odometry_log=data_dir / "carmen" / "aces.clf.bz2",
    )

    def rel(p: np.ndarray) -> np.ndarray:
        d = p[1:, :2] - p[:-1, :2]
        c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])

    np.testing.assert_allclose(rel(aces.poses_odom), rel(matched.poses_odom), atol=1e-3)


@pytest.mark.parametrize("kind", ["shift 0.5 m", "rotation 2 deg"])
def test_injected_error_is_caught(aces: ScanDataset, kind: str) -> None:
    pm = aces.poses_map.copy()
    k = len(pm) // 2
    if kind.startswith("shift"):
        pm[k:, 0] += 0.5
    else:
        a = math.radians(2.0)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        pivot = pm[k, :2].copy()
        pm[k:, :2] = (pm[k:, :2] - pivot) @ rot.T + pivot
        pm[k:, 2] += a
    res = _run(aces, pm)
    assert not res.consistent
    assert len(res.inconsistent_scans) >= 20  # measured 67 (shift), 101 (rotation)


def test_path_local_figure_2_case_from_aces(aces: ScanDataset) -> None:
    """Homing paper Fig. 2, built from ACES: the inner cross of corridors (scans 255 on) is
    displaced by (0.5, 0.3) m; max range 4.5 m (virtual scans), so scans within 9 m of the
    path are tested. A path along the top corridor (A->B) sees only the good outer loop; one
    down the middle corridor (C->D) crosses the displaced part."""
    cfg = ConsistencyConfig()  # max_range_m = 4.5, path_margin_factor = 2
    pm = aces.poses_map.copy()
    pm[255:, :2] += (0.5, 0.3)
    a_b = np.array([[12.0, 0.0], [22.0, 0.0]])
    c_d = np.array([[-0.5, -5.0], [-0.5, -30.0]])
    full = _run(aces, pm, cfg)
    assert not full.consistent
    good = _run(aces, pm, cfg, a_b)
    assert good.consistent and good.scans >= 20  # measured 30 scans
    broken = _run(aces, pm, cfg, c_d)
    assert not broken.consistent and len(broken.inconsistent_scans) >= 20  # measured 62
    assert set(broken.inconsistent_scans) <= set(full.tested_ids)
    # without the displacement the same path is consistent
    assert _run(aces, None, cfg, c_d).consistent


@pytest.fixture(scope="module")
def fr079_corrected(data_dir: Path) -> ScanDataset:
    return load_scan_dataset(data_dir / "carmen" / "freiburg-079-corrected.log.gz")


def test_fr079_corrected_is_consistent(fr079_corrected: ScanDataset) -> None:
    res = _run(fr079_corrected)
    assert res.consistent
    assert res.scans == 1254
    assert res.pairs_tested > 100_000  # measured 123,657
    assert res.inconsistent_scans == []


def test_fr079_raw_is_inconsistent(data_dir: Path) -> None:
    raw = load_scan_dataset(data_dir / "carmen" / "fr079.clf.bz2")
    assert raw.kind == "carmen-raw"
    res = _run(raw)
    assert not res.consistent
    assert res.scans == 1285
    assert len(res.inconsistent_scans) >= 500  # measured 792
