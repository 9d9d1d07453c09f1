"""Frontier detection, grouping, scoring, blacklisting and completion."""

from __future__ import annotations

import numpy as np
import pytest

from perception.grid import GridMap
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.frontiers import FrontierExplorer, find_frontiers, frontier_mask

RES = 0.05


def two_rooms(unknown_right: bool = True) -> GridMap:
    """6 m x 3 m: a known left room, a door, an unknown right room; a small unknown nook."""
    data = np.zeros((60, 120), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[:, 58:62] = 100
    data[20:40, 58:62] = 0  # 1 m door
    if unknown_right:
        data[1:-1, 62:-1] = -1
    data[1:3, 10:12] = -1  # 2 x 2 cell nook: 0.3 m of frontier, below min size 0.5 m
    return GridMap(data, RES)


def test_frontier_cells_groups_and_min_size() -> None:
    grid = two_rooms()
    mask = frontier_mask(grid)
    assert mask[21:39, 61].all()  # the door cells touching the unknown room (not by the frame)
    assert not mask[30, 30]
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
    fr = find_frontiers(grid, cm, (1.0, 1.5), PlanningConfig(frontier_min_size_m=0.5))
    assert len(fr) == 1  # the nook frontier is too small
    f = fr[0]
    assert f.reachable
    assert f.size_m == pytest.approx(18 * RES)  # the door minus the cells by its frame
    assert f.middle_xy[0] == pytest.approx(61.5 * RES)
    assert cm.is_free_xy(np.array([f.goal_xy])).all()
    assert f.distance_m == pytest.approx(np.hypot(f.goal_xy[0] - 1.0, f.goal_xy[1] - 1.5), rel=0.3)
    # the nook is an enclosed unknown pocket of 0.01 m^2: ignored unless asked for
    small = PlanningConfig(frontier_min_size_m=0.1)
    assert len(find_frontiers(grid, cm, (1.0, 1.5), small)) == 1
    small.frontier_min_unknown_area_m2 = 0.0
    assert len(find_frontiers(grid, cm, (1.0, 1.5), small)) == 2


def test_cost_prefers_near_large_frontiers() -> None:
    grid = two_rooms()
    data = grid.data.copy()
    data[1:-1, 1:10] = -1  # a big unknown strip on the far left as well
    grid = GridMap(data, RES)
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
    near_left = find_frontiers(grid, cm, (0.9, 1.5), PlanningConfig())
    assert near_left[0].middle_xy[0] < 1.0  # closest wins with the default weights
    size_heavy = PlanningConfig(frontier_distance_weight=0.1, frontier_size_weight=5.0)
    fr = find_frontiers(grid, cm, (2.9, 1.5), size_heavy)
    assert fr[0].size_m == max(f.size_m for f in fr)


def test_unreachable_frontier_is_not_a_goal_and_completion() -> None:
    grid = two_rooms()
    data = grid.data.copy()
    data[20:40, 58:62] = 100  # close the door: the unknown room is behind a wall
    data[1:3, 10:12] = 0
    grid = GridMap(data, RES)
    cm = Costmap.from_grid(grid, 0.2, PlanningConfig())
    ex = FrontierExplorer(PlanningConfig())
    assert ex.next_goal(grid, cm, (1.0, 1.5), 0.0) is None
    assert ex.complete


def _unknown_strip_explorer() -> tuple[GridMap, Costmap, FrontierExplorer]:
    """Two rooms with an unknown strip at the west wall; progress timeout 5 s."""
    grid = two_rooms()
    data = grid.data.copy()
    data[1:-1, 1:10] = -1
    grid = GridMap(data, RES)
    cfg = PlanningConfig(frontier_progress_timeout_s=5.0)
    return grid, Costmap.from_grid(grid, 0.2, cfg), FrontierExplorer(cfg)


def test_blacklisting_after_no_progress_and_unreachable() -> None:
    grid, cm, ex = _unknown_strip_explorer()
    g1 = ex.next_goal(grid, cm, (1.5, 1.5), 0.0)
    assert g1 is not None and not ex.complete
    assert ex.next_goal(grid, cm, (1.5, 1.5), 3.0) == g1  # still within the timeout
    g2 = ex.next_goal(grid, cm, (1.5, 1.5), 6.0)  # no progress for 6 s: blacklisted
    assert g2 is not None and g2 != g1 and g1 in ex.blacklist
    ex.mark_unreachable()
    assert ex.next_goal(grid, cm, (1.5, 1.5), 7.0) is None
    assert ex.complete


def test_progress_along_the_path_keeps_a_goal_whose_straight_line_distance_grows() -> None:
    # the way to another level winds round (down a ramp): measured along the path the
    # robot follows, a shrinking path keeps the goal however the straight line grows
    grid, cm, ex = _unknown_strip_explorer()
    g1 = ex.next_goal(grid, cm, (1.5, 1.5), 0.0, goal_path_m=None)
    assert g1 is not None
    for t, path_m in ((3.0, 20.0), (6.0, 19.0), (9.0, 18.0), (12.0, 17.0)):
        assert ex.next_goal(grid, cm, (1.5, 1.5), t, goal_path_m=path_m) == g1
    assert g1 not in ex.blacklist
    # the path stops shrinking: blacklisted after the timeout, as without it
    assert ex.next_goal(grid, cm, (1.5, 1.5), 18.0, goal_path_m=17.0) != g1
    assert g1 in ex.blacklist


def test_reached_goal_with_surviving_frontier_is_blacklisted() -> None:
    grid = two_rooms()
    cfg = PlanningConfig()
    cm = Costmap.from_grid(grid, 0.2, cfg)
    ex = FrontierExplorer(cfg)
    g = ex.next_goal(grid, cm, (1.0, 1.5), 0.0)
    assert g is not None
    assert ex.next_goal(grid, cm, g, 1.0) is None  # arrived, map unchanged: nothing left
    assert ex.complete


def speckled_tunnel() -> GridMap:
    """A 1.0 m tunnel 8 m long seen from its start: free to its far end, where unknown
    space begins (a frontier at x = 8 m), but at x = 5 m a row of obstacle speckles 0.25 m
    apart (range noise, or cells by the walls the beams only grazed) that a 0.6 m robot
    cannot pass on the map. The frontier is farther than ``frontier_goal_reach_m`` from
    every cell the robot reaches."""
    data = np.full((24, 220), -1, dtype=np.int8)
    data[1, :] = data[22, :] = 100  # walls: 20 free rows (1.0 m) between them
    data[:, 0] = 100
    data[2:22, 1:160] = 0
    data[2:22:5, 100] = 100  # speckles every 0.25 m across the tunnel at x = 5 m
    return GridMap(data, RES)


def test_a_frontier_beyond_reach_is_approached_not_given_up() -> None:
    grid = speckled_tunnel()
    cfg = PlanningConfig()
    cm = Costmap.from_grid(grid, 0.3, cfg)
    start = (0.5, 0.6)
    assert not any(f.reachable for f in find_frontiers(grid, cm, start, cfg))
    ex = FrontierExplorer(cfg)
    g = ex.next_goal(grid, cm, start, 0.0, home_xy=start)
    # the reachable point nearest to the tunnel's far frontier: clear of the speckles
    assert g is not None and not ex.complete and not ex.stuck
    assert 4.3 <= g[0] <= 4.75 and abs(g[1] - 0.6) <= 0.3
    assert "beyond reach" in ex.feedback
    assert ex.next_goal(grid, cm, start, 1.0, home_xy=start) == g  # committed to it
    # arrived and the map did not grow: nothing is left that the robot can get closer to
    assert ex.next_goal(grid, cm, g, 5.0, home_xy=start) is None
    assert ex.complete


def _frontier_mask_numpy(grid: GridMap, occupied: int, min_area_m2: float) -> np.ndarray:
    """The mask as its definition reads, in numpy (the compiled kernels must agree)."""
    from scipy import ndimage

    occ = grid.occupied(occupied)
    near_occ = ndimage.binary_dilation(occ, np.ones((3, 3), dtype=bool))
    unk = np.pad(grid.unknown() & ~near_occ, 1, constant_values=True)
    if min_area_m2 > 0:
        labels, _ = ndimage.label(unk)
        big = np.bincount(labels.ravel()) >= min_area_m2 / grid.resolution_m**2
        big[0] = False
        big[labels[0, 0]] = True
        unk = big[labels]
    near = unk[:-2, 1:-1] | unk[2:, 1:-1] | unk[1:-1, :-2] | unk[1:-1, 2:]
    return grid.free(occupied) & near


def test_frontier_mask_equals_its_definition_on_random_grids() -> None:
    rng = np.random.default_rng(3)
    values = np.array([-1, 0, 30, 50, 100], dtype=np.int8)
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        data = rng.choice(values, size=(h, w), p=rng.dirichlet(np.ones(5)))
        grid = GridMap(data, RES)
        for occupied, area in ((50, 0.0), (50, 0.01), (30, 0.05), (100, 0.0)):
            want = _frontier_mask_numpy(grid, occupied, area)
            assert np.array_equal(frontier_mask(grid, occupied, area), want)
