"""The footprint test: the map against the robot's own trajectory (no wall where it was)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.consistency import footprint_test
from perception.errors import InputError
from perception.grid import GridMap


def _corridor(width_m: float = 1.0, length_m: float = 10.0, res: float = 0.05) -> GridMap:
    """A corridor along x, walls one cell thick at y = +-width/2 (cell faces there)."""
    rows = round((width_m + 2 * res) / res)
    data = np.zeros((rows, round(length_m / res)), dtype=np.int8)
    data[0, :] = data[-1, :] = 100
    return GridMap(data, res, (0.0, -width_m / 2 - res))


def _poses(n: int = 20, y: float = 0.0) -> np.ndarray:
    return np.column_stack([np.linspace(0.5, 9.5, n), np.full(n, y)])


def test_a_trajectory_down_the_middle_is_consistent() -> None:
    grid = _corridor()
    r = footprint_test(grid, _poses(), None, 0.15)
    assert r.consistent and r.tested == 20 and r.describe() == ""
    # 0.5 m to each wall's face: even a clearance of 0.45 m passes
    assert footprint_test(grid, _poses(), None, 0.45).consistent
    assert not footprint_test(grid, _poses(), None, 0.55).consistent


def test_a_wall_across_the_way_driven_is_found_with_its_distance() -> None:
    grid = _corridor()
    data = grid.data.copy()
    # a bent wall: one cell whose near face is 0.10 m beside the pose at x = 5.0
    col = round(5.0 / 0.05)
    row = round((0.10 + 0.55) / 0.05)  # cell [0.10, 0.15) m above the centre line
    data[row, col] = 100
    bent = GridMap(data, grid.resolution_m, grid.origin_xy)
    poses = _poses(19)  # x = 0.5, 1.0, ..., 9.5: keyframe 9 at x = 5.0
    r = footprint_test(bent, poses, list(range(100, 119)), 0.15)
    assert not r.consistent and r.violations == [109]
    assert r.distances_m[0] == pytest.approx(0.10, abs=1e-9)
    assert np.allclose(r.positions_xy, [[5.0, 0.0]])
    assert "keyframe 109 at (5.00, 0.00): 0.10 m" in r.describe()
    # 0.10 m is not within a 0.10 m clearance (strictly closer counts)
    assert footprint_test(bent, poses, None, 0.10).consistent


def test_path_restriction_nans_and_disabling() -> None:
    grid = _corridor()
    data = grid.data.copy()
    data[round(0.55 / 0.05), round(9.5 / 0.05)] = 100  # on the last pose itself
    bent = GridMap(data, grid.resolution_m, grid.origin_xy)
    poses = _poses(19)
    assert footprint_test(bent, poses, None, 0.15).violations == [18]
    # only poses within 2 m of a path along x in [0, 4] are tested
    path = np.array([[0.0, 0.0], [4.0, 0.0]])
    r = footprint_test(bent, poses, None, 0.15, path_xy=path, margin_m=2.0)
    assert r.consistent and r.tested == 12
    poses[3] = [math.nan, 0.0]
    assert footprint_test(bent, poses, None, 0.15).tested == 18
    assert footprint_test(bent, poses, None, 0.0).consistent  # 0 disables
    # a pose outside the grid has nothing around it to contradict
    assert footprint_test(bent, np.array([[-5.0, 0.0]]), None, 0.15).consistent


def test_bad_input_is_refused() -> None:
    with pytest.raises(InputError, match="2 ids for 3 poses"):
        footprint_test(_corridor(), _poses(3), [1, 2], 0.15)
    with pytest.raises(InputError, match=">= 0 m"):
        footprint_test(_corridor(), _poses(3), None, -0.1)
