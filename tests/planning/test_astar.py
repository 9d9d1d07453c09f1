"""A*: optimality against brute-force Dijkstra, clearance, snapping, bad input."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.grid import GridMap
from planning.astar import plan
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError
from planning.paths import densify, path_is_valid

RES = 0.1
NO_CLEARANCE = PlanningConfig(clearance_weight=0.0, safety_margin_m=0.0, snap_radius_m=0.0)


def brute_force_dijkstra(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """Shortest 8-connected length in cells, no corner cutting (reference implementation)."""
    h, w = free.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == goal:
            return d
        if d > dist[(r, c)]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == dc == 0:
                    continue
                rr, cc = r + dr, c + dc
                if not (0 <= rr < h and 0 <= cc < w) or not free[rr, cc]:
                    continue
                if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                    continue
                nd = d + (math.sqrt(2.0) if dr and dc else 1.0)
                if nd < dist.get((rr, cc), math.inf):
                    dist[(rr, cc)] = nd
                    heapq.heappush(heap, (nd, (rr, cc)))
    return math.inf


def centre(grid: GridMap, rc: tuple[int, int]) -> tuple[float, float]:
    x, y = grid.cell_to_world(np.array([rc]))[0]
    return float(x), float(y)


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(2, 14),
    w=st.integers(2, 14),
    density=st.floats(0.0, 0.45),
    seed=st.integers(0, 2**31 - 1),
)
def test_optimal_octile_length_matches_brute_force(h: int, w: int, density: float, seed: int):
    rng = np.random.default_rng(seed)
    data = np.where(rng.random((h, w)) < density, 100, 0).astype(np.int8)
    data[0, 0] = data[-1, -1] = 0
    grid = GridMap(data, RES, (-0.3, 0.7))
    cm = Costmap.from_grid(grid, 0.0, NO_CLEARANCE)
    ref = brute_force_dijkstra(data == 0, (0, 0), (h - 1, w - 1))
    if math.isinf(ref):
        with pytest.raises(PlanningError, match="unreachable"):
            plan(cm, centre(grid, (0, 0)), centre(grid, (h - 1, w - 1)))
        return
    res = plan(cm, centre(grid, (0, 0)), centre(grid, (h - 1, w - 1)))
    assert res.length_m == pytest.approx(ref * RES, rel=1e-9, abs=1e-9)
    assert res.cost_m == pytest.approx(ref * RES, rel=1e-9, abs=1e-9)


def test_open_grid_length_is_octile_distance() -> None:
    grid = GridMap(np.zeros((50, 80), dtype=np.int8), 0.05)
    cm = Costmap.from_grid(grid, 0.0, NO_CLEARANCE)
    res = plan(cm, centre(grid, (3, 2)), centre(grid, (40, 75)))
    dx, dy = 73, 37
    assert res.length_m == pytest.approx((dx + dy + (math.sqrt(2) - 2) * dy) * 0.05, rel=1e-9)


def _wall_grid() -> GridMap:
    # 8 m x 6 m room with an inner wall (a gap of 1.2 m at the top), 5 cm cells
    data = np.zeros((120, 160), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[:96, 78:82] = 100
    data[50:60, 30:34] = 100  # a pillar
    return GridMap(data, 0.05, (0.0, 0.0))


@pytest.mark.parametrize("radius", [0.1, 0.25, 0.4])
def test_path_never_closer_than_robot_radius(radius: float) -> None:
    grid = _wall_grid()
    cm = Costmap.from_grid(grid, radius, PlanningConfig())
    res = plan(cm, (1.0, 1.0), (7.0, 1.0))
    assert path_is_valid(res.path_xy, cm)
    obstacles = grid.cell_to_world(np.argwhere(grid.occupied()))
    pts = densify(res.path_xy, 0.01)
    d = np.sqrt(((pts[:, None, :] - obstacles[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    assert d.min() >= radius  # exact: distance to obstacle cell centres, every 1 cm
    assert res.path_xy[0] == pytest.approx([1.0, 1.0])
    assert res.path_xy[-1] == pytest.approx([7.0, 1.0])


def test_clearance_cost_moves_path_away_from_walls() -> None:
    grid = _wall_grid()
    plain = plan(Costmap.from_grid(grid, 0.2, PlanningConfig(clearance_weight=0.0)), (1, 1), (7, 1))
    safe = plan(Costmap.from_grid(grid, 0.2, PlanningConfig(clearance_weight=3.0)), (1, 1), (7, 1))
    cm = Costmap.from_grid(grid, 0.2)
    assert cm.clearance_xy(safe.path_xy).mean() > cm.clearance_xy(plain.path_xy).mean() + 0.05
    assert safe.length_m >= plain.length_m


def test_start_and_goal_snap_to_nearest_free_cell() -> None:
    grid = _wall_grid()
    cm = Costmap.from_grid(grid, 0.25, PlanningConfig(snap_radius_m=0.6))
    res = plan(cm, (0.1, 1.0), (4.0, 2.0))  # start too close to the wall, goal inside it
    assert res.start_snapped and res.goal_snapped
    assert cm.is_free_xy(res.path_xy).all()
    assert math.hypot(res.start_xy[0] - 0.1, res.start_xy[1] - 1.0) <= 0.6


def test_bad_inputs_raise_clear_errors() -> None:
    grid = _wall_grid()
    cm = Costmap.from_grid(grid, 0.25, PlanningConfig(snap_radius_m=0.2))
    with pytest.raises(PlanningInputError, match=r"start \(-5.000, 1.000\) is outside the map"):
        plan(cm, (-5, 1), (7, 1))
    with pytest.raises(PlanningInputError, match=r"goal .* outside the map"):
        plan(cm, (1, 1), (7, 100))
    with pytest.raises(PlanningInputError, match=r"goal .* in an obstacle .* no free cell"):
        plan(cm, (1, 1), (4.0, 2.0))
    with pytest.raises(PlanningInputError, match="finite"):
        plan(cm, (float("nan"), 1), (7, 1))
    with pytest.raises(PlanningInputError, match="empty"):
        Costmap.from_grid(GridMap(np.zeros((0, 0), dtype=np.int8), 0.05), 0.2)
    with pytest.raises(PlanningInputError, match="non-finite cells"):
        Costmap.from_array(np.array([[0.0, np.nan], [0.0, 0.0]]), 0.05, 0.2)
    with pytest.raises(PlanningInputError, match="origin"):
        Costmap.from_grid(GridMap(np.zeros((4, 4), dtype=np.int8), 0.05, (np.nan, 0.0)), 0.2)
    with pytest.raises(PlanningInputError, match="radius"):
        Costmap.from_grid(grid, float("nan"))


def test_unknown_space_by_configuration() -> None:
    data = np.zeros((40, 60), dtype=np.int8)
    data[:, 25:35] = -1  # an unknown band separates the two halves
    grid = GridMap(data, 0.05)
    with pytest.raises(PlanningError, match="unreachable"):
        plan(
            Costmap.from_grid(grid, 0.1, PlanningConfig(unknown_traversable=False)),
            (0.3, 1),
            (2.7, 1),
        )
    res = plan(
        Costmap.from_grid(grid, 0.1, PlanningConfig(unknown_traversable=True)), (0.3, 1), (2.7, 1)
    )
    assert res.length_m == pytest.approx(2.4, abs=0.06)


def test_extra_obstacle_map_is_combined() -> None:
    grid = GridMap(np.zeros((40, 60), dtype=np.int8), 0.05)
    coarse = np.zeros((20, 30), dtype=np.int8)
    coarse[:, 14:16] = 100  # a wall at x = 1.4..1.6 m on a 10 cm map
    extra = GridMap(coarse, 0.1)
    cm = Costmap.from_grid(grid, 0.1, PlanningConfig(), extra_obstacles=extra)
    assert cm.obstacle[:, 28:32].all() and not cm.obstacle[:, :27].any()
    with pytest.raises(PlanningError):
        plan(cm, (0.5, 1), (2.5, 1))


def reference_dijkstra(cost: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Cost-to-come on an (H, W) step-cost array (inf = blocked) with a binary heap: the
    kernels' moves and arithmetic (float32 cell sums, no corner cutting), in plain Python."""
    h, w = cost.shape
    c32 = cost.astype(np.float32)
    dist = np.full((h, w), np.inf)
    dist[start] = 0.0
    heap = [(0.0, start)]
    done = np.zeros((h, w), dtype=bool)
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if done[r, c]:
            continue
        done[r, c] = True
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr == dc == 0) or not (0 <= rr < h and 0 <= cc < w):
                    continue
                if not np.isfinite(c32[rr, cc]) or done[rr, cc]:
                    continue
                if dr and dc:
                    ok_r = 0 <= r + dr < h and np.isfinite(c32[r + dr, c])
                    if not (ok_r and np.isfinite(c32[r, c + dc])):
                        continue
                    step = math.sqrt(2.0) * 0.5
                else:
                    step = 0.5
                nd = d + step * float(np.float32(c32[r, c] + c32[rr, cc]))
                if nd < dist[rr, cc]:
                    dist[rr, cc] = nd
                    heapq.heappush(heap, (nd, (rr, cc)))
    return dist


