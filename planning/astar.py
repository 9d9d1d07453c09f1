"""A* on a costmap: 8-connected, octile heuristic, clearance-preferring cost.

Depth-camera paper III-D: "To compute a collision-free path to the goal location, our
system uses the A* algorithm." The search runs in the compiled kernel
`planning._astar_kernel`; this module validates and snaps the request, converts between
metres and cells, and returns a `PlanResult`.
"""

from __future__ import annotations

import hashlib
import logging
import math
import threading
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.grid import GridMap
from planning import _astar_kernel as kernel
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError

__all__ = [
    "PlanResult",
    "StartInCollisionError",
    "UnreachableError",
    "connected_to",
    "cost_range",
    "costmap_of",
    "plan",
    "plan_on_grid",
    "snap_to_free",
    "warmup",
]

log = logging.getLogger(__name__)


class UnreachableError(PlanningError):
    """A* exhausted the start's connected free space without reaching the goal."""


class StartInCollisionError(PlanningError):
    """The robot's physical footprint at the start overlaps an obstacle of the map and no
    recovery (backing out along the recorded trajectory) was possible."""


@dataclass(slots=True)
class PlanResult:
    """A planned path in the map frame.

    :param path_xy: (N, 2) waypoints, m; cell centres from the start cell to the goal cell,
        with the exact start/goal points substituted when they were free (N >= 1).
    :param length_m: Euclidean length of ``path_xy``, m.
    :param cost_m: accumulated weighted cost (length times clearance multipliers), m.
    :param expanded_cells: cells taken off the open list.
    :param time_s: wall time of the search (snapping + A*), s.
    :param start_xy: the start actually used (after snapping), m.
    :param goal_xy: the goal actually used (after snapping), m.
    :param start_snapped: the requested start was not free and was moved.
    :param goal_snapped: the requested goal was not free and was moved.
    :param costmap_time_s: time to build the costmap when `plan_on_grid` built it, s.
    :param start_in_collision: the requested start's physical footprint overlapped an
        obstacle of the map (`planning.footprint`).
    :param retreat_m: length of the recovery prefix backing out along the recorded
        trajectory (0 when none), m; the prefix is ``path_xy[:retreat_vertices + 1]``.
    :param retreat_vertices: number of ``path_xy`` vertices before the point where the
        retreat ended and the A* path begins.
    """

    path_xy: NDArray[np.float64]
    length_m: float
    cost_m: float
    expanded_cells: int
    time_s: float
    start_xy: tuple[float, float]
    goal_xy: tuple[float, float]
    start_snapped: bool = False
    goal_snapped: bool = False
    costmap_time_s: float = 0.0
    start_in_collision: bool = False
    retreat_m: float = 0.0
    retreat_vertices: int = 0


_warm = False


def warmup() -> None:
    """Load/compile the numba kernels on a tiny grid (so timed calls exclude JIT)."""
    global _warm
    if _warm:
        return
    c = np.ones((5, 5), dtype=np.float32)
    c[0, :] = c[-1, :] = c[:, 0] = c[:, -1] = np.inf
    flat = c.ravel()
    n = flat.shape[0]
    w, nb = kernel.bucket_layout(kernel.ASTAR_BUCKET_CELLS, 4.0)
    kernel.astar_buckets(
        flat, 5, 6, 18, 1.0, w, nb, np.empty(n), np.zeros(n, np.uint8), np.empty(n, np.uint8)
    )
    kernel.dijkstra_padded(flat, 5, 6, np.inf)
    _warm = True


_work: dict[int, tuple[NDArray[Any], ...]] = {}
_work_lock = threading.Lock()


def _workspace(n_cells: int) -> tuple[NDArray[Any], ...]:
    """Reusable search arrays for a grid of ``n_cells`` (taken under a lock, so two
    threads never share them; the state array reset to 0). Fresh memory page-faults on
    first touch, a large part of a search on big grids."""
    with _work_lock:
        arrays = _work.pop(n_cells, None)
        if arrays is None:
            _work.clear()  # keep one grid size only: bounded memory
            arrays = (
                np.empty(n_cells, dtype=np.float64),  # g
                np.zeros(n_cells, dtype=np.uint8),  # state
                np.empty(n_cells, dtype=np.uint8),  # parent move
            )
        else:
            arrays[1].fill(0)
    return arrays


def _release(arrays: tuple[NDArray[Any], ...]) -> None:
    with _work_lock:
        _work[len(arrays[0])] = arrays


_ranges: weakref.WeakKeyDictionary[Costmap, tuple[float, float]] = weakref.WeakKeyDictionary()


