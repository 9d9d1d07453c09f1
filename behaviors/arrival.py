"""Arrival check leaf: after a map-based return, is the start really here? (issue 15)"""

from __future__ import annotations

import math
from typing import Any

from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams
from behaviors.registry import register
from perception.geometry import normalize_angle


class VerifyArrivalParams(BehaviourParams):
    tolerance_m: float | None = Field(
        None, gt=0, description="home within this of the start, m (executive.home_tolerance_m)"
    )
    discrepancy_m: float | None = Field(
        None,
        gt=0,
        description="'offset' needs the measured pose this far from the map's, m (default"
        " tolerance_m)",
    )
    turn: bool = Field(
        True, description="turn to the start's heading first (the cameras look forwards)"
    )
    search_xy_m: float = Field(
        2.0, gt=0, description="the scan match searches this far around the map's pose, m"
    )
    search_theta_deg: float = Field(30.0, gt=0, description="...and this far in heading, deg")
    wait_s: float = Field(
        5.0, gt=0, description="wait this long standing still for a depth cloud, s"
    )
    require_confirmation: bool = Field(
        False, description="FAILURE (not SUCCESS) when the check cannot tell (unverified)"
    )


@register
class VerifyArrival(AriadneBehaviour[VerifyArrivalParams]):
    """Check the start with the first keyframe's data when the map says the robot is home.

    A map bent by a false loop closure along a tunnel can pass the path-local consistency
    test and still put the start somewhere else. Standing still (after turning in place to
    the start's heading, so the cameras see what they saw at the start), the leaf registers
    the current scan and cloud with the first keyframe's (`planning.arrival.check_arrival`:
    a wide correlative scan match, point-to-line ICP of the scans, point-to-plane ICP of the
    clouds) and compares the measured pose with the map's.

    Reads ``world`` (``keyframes[0]``, ``pose()``), ``mission.observation``, ``config``
    (registration, slam, executive); writes ``mission.arrival_checks`` (the check's numbers,
    carried by the mission result), an ``arrival_check`` event, and for an offset start
    ``mission.rewind_progress.correction`` (odometry to the measured pose), so a
    `RewindTrajectory` after it finishes the last part from where the robot really is;
    commands ``robot`` (the turn). RUNNING while turning and waiting for a cloud; SUCCESS
    when the start is confirmed (or the check cannot tell, unless
    ``require_confirmation``); FAILURE when the start is measurably elsewhere (the feedback
    gives the offset). ``terminate()`` stops the robot.
    """

    kind = "VerifyArrival"
    Params = VerifyArrivalParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        from planning.rewind import warmup  # the scan match's KD-trees (scipy.spatial)

        warmup.start()

    def initialise(self) -> None:
        p = self.params
        self._phase = "turn" if p.turn else "settle"
        self._since = self.mission.now()
        self._scan: Any = None
        kfs = self.world.keyframes
        self._first = kfs[0] if len(kfs) else None

    def _start_heading_error(self) -> float:
        target = self._first.T_map_base.theta if self._first is not None else 0.0
        return normalize_angle(target - self.world.pose().theta)

    def update(self) -> Status:
        p = self.params
        mission = self.mission
        obs = mission.observation
        now = mission.now()
        if obs is not None and obs.scan is not None:
            self._scan = obs.scan
        if self._first is None:
            return self._finish(None, None, "no first keyframe to compare with")
        if self._phase == "turn":
            err = self._start_heading_error()
            if abs(err) > math.radians(5.0) and now - self._since < 20.0:
                cfg = self.config
                w_max = min(cfg.controller.max_angular_radps, cfg.robot.max_angular_radps)
                w = max(-w_max, min(w_max, cfg.controller.heading_gain * err))
                self.robot.command(0.0, w)
                return self.running(f"turning to the start's heading ({math.degrees(err):.0f} deg)")
            self._phase, self._since = "settle", now
            self.robot.stop()
            return self.running("standing still for the arrival check")
        self.robot.stop()
        waited = now - self._since
        if obs is None or waited < 0.2:  # the first tick after stopping may still be moving
            return self.running("standing still for the arrival check")
        if obs.cloud_base is None and waited < p.wait_s:
            return self.running("waiting for a depth cloud")
        return self._finish(obs.cloud_base, self._scan, None)

    def _finish(self, cloud: Any, scan: Any, missing: str | None) -> Status:
        from planning.arrival import ArrivalCheck, ArrivalVerdict, check_arrival, local_path_home

        p = self.params
        mission = self.mission
        cfg = self.config
        tol = p.tolerance_m or cfg.executive.home_tolerance_m
        pose = self.world.pose()
        if missing is not None or self._first is None:
            check = ArrivalCheck(
                t=mission.now(),
                verdict=ArrivalVerdict.UNVERIFIED,
                reason=missing or "no first keyframe",
                map_pose=pose,
                map_offset_m=pose.distance_to(mission.start_pose),
                tolerance_m=tol,
            )
        else:
            first = self._first
            check = check_arrival(
                cloud,
                scan,
                first.load_cloud(),
                first.scan,
                first.T_odom_base,
                pose,
                cfg.registration,
                cfg.slam,
                t=mission.now(),
                tolerance_m=tol,
                discrepancy_m=p.discrepancy_m or tol,
                search_xy_m=p.search_xy_m,
                search_theta_rad=math.radians(p.search_theta_deg),
            )
        mission.arrival_checks.append(check)
        mission.log("arrival_check", **check.to_dict())
        if check.verdict == ArrivalVerdict.OFFSET and check.measured_pose is not None:
            obs = mission.observation
            if obs is not None:
                # the first keyframe's frame is the odometry (start) frame: a rewind after
                # this leaf continues from the measured pose instead of the map's
                T = check.measured_pose @ obs.T_odom_base.inverse()
                mission.rewind_progress.correction = (T.x, T.y, T.theta)
                mission.rewind_pose = None
            if self._first is not None:
                # and the way there, on a local map of the two scans (the map is wrong here)
                path = local_path_home(
                    check.measured_pose,
                    scan,
                    self._first.T_odom_base,
                    self._first.scan,
                    cfg.robot.radius_m,
                    cfg.planning,
                )
                if path is not None:
                    mission.rewind_progress.finish_path = path.tolist()
            return self.fail(f"arrival check: {check.reason}")
        if check.verdict == ArrivalVerdict.UNVERIFIED and p.require_confirmation:
            return self.fail(f"arrival unverified: {check.reason}")
        if check.verdict == ArrivalVerdict.UNVERIFIED:
            return self.succeed(f"home by map, unverified: {check.reason}")
        return self.succeed(check.reason)

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()
