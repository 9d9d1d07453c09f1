"""Replan only when a map update invalidates the current plan (depth-camera paper III-D).

"In case of a map update, it checks whether the previous plan is still valid and replans
the path only if necessary." `Replanner` holds the current plan to one goal and, on every
`update`, checks the *remaining* part of the path (from the vertex nearest the robot) on
the new costmap; it replans when that part is blocked (the robot's physical footprint,
`planning.footprint`, would overlap an obstacle: plans keep off the costly safety margin
where there is room, so the margin is a hysteresis against replanning on sensor noise),
when the robot has left the path, or when there is no plan yet. Each replan is counted
with its reason.

With ``incremental=True`` a replan does not search from scratch: `HomeField` keeps the
cost-to-go field of the goal (home) and repairs it where the costmap changed (D* Lite,
Koenig & Likhachev 2002), so a replan on an unchanged or locally changed map reads the
path off the field in milliseconds; its cost is the cost a fresh A* finds on the same
costmap (the path may differ where several are equally short). A robot the map puts in
collision, or that the field cannot connect to the goal, is planned by ``planner``
instead (the mission's backs out along the recorded trajectory, `planning.retreat`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.grid import GridMap
from perception.warmup import Warmup
from planning.astar import PlanResult, cost_range, plan, result_from_cells, snap_to_free
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError
from planning.paths import path_is_valid

__all__ = ["HomeField", "ReplanEvent", "Replanner", "warmup"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ReplanEvent:
    """One (re)plan: why, from where, how long the new path is (m)."""

    reason: str  # "initial" | "path blocked" | "off path" | "forced"
    robot_xy: tuple[float, float]
    length_m: float
    map_version: int | None


class Replanner:
    """Keep a plan to ``goal_xy`` valid across map updates.

    :param config: planning parameters (``replan_off_path_m``).
    :param planner: the planning function (default `planning.astar.plan`).
    :param incremental: replan on a `HomeField` of the goal (repaired, not re-searched)
        instead of calling ``planner``.
    """

    def __init__(
        self,
        config: PlanningConfig | None = None,
        planner: Callable[[Costmap, ArrayLike, ArrayLike], PlanResult] = plan,
        incremental: bool = False,
    ) -> None:
        self.config = config if config is not None else PlanningConfig.model_validate({})
        self._planner = planner
        self.incremental = incremental
        self.field: HomeField | None = None
        self.goal_xy: tuple[float, float] | None = None
        self.plan: PlanResult | None = None
        self.replans = 0  # plans after the initial one for the current goal
        self.checks = 0
        self.last_reason: str | None = None
        self.events: list[ReplanEvent] = []
        self._map_version: int | None = None

    def set_goal(self, goal_xy: ArrayLike) -> None:
        """New goal: forget the plan and the replan count."""
        g = np.asarray(goal_xy, dtype=np.float64).reshape(2)
        self.goal_xy = (float(g[0]), float(g[1]))
        self.plan = None
        self.replans = 0
        self.last_reason = None
        self.events = []
        self._map_version = None
        self.field = HomeField(self.goal_xy) if self.incremental else None

    @property
    def path_xy(self) -> np.ndarray | None:
        return None if self.plan is None else self.plan.path_xy

    def update(
        self,
        costmap: Costmap,
        robot_xy: ArrayLike,
        map_version: int | None = None,
        force: bool = False,
    ) -> bool:
        """Check the plan against the (possibly updated) costmap; replan if needed.

        :param map_version: when given and equal to the version of the last check, the map
            is unchanged and only the off-path test runs.
        :returns: True if a new plan was made (``self.plan`` changed).
        :raises PlanningError / PlanningInputError: from the planner; the old plan is
            dropped so a caller never follows an invalid path.
        """
        if self.goal_xy is None:
            raise ValueError("Replanner.update called before set_goal")
        xy = np.asarray(robot_xy, dtype=np.float64).reshape(2)
        reason: str | None = None
        if self.plan is None:
            reason = "initial"
        elif force:
            reason = "forced"
        else:
            path = self.plan.path_xy
            d = np.hypot(path[:, 0] - xy[0], path[:, 1] - xy[1])
            i = int(np.argmin(d))
            if d[i] > self.config.replan_off_path_m:
                reason = "off path"
            elif map_version is None or map_version != self._map_version:
                self.checks += 1
                # depth-camera paper III-D: is the previous plan still valid? Valid means
                # no collision of the physical footprint; new plans keep out of the costly
                # margin where they can, so a plan is not dropped for obstacle cells that
                # merely shift by noise.
                # A recovery prefix (backing out along the recorded trajectory through
                # cells the map calls collisions, `planning.retreat`) is not re-checked:
                # it was physically driven; the plan from where it ends is.
                start = max(i, self.plan.retreat_vertices)
                if not path_is_valid(
                    path, costmap, start_index=start, clearance_m=costmap.robot_radius_m
                ):
                    reason = "path blocked"
        self._map_version = map_version
        if reason is None:
            return False
        try:
            new = None
            if self.field is not None and not bool(costmap.in_collision_xy(xy[None, :])[0]):
                try:
                    new = self.field.plan(costmap, xy)
                except PlanningInputError:
                    raise
                except PlanningError:
                    new = None  # cut off from the goal on the field: let the planner recover
            if new is None:
                new = self._planner(costmap, xy, self.goal_xy)
        except Exception:
            self.plan = None
            raise
        if reason != "initial":
            self.replans += 1
        self.plan = new
        self.last_reason = reason
        self.events.append(
            ReplanEvent(reason, (float(xy[0]), float(xy[1])), new.length_m, map_version)
        )
        log.info("plan (%s): %.2f m to %s", reason, new.length_m, self.goal_xy)
        return True


class HomeField:
    """Cost-to-go to one goal (home) over a costmap, repaired as the map changes.

    The first :meth:`plan` computes the whole field (a Dijkstra from the goal); each later
    one compares the costmap's step costs with the last ones, repairs the field around the
    cells that changed with D* Lite (Koenig & Likhachev 2002, Fig. 4: only as far as the
    robot's path needs) and reads the path off the field from the robot's cell. A new map
    geometry (size, origin, resolution), a change of more than ``max_changed_fraction`` of
    the cells, or a goal cell that became blocked starts a new field.

    :param goal_xy: the goal in the map frame, m (snapped like `planning.astar.plan`).
    :param max_changed_fraction: above this share of changed cells, rebuild instead of
        repairing (a whole-map Dijkstra is cheaper than repairing most of the map).
    """

    def __init__(self, goal_xy: ArrayLike, max_changed_fraction: float = 1.0 / 16.0) -> None:
        g = np.asarray(goal_xy, dtype=np.float64).reshape(2)
        self.goal_xy = (float(g[0]), float(g[1]))
        self.max_changed_fraction = max_changed_fraction
        self.builds = 0  # whole fields computed
        self.repairs = 0  # plans made by repairing the field
        self.last_changed_cells = 0
        self._key: tuple[object, ...] | None = None
        self._cost: NDArray[np.float32] | None = None
        self._g: NDArray[np.float64] = np.empty(0)
        self._rhs: NDArray[np.float64] = np.empty(0)
        self._pos: NDArray[np.int32] = np.empty(0, dtype=np.int32)
        self._mark: NDArray[np.uint8] = np.empty(0, dtype=np.uint8)
        self._changed: NDArray[np.int64] = np.empty(0, dtype=np.int64)
        self._heap: tuple[NDArray[Any], ...] = ()
        self._n_heap = 0
        self._goal_idx = -1
        self._goal_snapped = False
        self._start_idx = -1
        self._km = 0.0

    def _geometry(self, costmap: Costmap) -> tuple[object, ...]:
        g = costmap.grid
        return (g.shape, float(g.resolution_m), tuple(float(v) for v in g.origin_xy))

    def _build(self, costmap: Costmap, start_idx: int, goal_idx: int, goal_snapped: bool) -> int:
        from planning import _dstar_kernel as dk

        self._key = None  # until the new field is complete
        wp = costmap.shape[1] + 2
        self._goal_idx = goal_idx
        self._goal_snapped = goal_snapped
        cost = costmap.padded_cost().ravel()
        n = cost.shape[0]
        if self._cost is not None and self._cost.shape[0] == n:
            self._cost[:] = cost  # same size: reuse the arrays (no fresh pages to fault in)
            self._pos.fill(-1)
        else:
            self._cost = cost.copy()
            self._g = np.empty(n)
            self._rhs = np.empty(n)
            self._pos = np.full(n, -1, dtype=np.int32)
            self._mark = np.zeros(n, dtype=np.uint8)  # left all 0 by every repair
            self._changed = np.empty(max(int(n * self.max_changed_fraction), 16), dtype=np.int64)
        self._heap = (np.empty(1024, np.int32), np.empty(1024), np.empty(1024))
        self._n_heap = 0
        self._km = 0.0
        self._start_idx = start_idx
        settled = int(dk.full_field(self._cost, wp, self._goal_idx, self._g, self._rhs))
        self._key = self._geometry(costmap)
        self.builds += 1
        return settled

    def plan(self, costmap: Costmap, start_xy: ArrayLike) -> PlanResult:
        """The cheapest path from ``start_xy`` to the goal on ``costmap`` (see
        `planning.astar.plan`: same snapping, cost and result; ``expanded_cells`` counts the
        cells the field settled or the repair expanded).

        :raises PlanningInputError: start/goal outside the map or blocked beyond the snap
            radius; step costs below 1.
        :raises PlanningError: the goal is not reachable from the start.
        """
        warmup()  # (FollowPath's setup may be loading the kernels in the background)
        return self._plan(costmap, start_xy)

    def _plan(self, costmap: Costmap, start_xy: ArrayLike) -> PlanResult:
        from planning import _astar_kernel as ak
        from planning import _dstar_kernel as dk

        t0 = time.perf_counter()
        cost_range(costmap)  # rejects step costs below 1 (the heuristic must not overestimate)
        p = np.asarray(start_xy, dtype=np.float64).reshape(-1)
        (sr, sc), s_snap = snap_to_free(costmap, p, what="start")
        wp = costmap.shape[1] + 2
        start_idx = (sr + 1) * wp + sc + 1
        new = costmap.padded_cost().ravel()
        # the goal snaps as A* would snap it on this costmap: a field rooted elsewhere
        # (the goal cell blocked now, or free again after a snap) is started over
        (gr, gc), g_snap = snap_to_free(costmap, self.goal_xy, what="goal")
        goal_idx = (gr + 1) * wp + gc + 1
        rebuild = (
            self._key != self._geometry(costmap) or self._cost is None or goal_idx != self._goal_idx
        )
        n_changed = 0
        if not rebuild:
            assert self._cost is not None
            n_changed = int(dk.changed_cells(self._cost, new, self._changed))
            rebuild = n_changed > len(self._changed)  # (the copy in _cost is then partial)
            if rebuild:
                self._key = None  # until the new field is complete
        self.last_changed_cells = n_changed
        if rebuild:
            expanded = self._build(costmap, start_idx, goal_idx, g_snap)
        else:
            assert self._cost is not None
            # D* Lite's key modifier: the heuristic (to the robot) shrank by at most this
            lr, lc = divmod(self._start_idx, wp)
            dy, dx = abs(lr - (sr + 1)), abs(lc - (sc + 1))
            self._km += dx + dy + (math.sqrt(2.0) - 2.0) * min(dx, dy)
            self._start_idx = start_idx
            self._heap, self._n_heap, expanded = dk.repair(
                self._cost, wp, self._goal_idx, start_idx, self._km, self._g, self._rhs,
                self._pos, self._heap, self._n_heap, self._changed, n_changed, self._mark,
            )  # fmt: skip
            self.repairs += 1
        path_idx = dk.descend(self._cost, wp, self._g, start_idx, self._goal_idx)
        elapsed = time.perf_counter() - t0
        if len(path_idx) == 0:
            raise PlanningError(
                f"goal ({self.goal_xy[0]:.3f}, {self.goal_xy[1]:.3f}) is unreachable from "
                f"start ({p[0]:.3f}, {p[1]:.3f}) for a {costmap.robot_radius_m:.2f} m robot"
            )
        cost_cells = float(ak.path_cost(self._cost, wp, path_idx))
        return result_from_cells(
            costmap,
            path_idx,
            cost_cells,
            int(expanded),
            elapsed,
            (float(p[0]), float(p[1]), s_snap),
            (self.goal_xy[0], self.goal_xy[1], self._goal_snapped),
        )


def _load_kernels() -> None:
    from planning.astar import warmup as astar_warmup

    astar_warmup()
    data = np.zeros((6, 6), dtype=np.int8)
    cm = Costmap.from_grid(GridMap(data, 1.0), 0.0, PlanningConfig(snap_radius_m=0.0))
    field = HomeField((0.5, 0.5))
    field._plan(cm, (5.5, 5.5))
    data[2, :4] = 100
    field._plan(Costmap.from_grid(GridMap(data, 1.0), 0.0, cm.config), (4.5, 5.5))


#: Load the field's kernels (numba cache) once: ``warmup()`` waits for them,
#: ``warmup.start()`` loads them in the background (FollowPath's setup).
warmup = Warmup(_load_kernels)
