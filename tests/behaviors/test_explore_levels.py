"""Explore on a world with height: a frontier that vanishes for a selection (levels)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from py_trees.common import Status

from behaviors.exploration import Explore
from behaviors.testing import FakeRobot, FakeWorld, install_blackboard, tick_until
from perception.geometry import Pose2
from perception.grid import GridMap


@dataclass
class _LevelWorld(FakeWorld):
    """`FakeWorld` that says it maps levels (one level, no projection object)."""

    levels: object = True

    def level_projection(self) -> None:
        return None


def _corridor(sealed: bool) -> GridMap:
    """A corridor 1.5 m wide from x = -1 m east to x = 9 m, unknown beyond (a frontier at
    x = 9 m); ``sealed``: a wall at x = 9 m (the frontier gone, as when the projection
    flickers at the crest of a ramp seen from its foot). 5 cm cells."""
    res = 0.05
    data = np.full((60, 260), -1, dtype=np.int8)  # x -2..11, y -1.5..1.5
    c = lambda x: round((x + 2.0) / res)  # noqa: E731
    r = lambda y: round((y + 1.5) / res)  # noqa: E731
    data[r(-0.75) : r(0.75), c(-1.0) : c(9.0)] = 0
    data[r(-0.75) - 1, c(-1.0) : c(9.0)] = 100
    data[r(0.75), c(-1.0) : c(9.0)] = 100
    data[r(-0.75) : r(0.75), c(-1.0) - 1] = 100
    if sealed:
        data[r(-0.75) : r(0.75), c(9.0) : c(9.0) + 2] = 100
    return GridMap(data, res, (-2.0, -1.5))


def test_a_frontier_that_vanishes_for_a_selection_does_not_end_the_exploration() -> None:
    robot = FakeRobot(Pose2(0.0, 0.0, 0.0))
    world = _LevelWorld(robot, map=_corridor(sealed=False))
    mission = install_blackboard(robot, world)
    events: list[tuple[str, dict]] = []
    mission.events = lambda name, fields: events.append((name, fields))
    leaf = Explore(replan_period_s=2.0, min_time_s=1.0)
    leaf.setup()
    # drive east for 6 s (~2.4 m at 0.4 m/s), then the frontier is gone from the map
    tick_until(leaf, robot, mission, until=lambda: mission.now() >= 6.0, max_ticks=200)
    assert leaf.status == Status.RUNNING
    x_sealed = robot.pose.x
    assert 1.0 < x_sealed < 4.0
    world.map = _corridor(sealed=True)
    world.map_version += 1
    tick_until(leaf, robot, mission, max_ticks=600)
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    # it drove to where the frontier was (its goal ~0.5 m short of x = 9) before it
    # counted the level explored: not complete at x ~2.4 m as one empty selection made it
    vanished = [f for name, f in events if name == "explore_vanished_frontier"]
    assert len(vanished) == 1
    assert vanished[0]["x"] > 8.0 and abs(vanished[0]["y"]) < 0.3
    assert robot.pose.x > vanished[0]["x"] - 0.6
    assert mission.exploration_complete
    assert math.isclose(robot.v, 0.0)