def cost_range(costmap: Costmap) -> tuple[float, float]:
    """(smallest, largest) finite step cost of ``costmap`` (computed once per costmap).

    :raises PlanningInputError: a step cost below 1 (the octile heuristic would not be
        admissible, and the bucket queues assume one step costs at least 1 cell).
    """
    r = _ranges.get(costmap)
    if r is None:
        lo, hi = kernel.cost_range(costmap.padded_cost().ravel())
        r = (float(lo), float(hi))
        if r[0] < 1.0:
            raise PlanningInputError(f"costmap has step costs below 1 (smallest {r[0]:.3g})")
        _ranges[costmap] = r
    return r


def _xy(value: ArrayLike, what: str) -> tuple[float, float]:
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise PlanningInputError(f"{what} must be (x, y) numbers, got {value!r}") from None
    if a.shape[0] < 2:
        raise PlanningInputError(f"{what} must be (x, y), got {value!r}")
    x, y = float(a[0]), float(a[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise PlanningInputError(f"{what} must be finite, got ({x}, {y})")
    return x, y


def snap_to_free(
    costmap: Costmap, xy: ArrayLike, radius_m: float | None = None, what: str = "point"
) -> tuple[tuple[int, int], bool]:
    """The traversable cell nearest to ``xy`` within ``radius_m`` (default snap radius).

    :returns: ((row, col), snapped?) — snapped is False when ``xy``'s own cell is free.
    :raises PlanningInputError: ``xy`` non-finite, outside the map, or no free cell near.
    """
    x, y = _xy(xy, what)
    g = costmap.grid
    rc = g.world_to_cell(np.array([[x, y]]))[0]
    r, c = int(rc[0]), int(rc[1])
    h, w = g.shape
    if not (0 <= r < h and 0 <= c < w):
        x0, y0 = g.origin_xy
        raise PlanningInputError(
            f"{what} ({x:.3f}, {y:.3f}) is outside the map "
            f"(x in [{x0:.2f}, {x0 + g.width_m:.2f}], y in [{y0:.2f}, {y0 + g.height_m:.2f}])"
        )
    if costmap.traversable[r, c]:
        return (r, c), False
    rad = costmap.config.snap_radius_m if radius_m is None else radius_m
    k = math.ceil(rad / g.resolution_m)
    r0, r1, c0, c1 = max(r - k, 0), min(r + k + 1, h), max(c - k, 0), min(c + k + 1, w)
    window = costmap.traversable[r0:r1, c0:c1]
    cand = np.argwhere(window)
    if len(cand):
        centres = g.cell_to_world(cand + np.array([r0, c0]))
        d = np.hypot(centres[:, 0] - x, centres[:, 1] - y)
        best = int(np.argmin(d))
        if d[best] <= rad + 1e-9:
            rr, cc = cand[best] + np.array([r0, c0])
            return (int(rr), int(cc)), True
    why = (
        "an obstacle"
        if costmap.obstacle[r, c]
        else (
            "unknown space"
            if g.data[r, c] < 0 and not costmap.config.unknown_traversable
            else f"collision (clearance {costmap.distance_m[r, c]:.2f} m "
            f"< robot radius {costmap.robot_radius_m:.2f} m)"
        )
    )
    raise PlanningInputError(
        f"{what} ({x:.3f}, {y:.3f}) is in {why} and no free cell lies within {rad:.2f} m"
    )


def plan(
    costmap: Costmap,
    start_xy: ArrayLike,
    goal_xy: ArrayLike,
    heuristic_weight: float = 1.0,
    retreat_xy: ArrayLike | None = None,
) -> PlanResult:
    """Shortest footprint-cost path from ``start_xy`` to ``goal_xy`` (map frame, m).

    Every cell of the path is traversable: the robot's physical footprint overlaps no
    obstacle (`planning.footprint`); the safety margin and the clearance band only cost
    more, so a start or goal inside the margin plans out of it. With ``clearance_weight =
    0`` and ``margin_weight = 0`` the length is the optimal 8-connected (octile) length.
    The goal, and a start in unknown space, snap to the nearest traversable cell within
    ``costmap.config.snap_radius_m``.

    A start *in collision* on the map (the map moved under the robot) is recovered, with
    ``retreat_xy`` (the recorded trajectory, (N, 2), oldest first): the path first backs
    out along it to the first collision-free point (`planning.retreat`), then plans on. So
    does a start whose free space the map no longer connects to the goal: it backs out to
    the first point connected to it. Without ``retreat_xy`` a start in collision snaps
    like the goal (``start_in_collision`` says so).

    :param heuristic_weight: 1 for optimal A*; > 1 trades optimality for speed.
    :param retreat_xy: recorded trajectory to back out along (see above), m.
    :raises PlanningInputError: start/goal non-finite, outside the map, or blocked with no
        free cell within the snap radius.
    :raises StartInCollisionError: the start is in collision and cannot back out.
    :raises UnreachableError: the goal is not reachable from the start (nor from any point
        of the recorded trajectory within ``retreat_max_m``).
    """
    from planning.retreat import RetreatError, retreat_path

    if not (math.isfinite(heuristic_weight) and heuristic_weight >= 1.0):
        raise PlanningInputError(f"heuristic_weight must be >= 1, got {heuristic_weight}")
    sx, sy = _xy(start_xy, "start")
    gx, gy = _xy(goal_xy, "goal")
    if retreat_xy is None:
        return _plan(costmap, (sx, sy), (gx, gy), heuristic_weight)
    t0 = time.perf_counter()
    max_m = costmap.config.retreat_max_m
    collides = _start_collides(costmap, sx, sy)
    try:
        if not collides:
            return _plan(costmap, (sx, sy), (gx, gy), heuristic_weight)
        try:
            prefix = retreat_path(costmap, (sx, sy), retreat_xy, max_length_m=max_m)
        except RetreatError as exc:
            d = float(costmap.clearance_xy([(sx, sy)])[0])
            raise StartInCollisionError(
                f"start ({sx:.3f}, {sy:.3f}) is in collision on the map "
                f"({costmap.footprint.describe(d)}) and cannot back out: {exc}"
            ) from None
        end = (float(prefix[-1, 0]), float(prefix[-1, 1]))
        result = _plan(costmap, end, (gx, gy), heuristic_weight)
    except UnreachableError as exc:
        # The map closed around the robot? Back out to where it connects to the goal.
        target = connected_to(costmap, (gx, gy))
        try:
            prefix = retreat_path(costmap, (sx, sy), retreat_xy, target, max_length_m=max_m)
        except RetreatError as why:
            raise UnreachableError(f"{exc}; backing out: {why}") from None
        end = (float(prefix[-1, 0]), float(prefix[-1, 1]))
        result = _plan(costmap, end, (gx, gy), heuristic_weight)
    from planning.paths import path_length

    path = np.vstack([prefix[:-1], result.path_xy])
    retreat_m = path_length(prefix)
    result.path_xy = path
    result.length_m += retreat_m
    result.retreat_m = retreat_m
    result.retreat_vertices = len(prefix) - 1
    result.start_xy = (sx, sy)
    result.start_snapped = False
    result.start_in_collision = collides
    result.time_s = time.perf_counter() - t0
    log.info("plan backs out %.2f m along the recorded trajectory first", retreat_m)
    return result


def _start_collides(costmap: Costmap, x: float, y: float) -> bool:
    _, inside = costmap.cells_of([(x, y)])
    return bool(inside[0]) and bool(costmap.in_collision_xy([(x, y)])[0])


def connected_to(costmap: Costmap, xy: ArrayLike, what: str = "goal") -> NDArray[np.bool_]:
    """(H, W) bool: cells connected to ``xy``'s (snapped) cell through traversable cells.

    :param what: how ``xy`` is named in the error when it is not near free space.
    :raises PlanningInputError: ``xy`` outside the map or not near free space.
    """
    from planning import _frontier_kernel as fkernel

    fkernel.warmup()
    (r, c), _ = snap_to_free(costmap, xy, what=what)
    h, w = costmap.shape
    wp = w + 2
    seen = fkernel.reachable_padded(costmap.padded_cost().ravel(), wp, (r + 1) * wp + c + 1)
    return np.asarray(seen.reshape(h + 2, wp)[1:-1, 1:-1])


def _plan(
    costmap: Costmap,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    heuristic_weight: float,
) -> PlanResult:
    warmup()
    t0 = time.perf_counter()
    sx, sy = start_xy
    gx, gy = goal_xy
    in_collision = _start_collides(costmap, sx, sy)
    (sr, sc), s_snap = snap_to_free(costmap, (sx, sy), what="start")
    (gr, gc), g_snap = snap_to_free(costmap, (gx, gy), what="goal")
    wp = costmap.shape[1] + 2
    cost = costmap.padded_cost().ravel()
    s_idx = (sr + 1) * wp + (sc + 1)
    g_idx = (gr + 1) * wp + (gc + 1)
    _, max_cost = cost_range(costmap)
    # one step raises f by at most sqrt(2) * (largest cost + heuristic weight)
    bucket_w, n_buckets = kernel.bucket_layout(
        kernel.ASTAR_BUCKET_CELLS, math.sqrt(2.0) * (max_cost + heuristic_weight)
    )
    work = _workspace(cost.shape[0])
    try:
        path_idx, g_cells, expanded = kernel.astar_buckets(
            cost, wp, s_idx, g_idx, float(heuristic_weight), bucket_w, n_buckets, *work
        )
    finally:
        _release(work)
    elapsed = time.perf_counter() - t0
    if len(path_idx) == 0:
        raise UnreachableError(
            f"goal ({gx:.3f}, {gy:.3f}) is unreachable from start ({sx:.3f}, {sy:.3f}) "
            f"for a {costmap.robot_radius_m:.2f} m robot ({expanded} cells searched)"
        )
    result = result_from_cells(
        costmap,
        path_idx,
        float(g_cells),
        int(expanded),
        elapsed,
        (sx, sy, s_snap),
        (gx, gy, g_snap),
    )
    result.start_in_collision = in_collision
    log.debug("A*: %.2f m, %d cells expanded in %.1f ms", result.length_m, expanded, elapsed * 1e3)
    return result


def result_from_cells(
    costmap: Costmap,
    path_idx: NDArray[np.int64],
    cost_cells: float,
    expanded: int,
    time_s: float,
    start: tuple[float, float, bool],
    goal: tuple[float, float, bool],
) -> PlanResult:
    """`PlanResult` of a path of flat indices into ``costmap``'s padded grid.

    :param cost_cells: the path's cost in cells.
    :param start, goal: (x, y, snapped?) as requested; an unsnapped end replaces its
        cell centre in ``path_xy``.
    """
    from planning.paths import path_length

    wp = costmap.shape[1] + 2
    rows = path_idx // wp - 1
    cols = path_idx % wp - 1
    path_xy = costmap.grid.cell_to_world(np.column_stack([rows, cols]))
    sx, sy, s_snap = start
    gx, gy, g_snap = goal
    if not s_snap:
        path_xy[0] = (sx, sy)
    if not g_snap:
        path_xy[-1] = (gx, gy)
    return PlanResult(
        path_xy=path_xy,
        length_m=path_length(path_xy),
        cost_m=cost_cells * costmap.resolution_m,
        expanded_cells=expanded,
        time_s=time_s,
        start_xy=(float(path_xy[0, 0]), float(path_xy[0, 1])),
        goal_xy=(float(path_xy[-1, 0]), float(path_xy[-1, 1])),
        start_snapped=s_snap,
        goal_snapped=g_snap,
    )


def plan_on_grid(
    grid: GridMap,
    start_xy: ArrayLike,
    goal_xy: ArrayLike,
    robot_radius_m: float,
    config: PlanningConfig | None = None,
) -> PlanResult:
    """Plan on the costmap of ``grid`` (see :func:`plan`).

    The costmap (distance transform) is built once per map content, robot radius and
    configuration and reused by later queries on the same map (a small cache keyed by a
    digest of the cells, so a map changed in place is never planned on stale).
    ``costmap_time_s`` of the result is the time to build it (or to find it), s.
    """
    warmup()
    t0 = time.perf_counter()
    costmap = costmap_of(grid, robot_radius_m, config)
    t_costmap = time.perf_counter() - t0
    result = plan(costmap, start_xy, goal_xy)
    result.costmap_time_s = t_costmap
    return result


_COSTMAP_CACHE_SIZE = 1  # a 2000 x 2000 costmap holds ~90 MB
_costmaps: OrderedDict[tuple[object, ...], Costmap] = OrderedDict()
_costmaps_lock = threading.Lock()


def costmap_of(
    grid: GridMap, robot_radius_m: float, config: PlanningConfig | None = None
) -> Costmap:
    """`Costmap.from_grid`, reusing the costmap of an earlier call on an equal map.

    The key is a BLAKE2 digest of the cells (~1.5 ms per million cells, against ~30-60 ms
    per million for the distance transform) with the geometry, radius and configuration.
    Only the most recent costmap is kept.
    """
    cfg = config if config is not None else PlanningConfig.model_validate({})
    data = np.ascontiguousarray(grid.data)
    key = (
        hashlib.blake2b(data.tobytes(), digest_size=16).digest(),
        data.shape,
        float(grid.resolution_m),
        tuple(float(v) for v in grid.origin_xy),
        float(robot_radius_m),
        cfg.model_dump_json(),
    )
    with _costmaps_lock:
        hit = _costmaps.get(key)
        if hit is not None:
            _costmaps.move_to_end(key)
            return hit
    costmap = Costmap.from_grid(grid, robot_radius_m, cfg)
    with _costmaps_lock:
        _costmaps[key] = costmap
        while len(_costmaps) > _COSTMAP_CACHE_SIZE:
            _costmaps.popitem(last=False)
    return costmap
