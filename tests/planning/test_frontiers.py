"""Frontier detection, grouping, scoring, blacklisting and completion."""

from __future__ import annotations

import numpy as np
import pytest

from perception.grid import GridMap
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.frontiers import (
    FrontierExplorer,
    find_frontiers,
    frontier_mask,
    min_frontier_size_m,
)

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


def _random_explored_map(seed: int, shape: tuple[int, int] = (160, 220)) -> GridMap:
    """Rooms of random walls and pillars, with unknown blobs and an unknown margin: many
    frontiers of all sizes, some beside walls, some far from everything reachable."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    h, w = shape
    data = np.zeros(shape, dtype=np.int8)
    for _ in range(25):  # walls and pillars
        r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
        if rng.random() < 0.5:
            data[r : r + int(rng.integers(1, 3)), c : c + int(rng.integers(5, 60))] = 100
        else:
            data[r : r + int(rng.integers(2, 8)), c : c + int(rng.integers(2, 8))] = 100
    blobs = ndimage.gaussian_filter(rng.random(shape), 6.0)
    data[blobs > np.quantile(blobs, 0.7)] = -1
    data[: int(rng.integers(3, 20)), :] = -1
    data[:, w - int(rng.integers(3, 30)) :] = -1
    return GridMap(data, RES, (float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5))))


def test_goals_near_a_point_equal_the_whole_maps() -> None:
    """frontier_goals(near=...) (the goal candidates searched in a window around the
    frontiers that can be near the point) gives those frontiers exactly the goals of the
    whole map's search, and leaves out none that is near the point."""
    from planning.frontiers import _SAME_FRONTIER_M, _near, frontier_goals

    checked = far = 0
    for seed in range(12):
        grid = _random_explored_map(seed)
        cfg = PlanningConfig()
        # a wide robot on half the maps: goals far from their frontiers, beside walls
        cm = Costmap.from_grid(grid, 0.2 if seed % 2 else 0.45, cfg)
        free = np.argwhere(cm.traversable)
        robot = grid.cell_to_world(free[len(free) // 2 : len(free) // 2 + 1])[0]
        full = frontier_goals(grid, cm, robot, cfg)
        by_first = {(int(f.cells[0, 0]), int(f.cells[0, 1])): f for f in full}
        rng = np.random.default_rng(seed)
        points = [f.goal_xy for f in full if f.goal_xy is not None]
        points += [f.middle_xy for f in full]
        lo = np.asarray(grid.origin_xy)
        points += [tuple(lo + rng.uniform(0, 1, 2) * np.array([11.0, 8.0])) for _ in range(10)]
        for p in points:
            xy = (float(p[0]), float(p[1]))
            near = frontier_goals(grid, cm, robot, cfg, near=(xy, _SAME_FRONTIER_M))
            for f in near:
                g = by_first[(int(f.cells[0, 0]), int(f.cells[0, 1]))]
                assert np.array_equal(f.cells, g.cells)
                assert f.goal_xy == g.goal_xy and f.goal_cell == g.goal_cell
                assert f.middle_xy == g.middle_xy and f.centroid_xy == g.centroid_xy
                assert f.size_m == g.size_m
            got = {(int(f.cells[0, 0]), int(f.cells[0, 1])) for f in near}
            want = {k for k, f in by_first.items() if _near(f, xy, _SAME_FRONTIER_M)}
            assert want <= got
            checked += len(want)
        for f in full:  # goals that are not next to their frontier (the window matters)
            if f.goal_xy is not None:
                d = np.hypot(*(f.cells_xy - np.asarray(f.goal_xy)).T).min()
                far += bool(d > 0.3)
    assert checked > 50 and far >= 3


def test_explorer_near_goal_only_chooses_the_same_goals() -> None:
    """FrontierExplorer with near_goal_only (the windowed search while it follows a goal)
    chooses the same goals, with the same feedback and flags, as the whole map's search,
    over a sequence of maps that reveal more of the world around a moving robot."""
    for seed in range(4):
        grid0 = _random_explored_map(seed + 20)
        cfg = PlanningConfig()
        a, b = FrontierExplorer(cfg), FrontierExplorer(cfg, near_goal_only=True)
        rng = np.random.default_rng(seed)
        data = grid0.data.copy()
        cm = Costmap.from_grid(GridMap(data, RES, grid0.origin_xy), 0.2, cfg)
        free = np.argwhere(cm.traversable)
        robot = grid0.cell_to_world(free[len(free) // 3 : len(free) // 3 + 1])[0]
        kept = 0
        for step in range(14):
            grid = GridMap(data.copy(), RES, grid0.origin_xy)
            cm = Costmap.from_grid(grid, 0.2, cfg)
            ga = a.next_goal(grid, cm, robot, 2.0 * step, (0.0, 0.0))
            had = b.goal_xy is not None
            gb = b.next_goal(grid, cm, robot, 2.0 * step, (0.0, 0.0))
            assert ga == gb
            assert (a.feedback, a.complete, a.stuck, a.goals_chosen) == (
                b.feedback, b.complete, b.stuck, b.goals_chosen,
            )  # fmt: skip
            kept += had and gb is not None and a.goals_chosen == b.goals_chosen
            if ga is None:
                break
            # drive part of the way to the goal and reveal the unknown around the robot
            robot = robot + 0.5 * (np.asarray(ga) - robot)
            rc = grid.world_to_cell(robot[None])[0]
            r0, c0 = max(rc[0] - 25, 0), max(rc[1] - 25, 0)
            win = data[r0 : rc[0] + 25, c0 : rc[1] + 25]
            win[win < 0] = np.where(rng.random(win[win < 0].shape) < 0.03, 100, 0)
        assert kept >= 2


def test_a_gallery_narrower_than_the_min_size_still_has_its_frontier() -> None:
    """A 0.8 m gallery open at its end: its frontier is the width less the cells by the
    walls (0.7 m), under explore_lite's 0.75 m; a 0.6 m robot fits through, so it counts
    (it was dropped, and exploration of 0.8 m tunnels ended "complete" at the first bend)."""
    data = np.full((40, 120), 100, dtype=np.int8)  # 2 m x 6 m of rock
    data[12:28, 1:80] = 0  # a 0.8 m gallery (16 cells), 4 m long ...
    data[12:28, 80:119] = -1  # ... running on into unknown
    grid = GridMap(data, RES)
    cfg = PlanningConfig()
    assert cfg.frontier_min_size_m == 0.75
    cm = Costmap.from_grid(grid, 0.3, cfg)
    fr = find_frontiers(grid, cm, (0.5, 1.0), cfg)
    assert len(fr) == 1 and fr[0].reachable
    assert fr[0].size_m == pytest.approx(14 * RES)  # below 0.75, above the robot's 0.6
    assert fr[0].middle_xy[0] == pytest.approx(79.5 * RES)
    # a robot as wide as the gallery: the configured minimum holds
    assert min_frontier_size_m(cfg, 0.4) == 0.75 and min_frontier_size_m(cfg, 0.3) == 0.6
