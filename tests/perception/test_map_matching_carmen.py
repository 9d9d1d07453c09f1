"""Map-matching front-end on the real ACES log (Kümmerle et al. 2009 relations)."""

from __future__ import annotations

import bz2
from pathlib import Path

import numpy as np
import pytest

from perception.config import MapMatchingConfig
from perception.evaluation import relative_pose_error
from perception.logs import read_carmen
from perception.map_matching import build_map_matching
from perception.trajectory_io import Trajectory, read_relations

pytestmark = pytest.mark.data


def _ipc_stamps(path: Path, lines: list[int]) -> np.ndarray:
    """The relations use the ipc timestamp (third-last field), not the logger timestamp."""
    text = bz2.open(path, "rt").read().splitlines()
    return np.array([float(text[i - 1].split()[-3]) for i in lines])


def test_aces_map_matching_beats_raw_odometry(data_dir: Path) -> None:
    path = data_dir / "carmen" / "aces.clf.bz2"
    log = read_carmen(path)
    stamps = _ipc_stamps(path, [r.line for r in log.scans])
    relations = read_relations(data_dir / "carmen" / "aces.relations")
    poses, grid, run = build_map_matching(log, MapMatchingConfig(), return_run=True)
    assert poses.shape == (len(log.scans), 3)
    raw = relative_pose_error(Trajectory(stamps, log.poses_array()), relations, 0.01)
    mm = relative_pose_error(Trajectory(stamps, poses), relations, 0.01)
    assert mm.relations_used == raw.relations_used == len(relations)
    assert run.corrections > 100 and run.corridor_corrections > 0
    # measured: raw 0.549 m / 0.0406 rad, map matching 0.199 m / 0.0177 rad (0.17..0.35 m
    # over a parameter sweep, so the margin is wide)
    assert mm.translational_error_mean_m < 0.8 * raw.translational_error_mean_m
    assert mm.rotational_error_mean_rad < 0.8 * raw.rotational_error_mean_rad
    assert grid.occupied().sum() > 1000
