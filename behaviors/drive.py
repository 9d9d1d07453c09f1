"""One local safety layer for every motion the tree commands (issue 15).

The rewind has always passed its commands through `planning.safety.LocalSafety`: the arc
ahead checked against the obstacle points the lidar and depth cameras see *now*, with the
robot's physical footprint. Exploration and the map-based return drove on the map alone:
a path follower cuts the inside of a bend by its look-ahead, and in a 1.0 m tunnel a
0.6 m robot has 0.2 m to either side, so a T-junction's corner was enough for a contact
(`--world tunnels --seed 8`, 49 s into exploration). `drive` gives `Explore` and
`FollowPath` the same guard: one layer per mission (its points outlive a switch of
behaviour), fed each observation once, settings from ``rewind.safety``
(`planning.config.SafetyConfig`; ``enabled: false`` switches it off for every behaviour).

A command the guard blocks becomes a turn in place or a stop; the behaviours' own progress
timeouts (a frontier blacklisted, a return that fails over to the rewind) decide what
happens when that lasts.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from planning.footprint import Footprint
from planning.safety import GuardAction, GuardResult, LocalSafety

if TYPE_CHECKING:
    from behaviors.config import BehaviourConfig
    from behaviors.context import MissionContext
    from behaviors.interfaces import Robot

__all__ = ["DriveGuard", "drive"]

_CACHE_KEY = "drive_guard"
_CLOUD_POINTS = 6000  # depth points per frame the layer looks at (evenly spaced)


@dataclass
class DriveGuard:
    """The mission's safety layer for map-driven motion and what it did.

    :param safety: the layer (obstacle points in the odometry frame).
    :param actions: ticks per `GuardAction` value, over the mission.
    """

    safety: LocalSafety
    actions: dict[str, int] = field(default_factory=lambda: {a.value: 0 for a in GuardAction})
    _last_stamp: float | None = None
    _last_action: GuardAction = GuardAction.PASSED

    @classmethod
    def for_mission(cls, mission: MissionContext, config: BehaviourConfig) -> DriveGuard:
        """The mission's guard (made on first use, kept in ``mission.cache``)."""
        guard = mission.cache.get(_CACHE_KEY)
        if not isinstance(guard, cls):
            ctl, robot = config.controller, config.robot
            guard = cls(
                LocalSafety(
                    Footprint.of(config),
                    config.rewind.safety,
                    min(ctl.max_linear_mps, robot.max_linear_mps),
                    min(ctl.max_linear_accel_mps2, robot.max_linear_accel_mps2),
                    min(ctl.max_angular_radps, robot.max_angular_radps),
                )
            )
            mission.cache[_CACHE_KEY] = guard
        return guard

    def guard(self, mission: MissionContext, v: float, w: float) -> GuardResult | None:
        """``(v, w)`` checked against the newest observation (None: no observation yet,
        the command passes unchanged)."""
        obs = mission.observation
        if obs is None:
            return None
        if obs.stamp_s != self._last_stamp:
            if obs.cloud_base is not None and len(obs.cloud_base) > _CLOUD_POINTS:
                # a depth frame holds ~27,000 points, the layer keeps one per 4 cm cell:
                # every k-th point fills those cells as well at a fraction of the cost
                # (each tick, not only while rewinding)
                step = -(-len(obs.cloud_base) // _CLOUD_POINTS)
                obs = replace(obs, cloud_base=obs.cloud_base[::step])
            self.safety.observe(obs)
            self._last_stamp = obs.stamp_s
        g = self.safety.guard(v, w, obs.T_odom_base)
        self.actions[g.action.value] += 1
        if g.action == GuardAction.BLOCKED and self._last_action != GuardAction.BLOCKED:
            mission.log(
                "drive_blocked",
                clearance_m=g.clearance_m,
                free_m=g.free_m,
                v=v,
                w=w,
            )
        self._last_action = g.action
        return g


def drive(
    robot: Robot, mission: MissionContext, config: BehaviourConfig, v: float, w: float
) -> GuardResult | None:
    """Command ``(v, w)`` (m/s, rad/s, base frame) through the mission's safety layer.

    :returns: what the guard did (None: no observation yet, commanded unchanged).
    """
    g = DriveGuard.for_mission(mission, config).guard(mission, v, w)
    if g is None:
        robot.command(v, w)
    else:
        robot.command(g.v, g.w)
    return g
