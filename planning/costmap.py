"""Costmap of a circular robot: obstacles, Euclidean distance transform, footprint costs.

Depth-camera paper III-D: "For collision checks in the projected map, we assume a circular
robot model [...] collision checks in constant time, once a distance transform of the 2D
obstacle map is computed." ``distance_m`` is that distance transform. What a clearance
means is `planning.footprint.Footprint`'s, the one model all of navigation shares: a cell
is traversable when the robot's *physical* disc centred there touches no obstacle (and the
cell is known free, or unknown and the configuration allows it); the safety margin and the
clearance band are step costs, never walls (Nav2's inscribed vs lethal), so a robot inside
the margin, a narrow door or a pocket plans like anywhere else, only at a higher cost.

Cells follow `perception.grid.GridMap`: ``[row, col]`` with row 0 at the lowest y.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.grid import GridMap
from planning.config import PlanningConfig
from planning.errors import PlanningInputError
from planning.footprint import Footprint

__all__ = ["ClearanceProbe", "Costmap", "validate_grid"]


def validate_grid(grid: GridMap, what: str = "map") -> None:
    """Reject maps a planner cannot use, with one-line messages.

    :raises PlanningInputError: empty map, non-finite origin/resolution, values outside
        {-1} U [0, 100] (e.g. a NaN cast to int8).
    """
    h, w = grid.data.shape
    if h == 0 or w == 0:
        raise PlanningInputError(f"{what} is empty ({h} x {w} cells)")
    ox, oy = grid.origin_xy
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise PlanningInputError(f"{what} origin is not finite: ({ox}, {oy})")
    if not (math.isfinite(grid.resolution_m) and grid.resolution_m > 0):
        raise PlanningInputError(f"{what} resolution must be positive, got {grid.resolution_m}")
    # two reductions, no full-grid temporaries (a costmap and a clearance probe check each
    # map version: 30 us instead of 150 us on the office map); the cells only on failure
    if int(grid.data.min()) >= -1 and int(grid.data.max()) <= 100:
        return
    bad = (grid.data < -1) | (grid.data > 100)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise PlanningInputError(
            f"{what} has {int(bad.sum())} cells outside -1/0..100 "
            f"(first at row {r}, col {c}: {int(grid.data[r, c])})"
        )


def _grid_from_values(
    values: ArrayLike, resolution_m: float, origin_xy: tuple[float, float], what: str
) -> GridMap:
    a = np.asarray(values)
    if a.ndim != 2:
        raise PlanningInputError(f"{what} must be 2-D, got shape {a.shape}")
    if a.size == 0:
        raise PlanningInputError(f"{what} is empty ({a.shape[0]} x {a.shape[1]} cells)")
    if np.issubdtype(a.dtype, np.floating):
        nan = ~np.isfinite(a)
        if nan.any():
            r, c = np.argwhere(nan)[0]
            raise PlanningInputError(
                f"{what} has {int(nan.sum())} non-finite cells (first at row {r}, col {c})"
            )
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise PlanningInputError(f"{what} resolution must be positive, got {resolution_m}")
    if ((a < -1) | (a > 100)).any():
        raise PlanningInputError(f"{what} values must be -1 (unknown) or 0..100")
    return GridMap(np.round(a).astype(np.int8), float(resolution_m), origin_xy)


@dataclass(eq=False)
class Costmap:
    """Obstacles, distance transform and step costs of one map for one robot radius.

    :param grid: the source occupancy grid (map frame).
    :param robot_radius_m: radius of the circular footprint, m.
    :param config: planning parameters (unknown space, safety margin, clearance cost).
    :param obstacle: (H, W) bool, occupied cells (occupancy >= ``config.occupied_threshold``,
        plus any extra obstacle map).
    :param distance_m: (H, W) float64, clearance of each cell centre: the Euclidean
        distance to the nearest obstacle cell centre minus half a cell (the obstacle's face),
        m; 0 in obstacles, ``inf`` when the map has no obstacle.
    :param traversable: (H, W) bool, the robot's physical disc centred here touches no
        obstacle (``distance_m >= robot_radius_m``: `Footprint.in_collision` is False), and
        the cell is known free (or unknown with ``config.unknown_traversable``).
    :param cost: (H, W) float64 step-cost multiplier >= 1 (``inf`` where not traversable):
        `Footprint.cost` of the clearance (high inside the safety margin, falling through
        the clearance band to 1), times ``unknown_cost_factor`` in unknown cells.
        Multipliers >= 1 keep the octile heuristic admissible.
    """

    grid: GridMap
    robot_radius_m: float
    config: PlanningConfig
    obstacle: NDArray[np.bool_]
    distance_m: NDArray[np.float64]
    traversable: NDArray[np.bool_]
    cost: NDArray[np.float64]
    _padded_cost: NDArray[np.float32] | None = field(default=None, repr=False)
    #: the obstacles' squared distance transform (cells^2) and its column pass, kept by
    #: the common path of :meth:`from_grid` so that the next map's costmap can repair them
    #: (``previous``) instead of transforming the whole grid again; that costmap takes them
    #: over (None here afterwards: one repair per source)
    _edt_sq: NDArray[np.float64] | None = field(default=None, repr=False)
    _edt_col: NDArray[np.float64] | None = field(default=None, repr=False)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_grid(
        cls,
        grid: GridMap,
        robot_radius_m: float,
        config: PlanningConfig | None = None,
        extra_obstacles: GridMap | NDArray[np.bool_] | None = None,
        previous: Costmap | None = None,
    ) -> Costmap:
        """Build the costmap of ``grid`` for a disc robot of ``robot_radius_m``.

        :param previous: the costmap of an earlier version of the same map (same cells,
            the grid possibly grown by its edges): its distance transform is repaired where
            the obstacles changed instead of computed over the whole grid again. The
            costmap is the same either way, bit for bit; a ``previous`` that does not fit
            (another resolution, a grid that shrank or moved off its cells) is ignored.

        :param extra_obstacles: optional second obstacle source, e.g. the projection of the
            3D map or a live obstacle layer (depth-camera paper III-A): a GridMap (its
            occupied cells are added, resampled by cell centre if its geometry differs) or
            an (H, W) bool mask. Obstacles only it knows get an extra clearance cost
            (``extra_clearance_weight`` within ``extra_clearance_distance_m``).
        :raises PlanningInputError: empty map, bad values, bad radius, mismatched mask.
        """
        from planning._edt import clearance_and_cost_of, distance_cells, edt_sq_with_columns

        cfg = config if config is not None else PlanningConfig.model_validate({})
        validate_grid(grid)
        if not (math.isfinite(robot_radius_m) and robot_radius_m >= 0):
            raise PlanningInputError(f"robot radius must be >= 0 m, got {robot_radius_m}")
        obstacle = grid.data >= cfg.occupied_threshold
        extra = None
        if extra_obstacles is not None:
            extra = _extra_mask(grid, extra_obstacles, cfg.occupied_threshold) & ~obstacle
            obstacle = obstacle | extra
        res = grid.resolution_m
        fp = Footprint.from_config(robot_radius_m, cfg)
        has_obstacle = bool(obstacle.any())
        plain = not (extra is not None and extra.any() and cfg.extra_clearance_weight > 0) and not (
            cfg.unknown_traversable and cfg.unknown_cost_factor != 1.0
        )
        if has_obstacle and plain:
            # The common case (every mission replan) in one compiled pass: same numbers
            # as the general expressions below, without their full-grid temporaries.
            known_free = (grid.data >= 0) & ~obstacle
            space = (
                known_free | (grid.unknown() & ~obstacle) if cfg.unknown_traversable else known_free
            )
            repair = _take_repair_source(previous, grid)
            if repair is None:
                sq, col = edt_sq_with_columns(obstacle)
            else:
                # the arrays are this costmap's now: a grid of the same cells is repaired
                # over them (no whole-grid copies), a grown one into new arrays
                sq, col = edt_sq_with_columns(obstacle, *repair, inplace=True)
            distance_m, traversable, cost, padded = clearance_and_cost_of(sq, res, fp, space)
            return cls(
                grid, float(robot_radius_m), cfg, obstacle, distance_m, traversable, cost,
                _padded_cost=padded, _edt_sq=sq, _edt_col=col,
            )  # fmt: skip
        if has_obstacle:
            # Depth-camera paper III-D: the distance transform makes the disc check O(1).
            # Obstacles are cells, not points: their face is half a cell nearer than their
            # centre, so the clearance of a cell centre is the centre distance - res/2.
            # (planning._edt: exact, equal to scipy's distance_transform_edt, ~3x faster)
            distance_m = np.maximum(distance_cells(obstacle) * res - 0.5 * res, 0.0)
        else:
            distance_m = np.full(obstacle.shape, np.inf)
        known_free = (grid.data >= 0) & ~obstacle
        space = known_free | (grid.unknown() & ~obstacle) if cfg.unknown_traversable else known_free
        traversable = space & ~fp.in_collision(distance_m)
        base = fp.cost(distance_m)
        cost = np.full(obstacle.shape, np.inf)
        if extra is not None and extra.any() and cfg.extra_clearance_weight > 0:
            # Obstacles only the extra (live) map knows, e.g. a person on the path: a detour
            # keeps well away, since only their near side has been seen (depth-camera IV-C).
            d_extra = distance_cells(extra) * res - 0.5 * res
            excess = np.clip(d_extra - fp.inflated_radius_m, 0.0, None)
            scale = max(cfg.extra_clearance_distance_m, 1e-9)
            base = base + cfg.extra_clearance_weight * np.clip(1.0 - excess / scale, 0.0, 1.0)
        if cfg.unknown_traversable and cfg.unknown_cost_factor != 1.0:
            base = np.where(grid.unknown(), base * cfg.unknown_cost_factor, base)
        cost[traversable] = base[traversable]
        return cls(grid, float(robot_radius_m), cfg, obstacle, distance_m, traversable, cost)

    @classmethod
    def from_array(
        cls,
        values: ArrayLike,
        resolution_m: float,
        robot_radius_m: float,
        origin_xy: tuple[float, float] = (0.0, 0.0),
        config: PlanningConfig | None = None,
    ) -> Costmap:
        """Costmap from a raw (H, W) array (-1 unknown, 0..100 occupancy %).

        :raises PlanningInputError: NaN/inf cells, empty or non-2-D array, values out of range.
        """
        grid = _grid_from_values(values, resolution_m, origin_xy, "map")
        return cls.from_grid(grid, robot_radius_m, config)

    # --- queries ------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape

    @property
    def resolution_m(self) -> float:
        return self.grid.resolution_m

    @property
    def footprint(self) -> Footprint:
        """The robot's footprint model (`planning.footprint`) this costmap was built for."""
        return Footprint.from_config(self.robot_radius_m, self.config)

    @property
    def inflated_radius_m(self) -> float:
        """Robot radius plus safety margin, m: the outer edge of the costly margin (cells
        this clear are "clear"; traversable cells need only the robot radius)."""
        return self.robot_radius_m + self.config.safety_margin_m

    def in_collision_xy(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """(N,) bool: the robot's physical footprint centred at each (N, 2) map point
        overlaps an obstacle of this map (`Footprint.in_collision`); outside the map counts
        as a collision. Unknown cells are not collisions (they are merely not traversable
        unless configured so)."""
        rc, inside = self.cells_of(xy)
        out = np.ones(len(rc), dtype=bool)
        r, c = rc[inside, 0], rc[inside, 1]
        out[inside] = self.obstacle[r, c] | (self.distance_m[r, c] < self.robot_radius_m)
        return out

    def cells_of(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """(N, 2) world points -> ((N, 2) ``(row, col)``, (N,) in-bounds mask)."""
        p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        rc = self.grid.world_to_cell(p)
        inside = self.grid.in_bounds(rc) & np.isfinite(p).all(axis=1)
        return rc, inside

    def is_free_xy(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """(N,) bool: the robot centred at each (N, 2) map-frame point is traversable
        (collision-free, and in known free space unless unknown is traversable).

        Points outside the map are not free.
        """
        rc, inside = self.cells_of(xy)
        out = np.zeros(len(rc), dtype=bool)
        out[inside] = self.traversable[rc[inside, 0], rc[inside, 1]]
        return out

    def is_safe_xy(self, xy: ArrayLike, clearance_m: float) -> NDArray[np.bool_]:
        """(N,) bool: like :meth:`is_free_xy` but with ``clearance_m`` instead of the inflated
        radius (e.g. the bare robot radius, for a hysteresis between planning and checking)."""
        rc, inside = self.cells_of(xy)
        out = np.zeros(len(rc), dtype=bool)
        r, c = rc[inside, 0], rc[inside, 1]
        known_ok = self.grid.data[r, c] >= 0 if not self.config.unknown_traversable else True
        out[inside] = (~self.obstacle[r, c]) & (self.distance_m[r, c] >= clearance_m) & known_ok
        return out

    def clearance_xy(self, xy: ArrayLike) -> NDArray[np.float64]:
        """(N,) distance from each point's cell centre to the nearest obstacle, m (0 outside)."""
        rc, inside = self.cells_of(xy)
        out = np.zeros(len(rc))
        out[inside] = self.distance_m[rc[inside, 0], rc[inside, 1]]
        return out

    def padded_cost(self) -> NDArray[np.float32]:
        """``cost`` as float32 with a one-cell border of ``inf`` (so the search needs no
        bounds checks; float32 halves the memory traffic of the hot loop)."""
        if self._padded_cost is None:
            h, w = self.cost.shape
            p = np.full((h + 2, w + 2), np.inf, dtype=np.float32)
            p[1:-1, 1:-1] = self.cost
            self._padded_cost = p
        return self._padded_cost


#: taking a costmap's transform over (`_take_repair_source`) is one step for any thread
_TAKE_LOCK = threading.Lock()


def _take_repair_source(
    previous: Costmap | None, grid: GridMap
) -> (
    tuple[tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]], tuple[int, int]]
    | None
):
    """:func:`_repair_source`, the transform arrays taken from ``previous`` (its
    ``_edt_sq`` / ``_edt_col`` set to None): the new costmap repairs them, in place when
    the grid has the same cells, and owns them. A costmap is the source of one repair
    (the next map version's); a second costmap built from it computes its transform in
    full, with the same values. Its own layers (``distance_m``, ``cost``, ...) are not
    touched."""
    with _TAKE_LOCK:
        repair = _repair_source(previous, grid)
        if repair is not None and previous is not None:
            previous._edt_sq = previous._edt_col = None
    return repair


def _repair_source(
    previous: Costmap | None, grid: GridMap
) -> (
    tuple[tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]], tuple[int, int]]
    | None
):
    """``((obstacle, squared transform, column pass), (row, col) offset)`` of ``previous``
    in ``grid``'s cells, when its transform can be repaired into ``grid``'s; else None."""
    if previous is None or previous._edt_sq is None or previous._edt_col is None:
        return None
    old = previous.grid
    res = grid.resolution_m
    if old.resolution_m != res:
        return None
    dr = (old.origin_xy[1] - grid.origin_xy[1]) / res
    dc = (old.origin_xy[0] - grid.origin_xy[0]) / res
    r0, c0 = round(dr), round(dc)
    if abs(dr - r0) > 1e-6 or abs(dc - c0) > 1e-6:  # not the same cells
        return None
    (h0, w0), (h, w) = previous.obstacle.shape, grid.shape
    if not (0 <= r0 and r0 + h0 <= h and 0 <= c0 and c0 + w0 <= w):
        return None
    return (previous.obstacle, previous._edt_sq, previous._edt_col), (r0, c0)