def costmap_with_cost(cost: np.ndarray, res: float = RES) -> Costmap:
    """A Costmap whose step costs are ``cost`` (inf = blocked), for search tests."""
    free = np.isfinite(cost)
    grid = GridMap(np.where(free, 0, 100).astype(np.int8), res)
    dist = np.where(free, np.inf, 0.0)
    return Costmap(grid, 0.0, NO_CLEARANCE, ~free, dist, free, cost.astype(np.float64))


def random_cost(h: int, w: int, density: float, spread: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cost = 1.0 + spread * rng.random((h, w)) ** 2
    cost[rng.random((h, w)) < density] = np.inf
    cost[0, 0] = cost[-1, -1] = 1.0
    return cost


@settings(max_examples=80, deadline=None)
@given(
    h=st.integers(2, 24),
    w=st.integers(2, 24),
    density=st.floats(0.0, 0.4),
    spread=st.sampled_from([0.0, 0.3, 2.0, 40.0]),
    seed=st.integers(0, 2**31 - 1),
)
def test_weighted_cost_is_optimal_against_reference(
    h: int, w: int, density: float, spread: float, seed: int
) -> None:
    """A* with varying step costs (clearance-like, up to 41x) finds the reference optimum;
    its reported cost is the cost of the path it returns."""
    cost = random_cost(h, w, density, spread, seed)
    cm = costmap_with_cost(cost)
    ref = reference_dijkstra(cost, (0, 0))[-1, -1]
    start, goal = centre(cm.grid, (0, 0)), centre(cm.grid, (h - 1, w - 1))
    if math.isinf(ref):
        with pytest.raises(PlanningError, match="unreachable"):
            plan(cm, start, goal)
        return
    res = plan(cm, start, goal)
    assert res.cost_m == pytest.approx(ref * RES, rel=1e-12, abs=1e-12)
    cells = cm.grid.world_to_cell(res.path_xy)
    steps = np.abs(np.diff(cells, axis=0))
    assert steps.max(initial=0) <= 1 and (steps.sum(axis=1) > 0).all()  # 8-adjacent moves
    assert np.isfinite(cost[cells[:, 0], cells[:, 1]]).all()
    diag = steps.sum(axis=1) == 2  # no corner cutting
    a, b = cells[:-1][diag], cells[1:][diag]
    assert np.isfinite(cost[a[:, 0], b[:, 1]]).all() and np.isfinite(cost[b[:, 0], a[:, 1]]).all()
    c = cost[cells[:, 0], cells[:, 1]]
    lengths = np.where(diag, math.sqrt(2.0), 1.0)
    assert res.cost_m == pytest.approx(float((lengths * (c[:-1] + c[1:]) / 2).sum()) * RES)
    slow = plan(cm, start, goal, heuristic_weight=2.0)  # weighted A*: bounded suboptimality
    assert ref * RES - 1e-9 <= slow.cost_m <= 2.0 * ref * RES + 1e-9


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 30),
    w=st.integers(1, 30),
    density=st.floats(0.0, 0.4),
    spread=st.sampled_from([0.0, 1.0, 9.0]),
    seed=st.integers(0, 2**31 - 1),
)
def test_bucket_dijkstra_is_bit_identical_to_a_heap(
    h: int, w: int, density: float, spread: float, seed: int
) -> None:
    """The bucket-queue Dijkstra gives the binary-heap Dijkstra's values bit for bit."""
    from planning.frontiers import distance_field

    cost = random_cost(h, w, density, spread, seed)
    cm = costmap_with_cost(cost, res=1.0)
    ref = reference_dijkstra(cost, (0, 0))
    got = distance_field(cm, centre(cm.grid, (0, 0)))
    assert np.array_equal(got, ref)
    limit = float(np.nanmedian(np.where(np.isfinite(ref), ref, np.nan)))
    capped = distance_field(cm, centre(cm.grid, (0, 0)), max_distance_m=limit)
    settled = ref <= limit
    assert np.array_equal(capped[settled], ref[settled])


def test_plan_on_grid_reuses_the_costmap_of_an_unchanged_map() -> None:
    from planning.astar import costmap_of, plan_on_grid

    grid = _wall_grid()
    cfg = PlanningConfig()
    first = costmap_of(grid, 0.2, cfg)
    assert costmap_of(grid, 0.2, cfg) is first
    assert costmap_of(GridMap(grid.data.copy(), 0.05), 0.2, cfg) is first  # equal content
    assert costmap_of(grid, 0.25, cfg) is not first  # another radius
    res = plan_on_grid(grid, (1.0, 1.0), (7.0, 1.0), 0.2, cfg)
    again = plan_on_grid(grid, (1.0, 1.0), (7.0, 1.0), 0.2, cfg)
    assert again.cost_m == res.cost_m
    grid.data[60:120, 120] = 100  # changed in place: a new costmap, never a stale one
    changed = costmap_of(grid, 0.2, cfg)
    assert changed is not first and changed.obstacle[70, 120]
