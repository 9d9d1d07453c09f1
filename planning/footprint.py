"""The robot's footprint: one model of its shape and clearances for all of navigation.

Exploration, frontier reachability, A*, the path follower and the rewind's safety layer
all decide "does the robot fit here?" with this one model, so that they never disagree
(a planner that calls a place a wall while the follower drove into it cannot plan out).

The robot is a disc (depth-camera paper III-D: "we assume a circular robot model"). Its
*clearance* ``d`` at a position is the distance from the disc's centre to the nearest
obstacle surface, m (in a grid: the distance to the nearest obstacle cell's face, see
`planning.costmap.Costmap.distance_m`). Like Nav2's costmap_2d (LETHAL / INSCRIBED /
inflated), three bands, and only the first is ever a wall:

- **collision** ``d < radius_m``: the physical footprint overlaps an obstacle. Nothing
  plans, drives or rewinds into it; a robot found there (the map moved under it) must
  recover (back out along the way it came), it is not "unreachable".
- **margin** ``radius_m <= d < radius_m + safety_margin_m``: allowed, but expensive
  (covers path-following and map error). A start or goal inside the margin plans out of
  it; narrow doors and pockets are passable, centred, at reduced speed.
- **clearance band** ``radius_m + safety_margin_m <= d < ... + clearance_distance_m``: a
  cost falling linearly to zero, so that paths keep off walls where there is room.

Step-cost multipliers are >= 1 (so A*'s octile heuristic stays admissible) and continuous
in ``d``::

    cost(d) = inf                                                   d < r
            = 1 + w_c + w_m * (r + m - d) / m                       r <= d < r + m
            = 1 + w_c * (1 - (d - r - m) / D)                       r + m <= d < r + m + D
            = 1                                                     beyond

with r = ``radius_m``, m = ``safety_margin_m``, D = ``clearance_distance_m``,
w_c = ``clearance_weight``, w_m = ``margin_weight``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.config import PlanningConfig, RobotLimits
from planning.errors import PlanningInputError

__all__ = ["CLEAR", "COLLISION", "MARGIN", "Footprint", "RobotAndPlanning", "Zone"]

Zone = Literal["collision", "margin", "clear"]
COLLISION: Zone = "collision"
MARGIN: Zone = "margin"
CLEAR: Zone = "clear"


class RobotAndPlanning(Protocol):
    """A configuration with the ``robot`` and ``planning`` sections (the mission's has)."""

    @property
    def robot(self) -> RobotLimits: ...
    @property
    def planning(self) -> PlanningConfig: ...


@dataclass(frozen=True, slots=True)
class Footprint:
    """A disc robot and the costs of its clearance (module docstring for the bands).

    :param radius_m: physical radius, m: clearance below it is a collision.
    :param safety_margin_m: band beyond the radius that is allowed but costly, m.
    :param clearance_distance_m: beyond the margin, the clearance cost falls to 0 over this, m.
    :param clearance_weight: extra step cost at the margin's outer edge (w_c).
    :param margin_weight: extra step cost, on top of w_c, at the physical limit (w_m).
    :param margin_speed_fraction: fraction of the top speed allowed at the physical limit;
        the speed limit rises linearly to full speed at the margin's outer edge.
    """

    radius_m: float = 0.3
    safety_margin_m: float = 0.1
    clearance_distance_m: float = 0.5
    clearance_weight: float = 1.0
    margin_weight: float = 10.0
    margin_speed_fraction: float = 0.4

    def __post_init__(self) -> None:
        for name in ("radius_m", "safety_margin_m", "clearance_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PlanningInputError(f"footprint {name} must be >= 0 m, got {v}")
        for name in ("clearance_weight", "margin_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PlanningInputError(f"footprint {name} must be >= 0, got {v}")
        if not (0 < self.margin_speed_fraction <= 1):
            raise PlanningInputError(
                f"footprint margin_speed_fraction must be in (0, 1], got {self.margin_speed_fraction}"
            )

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_config(cls, radius_m: float, planning: PlanningConfig | None = None) -> Footprint:
        """The footprint of a robot of ``radius_m`` with the costs of a `PlanningConfig`
        (``safety_margin_m``, ``clearance_distance_m``, ``clearance_weight``,
        ``margin_weight``, ``margin_speed_fraction``); None: the default costs."""
        if planning is None:
            return cls(radius_m=float(radius_m))
        return cls(
            radius_m=float(radius_m),
            safety_margin_m=float(planning.safety_margin_m),
            clearance_distance_m=float(planning.clearance_distance_m),
            clearance_weight=float(planning.clearance_weight),
            margin_weight=float(planning.margin_weight),
            margin_speed_fraction=float(planning.margin_speed_fraction),
        )

    @classmethod
    def of(cls, config: RobotAndPlanning) -> Footprint:
        """The footprint of a whole configuration (``config.robot.radius_m``,
        ``config.planning``): what every mission component uses."""
        return cls.from_config(config.robot.radius_m, config.planning)

    # --- bands --------------------------------------------------------------------------
    @property
    def inflated_radius_m(self) -> float:
        """``radius_m + safety_margin_m``: the outer edge of the margin, m."""
        return self.radius_m + self.safety_margin_m

    def in_collision(self, clearance_m: ArrayLike) -> NDArray[np.bool_]:
        """Elementwise: the physical footprint overlaps an obstacle (``d < radius_m``).
        NaN clearance counts as a collision (unknown is never assumed safe)."""
        d = np.asarray(clearance_m, dtype=np.float64)
        return np.asarray(~(d >= self.radius_m))

    def in_margin(self, clearance_m: ArrayLike) -> NDArray[np.bool_]:
        """Elementwise: allowed but inside the safety margin (``r <= d < r + m``)."""
        d = np.asarray(clearance_m, dtype=np.float64)
        return np.asarray((d >= self.radius_m) & (d < self.inflated_radius_m))

    def zone(self, clearance_m: float) -> Zone:
        """``"collision"``, ``"margin"`` or ``"clear"`` for one clearance, m."""
        if not clearance_m >= self.radius_m:
            return COLLISION
        return MARGIN if clearance_m < self.inflated_radius_m else CLEAR

    # --- costs --------------------------------------------------------------------------
    def cost(self, clearance_m: ArrayLike) -> NDArray[np.float64]:
        """Elementwise step-cost multiplier (>= 1; ``inf`` in collision), module docstring."""
        d = np.asarray(clearance_m, dtype=np.float64)
        out = np.ones(d.shape, dtype=np.float64)
        r, m = self.radius_m, self.safety_margin_m
        if self.clearance_distance_m > 0 and self.clearance_weight > 0:
            excess = np.clip(d - (r + m), 0.0, None)
            out = out + self.clearance_weight * np.clip(
                1.0 - excess / self.clearance_distance_m, 0.0, 1.0
            )
        if m > 0 and self.margin_weight > 0:
            depth = np.clip((r + m - d) / m, 0.0, 1.0)
            out = out + self.margin_weight * depth
        return np.where(self.in_collision(d), np.inf, out)

    def speed_limit(self, clearance_m: float, max_speed_mps: float) -> float:
        """Top speed allowed at a clearance, m/s: ``max_speed_mps`` outside the margin,
        falling linearly to ``margin_speed_fraction * max_speed_mps`` at the physical
        limit, 0 in collision (a turn in place is the only safe motion there)."""
        if not clearance_m >= self.radius_m:
            return 0.0
        m = self.safety_margin_m
        if m <= 0 or clearance_m >= self.inflated_radius_m:
            return float(max_speed_mps)
        t = (clearance_m - self.radius_m) / m
        f = self.margin_speed_fraction + (1.0 - self.margin_speed_fraction) * t
        return float(max_speed_mps) * f

    def describe(self, clearance_m: float) -> str:
        """One phrase for messages: ``"clearance 0.27 m < radius 0.30 m (collision)"``."""
        z = self.zone(clearance_m)
        if z == COLLISION:
            return f"clearance {clearance_m:.2f} m < radius {self.radius_m:.2f} m (collision)"
        if z == MARGIN:
            return (
                f"clearance {clearance_m:.2f} m inside the safety margin "
                f"({self.radius_m:.2f}-{self.inflated_radius_m:.2f} m)"
            )
        return f"clearance {clearance_m:.2f} m"