def _extra_mask(
    grid: GridMap, extra: GridMap | NDArray[np.bool_], threshold: int
) -> NDArray[np.bool_]:
    if isinstance(extra, GridMap):
        validate_grid(extra, "extra obstacle map")
        occ = extra.data >= threshold
        same = (
            extra.shape == grid.shape
            and math.isclose(extra.resolution_m, grid.resolution_m)
            and np.allclose(extra.origin_xy, grid.origin_xy)
        )
        if same:
            return occ
        # Sample the other map at our cell centres (axis-aligned grids: separable in x, y).
        h, w = grid.shape
        xs = grid.origin_xy[0] + (np.arange(w) + 0.5) * grid.resolution_m
        ys = grid.origin_xy[1] + (np.arange(h) + 0.5) * grid.resolution_m
        ec = np.floor((xs - extra.origin_xy[0]) / extra.resolution_m).astype(np.int64)
        er = np.floor((ys - extra.origin_xy[1]) / extra.resolution_m).astype(np.int64)
        eh, ew = extra.shape
        okc, okr = (ec >= 0) & (ec < ew), (er >= 0) & (er < eh)
        mask = np.zeros(grid.shape, dtype=bool)
        sub = occ[np.ix_(er[okr], ec[okc])]
        mask[np.ix_(np.flatnonzero(okr), np.flatnonzero(okc))] = sub
        return mask
    m = np.asarray(extra)
    if m.shape != grid.shape:
        raise PlanningInputError(
            f"extra obstacle mask has shape {m.shape}, the map has {grid.shape}"
        )
    if np.issubdtype(m.dtype, np.floating) and not np.isfinite(m).all():
        raise PlanningInputError("extra obstacle mask contains NaN/inf")
    return m.astype(bool)


