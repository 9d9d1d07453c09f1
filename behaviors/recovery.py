"""Recovery and utility leaves: BackUp, Spin, Wait, Stop (Nav2's recovery vocabulary)."""

from __future__ import annotations

import math
from typing import Any

from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams, NoParams
from behaviors.registry import register
from perception.geometry import Pose2, normalize_angle


def _odom(behaviour: AriadneBehaviour[Any]) -> Pose2 | None:
    obs = behaviour.mission.observation
    return None if obs is None else obs.T_odom_base


class BackUpParams(BehaviourParams):
    distance_m: float = Field(0.3, gt=0, description="distance to reverse, m (odometry)")
    speed_mps: float = Field(0.1, gt=0, description="reversing speed, m/s")
    timeout_s: float = Field(15.0, gt=0, description="FAILURE if not done by then, s")


@register
class BackUp(AriadneBehaviour[BackUpParams]):
    """Drive straight backwards a short distance (measured by odometry).

    Reads ``mission`` (clock, last observation); commands ``robot``.
    RUNNING while reversing; SUCCESS once ``distance_m`` is covered; FAILURE after
    ``timeout_s`` (e.g. blocked) or without odometry. ``terminate()`` stops the robot.
    """

    kind = "BackUp"
    Params = BackUpParams
    READS = ("robot", "mission")

    def initialise(self) -> None:
        self._start = _odom(self)
        self._t0 = self.mission.now()

    def update(self) -> Status:
        p = self.params
        now_pose = _odom(self)
        if self._start is None or now_pose is None:
            return self.fail("no odometry")
        done = self._start.distance_to(now_pose)
        if done >= p.distance_m:
            self.robot.stop()
            return self.succeed(f"backed up {done:.2f} m")
        if self.mission.now() - self._t0 > p.timeout_s:
            self.robot.stop()
            return self.fail(f"backed up only {done:.2f} m in {p.timeout_s:.0f} s")
        self.robot.command(-p.speed_mps, 0.0)
        return self.running(f"backing up: {done:.2f}/{p.distance_m:.2f} m")

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()


class SpinParams(BehaviourParams):
    angle_rad: float = Field(math.pi / 2, description="signed rotation, rad (CCW positive)")
    speed_radps: float = Field(0.5, gt=0, description="turn rate, rad/s")
    timeout_s: float = Field(20.0, gt=0)


@register
class Spin(AriadneBehaviour[SpinParams]):
    """Turn in place by ``angle_rad`` (measured by odometry).

    Reads ``mission`` (clock, last observation); commands ``robot``.
    RUNNING while turning; SUCCESS when turned; FAILURE on timeout or without odometry.
    """

    kind = "Spin"
    Params = SpinParams
    READS = ("robot", "mission")

    def initialise(self) -> None:
        start = _odom(self)
        self._last = start
        self._turned = 0.0
        self._t0 = self.mission.now()

    def update(self) -> Status:
        p = self.params
        pose = _odom(self)
        if pose is None or self._last is None:
            return self.fail("no odometry")
        self._turned += normalize_angle(pose.theta - self._last.theta)
        self._last = pose
        if abs(self._turned) >= abs(p.angle_rad):
            self.robot.stop()
            return self.succeed(f"turned {math.degrees(self._turned):.0f} deg")
        if self.mission.now() - self._t0 > p.timeout_s:
            self.robot.stop()
            return self.fail(f"turned only {math.degrees(self._turned):.0f} deg")
        self.robot.command(0.0, math.copysign(p.speed_radps, p.angle_rad))
        return self.running(
            f"spinning: {math.degrees(self._turned):.0f}/{math.degrees(p.angle_rad):.0f} deg"
        )

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()


class WaitParams(BehaviourParams):
    duration_s: float = Field(1.0, ge=0, description="mission time to wait, s")


@register
class Wait(AriadneBehaviour[WaitParams]):
    """Stand still for ``duration_s`` of mission time.

    Reads ``mission`` (clock); stops ``robot`` on entry. RUNNING until the time has passed,
    then SUCCESS. Never FAILURE.
    """

    kind = "Wait"
    Params = WaitParams
    READS = ("robot", "mission")

    def initialise(self) -> None:
        self._until = self.mission.now() + self.params.duration_s
        self.stop_robot()

    def update(self) -> Status:
        left = self._until - self.mission.now()
        if left <= 1e-9:  # float clock: 10 x 0.1 s is 0.9999999 s
            return self.succeed("waited")
        return self.running(f"waiting {left:.1f} s")


@register
class Stop(AriadneBehaviour[NoParams]):
    """Command zero velocity. Reads ``robot``. Always SUCCESS (never FAILURE or RUNNING)."""

    kind = "Stop"
    Params = NoParams
    READS = ("robot",)

    def update(self) -> Status:
        self.robot.stop()
        return self.succeed("stopped")
