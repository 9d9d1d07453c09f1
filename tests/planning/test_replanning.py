"""Replanner: replan only when the map update invalidates the plan (depth-camera III-D)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.grid import GridMap
from planning.astar import plan
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError
from planning.replanning import HomeField, Replanner
from tests.planning.test_astar import centre, costmap_with_cost, random_cost


def hall(box: tuple[int, int] | None = None, wall: bool = False) -> Costmap:
    data = np.zeros((80, 200), dtype=np.int8)  # 10 m x 4 m
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    if box is not None:
        r, c = box
        data[r - 5 : r + 5, c - 5 : c + 5] = 100
    if wall:
        data[:, 120:124] = 100
    return Costmap.from_grid(GridMap(data, 0.05), 0.3, PlanningConfig())


def test_no_replan_while_the_plan_stays_valid() -> None:
    rp = Replanner(PlanningConfig())
    rp.set_goal((9.0, 2.0))
    assert rp.update(hall(), (1.0, 2.0), map_version=1)
    assert rp.last_reason == "initial" and rp.replans == 0
    path = rp.plan.path_xy.copy()
    # new map versions with an obstacle away from the path: checked, kept
    for v in range(2, 6):
        assert not rp.update(hall(box=(10, 100)), (1.0 + 0.2 * v, 2.0), map_version=v)
    assert rp.replans == 0 and rp.checks == 4
    assert np.array_equal(rp.plan.path_xy, path)
    # same version: not even checked
    assert not rp.update(hall(box=(40, 150)), (2.0, 2.0), map_version=5)
    assert rp.checks == 4


def test_blocking_obstacle_triggers_one_replan_with_reason() -> None:
    rp = Replanner(PlanningConfig())
    rp.set_goal((9.0, 2.0))
    rp.update(hall(), (1.0, 2.0), map_version=1)
    blocked = hall(box=(40, 100))  # a 0.5 m box on the straight path at x = 5 m
    assert rp.update(blocked, (1.5, 2.0), map_version=2)
    assert rp.replans == 1 and rp.last_reason == "path blocked"
    assert blocked.is_free_xy(rp.plan.path_xy).all()
    for v in range(3, 8):  # the detour stays valid
        assert not rp.update(blocked, (1.5 + 0.1 * v, 2.0), map_version=v)
    assert rp.replans == 1
    assert [e.reason for e in rp.events] == ["initial", "path blocked"]


@pytest.mark.parametrize("incremental", [False, True])
def test_off_path_and_forced_and_unreachable(incremental: bool) -> None:
    rp = Replanner(PlanningConfig(replan_off_path_m=0.5), incremental=incremental)
    rp.set_goal((9.0, 2.0))
    rp.update(hall(), (1.0, 2.0), map_version=1)
    assert rp.update(hall(), (3.0, 3.2), map_version=1)
    assert rp.last_reason == "off path"
    assert rp.update(hall(), (3.0, 3.2), map_version=1, force=True)
    assert rp.last_reason == "forced" and rp.replans == 2
    with pytest.raises(PlanningError):
        rp.update(hall(wall=True), (3.0, 3.2), map_version=2)
    assert rp.plan is None  # never keep following an invalid plan


def fresh_cost(cm: Costmap, start: tuple[float, float], goal: tuple[float, float]) -> float:
    try:
        return plan(cm, start, goal).cost_m
    except PlanningError:
        return math.inf


@pytest.mark.parametrize("seed", range(12))
def test_home_field_repairs_give_a_fresh_astar_cost(seed: int) -> None:
    """Random step costs, then local changes (blocks, openings, new costs) while the start
    moves: every plan off the repaired field costs what a fresh A* finds (to rounding),
    and only the first builds a whole field."""
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(8, 40, 2))
    cost = random_cost(h, w, 0.12, [0.0, 0.5, 3.0][seed % 3], seed)
    cost[:2, :2] = 1.0
    goal = centre(costmap_with_cost(cost).grid, (0, 0))
    field = HomeField(goal, max_changed_fraction=1.0)  # always repair (small grids)
    plans = 0
    for _ in range(25):
        s = (int(rng.integers(h)), int(rng.integers(w)))
        cost[s] = min(cost[s], 2.0)  # the start cell stays free
        cm = costmap_with_cost(cost)
        start = centre(cm.grid, s)
        ref = fresh_cost(cm, start, goal)
        try:
            res = field.plan(cm, start)
        except PlanningError:
            assert math.isinf(ref)
        else:
            plans += 1
            assert res.cost_m == pytest.approx(ref, rel=1e-9)
            cells = cm.grid.world_to_cell(res.path_xy)
            assert cm.traversable[cells[:, 0], cells[:, 1]].all()
            assert np.abs(np.diff(cells, axis=0)).max(initial=0) <= 1
        r, c, k = int(rng.integers(h)), int(rng.integers(w)), int(rng.integers(1, 4))
        patch = cost[max(r - k, 0) : r + k, max(c - k, 0) : c + k]
        patch[...] = [np.inf, 1.0, 1.0 + 5.0 * rng.random()][int(rng.integers(3))]
        cost[:2, :2] = 1.0
    assert plans > 5
    assert field.builds == 1 and field.repairs == 24


def test_home_field_rebuilds_on_new_geometry_and_blocked_goal() -> None:
    field = HomeField((9.0, 2.0), max_changed_fraction=0.5)  # a box changes ~10% of the hall
    first = field.plan(hall(), (1.0, 2.0))
    assert field.builds == 1
    again = field.plan(hall(), (1.0, 2.0))  # unchanged map: read off the field
    assert (field.builds, field.repairs, field.last_changed_cells) == (1, 1, 0)
    assert again.cost_m == first.cost_m and np.array_equal(again.path_xy, first.path_xy)
    detour = field.plan(hall(box=(40, 100)), (1.0, 2.0))
    assert field.builds == 1 and field.last_changed_cells > 100
    assert detour.cost_m == pytest.approx(fresh_cost(hall(box=(40, 100)), (1.0, 2.0), (9.0, 2.0)))
    assert detour.cost_m > first.cost_m
    bigger = np.zeros((80, 220), dtype=np.int8)  # the map grew: another geometry
    bigger[0, :] = bigger[-1, :] = bigger[:, 0] = bigger[:, -1] = 100
    cm = Costmap.from_grid(GridMap(bigger, 0.05), 0.3, PlanningConfig())
    res = field.plan(cm, (1.0, 2.0))
    assert field.builds == 2 and res.cost_m == pytest.approx(fresh_cost(cm, (1.0, 2.0), (9.0, 2.0)))
    near_goal = hall(box=(40, 186))  # an obstacle next to the goal: it snaps again
    res = field.plan(near_goal, (1.0, 2.0))
    assert field.builds == 3 and res.goal_snapped
    with pytest.raises(PlanningInputError, match="outside the map"):
        field.plan(near_goal, (-5.0, 2.0))
    with pytest.raises(PlanningError, match="unreachable"):
        field.plan(hall(wall=True), (1.0, 2.0))
    assert field.plan(hall(), (1.0, 2.0)).cost_m == pytest.approx(first.cost_m)


def test_incremental_replanner_replans_on_the_field() -> None:
    rp = Replanner(PlanningConfig(), incremental=True)
    rp.set_goal((9.0, 2.0))
    rp.update(hall(), (1.0, 2.0), map_version=1)
    blocked = hall(box=(40, 100))
    assert rp.update(blocked, (1.5, 2.0), map_version=2)
    assert rp.last_reason == "path blocked" and blocked.is_free_xy(rp.plan.path_xy).all()
    assert rp.field is not None and rp.field.builds + rp.field.repairs == 2
    assert rp.plan.cost_m == pytest.approx(fresh_cost(blocked, (1.5, 2.0), (9.0, 2.0)))
