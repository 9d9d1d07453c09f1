"""Frontiers of other levels, remembered while the robot is on one (worlds with height).

The 2D map is the 3D map projected at the robot's level (`perception.levels`): where two
levels overlap in plan view only the robot's own shows, so a frontier of the corridor
below a gallery disappears from the map while the robot is on the gallery. Exploration
remembers the frontiers it saw on each level (their goal points and the level's height) and,
when its own level has none left, drives to the nearest remembered one of another level
(planned on the current map, which holds the way down: the ramp); once there, the map is
that level's again and shows whether the frontier is still open.

The explorer's blacklist is kept per level as well: a goal blacklisted for making no
progress was judged on the map of the level the robot was on (from a gallery, a frontier
of the corridor below is reached by a long way round, down the ramp, along which the
straight-line distance grows), so on another level it does not count. An entry's level is
that of the goal's floor (the projection's floor in its column when it was blacklisted),
not the robot's height: on a ramp the robot's height crosses from one level's band into
the other's, and a blacklist that followed it made the robot turn back and forth there (a
frontier of the upper level reached and blacklisted up there, open again from half-way
down; levels seed 2, 400 s on the ramp).

A frontier can also vanish from the robot's own level for one selection without having
been explored: the projection is recomputed with the robot's height and every map
version, and a frontier at the far end of what the cameras saw (the top of a ramp seen
from its foot) comes and goes with it. When the last frontiers of a level vanish at once
while the robot was further than ``seen_m`` from them (not seen explored from close by),
they are kept as *vanished*: exploration drives to them before it counts the level done
(one selection without a frontier ended the exploration on the lower level in levels seeds
3, 9, 10, 11, 14, 19: the ramp was never climbed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(slots=True)
class RememberedFrontier:
    """A frontier goal ``xy`` (map frame, m) seen from a robot at height ``z_m``."""

    xy: tuple[float, float]
    z_m: float
    size_m: float


@dataclass
class LevelFrontierMemory:
    """Per level (heights within ``band_m``), the reachable frontiers seen last.

    :param band_m: heights closer than this are one level.
    """

    band_m: float = 0.5
    #: a frontier that vanished with the robot nearer than this (plan view, m) was seen
    #: explored: the depth cameras reach 4.5 m, their floor view starts ~1 m ahead
    seen_m: float = 2.0
    frontiers: list[RememberedFrontier] = field(default_factory=list)
    #: frontiers of a level that all vanished at once, far from the robot (module docstring)
    vanished: list[RememberedFrontier] = field(default_factory=list)
    #: every blacklisted goal with the height of the level it was blacklisted on
    blacklisted: list[tuple[tuple[float, float], float]] = field(default_factory=list)
    _shown: int = 0  # entries of the explorer's blacklist set by the last `own_blacklist`

    def own_blacklist(
        self,
        blacklist: list[tuple[float, float]],
        z_m: float,
        floor_at: Callable[[tuple[float, float]], float] | None = None,
    ) -> None:
        """Make the explorer's ``blacklist`` (in place) that of the level shown now: every
        entry but those whose column now holds a floor (``floor_at(xy)``, the
        projection's) further than ``band_m`` from the goal's floor when it was
        blacklisted (another level's frontier there now). Without ``floor_at``, or where a
        floor was not known, the robot's height ``z_m`` stands in. The entries it added
        since the last call are recorded first."""

        def floor(xy: tuple[float, float]) -> float:
            return math.nan if floor_at is None else float(floor_at(xy))

        def level(xy: tuple[float, float]) -> float:
            f = floor(xy)
            return f if math.isfinite(f) else float(z_m)

        for xy in blacklist[self._shown :]:
            g = (float(xy[0]), float(xy[1]))
            self.blacklisted.append((g, level(g)))
        blacklist[:] = [
            xy
            for xy, z in self.blacklisted
            if abs(z - level(xy)) <= self.band_m
            or (floor_at is not None and not math.isfinite(floor(xy)))
        ]
        self._shown = len(blacklist)

    def remember(
        self, frontiers: list[Any], z_m: float, robot_xy: tuple[float, float] | None = None
    ) -> None:
        """Replace this level's entries by the reachable ``frontiers``
        (`planning.frontiers.Frontier`) seen from height ``z_m``.

        With ``robot_xy`` (map frame, m): when none is seen, the level's entries further
        than ``seen_m`` from the robot become `vanished` (module docstring); a vanished
        one within ``seen_m`` of a frontier seen now is back on the map and dropped. A
        vanished frontier stays until `forget` (reached, or given up), whatever else the
        robot explores meanwhile."""
        mine = [f for f in self.frontiers if abs(f.z_m - z_m) <= self.band_m]
        keep = [f for f in self.frontiers if abs(f.z_m - z_m) > self.band_m]
        seen = [
            (float(f.goal_xy[0]), float(f.goal_xy[1])) for f in frontiers if f.goal_xy is not None
        ]
        if robot_xy is not None:
            self.vanished = [
                v
                for v in self.vanished
                if abs(v.z_m - z_m) > self.band_m
                or all(math.dist(v.xy, g) > self.seen_m for g in seen)
            ]
            if not seen:
                for f in mine:
                    far = math.dist(f.xy, robot_xy) > self.seen_m
                    if far and all(math.dist(f.xy, v.xy) > 0.5 for v in self.vanished):
                        self.vanished.append(f)
        for f in frontiers:
            if f.goal_xy is not None:
                g = (float(f.goal_xy[0]), float(f.goal_xy[1]))
                keep.append(RememberedFrontier(g, float(z_m), float(f.size_m)))
        self.frontiers = keep

    def others(self, xy: tuple[float, float], z_m: float) -> list[RememberedFrontier]:
        """Frontiers of the other levels, nearest (in plan view) first."""
        out = [f for f in self.frontiers if abs(f.z_m - z_m) > self.band_m]
        return sorted(out, key=lambda f: math.dist(f.xy, xy))

    def vanished_on(self, xy: tuple[float, float], z_m: float) -> list[RememberedFrontier]:
        """The vanished frontiers of the level at height ``z_m``, nearest (plan view) first."""
        out = [f for f in self.vanished if abs(f.z_m - z_m) <= self.band_m]
        return sorted(out, key=lambda f: math.dist(f.xy, xy))

    def forget(self, xy: tuple[float, float], radius_m: float = 0.5) -> None:
        """Drop the remembered and vanished frontiers within ``radius_m`` of ``xy`` (any
        level)."""
        self.frontiers = [f for f in self.frontiers if math.dist(f.xy, xy) > radius_m]
        self.vanished = [f for f in self.vanished if math.dist(f.xy, xy) > radius_m]
