"""Margin as cost, collision as the only wall, and backing out (planning.retreat)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.grid import GridMap
from planning.astar import StartInCollisionError, UnreachableError, plan
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.retreat import RetreatError, retreat_path

RES = 0.05


def _corridor_with_pocket(pocket_w_cells: int = 16, squeeze: bool = False) -> GridMap:
    """10 x 5 m at 5 cm, origin (0, 0): a 1.0 m corridor along y in [2, 3], a pocket
    ``pocket_w_cells`` wide going north at x in [4.6, 4.6 + w] up to y = 5 - 0.5."""
    data = np.full((100, 200), 100, dtype=np.int8)
    data[40:60, 10:190] = 0
    data[60:90, 92 : 92 + pocket_w_cells] = 0
    if squeeze:  # the map narrowed the pocket's end to 0.4 m around a robot there
        data[80:90, 92:96] = 100
        data[80:90, 92 + pocket_w_cells - 4 : 92 + pocket_w_cells] = 100
    return GridMap(data, RES)


def _trajectory(x: float) -> np.ndarray:
    """From (1, 2.5) east to (x, 2.5), then north up the pocket to (x, 4.1); 0.25 m apart."""
    east = [(1.0 + 0.25 * i, 2.5) for i in range(int((x - 1.0) / 0.25) + 1)]
    north = [(x, 2.5 + 0.25 * i) for i in range(1, 7)] + [(x, 4.1)]
    return np.array(east + north)


def test_margin_cells_are_traversable_at_a_cost_and_both_costmap_paths_agree() -> None:
    grid = _corridor_with_pocket()
    cfg = PlanningConfig()
    cm = Costmap.from_grid(grid, 0.3, cfg)
    fp = cm.footprint
    d = cm.distance_m
    assert np.array_equal(cm.traversable, (grid.data == 0) & (d >= 0.3))
    margin = cm.traversable & (d < 0.4)
    assert margin.any() and np.all(cm.cost[margin] > 1.0 + cfg.clearance_weight)
    assert np.array_equal(cm.cost[cm.traversable], fp.cost(d[cm.traversable]))
    # the general numpy path (forced by unknown cells with a cost factor) gives the same
    # traversability and costs as the compiled one in the known cells
    data = grid.data.copy()
    data[0, 0] = -1
    cfg_u = PlanningConfig(unknown_traversable=True, unknown_cost_factor=2.0)
    general = Costmap.from_grid(GridMap(data, RES), 0.3, cfg_u)
    known = data >= 0
    assert np.array_equal(general.traversable[known], cm.traversable[known])
    assert np.array_equal(general.cost[known], cm.cost[known])


def test_a_start_inside_the_margin_plans_out_of_a_pocket() -> None:
    cm = Costmap.from_grid(_corridor_with_pocket(), 0.3)
    start = (5.0, 4.1)  # pocket 0.8 m wide: clearance 0.375 m, inside the 0.1 m margin
    assert 0.3 <= cm.clearance_xy([start])[0] < 0.4
    res = plan(cm, start, (1.0, 2.5))
    assert not res.start_snapped and not res.start_in_collision and res.retreat_m == 0
    assert cm.is_free_xy(res.path_xy).all()
    # the path stays centred in the pocket (the margin's cost grows towards the walls)
    in_pocket = res.path_xy[res.path_xy[:, 1] > 3.2]
    assert np.abs(in_pocket[:, 0] - 5.0).max() <= RES


def test_a_start_in_collision_backs_out_along_the_trajectory() -> None:
    cm = Costmap.from_grid(_corridor_with_pocket(squeeze=True), 0.3)
    start = (5.0, 4.1)
    assert cm.in_collision_xy([start])[0]
    traj = _trajectory(5.0)
    res = plan(cm, start, (1.0, 2.5), retreat_xy=traj)
    assert res.start_in_collision and res.start_xy == start
    prefix = res.path_xy[: res.retreat_vertices + 1]
    assert np.allclose(prefix[:, 0], 5.0) and np.all(np.diff(prefix[:, 1]) < 0)
    # it backs out just past the squeeze (y < 4.0 - 0.3 m) and no farther than needed
    end = prefix[-1]
    assert cm.is_free_xy([end])[0] and not cm.is_free_xy(prefix[:-1]).any()
    assert 3.6 < end[1] < 3.85
    assert res.retreat_m == pytest.approx(4.1 - end[1], abs=1e-9)
    assert cm.is_free_xy(res.path_xy[res.retreat_vertices :]).all()
    assert res.length_m == pytest.approx(
        float(np.hypot(*np.diff(res.path_xy, axis=0).T).sum()), rel=1e-9
    )
    # without a trajectory: the old behaviour, snapping (and saying so)
    snapped = plan(cm, start, (1.0, 2.5))
    assert snapped.start_in_collision and snapped.start_snapped
    # a trajectory that does not lead out within retreat_max_m: no guess, a clear error
    short = Costmap.from_grid(
        _corridor_with_pocket(squeeze=True), 0.3, PlanningConfig(retreat_max_m=0.2)
    )
    with pytest.raises(StartInCollisionError, match=r"in collision on the map .* cannot back out"):
        plan(short, start, (1.0, 2.5), retreat_xy=traj)


def test_cut_off_from_the_goal_backs_out_to_where_the_map_connects() -> None:
    grid = _corridor_with_pocket()
    data = grid.data.copy()
    data[60:64, 92:95] = 100  # the pocket's mouth narrowed to 0.5 m on the map
    data[60:64, 105:108] = 100
    cm = Costmap.from_grid(GridMap(data, RES), 0.3)
    start, goal = (5.0, 4.1), (1.0, 2.5)
    with pytest.raises(UnreachableError):
        plan(cm, start, goal)
    res = plan(cm, start, goal, retreat_xy=_trajectory(5.0))
    assert not res.start_in_collision and res.retreat_m > 1.0
    assert cm.is_free_xy(res.path_xy[res.retreat_vertices :]).all()
    assert math.dist(res.path_xy[-1], goal) < 0.05


def test_retreat_joins_where_the_way_back_is_shortest() -> None:
    # into the pocket and (part way) out again: the newest visit of the robot's place is
    # the back-out itself; walking back from it would only retrace it into the pocket
    cm = Costmap.from_grid(_corridor_with_pocket(squeeze=True), 0.3)
    out_again = np.array([(5.0, 4.1 - 0.1 * i) for i in range(1, 3)])  # back to y = 3.9
    traj = np.vstack([_trajectory(5.0), out_again])
    path = retreat_path(cm, (5.0, 3.9), traj)
    assert np.all(np.diff(path[:, 1]) < 0) and path[-1, 1] > 3.6
    # beyond_m carries on while the points stay accepted
    longer = retreat_path(cm, (5.0, 3.9), traj, beyond_m=0.3)
    assert longer[-1, 1] == pytest.approx(path[-1, 1] - 0.3, abs=RES)


def test_retreat_refuses_what_the_map_contradicts() -> None:
    cm = Costmap.from_grid(_corridor_with_pocket(squeeze=True), 0.3)
    data = cm.grid.data.copy()
    data[70, 92:108] = 100  # a wall across the pocket below the robot, on the trajectory
    blocked = Costmap.from_grid(GridMap(data, RES), 0.3)
    with pytest.raises(RetreatError, match="runs through an obstacle"):
        retreat_path(blocked, (5.0, 4.1), _trajectory(5.0))
    with pytest.raises(RetreatError, match="no recorded trajectory"):
        retreat_path(cm, (5.0, 4.1), np.zeros((0, 2)))
    with pytest.raises(RetreatError, match="from the robot"):
        retreat_path(cm, (5.0, 4.1), np.array([[1.0, 2.5]]), max_length_m=1.0)
    with pytest.raises(RetreatError, match=r"within 0\.3 m back"):
        retreat_path(cm, (5.0, 4.1), _trajectory(5.0), max_length_m=0.3)
