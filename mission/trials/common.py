"""What every simulation trial needs: its configuration, the ground-truth map in the start
frame, coverage, and a driver that runs a behaviour tree in lock-step with the simulator."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from py_trees.common import Status

from perception.geometry import Pose2
from perception.grid import GridMap
from perception.observation import Observation

if TYPE_CHECKING:
    from mission.config import AriadneConfig


def sim_config(
    world: str = "office", seed: int = 1, depth: bool = True, **sections: dict[str, Any]
) -> AriadneConfig:
    """The defaults (no environment) for ``world`` and ``seed``; ``depth=False`` drops the
    depth cameras; ``sections`` override further (``localization={"particles": 500}``)."""
    from mission.config import load_config, overrides

    if not depth:
        sections = {**sections, "sensors": {"depth_cameras": [], **sections.get("sensors", {})}}
    return load_config(environ={}, overrides=overrides(world, seed, **sections))


def grid_in_start_frame(grid: GridMap, start: Pose2) -> GridMap:
    """Express a world-frame grid in the start frame (nearest-neighbour resampling; exact
    when the start heading is 0, a pure shift of the origin)."""
    if abs(start.theta) < 1e-12:
        ox, oy = grid.origin_xy
        return GridMap(grid.data.copy(), grid.resolution_m, (ox - start.x, oy - start.y))
    res = grid.resolution_m
    x0, y0 = grid.origin_xy
    corners = np.array(
        [
            [x0, y0],
            [x0 + grid.width_m, y0],
            [x0, y0 + grid.height_m],
            [x0 + grid.width_m, y0 + grid.height_m],
        ]
    )
    c = start.inverse().transform_points(corners)
    lo = np.floor(c.min(axis=0) / res) * res
    hi = np.ceil(c.max(axis=0) / res) * res
    w, h = round(float(hi[0] - lo[0]) / res), round(float(hi[1] - lo[1]) / res)
    out = GridMap(np.full((h, w), -1, dtype=np.int8), res, (float(lo[0]), float(lo[1])))
    rc = np.indices((h, w)).reshape(2, -1).T
    world_xy = start.transform_points(out.cell_to_world(rc))
    src = grid.world_to_cell(world_xy)
    ok = grid.in_bounds(src)
    out.data[rc[ok, 0], rc[ok, 1]] = grid.data[src[ok, 0], src[ok, 1]]
    return out


def reachable_free(grid: GridMap, xy: tuple[float, float]) -> NDArray[np.bool_]:
    """Free cells in the 8-connected free component containing ``xy``."""
    from scipy import ndimage

    free = grid.free()
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    r, c = grid.world_to_cell(np.array([xy]))[0]
    return np.asarray(labels == labels[r, c])


def coverage(built: GridMap, truth: GridMap, mask: NDArray[np.bool_]) -> float:
    """Fraction of ``mask`` cells of ``truth`` that are known free in ``built``."""
    centres = truth.cell_to_world(np.argwhere(mask))
    rc = built.world_to_cell(centres)
    ok = built.in_bounds(rc)
    known = np.zeros(len(rc), dtype=bool)
    known[ok] = built.data[rc[ok, 0], rc[ok, 1]] == 0
    return float(known.mean()) if len(known) else 0.0


@dataclass
class TreeRun:
    """How a tree run ended: its last status, mission time (s), ticks and event counts."""

    status: Status
    sim_time_s: float
    ticks: int
    events: Counter[str] = field(default_factory=Counter)


def run_tree(
    config: AriadneConfig,
    tree: str,
    robot: Any,
    world: Any,
    duration_s: float,
    faults: list[Any] | None = None,
    on_tick: Callable[[float, Observation], None] | None = None,
) -> TreeRun:
    """Tick ``tree`` (YAML text) against ``robot`` and ``world`` in lock-step, as a mission
    does (:class:`mission.executive.Executive`, nothing recorded), until it stops RUNNING or
    ``duration_s`` of mission time passed; ``on_tick(t, obs)`` after every tick (mission time
    in s, the tick's observation)."""
    from behaviors.loader import tree_from_text
    from mission.executive import Executive

    ex = Executive(config, tree_from_text(tree), robot, world, faults=faults)
    counts: Counter[str] = Counter()
    sink = ex.mission.events

    def count(event: str, fields: dict[str, Any]) -> None:
        counts[event] += 1
        if sink is not None:
            sink(event, fields)

    ex.mission.events = count
    ex.root.setup_with_descendants()
    status = Status.RUNNING
    t = 0.0
    try:
        while t < duration_s:
            status = ex.tick()
            t = ex.mission.elapsed_s()
            if on_tick is not None and ex.mission.observation is not None:
                on_tick(t, ex.mission.observation)
            if status != Status.RUNNING:
                break
            robot.step(ex.dt_s)
    finally:
        robot.stop()
        ex.root.stop(Status.INVALID)
    return TreeRun(status, t, ex.ticks, counts)
