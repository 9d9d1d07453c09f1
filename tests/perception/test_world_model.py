"""World model: keyframe policy, cheap ticks, maps at SLAM poses, consistency inputs, layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from perception.config import MappingConfig, SlamConfig
from perception.geometry import Pose2
from perception.observation import Observation
from perception.world_model import WorldModel
from tests.perception.synthetic_world import make_scan, ring_world


def _wall_cloud(rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    """Base-frame cloud: a wall 2 m ahead and a low box 1 m ahead, left of centre."""
    wall = np.column_stack([np.full(n, 2.0), rng.uniform(-1.5, 1.5, n), rng.uniform(0, 1.5, n)])
    box = np.column_stack(
        [np.full(n // 4, 1.0), rng.uniform(0.2, 0.6, n // 4), rng.uniform(0.0, 0.3, n // 4)]
    )
    return np.vstack([wall, box])


def test_keyframe_only_after_motion_and_pose_follows_odometry(rng) -> None:
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    segs = ring_world()
    p = Pose2(-1.0, -1.0, 0.0)
    kf0 = wm.update(Observation(0.0, p, scan=make_scan(segs, p, rng)))
    assert kf0 is not None and kf0.id == 0
    assert kf0.T_map_base.is_close(p, 1e-9, 1e-9)  # map frame == odometry frame at start
    for i in range(1, 3):  # 0.2 m: no keyframe yet
        q = Pose2(-1.0 + 0.1 * i, -1.0, 0.0)
        assert wm.update(Observation(0.1 * i, q, scan=make_scan(segs, q, rng))) is None
        assert wm.pose().is_close(q, 0.02, 0.01)
    q = Pose2(-0.7, -1.0, 0.0)
    kf1 = wm.update(Observation(0.3, q, scan=make_scan(segs, q, rng)))
    assert kf1 is not None and kf1.id == 1
    assert wm.map_version == 2
    # rotation alone also makes a keyframe
    r = Pose2(-0.7, -1.0, np.radians(11))
    assert wm.update(Observation(0.4, r, scan=make_scan(segs, r, rng))) is not None


def test_waits_for_a_depth_frame_then_builds_virtual_scan_and_3d_map(rng, tmp_path) -> None:
    wm = WorldModel(mapping=MappingConfig(), slam=SlamConfig(), storage_dir=tmp_path)
    segs = ring_world()
    p0 = Pose2(-1.0, -1.0, 0.0)
    assert wm.update(Observation(0.0, p0, _wall_cloud(rng), make_scan(segs, p0, rng))) is not None
    p1 = Pose2(-0.65, -1.0, 0.0)
    # due, but a depth frame is expected (seen before): wait for it
    assert wm.update(Observation(0.1, p1, None, make_scan(segs, p1, rng))) is None
    kf = wm.update(Observation(0.2, p1, _wall_cloud(rng), make_scan(segs, p1, rng)))
    assert kf is not None and kf.virtual_scan is not None and kf.cloud_path is not None
    assert np.isfinite(kf.virtual_scan.ranges_m).sum() > 20
    assert (tmp_path / "keyframes" / "000001.pcd").is_file()
    og = wm.obstacle_grid()
    g = wm.grid()
    assert og.shape == g.shape and (og.data == 100).sum() > (g.data == 100).sum()
    # the low box 1 m ahead of keyframe 1 is an obstacle in the combined grid
    box_map = kf.T_map_base.transform_points(np.array([[1.05, 0.4]]))
    rc = og.world_to_cell(box_map)[0]
    assert (og.data[rc[0] - 2 : rc[0] + 3, rc[1] - 2 : rc[1] + 3] == 100).any()
    # times out waiting: a keyframe without a cloud
    p2 = Pose2(-0.3, -1.0, 0.0)
    assert wm.update(Observation(0.3, p2, None, make_scan(segs, p2, rng))) is None
    kf2 = wm.update(Observation(1.5, p2, None, make_scan(segs, p2, rng)))
    assert kf2 is not None and kf2.cloud_path is None


def test_nan_points_are_dropped(rng) -> None:
    wm = WorldModel(mapping=MappingConfig(use_octomap=False))
    cloud = _wall_cloud(rng)
    cloud[::5] = np.nan
    kf = wm.update(Observation(0.0, Pose2(), cloud, None))
    assert kf is not None  # virtual scan used for SLAM when there is no lidar
    assert wm.stats.dropped_points == int(np.ceil(cloud.shape[0] / 5))
    assert np.isfinite(kf.load_cloud()).all()


def test_a_frame_without_valid_points_makes_a_keyframe_without_a_cloud(rng) -> None:
    # a wall closer than the cameras' minimum range: every point NaN (or none at all)
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig())
    segs = ring_world()
    p = Pose2(-1.0, -1.0, 0.0)
    kf = wm.update(Observation(0.0, p, np.full((10, 3), np.nan), make_scan(segs, p, rng)))
    assert kf is not None and kf.cloud_path is None
    assert len(wm.keyframes) == len(wm.slam) == 1


def test_scans_for_consistency_and_flush_layout(rng, tmp_path: Path) -> None:
    wm = WorldModel(mapping=MappingConfig(use_octomap=False), storage_dir=tmp_path)
    segs = ring_world()
    for i in range(12):
        p = Pose2(-1.0 + 0.3 * i, -1.0, 0.0)
        wm.update(Observation(0.1 * i, p, _wall_cloud(rng, 1000), make_scan(segs, p, rng)))
    poses_map, scans, poses_odom, ids = wm.scans_for_consistency()
    assert poses_map.shape == poses_odom.shape == (12, 3) and len(scans) == len(ids) == 12
    assert scans[0].angles_rad.max() < np.pi / 4 + 1e-9  # virtual scans by default
    _, lidar, _, _ = wm.scans_for_consistency("scan")
    assert lidar[0].angles_rad.size == 360
    wm.flush()
    for name in ("graph.g2o", "map.pgm", "map.yaml", "keyframes/index.jsonl"):
        assert (tmp_path / name).is_file(), name
    rec = json.loads((tmp_path / "keyframes" / "index.jsonl").read_text().splitlines()[-1])
    assert rec["id"] == 11 and len(rec["slam"]) == 3


def test_false_loop_closure_changes_the_map(rng) -> None:
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False), slam=SlamConfig(loop_closure_min_separation=5)
    )
    segs = ring_world()
    for i in range(20):
        p = Pose2(-1.0 + 0.3 * i, -1.0, 0.0)
        wm.update(Observation(0.1 * i, p, None, make_scan(segs, p, rng)))
    before_pose, v = wm.pose(), wm.map_version
    g0 = wm.grid()
    wm.inject_false_loop_closure(1.0)
    assert wm.map_version > v
    assert wm.pose().distance_to(before_pose) > 0.5
    g1 = wm.grid()
    assert wm.stats.grid_rebuilds >= 1
    assert g1.shape != g0.shape or not np.array_equal(g1.data, g0.data)


def test_empty_world_model_is_well_defined() -> None:
    wm = WorldModel(mapping=MappingConfig(use_octomap=False))
    assert wm.pose() == Pose2() and wm.T_map_odom == Pose2()
    assert wm.grid().shape == (1, 1)
    assert wm.update(Observation(0.0, Pose2())) is None  # no scan, no cloud
    poses, scans, _, ids = wm.scans_for_consistency()
    assert poses.shape == (0, 3) and scans == [] and ids == []
    with pytest.raises(Exception, match="fewer than 2"):
        wm.inject_false_loop_closure(1.0)


def test_map_matching_frontend_corrects_keyframes_keeps_raw_odometry() -> None:
    """``slam.frontend: map_matching`` (sonar paper 3.2) online: keyframes are inserted at the
    matcher's corrected pose; their ``T_odom_base`` stays the raw odometry (the rewind's)."""
    from tests.perception.synthetic_world import drive

    truth, obs = drive(np.random.default_rng(5), laps=1.2)
    wm = WorldModel(
        mapping=MappingConfig(use_octomap=False), slam=SlamConfig(frontend="map_matching")
    )
    assert wm.matcher is not None
    raw = WorldModel(mapping=MappingConfig(use_octomap=False), slam=SlamConfig(frontend="odometry"))
    inserted = []
    for o in obs:
        raw.update(o)
        kf = wm.update(o)
        if kf is not None:
            inserted.append((kf.id, wm.matcher.pose(o.T_odom_base), o.T_odom_base))
    assert len(inserted) > 50
    for kid, corrected, odom in inserted:
        kf = wm.keyframes[kid]
        assert kf.T_odom_base.is_close(odom, 1e-12, 1e-12)
        assert kf.T_map_base.is_close(corrected, 1e-6, 1e-6)  # SLAM chains the matched poses
    applied = [r for r in wm.matcher.results if r.applied]
    assert applied  # the second lap re-enters the mapped ring: the matcher corrects
    # the map-matched end pose is closer to the truth than raw odometry's
    err_mm = wm.pose().distance_to(truth[-1])
    err_raw = raw.pose().distance_to(truth[-1])
    assert err_mm < 0.5 * err_raw  # measured 0.51 m vs 1.83 m
