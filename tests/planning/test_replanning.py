"""Replanner: replan only when the map update invalidates the plan (depth-camera III-D)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.grid import GridMap
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError
from planning.replanning import Replanner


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


def test_off_path_and_forced_and_unreachable() -> None:
    rp = Replanner(PlanningConfig(replan_off_path_m=0.5))
    rp.set_goal((9.0, 2.0))
    rp.update(hall(), (1.0, 2.0), map_version=1)
    assert rp.update(hall(), (3.0, 3.2), map_version=1)
    assert rp.last_reason == "off path"
    assert rp.update(hall(), (3.0, 3.2), map_version=1, force=True)
    assert rp.last_reason == "forced" and rp.replans == 2
    with pytest.raises(PlanningError):
        rp.update(hall(wall=True), (3.0, 3.2), map_version=2)
    assert rp.plan is None  # never keep following an invalid plan