@dataclass(eq=False)
class ClearanceProbe:
    """:meth:`Costmap.clearance_xy` of one point without building the costmap: the same
    value, bit for bit, from a search outwards from the point's cell (`planning._edt`)
    instead of the whole grid's distance transform. For a caller that needs the robot's
    clearance every tick while the map changes faster than it replans.

    :param grid: the occupancy grid the costmap would be built from (map frame).
    :param obstacle: (H, W) bool, its obstacle cells (``>= config.occupied_threshold``).
    """

    grid: GridMap
    obstacle: NDArray[np.bool_]
    #: the last cell asked about and its clearance (a robot stays in a cell for ticks)
    _last: tuple[int, int, float] | None = field(default=None, repr=False)

    @classmethod
    def from_grid(
        cls, grid: GridMap, robot_radius_m: float, config: PlanningConfig | None = None
    ) -> ClearanceProbe:
        """The probe of ``grid``; raises what :meth:`Costmap.from_grid` raises on it.

        :raises PlanningInputError: empty map, bad values, bad radius.
        """
        cfg = config if config is not None else PlanningConfig.model_validate({})
        validate_grid(grid)
        if not (math.isfinite(robot_radius_m) and robot_radius_m >= 0):
            raise PlanningInputError(f"robot radius must be >= 0 m, got {robot_radius_m}")
        return cls(grid, np.ascontiguousarray(grid.data >= cfg.occupied_threshold))

    def clearance_xy(self, xy: ArrayLike) -> float:
        """Clearance of the cell centre under the (2,) map point ``xy``, m: the distance to
        the nearest obstacle cell centre minus half a cell, >= 0; 0 outside the map (or at a
        non-finite point), ``inf`` on a map without obstacles — :meth:`Costmap.clearance_xy`."""
        from planning._edt import distance_sq_at

        p = np.asarray(xy, dtype=np.float64).reshape(-1)
        x, y = float(p[0]), float(p[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return 0.0
        g = self.grid
        res = g.resolution_m
        # GridMap.world_to_cell's operations on one point (the same doubles)
        col = math.floor((x - g.origin_xy[0]) / res)
        row = math.floor((y - g.origin_xy[1]) / res)
        h, w = self.obstacle.shape
        if not (0 <= row < h and 0 <= col < w):
            return 0.0
        last = self._last
        if last is not None and last[0] == row and last[1] == col:
            return last[2]
        sq = distance_sq_at(self.obstacle, row, col)
        if sq < 0:
            d = math.inf
        else:
            # the costmap's own operations (planning._edt._clearance_cost), in its order
            d = max(math.sqrt(float(sq)) * res - 0.5 * res, 0.0)
        self._last = (row, col, d)
        return d
