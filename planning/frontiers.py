"""Frontier-based exploration (Yamauchi 1997), scored and blacklisted as in explore_lite.

A *frontier cell* is a known-free cell with a 4-neighbour in unknown space (outside the map
counts as unknown); frontier cells are grouped by 8-connectivity, groups smaller than
``frontier_min_size_m`` or the robot's width are dropped. Two filters keep the robot from
chasing map noise: unknown cells touching an obstacle (the uncertain fringe of walls) and
enclosed unknown pockets smaller than ``frontier_min_unknown_area_m2`` (speckle between
rays) are not unknown space to explore. Each group gets a goal: the reachable traversable
cell, within ``frontier_goal_reach_m`` of the group, nearest to the group's middle cell. The cost is
explore_lite's ``distance_weight * path_distance - size_weight * size`` (the path distance
comes from one Dijkstra pass from the robot over the costmap, so "reachable" is exact).
`FrontierExplorer` picks the cheapest goal and commits to its frontier while it exists,
blacklists goals that make no progress within
``frontier_progress_timeout_s``, that the caller reports unreachable, or that were reached
while their frontier persisted; exploration is *complete* when no reachable,
non-blacklisted frontier remains and the robot's reachable free space connects to home,
and *stuck* when none remains because the map cuts the robot off (`FrontierExplorer`).
Reachability and goals use the costmap's footprint (`planning.footprint`): the physical
radius decides, the safety margin only costs; goals keep out of the margin when they can.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.grid import GridMap
from planning import _astar_kernel as kernel
from planning import _frontier_kernel as fkernel
from planning._edt import nearest_candidates
from planning.astar import connected_to, snap_to_free, warmup
from planning.config import PlanningConfig
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError

__all__ = [
    "Frontier",
    "FrontierExplorer",
    "distance_field",
    "find_frontiers",
    "frontier_goals",
    "reachable_mask",
    "score_frontiers",
]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class Frontier:
    """One connected frontier.

    :param cells: (K, 2) ``(row, col)`` of its cells.
    :param cells_xy: (K, 2) their centres in the map frame, m.
    :param size_m: ``K * resolution``, m (explore_lite's size).
    :param centroid_xy: mean of the cell centres, m.
    :param middle_xy: the frontier cell nearest to the centroid, m.
    :param goal_xy: reachable traversable point to drive to, or None when unreachable.
    :param distance_m: path distance (clearance-weighted) from the robot to the goal, m.
    :param cost: ``distance_weight * distance_m - size_weight * size_m`` (inf if unreachable).
        ``distance_m`` and ``cost`` are NaN on a reachable frontier not scored yet
        (:func:`frontier_goals` without :func:`score_frontiers`).
    :param goal_cell: ``(row, col)`` of ``goal_xy``, or None when unreachable.
    :param approach: ``goal_xy`` is an approach goal (:func:`approach_goals`).
    """

    cells: NDArray[np.int64]
    cells_xy: NDArray[np.float64]
    size_m: float
    centroid_xy: tuple[float, float]
    middle_xy: tuple[float, float]
    goal_xy: tuple[float, float] | None
    distance_m: float
    cost: float
    goal_cell: tuple[int, int] | None = None
    #: the goal is not near the frontier but the reachable point nearest to it
    #: (:func:`approach_goals`): driving there maps the way on
    approach: bool = False

    @property
    def reachable(self) -> bool:
        return self.goal_xy is not None


def distance_field(
    costmap: Costmap, start_xy: ArrayLike, max_distance_m: float = math.inf
) -> NDArray[np.float64]:
    """(H, W) clearance-weighted path distance from ``start_xy`` (snapped), m; inf = unreachable.

    :raises PlanningInputError: start outside the map or not near free space.
    """
    warmup()
    (sr, sc), _ = snap_to_free(costmap, start_xy, what="robot")
    h, w = costmap.shape
    wp = w + 2
    g = kernel.dijkstra_padded(
        costmap.padded_cost().ravel(),
        wp,
        (sr + 1) * wp + sc + 1,
        max_distance_m / costmap.resolution_m,
    )
    field: NDArray[np.float64] = g.reshape(h + 2, wp)[1:-1, 1:-1] * costmap.resolution_m
    return field


def frontier_mask(
    grid: GridMap, occupied_threshold: int = 50, min_unknown_area_m2: float = 0.0
) -> NDArray[np.bool_]:
    """(H, W) bool: known-free cells with a 4-neighbour in unknown space (or off the map).

    Unknown cells 8-adjacent to an obstacle do not count (the uncertain fringe of walls).

    :param min_unknown_area_m2: unknown pockets (4-connected) smaller than this, enclosed by
        known cells, do not make frontiers: they are speckle between scan rays or cells by
        a wall that no beam grazed, and nothing lies behind them to explore.
    """
    # (the uncertain fringe of walls: cells hit and missed by beams flip between free,
    # unknown and occupied; they are not a view into unexplored space)
    data = np.ascontiguousarray(grid.data)
    unk = fkernel.open_unknown_padded(data, occupied_threshold)  # off the map is unknown
    if min_unknown_area_m2 > 0:
        min_cells = min_unknown_area_m2 / grid.resolution_m**2
        # pockets of min_cells and more, and the outside of the map (always open unknown
        # space: the padded border, component of [0, 0]); 4-connected: walls with diagonal
        # gaps still close (the components of scipy.ndimage.label, found by flood fills)
        unk = fkernel.large_open_components(unk, min_cells)
    mask: NDArray[np.bool_] = fkernel.free_next_to(data, occupied_threshold, unk)
    return mask


def find_frontiers(
    grid: GridMap,
    costmap: Costmap,
    robot_xy: ArrayLike,
    config: PlanningConfig | None = None,
    distance_m: NDArray[np.float64] | None = None,
) -> list[Frontier]:
    """Frontiers of ``grid`` with goals and costs for a robot at ``robot_xy``, cheapest first.

    Unreachable frontiers come last (``goal_xy`` None, ``cost`` inf).

    :param costmap: costmap of the same grid geometry (used for reachability and goals).
    :param distance_m: optional precomputed :func:`distance_field` from ``robot_xy``.
    :raises PlanningInputError: mismatched grids, robot outside the map / not in free space.
    """
    cfg = config if config is not None else costmap.config
    frontiers = frontier_goals(grid, costmap, robot_xy, cfg, distance_m)
    score_frontiers(frontiers, costmap, robot_xy, cfg, distance_m)
    frontiers.sort(key=lambda f: f.cost)
    return frontiers


def min_frontier_size_m(config: PlanningConfig, robot_radius_m: float) -> float:
    """The smallest frontier explored, m: ``frontier_min_size_m`` (explore_lite's 0.75 m),
    but never more than the robot's width (twice ``robot_radius_m``).

    A frontier across a gallery is the gallery's width less the fringe of unknown cells
    along its walls (`frontier_mask`): in 0.8 m galleries, 0.6-0.7 m for a 0.6 m robot that
    fits through them, and every frontier at a gallery's open end was dropped (tunnels of
    0.8 m, seed 3: exploration "complete" after 9 m, 0 frontiers left)."""
    return min(config.frontier_min_size_m, 2.0 * robot_radius_m)


def frontier_goals(
    grid: GridMap,
    costmap: Costmap,
    robot_xy: ArrayLike,
    config: PlanningConfig | None = None,
    distance_m: NDArray[np.float64] | None = None,
    near: tuple[tuple[float, float], float] | None = None,
) -> list[Frontier]:
    """Frontiers of ``grid`` with their goals, in label order, *not yet scored*.

    ``distance_m`` and ``cost`` are NaN until :func:`score_frontiers` fills them (the path
    distances need a Dijkstra pass, the goals only reachability: a flood fill). Splitting
    the two lets `FrontierExplorer` skip the Dijkstra pass while it follows its frontier.

    :param near: ``((x, y), radius_m)``: only the frontiers that can have a cell or their
        goal within ``radius_m`` of ``(x, y)`` (map frame, m), with the goals the full
        search gives them: their goal candidates are searched in a window around them
        instead of the whole map (`FrontierExplorer` following its frontier).
    :raises PlanningInputError: mismatched grids, robot outside the map / not in free space.
    """
    search = _search(grid, costmap, robot_xy, config, distance_m)
    return [] if search is None else search.goals(near)


@dataclass(slots=True)
class _Search:
    """The map-wide part of :func:`frontier_goals` (mask, labels, reachability), from
    which the goals of all frontiers or of those near a point follow (:meth:`goals`)."""

    grid: GridMap
    costmap: Costmap
    cfg: PlanningConfig
    mask: NDArray[np.bool_]
    labels: NDArray[np.int32]
    n: int
    #: the frontier cells grouped by label (each group row-major), their centres, and
    #: where each label's group starts in them (label l: ``starts[l - 1]:starts[l]``)
    cells: NDArray[np.int64]
    centres: NDArray[np.float64]
    starts: NDArray[np.int64]
    reachable: NDArray[np.bool_]

    def goals(self, near: tuple[tuple[float, float], float] | None = None) -> list[Frontier]:
        """The frontiers (all, or those near a point: :func:`frontier_goals`) with goals."""
        grid, costmap, cfg, n = self.grid, self.costmap, self.cfg, self.n
        cells, centres_all, starts = self.cells, self.centres, self.starts
        res = grid.resolution_m
        # For every cell, the nearest frontier cell (and how far it is): goal candidates are
        # reachable cells close to a frontier, assigned to that frontier's label. (planning._edt:
        # exact like scipy's distance_transform_edt with indices — the same nearest cells on the
        # mission maps — resolved only within the search radius, several times faster.)
        # A frontier at the far end of a tunnel lies beyond a stretch the map shows narrower
        # than it is (walls seen at grazing angles): its goal is the reachable cell nearest to
        # it within frontier_goal_reach_m, and driving there maps that stretch.
        radius_cells = (costmap.inflated_radius_m + cfg.frontier_goal_reach_m) / res
        wanted: NDArray[np.bool_] | None = None
        if near is not None:
            # a goal lies within the radius of a cell of its frontier: a frontier with no
            # cell within radius + near_m (and two cells of slack) of the point has neither
            (px, py), near_m = near
            reach_m = near_m + radius_cells * res + 2.0 * res
            close = np.hypot(centres_all[:, 0] - px, centres_all[:, 1] - py) <= reach_m
            wanted = np.zeros(n + 1, dtype=bool)
            lab_of = np.repeat(np.arange(1, n + 1), np.diff(starts))
            wanted[lab_of[close]] = True
        # each kept frontier's middle cell: the goal is the candidate nearest to it
        middle = np.full((n + 1, 2), -1, dtype=np.int64)
        kept: list[tuple[int, int, int, NDArray[np.float64], NDArray[np.float64]]] = []
        min_size_m = min_frontier_size_m(cfg, costmap.robot_radius_m)
        for lab in range(1, n + 1):
            a, b = int(starts[lab - 1]), int(starts[lab])
            if b == a or (b - a) * res < min_size_m:
                continue
            if wanted is not None and not wanted[lab]:
                continue
            centres = centres_all[a:b]
            centroid = centres.mean(axis=0)
            k = int(np.argmin(np.hypot(*(centres - centroid).T)))
            middle[lab] = cells[a + k]
            kept.append((lab, a, b, centroid, centres[k]))
        if not kept:
            return []
        # Goals keep out of the footprint's safety margin where the frontier allows (a goal in
        # the margin is still a goal: a pocket narrower than the margin is explored too):
        # cand_clear says which candidates are clear of it. Only the candidates that can be
        # the nearest to their frontier's middle cell come back (planning._edt).
        h, w = self.mask.shape
        r0, c0, r1, c1 = 0, 0, h, w
        inner: tuple[int, int, int, int] | None = None
        if wanted is not None:
            # the kept frontiers' candidates lie within the radius of their cells, and the
            # frontier cells nearest to those candidates within the radius of them: a
            # window of the kept cells' box grown by twice the radius holds every feature
            # and candidate the whole map's search would weigh for them (the same nearest
            # cells, ties included: the window's rows and columns keep their order)
            sel = np.concatenate([cells[a:b] for _, a, b, _, _ in kept])
            grow = math.floor(radius_cells) + 1
            lo_r, lo_c = int(sel[:, 0].min()), int(sel[:, 1].min())
            hi_r, hi_c = int(sel[:, 0].max()) + 1, int(sel[:, 1].max()) + 1
            r0, c0 = max(lo_r - 2 * grow, 0), max(lo_c - 2 * grow, 0)
            r1, c1 = min(hi_r + 2 * grow, h), min(hi_c + 2 * grow, w)
            middle[[lab for lab, _, _, _, _ in kept]] -= (r0, c0)
            # candidates only where the kept frontiers' can lie (within the radius of
            # their cells), each weighed against every feature of the window
            inner = (lo_r - grow - r0, hi_r + grow - r0, lo_c - grow - c0, hi_c + grow - c0)
        cand_rc, cand_label, cand_clear = nearest_candidates(
            self.mask[r0:r1, c0:c1],
            radius_cells,
            self.reachable[r0:r1, c0:c1],
            self.labels[r0:r1, c0:c1],
            costmap.distance_m[r0:r1, c0:c1],
            costmap.inflated_radius_m,
            middle,
            inner,
        )
        if r0 or c0:
            cand_rc = cand_rc + np.array([r0, c0], dtype=np.int64)
        # candidates grouped by label once (a stable sort keeps each group in row-major order,
        # as a boolean selection would), instead of a pass over all candidates per frontier
        by_label = np.argsort(cand_label, kind="stable")
        bounds = np.searchsorted(cand_label[by_label], np.arange(1, n + 2))
        frontiers: list[Frontier] = []
        for lab, a, b, centroid, mid in kept:
            local = cells[a:b]
            centres = centres_all[a:b]
            sel = by_label[bounds[lab - 1] : bounds[lab]]  # this frontier's candidates
            clear = sel[cand_clear[sel]]
            if clear.size:
                sel = clear
            goal: tuple[float, float] | None = None
            goal_cell: tuple[int, int] | None = None
            if sel.size:
                rc = cand_rc[sel]
                pts = grid.cell_to_world(rc)
                k = int(np.argmin(np.hypot(*(pts - mid).T)))
                goal = (float(pts[k, 0]), float(pts[k, 1]))
                goal_cell = (int(rc[k, 0]), int(rc[k, 1]))
            frontiers.append(
                Frontier(
                    cells=local,
                    cells_xy=centres,
                    size_m=len(local) * res,
                    centroid_xy=(float(centroid[0]), float(centroid[1])),
                    middle_xy=(float(mid[0]), float(mid[1])),
                    goal_xy=goal,
                    distance_m=math.nan if goal is not None else math.inf,
                    cost=math.nan if goal is not None else math.inf,
                    goal_cell=goal_cell,
                )
            )
        return frontiers


def _search(
    grid: GridMap,
    costmap: Costmap,
    robot_xy: ArrayLike,
    config: PlanningConfig | None = None,
    distance_m: NDArray[np.float64] | None = None,
) -> _Search | None:
    """The map-wide part of :func:`frontier_goals`; None when the map has no frontier cell.

    :raises PlanningInputError: mismatched grids, robot outside the map / not in free space.
    """
    cfg = config if config is not None else costmap.config
    if grid.shape != costmap.shape:
        raise PlanningInputError(
            f"frontier grid {grid.shape} and costmap {costmap.shape} differ in shape"
        )
    mask = frontier_mask(grid, cfg.occupied_threshold, cfg.frontier_min_unknown_area_m2)
    if not mask.any():
        return None
    # scipy.ndimage.label's 8-connected labels, np.argwhere(mask) and labels[mask] in one
    # compiled pass (the same arrays; ~2x faster on the mission maps' sparse masks)
    labels, n, cells, cell_label = fkernel.label_cells(mask)
    if distance_m is not None:
        reachable = np.isfinite(distance_m)
    else:
        reachable = reachable_mask(costmap, robot_xy)
    # the frontier cells grouped by label once: each group in row-major order (what an
    # argwhere of the label's own cells gives), centres in one vectorised pass
    order = np.argsort(cell_label, kind="stable")
    cells = cells[order]
    centres_all = grid.cell_to_world(cells)
    starts = np.searchsorted(cell_label[order], np.arange(1, n + 2))
    return _Search(grid, costmap, cfg, mask, labels, n, cells, centres_all, starts, reachable)


def approach_goals(
    frontiers: list[Frontier],
    costmap: Costmap,
    region: NDArray[np.bool_],
    robot_xy: ArrayLike,
    min_distance_m: float,
) -> list[Frontier]:
    """Frontiers without a goal near them, given the cell of ``region`` nearest to each
    (clear of the safety margin where the region has such cells) as an approach goal, where
    that cell is at least ``min_distance_m`` from the robot; the others are left out.

    A frontier can lie farther from everything the robot can reach than
    ``frontier_goal_reach_m`` while the way there is open: the far end of a narrow tunnel
    seen from its start, where the depth camera's and the lidar's beams fan out and leave
    streaks of unknown cells between them, so the free band the map shows is narrower than
    the robot. Driving to the reachable point nearest to it maps that stretch; calling the
    exploration complete, as a frontier "unreachable" by the goal radius alone did, leaves
    the robot at the start with the tunnel unexplored.

    :param region: (H, W) bool, the cells the robot can reach (:func:`reachable_mask`).
    :param robot_xy: the robot's position (or its back-out point), map frame, m.
    :param min_distance_m: an approach goal closer than this would not move the robot
        (it is there already): that frontier stays unreachable, m.
    :returns: the frontiers given an approach goal (``approach`` True), label order.
    """
    from scipy.spatial import cKDTree

    cells = np.argwhere(region)
    if len(cells) == 0:
        return []
    clear = costmap.distance_m[region] >= costmap.inflated_radius_m
    if clear.any():
        cells = cells[clear]
    pts = costmap.grid.cell_to_world(cells)
    xy = np.asarray(robot_xy, dtype=np.float64).reshape(2)
    out: list[Frontier] = []
    for f in frontiers:
        if f.reachable:
            continue
        d, _ = cKDTree(f.cells_xy).query(pts, k=1)
        k = int(np.argmin(d))
        if float(np.hypot(*(pts[k] - xy))) < min_distance_m:
            continue
        f.goal_xy = (float(pts[k, 0]), float(pts[k, 1]))
        f.goal_cell = (int(cells[k, 0]), int(cells[k, 1]))
        f.distance_m = f.cost = math.nan
        f.approach = True
        out.append(f)
    return out


def reachable_mask(costmap: Costmap, start_xy: ArrayLike) -> NDArray[np.bool_]:
    """(H, W) bool: cells :func:`distance_field` reaches from ``start_xy`` (finite there).

    :raises PlanningInputError: start outside the map or not near free space.
    """
    return connected_to(costmap, start_xy, what="robot")


def score_frontiers(
    frontiers: list[Frontier],
    costmap: Costmap,
    robot_xy: ArrayLike,
    config: PlanningConfig | None = None,
    distance_m: NDArray[np.float64] | None = None,
) -> None:
    """Fill ``distance_m`` and ``cost`` of the reachable ``frontiers`` in place.

    The path distance to each goal comes from a Dijkstra pass from the robot that stops as
    soon as every goal is settled (values identical to the full :func:`distance_field`).
    """
    cfg = config if config is not None else costmap.config
    todo = [f for f in frontiers if f.goal_cell is not None and math.isnan(f.cost)]
    if not todo:
        return
    w = costmap.shape[1]
    wp = w + 2
    if distance_m is None:
        fkernel.warmup()
        (sr, sc), _ = snap_to_free(costmap, robot_xy, what="robot")
        targets = np.array(
            [(f.goal_cell[0] + 1) * wp + f.goal_cell[1] + 1 for f in todo],  # type: ignore[index]
            dtype=np.int64,
        )
        g = fkernel.dijkstra_to_targets(
            costmap.padded_cost().ravel(), wp, (sr + 1) * wp + sc + 1, targets
        )
        dist = g[targets] * costmap.resolution_m
    else:
        dist = np.array([distance_m[f.goal_cell] for f in todo])
    for f, d in zip(todo, dist, strict=True):
        f.distance_m = float(d)
        # explore_lite: cost = potential_scale * distance - gain_scale * size
        f.cost = cfg.frontier_distance_weight * f.distance_m - cfg.frontier_size_weight * f.size_m


_SAME_FRONTIER_M = 1.0  # a frontier with a cell this close to the current goal is "the same"


def _near(f: Frontier, xy: tuple[float, float], radius_m: float) -> bool:
    if f.goal_xy is not None and math.dist(f.goal_xy, xy) <= radius_m:
        return True
    if len(f.cells_xy) == 0:
        return False
    return bool(np.min(np.hypot(f.cells_xy[:, 0] - xy[0], f.cells_xy[:, 1] - xy[1])) <= radius_m)


def _xy(p: ArrayLike) -> tuple[float, float]:
    a = np.asarray(p, dtype=np.float64).reshape(2)
    return float(a[0]), float(a[1])


@dataclass(slots=True)
class _Goal:
    xy: tuple[float, float]
    set_s: float
    best_distance_m: float
    last_progress_s: float
    by_path: bool = False  # best_distance_m is a distance along the path
    #: where the goal point and the robot were at the last progress (receding frontiers)
    mark_goal_xy: tuple[float, float] | None = None
    mark_robot_xy: tuple[float, float] | None = None


@dataclass
class FrontierExplorer:
    """Choose frontier goals until no reachable frontier remains.

    Call :meth:`next_goal` periodically (e.g. every ``replan_period_s``) with the current
    map; it returns the goal to drive to, or None. When no reachable, non-blacklisted
    frontier is left the exploration is either

    - ``complete``: the robot's reachable free space connects to home (if given): the map
      leaves nothing to explore that the robot could get to; or
    - ``stuck``: the map encloses the robot in free space that does not even connect to
      home (where it came from, so the map is wrong about the way out, or the robot is
      trapped): "no frontier" says nothing about the world then. The caller recovers
      (backs out along its trajectory, `planning.retreat`) and asks again.
    """

    config: PlanningConfig = field(default_factory=lambda: PlanningConfig.model_validate({}))
    blacklist: list[tuple[float, float]] = field(default_factory=list)
    complete: bool = False
    stuck: bool = False
    #: the robot's reachable free space when the last search found no frontier, m^2
    reachable_area_m2: float = math.nan
    feedback: str = "not started"
    frontiers: list[Frontier] = field(default_factory=list)
    goals_chosen: int = 0
    #: while a goal is followed, search goals only near it (``frontiers`` then holds the
    #: frontiers near the goal, not all of them): the same goals chosen, at a fraction of
    #: the cost; off for a caller that reads every frontier (worlds with height)
    near_goal_only: bool = False
    _goal: _Goal | None = None

    @property
    def goal_xy(self) -> tuple[float, float] | None:
        return None if self._goal is None else self._goal.xy

    def mark_unreachable(self, goal_xy: ArrayLike | None = None) -> None:
        """Blacklist ``goal_xy`` (default: the current goal), e.g. when planning to it failed."""
        xy = self.goal_xy if goal_xy is None else tuple(np.asarray(goal_xy, float).reshape(2))
        if xy is not None:
            self._blacklist((float(xy[0]), float(xy[1])), "unreachable")

    def _blacklist(self, xy: tuple[float, float], why: str) -> None:
        self.blacklist.append(xy)
        log.info("frontier goal (%.2f, %.2f) blacklisted: %s", xy[0], xy[1], why)
        if self._goal is not None and self._goal.xy == xy:
            self._goal = None

    def _is_blacklisted(self, f: Frontier) -> bool:
        if not self.blacklist or f.goal_xy is None:
            return False
        bl = np.asarray(self.blacklist)
        r = self.config.frontier_blacklist_radius_m
        for p in (f.goal_xy, f.middle_xy):
            if (np.hypot(bl[:, 0] - p[0], bl[:, 1] - p[1]) <= r).any():
                return True
        return False

    def _receded(self, robot_xy: NDArray[np.float64], min_m: float) -> bool:
        """Have the goal point and the robot both moved by ``min_m`` since the last
        progress (a receding frontier followed)?"""
        g = self._goal
        assert g is not None
        if g.mark_goal_xy is None or g.mark_robot_xy is None:
            g.mark_goal_xy, g.mark_robot_xy = g.xy, _xy(robot_xy)
            return False
        return math.dist(g.xy, g.mark_goal_xy) >= min_m and (
            math.dist(_xy(robot_xy), g.mark_robot_xy) >= min_m
        )

    def _follow(
        self, same: list[Frontier], costmap: Costmap, xy: NDArray[np.float64]
    ) -> tuple[float, float]:
        """Keep following the current goal's frontier: the goal of the cheapest of
        ``same`` (the usable frontiers near the goal, label order)."""
        assert self._goal is not None
        if len(same) > 1:  # the cheapest of them: only these need path distances
            score_frontiers(same, costmap, xy, self.config)
            same.sort(key=lambda f: f.cost)  # stable: label order on ties, as before
        g = same[0].goal_xy
        assert g is not None
        self._goal.xy = g
        self.feedback = f"exploring frontier at ({g[0]:.1f}, {g[1]:.1f})"
        return g

    def next_goal(
        self,
        grid: GridMap,
        costmap: Costmap,
        robot_xy: ArrayLike,
        now_s: float,
        home_xy: ArrayLike | None = None,
        goal_path_m: float | None = None,
    ) -> tuple[float, float] | None:
        """The frontier goal to pursue now (map frame, m), or None.

        Blacklists the current goal when it was reached (its frontier survived) or when the
        robot got no closer by ``frontier_progress_min_m`` within
        ``frontier_progress_timeout_s``. With no goal left, sets ``complete`` or ``stuck``
        (class docstring; without ``home_xy`` never ``stuck``). The committed frontier's goal
        point moving on while the robot drives after it counts as progress (both by
        ``frontier_progress_min_m``; as explore_lite resets its progress clock on a new
        goal): down a corridor the frontier recedes as fast as the robot advances, and its
        goal, a constant distance ahead, would be blacklisted at whatever junction it had
        reached when the timeout ran out (a 0.2 m/s robot in a 1 m gallery: exploration
        "complete" after 16 m).

        :param robot_xy: where reachability is measured from: the robot, or where backing
            out of a collision on the map would take it (`planning.retreat`).
        :param goal_path_m: the length of the path the robot follows to the current goal,
            m, when progress is to be measured along it (a way to another level winds
            round, down a ramp, while the straight-line distance grows); None: the
            straight-line distance.
        """
        cfg = self.config
        xy = np.asarray(robot_xy, dtype=np.float64).reshape(2)
        if self._goal is not None:
            d = float(np.hypot(*(np.asarray(self._goal.xy) - xy)))
            if goal_path_m is not None and d > cfg.frontier_goal_reached_m:
                if not self._goal.by_path:  # from now on along the path
                    self._goal.by_path = True
                    self._goal.best_distance_m = goal_path_m
                    self._goal.last_progress_s = now_s
                d = goal_path_m
            if d <= cfg.frontier_goal_reached_m:
                self._blacklist(self._goal.xy, "reached")
            elif d < self._goal.best_distance_m - cfg.frontier_progress_min_m:
                self._goal.best_distance_m = d
                self._goal.last_progress_s = now_s
                self._goal.mark_goal_xy, self._goal.mark_robot_xy = self._goal.xy, _xy(xy)
            elif self._receded(xy, cfg.frontier_progress_min_m):
                self._goal.best_distance_m = d
                self._goal.last_progress_s = now_s
                self._goal.mark_goal_xy, self._goal.mark_robot_xy = self._goal.xy, _xy(xy)
            elif now_s - self._goal.last_progress_s > cfg.frontier_progress_timeout_s:
                self._blacklist(self._goal.xy, "no progress")
        try:
            # Goals first, path distances only where a decision needs them (below).
            search = _search(grid, costmap, xy, cfg)
        except (PlanningInputError, PlanningError) as exc:
            self.feedback = f"cannot search frontiers: {exc}"
            return self.goal_xy
        if search is not None and self._goal is not None and self.near_goal_only:
            # Following a frontier (below: kept while any of it remains near the goal) needs
            # the goals of the frontiers near the goal only, which a window around them
            # gives as the whole map's search does; the whole map only when none is left.
            near = search.goals((self._goal.xy, _SAME_FRONTIER_M))
            same = [
                f
                for f in near
                if f.reachable
                and not self._is_blacklisted(f)
                and _near(f, self._goal.xy, _SAME_FRONTIER_M)
            ]
            if same:
                self.frontiers = near
                self.complete = False
                self.stuck = False
                return self._follow(same, costmap, xy)
        frontiers = [] if search is None else search.goals()
        self.frontiers = frontiers
        usable = [f for f in frontiers if f.reachable and not self._is_blacklisted(f)]
        region: NDArray[np.bool_] | None = None
        region_error: PlanningInputError | None = None
        if not usable:
            try:
                region = reachable_mask(costmap, xy)
            except PlanningInputError as exc:
                region_error = exc
            if region is not None:
                # none within reach of its frontier: drive towards the nearest part of one
                approach = approach_goals(
                    frontiers, costmap, region, xy, 2.0 * cfg.frontier_goal_reached_m
                )
                usable = [f for f in approach if not self._is_blacklisted(f)]
        if not usable:
            self._goal = None
            left = (
                f"{len(frontiers)} frontiers left, "
                f"{sum(not f.reachable for f in frontiers)} unreachable, "
                f"{len(self.blacklist)} blacklisted"
            )
            if region is None:
                self.complete, self.stuck = False, True
                self.feedback = f"exploration stuck: {region_error} ({left})"
                return None
            self.reachable_area_m2 = float(region.sum()) * costmap.resolution_m**2
            home_ok = True
            if home_xy is not None:
                rc, inside = costmap.cells_of(np.asarray(home_xy, dtype=float).reshape(1, 2))
                home_ok = bool(inside[0]) and bool(region[rc[0, 0], rc[0, 1]])
                if not home_ok and bool(inside[0]):
                    # home itself may sit in the margin's snap range (a start by a wall)
                    try:
                        (hr, hc), _ = snap_to_free(costmap, home_xy, what="home")
                        home_ok = bool(region[hr, hc])
                    except PlanningInputError:
                        home_ok = False
            self.complete, self.stuck = home_ok, not home_ok
            if home_ok:
                self.feedback = f"exploration complete ({left})"
            else:
                self.feedback = (
                    f"exploration stuck: the robot's free space on the map "
                    f"({self.reachable_area_m2:.1f} m^2) does not connect to home ({left})"
                )
            return None
        self.complete = False
        self.stuck = False
        if self._goal is not None:
            # Commit to the current frontier while any of it remains near the goal (no
            # dithering between frontiers of similar cost), following its goal point as
            # it shrinks; the progress clock keeps running, so a frontier that cannot be
            # cleared is blacklisted after the timeout instead of being revisited forever.
            same = [f for f in usable if _near(f, self._goal.xy, _SAME_FRONTIER_M)]
            if same:
                return self._follow(same, costmap, xy)
        score_frontiers(usable, costmap, xy, cfg)
        usable.sort(key=lambda f: f.cost)
        best = usable[0]
        assert best.goal_xy is not None
        d0 = float(np.hypot(*(np.asarray(best.goal_xy) - xy)))
        self._goal = _Goal(best.goal_xy, now_s, d0, now_s)
        self.goals_chosen += 1
        self.feedback = (
            f"new frontier goal ({best.goal_xy[0]:.1f}, {best.goal_xy[1]:.1f}): "
            f"size {best.size_m:.1f} m, {best.distance_m:.1f} m away"
            + (" (approaching a frontier beyond reach)" if best.approach else "")
        )
        return best.goal_xy
