"""Map-matching front-end on the real ACES log (Kümmerle et al. 2009 relations)."""

from __future__ import annotations

from pathlib import Path

import pytest

from perception.config import MapMatchingConfig
from perception.evaluation import relative_pose_error
from perception.logs import read_carmen
from perception.map_matching import build_map_matching, map_matching_run
from perception.offline_slam import ipc_stamps
from perception.trajectory_io import Trajectory, read_relations

pytestmark = pytest.mark.data


def test_aces_map_matching_beats_raw_odometry(data_dir: Path) -> None:
    path = data_dir / "carmen" / "aces.clf.bz2"
    log = read_carmen(path)
    # the relations use the ipc timestamp, not the logger timestamp read_carmen reports
    stamps = ipc_stamps(path, [r.line for r in log.scans])
    assert stamps is not None
    relations = read_relations(data_dir / "carmen" / "aces.relations")
    poses, grid, run = map_matching_run(log, MapMatchingConfig())
    assert poses.shape == (len(log.scans), 3)
    raw = relative_pose_error(Trajectory(stamps, log.poses_array()), relations, 0.01)
    mm = relative_pose_error(Trajectory(stamps, poses), relations, 0.01)
    assert mm.relations_used == raw.relations_used == len(relations)
    assert run.corrections > 100 and run.corridor_corrections > 0
    # measured: raw 0.549 m / 0.0406 rad, map matching 0.206 m / 0.0189 rad (0.199 m before
    # the rotation-at-the-bound deferral and the queue factor over the travel since the
    # previous correction; 0.17..0.35 m over a parameter sweep, 0.28 m with the office sonar
    # settings, so the margin is wide)
    assert mm.translational_error_mean_m < 0.8 * raw.translational_error_mean_m
    assert mm.rotational_error_mean_rad < 0.8 * raw.rotational_error_mean_rad
    assert grid.occupied().sum() > 1000


def test_build_map_matching_on_a_short_log(data_dir: Path) -> None:
    """The signature `ariadne map build --frontend map-matching` calls: (poses, grid)."""
    from dataclasses import replace

    log = read_carmen(data_dir / "carmen" / "aces.clf.bz2")
    log = replace(log, scans=log.scans[:300])
    poses, grid = build_map_matching(log)
    assert poses.shape == (300, 3)
    assert abs(poses[0] - log.scans[0].pose.as_array()).max() < 1e-9  # map frame = start
    assert grid.resolution_m == MapMatchingConfig().resolution_m and grid.occupied().any()
