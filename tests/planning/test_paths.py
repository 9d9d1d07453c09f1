"""Path utilities: length, validity, smoothing, subsampling (homing paper III-C)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from perception.geometry import Pose2
from perception.grid import GridMap
from planning.astar import plan
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError
from planning.paths import path_is_valid, path_length, smooth_path, subsample_poses


def test_path_length() -> None:
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == pytest.approx(6.0)
    assert path_length(np.zeros((1, 2))) == 0.0
    with pytest.raises(PlanningInputError):
        path_length(np.array([[0.0, np.nan]]))


def _room_with_pillars(seed: int) -> GridMap:
    rng = np.random.default_rng(seed)
    data = np.zeros((100, 140), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    for _ in range(12):
        r, c = rng.integers(10, 90), rng.integers(15, 125)
        data[r - 4 : r + 4, c - 4 : c + 4] = 100
    return GridMap(data, 0.05)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_smoothing_keeps_path_valid_and_never_longer(seed: int) -> None:
    grid = _room_with_pillars(seed)
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig(snap_radius_m=1.0))
    try:
        res = plan(cm, (0.5, 0.5), (6.4, 4.4))
    except PlanningError:
        assume(False)  # pillars closed the room off: not a smoothing case
    smooth = smooth_path(res.path_xy, cm)
    assert path_is_valid(smooth, cm)
    assert path_length(smooth) <= res.length_m + 1e-9
    assert smooth[0] == pytest.approx(res.path_xy[0])
    assert smooth[-1] == pytest.approx(res.path_xy[-1])
    assert len(smooth) <= len(res.path_xy)


def test_validity_against_a_new_costmap() -> None:
    grid = GridMap(np.zeros((60, 100), dtype=np.int8), 0.05)
    cm = Costmap.from_grid(grid, 0.2)
    res = plan(cm, (0.5, 1.5), (4.5, 1.5))
    assert path_is_valid(res.path_xy, cm)
    blocked = grid.data.copy()
    blocked[25:35, 48:52] = 100  # a box on the straight path
    cm2 = Costmap.from_grid(GridMap(blocked, 0.05), 0.2)
    assert not path_is_valid(res.path_xy, cm2)
    # the part of the path already behind the obstacle is still valid
    past = int(np.argmax(res.path_xy[:, 0] > 3.2))
    assert path_is_valid(res.path_xy, cm2, start_index=past)


def test_subsample_every_metre_or_ten_degrees() -> None:
    # 0.1 m steps straight for 3 m, then turning on the spot in 2.5 degree steps
    poses = [Pose2(0.1 * i, 0.0, 0.0) for i in range(31)]
    poses += [Pose2(3.0, 0.0, math.radians(2.5 * k)) for k in range(1, 13)]
    idx = subsample_poses(poses, 1.0, math.radians(10.0))
    assert idx[0] == 0 and idx[-1] == len(poses) - 1
    assert idx[:4] == [0, 10, 20, 30]  # every 1 m
    turn = [i for i in idx if i > 30]
    # 10 degrees = 4 steps of 2.5 deg (30 + 4 = 34, 38, 42 = last)
    assert turn == [34, 38, 42]
    kept = [poses[i] for i in idx]
    for a, b in itertools.pairwise(kept[:-1]):
        assert a.distance_to(b) >= 1.0 - 1e-9 or abs(b.theta - a.theta) >= math.radians(10) - 1e-9
    assert subsample_poses([]) == []
    assert subsample_poses([Pose2()]) == [0]
