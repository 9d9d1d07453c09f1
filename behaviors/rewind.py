"""Trajectory rewind leaf (homing paper III-C) around `planning.rewind.TrajectoryRewinder`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams
from behaviors.registry import register
from perception.geometry import Pose2, normalize_angle
from planning.rewind import PATH_KEYFRAME_ID0 as PATH_ID0
from planning.rewind import RewindFailureReason


class RewindParams(BehaviourParams):
    use_icp: bool | None = Field(
        None, description="correct each step by ICP (default rewind.use_icp); off = odometry only"
    )
    shortcuts: bool | None = Field(
        None,
        description="skip the recording's loops where an alignment verifies the place"
        " (default rewind.shortcuts); off = retrace every pass, as the paper's rewind",
    )
    stuck_timeout_s: float = Field(
        30.0, gt=0, description="FAILURE when commanded to move but odometry moved < 5 cm, s"
    )
    join_distance_m: float = Field(
        0.5, gt=0, description="after a partial map return, join the outbound path this close"
    )


@register
class RewindTrajectory(AriadneBehaviour[RewindParams]):
    """Drive home without the map by rewinding the recorded trajectory.

    The rewinder subsamples the keyframe trajectory (1 m / 10 deg), drives backwards to
    each pose in reverse order and corrects the odometry by aligning the current cloud with
    the one recorded there (homing paper III-C, eq. 2); home within ``rewind.d_max_m``.
    Where the recording loops back on itself (an exploration's back-and-forth) and the
    current cloud also aligns with a later waypoint's, verified, it skips the loop
    (``shortcuts``; `planning.rewind.TrajectoryRewinder`).

    Every command passes the rewinder's local safety layer (`planning.safety`): the
    current scan and depth clouds, the physical footprint, ICP corrections limited to what
    the measured clearance allows, slower near obstacles; a stall or contact backs off along
    the way the robot came and retries, a bounded number of times (issue 15).

    After a map return whose arrival check (`behaviors.arrival.VerifyArrival`) found the
    start elsewhere, it finishes the last part from the measured pose: along the first
    outbound keyframes when one is near, else along the check's path on its local map of
    the two scans (``rewind_state["finish_path"]``), else straight to the first keyframe.

    Reads ``world.rewind_keyframes()`` (the trajectory and clouds recorded so far, the way
    back; or, for a resumed mission, ``mission.rewind_progress.keyframes``), ``mission.observation``,
    ``config`` (rewind, registration, controller, robot, planning); writes ``mission``
    (homing decision ``rewind``, ``rewind_pose``, ``rewind_summary``, ``rewind_progress``, one
    ``rewind_step`` event per waypoint, one ``rewind_incident`` event per stall or contact);
    commands ``robot``. RUNNING while rewinding; SUCCESS when the rewinder reports done;
    FAILURE when it reports a failure (``rewind_failed`` event with the typed
    `planning.rewind.RewindFailureReason`; the feedback names it) or when odometry has not
    moved for ``stuck_timeout_s`` although commanded (a last-resort watchdog above the
    rewinder's own stall handling). ``terminate()`` stops the robot.
    """

    kind = "RewindTrajectory"
    Params = RewindParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        from planning.rewind import warmup

        # the first alignment's imports load in the background (after the first tick)
        warmup.start()

    def initialise(self) -> None:
        from planning.footprint import Footprint
        from planning.rewind import TrajectoryRewinder

        p = self.params
        cfg = self.config
        mission = self.mission
        reason = "map inconsistent along the path home"
        if mission.last_consistency is not None and mission.last_consistency.consistent:
            reason = "map-based return failed"
        elif mission.last_consistency is None:
            reason = "no map check (rewind tree or fallback)"
        after_map = mission.homing_mode == "map" and mission.homing_started_s is not None
        arrival = self._arrival_offset() if after_map else None
        if arrival is not None:
            reason = "arrival check: the start is not where the map says"
        mission.start_homing("rewind", reason=reason)
        progress = mission.rewind_progress
        keyframes: Any = progress.keyframes  # a resumed mission's recorded keyframes
        if keyframes is None:
            # the way back: continuous across stretches localized in places the graph held
            # (no keyframes there: slam.revisit_skip), else every keyframe in order
            keyframes = self.world.rewind_keyframes()
            if progress.keyframe_ids is not None:  # re-entered: the first try's trajectory
                ids = set(progress.keyframe_ids)
                keyframes = [k for k in keyframes if k.id in ids]
                if progress.finish_path and len(keyframes) == 1:
                    from planning.rewind import path_keyframes

                    path = np.asarray(progress.finish_path, dtype=float)
                    keyframes = path_keyframes(keyframes[0], path)
            else:
                if arrival is not None:
                    keyframes = self._last_part(keyframes, arrival, p.join_distance_m)
                    mission.log(
                        "rewind_finishes_arrival",
                        keyframes=len(keyframes),
                        measured_pose=[arrival.x, arrival.y, arrival.theta],
                    )
                elif after_map:
                    # fallback after part of the way home by map: rewind the forward (outbound)
                    # trajectory from its keyframe nearest to the robot if the robot is on it;
                    # otherwise the whole recorded trajectory, the way home included (driving
                    # backwards straight across to a distant keyframe could hit a wall)
                    t0 = float(mission.homing_started_s or 0.0)
                    outbound = [k for k in keyframes if k.stamp_s <= t0]
                    if outbound and self._joins(outbound, p.join_distance_m):
                        keyframes = outbound
                        progress.last_keyframe_id = int(outbound[-1].id)
                progress.keyframe_ids = [int(k.id) for k in keyframes if k.id < PATH_ID0]
        keyframes = self._remaining(list(keyframes))
        rewind_cfg = cfg.rewind
        overrides = {
            k: v
            for k, v in (("use_icp", p.use_icp), ("shortcuts", p.shortcuts))
            if v is not None and v != getattr(rewind_cfg, k)
        }
        if overrides:
            rewind_cfg = rewind_cfg.model_copy(update=overrides)
        self._rewinder = TrajectoryRewinder(
            keyframes,
            rewind_cfg,
            cfg.registration,
            cfg.controller,
            cfg.robot,
            footprint=Footprint.of(cfg),
            submit=self._submit_alignment,
        )
        if progress.correction is not None:
            # resumed mission: keep the odometry correction the rewinder had reached
            self._rewinder.correction = Pose2(*progress.correction)
        if progress.started_s is None:
            progress.started_s = mission.now()
        self._moving_since: float | None = None
        self._logged = 0  # rewind report rows already in the event log
        self._logged_incidents = 0
        self._still_odom = None if mission.observation is None else mission.observation.T_odom_base
        mission.log(
            "rewind_started",
            keyframes=len(keyframes),
            resumed=mission.resumed,
            # p_n..p_0, odometry frame: what a viewer draws the rewind against
            waypoints=[_pose_list(p) for p in self._rewinder.waypoint_poses],
        )

    def update(self) -> Status:
        mission = self.mission
        obs = mission.observation
        if obs is None:
            return self.running("waiting for an observation")
        v, w = self._rewinder.step(obs, mission.dt_s)
        mission.rewind_pose = self._rewinder.estimate()
        mission.rewind_summary = dict(self._rewinder.summary())
        report = self._rewinder.report
        for row in report[self._logged :]:
            # one event per waypoint: a field engineer reads where the ICP corrections held
            mission.log(
                "rewind_step",
                waypoint=row.waypoint,
                keyframe=row.keyframe_id,
                accepted=row.accepted,
                partial=row.partial,
                outcome=row.outcome.value,
                kind=row.kind,
                reason=row.reason,
                fitness=round(row.fitness, 3),
                rmse_m=round(row.rmse_m, 4) if math.isfinite(row.rmse_m) else None,
                correction=[
                    round(row.correction.x, 3),
                    round(row.correction.y, 3),
                    round(row.correction.theta, 4),
                ],
                limited=row.limited,
                limit_fraction=round(row.limit_fraction, 2),
                clearance_m=round(row.clearance_m, 3) if math.isfinite(row.clearance_m) else None,
                expected=_pose_list(row.expected),
                corrected=_pose_list(row.corrected),
            )
        self._logged = len(report)
        for incident in self._rewinder.incidents[self._logged_incidents :]:
            # a stall or contact and the back-off it started (retry 0: retries exhausted)
            mission.log("rewind_incident", **incident.to_dict())
        self._logged_incidents = len(self._rewinder.incidents)
        if report:
            mission.rewind_progress.last_keyframe_id = int(report[-1].keyframe_id)
        c = self._rewinder.correction
        mission.rewind_progress.correction = (c.x, c.y, c.theta)
        failure = self._rewinder.failed
        if failure is not None:
            self.robot.stop()
            mission.log("rewind_failed", **failure.to_dict())
            return self.fail(f"rewind failed ({failure.reason.value}): {failure.message}")
        if self._rewinder.done:
            self.robot.stop()
            mission.log("rewind_done", **mission.rewind_summary)
            return self.succeed("home by rewind")
        if self._stuck(obs.T_odom_base, v, w):
            self.robot.stop()
            p = self.params
            message = f"rewind stuck: no motion for {p.stuck_timeout_s:.0f} s"
            mission.log(
                "rewind_failed",
                reason=RewindFailureReason.STALLED.value,
                message=message,
                timeout_s=p.stuck_timeout_s,
            )
            return self.fail(f"rewind failed ({RewindFailureReason.STALLED.value}): {message}")
        self.robot.command(v, w)
        s = mission.rewind_summary
        return self.running(
            f"rewinding: {s.get('steps', 0)} steps, {s.get('accepted', 0)} ICP corrections"
        )

    def _arrival_offset(self) -> Pose2 | None:
        """The measured pose of the last arrival check, if it found the start elsewhere."""
        from planning.arrival import ArrivalVerdict

        checks = self.mission.arrival_checks
        last = checks[-1] if checks else None
        if last is None or last.verdict != ArrivalVerdict.OFFSET:
            return None
        return last.measured_pose

    def _last_part(self, keyframes: list[Any], measured: Pose2, join_m: float) -> list[Any]:
        """The trajectory that finishes a map return that ended beside the start.

        The arrival check measured the pose in the first keyframe's frame, the start frame
        of the odometry: the first outbound keyframes (odometry has hardly drifted there)
        lead home from the earliest of them within ``join_m`` of that pose, when the way to
        it along them is short; otherwise the first keyframe alone (a straight approach,
        checked by the rewind's safety layer).
        """
        from planning.rewind import path_keyframes

        t0 = float(self.mission.homing_started_s or 0.0)
        outbound = [k for k in keyframes if k.stamp_s <= t0] or keyframes[:1]
        far = measured.distance_to(outbound[0].T_odom_base)
        travelled = 0.0
        for j, k in enumerate(outbound):
            if j:
                travelled += k.T_odom_base.distance_to(outbound[j - 1].T_odom_base)
            if travelled > 3.0 * far + 2.0:
                break
            if k.T_odom_base.distance_to(measured) <= join_m:
                return outbound[: j + 1]
        path = self.mission.rewind_progress.finish_path
        if path:  # the arrival check's way home on its local map of the two scans
            return path_keyframes(outbound[0], np.asarray(path, dtype=float))
        return outbound[:1]

    def _remaining(self, keyframes: list[Any]) -> list[Any]:
        """The part of the trajectory still to rewind after an interruption.

        A resumed or re-entered rewind continues from the keyframe nearest to the robot
        among those not yet passed (ids up to the last waypoint reached), so the rewinder's
        p_n is where the robot is instead of back where the first attempt started.
        """
        mission = self.mission
        last = mission.rewind_progress.last_keyframe_id
        if last is None or not keyframes:
            return keyframes
        ahead = [k for k in keyframes if k.id <= int(last)] or keyframes[:1]
        j, d = self._nearest(ahead)
        mission.log("rewind_continues", from_keyframe=int(ahead[j].id), distance_m=d)
        return ahead[: j + 1]

    def _pose_odom(self) -> Pose2 | None:
        """Best pose in the odometry frame: the rewinder's estimate, else corrected odometry."""
        mission = self.mission
        if mission.rewind_pose is not None:
            return mission.rewind_pose
        if mission.observation is None:
            return None
        c = mission.rewind_progress.correction or (0.0, 0.0, 0.0)
        return Pose2(*c) @ mission.observation.T_odom_base

    def _joins(self, outbound: list[Any], join_m: float) -> bool:
        """Is the robot on the outbound trajectory, at its keyframe nearest by odometry?

        Near in odometry is not near in the world: the map return drove for minutes, and
        odometry drifted meanwhile (tunnels seed 15 with the fault: 0.1 m from a keyframe
        by odometry, 2 m from it in truth; every alignment of the rewind then failed and it
        was blocked 21 m from home). The current scan is aligned with that keyframe's, from
        the odometry guess (`register_scan`, the rewind's guards): only a full alignment
        (3 DOF) within ``join_m`` confirms the join, and its measured pose seeds the
        rewinder's odometry correction. Otherwise the whole trajectory is rewound, the way
        home included, whose newest keyframes are where the robot is. Without a scan on both
        sides the odometry distance alone decides, as before.
        """
        j, d = self._nearest(outbound)
        if d > join_m:
            return False
        obs = self.mission.observation
        kf = outbound[j]
        stored = getattr(kf, "scan", None)
        if obs is None or obs.scan is None or stored is None:
            return True
        from perception.registration import register_scan, scan_target

        reg = self.config.registration
        target = scan_target(stored.points(), reg)
        res = register_scan(
            obs.scan.points(), target, kf.T_odom_base.inverse() @ obs.T_odom_base, reg
        )
        offset = res.delta.distance_to(Pose2()) if res.accepted else math.inf
        joined = res.accepted and offset <= join_m
        if joined and self.mission.rewind_progress.correction is None:
            # the rewind starts where the scans put the robot, not where odometry drifted
            # to during the map return (0.48 m by odometry, 0.22 m measured: from the
            # odometry's guess in a 0.8 m gallery every alignment failed, RMSE 0.08-0.15 m,
            # and the way on was blocked): T_est_odom = (keyframe @ measured) @ odometry^-1
            c = kf.T_odom_base @ res.delta @ obs.T_odom_base.inverse()
            self.mission.rewind_progress.correction = (c.x, c.y, c.theta)
        self.mission.log(
            "rewind_join",
            keyframe=int(kf.id),
            odometry_distance_m=round(d, 3),
            joined=joined,
            reason=res.reason,
            fitness=round(res.fitness, 3),
            measured_distance_m=round(offset, 3) if math.isfinite(offset) else None,
        )
        return joined

    def _nearest(self, keyframes: list[Any]) -> tuple[int, float]:
        pose = self._pose_odom()
        if pose is None:
            return len(keyframes) - 1, 0.0
        d = [math.hypot(k.T_odom_base.x - pose.x, k.T_odom_base.y - pose.y) for k in keyframes]
        j = int(min(range(len(d)), key=d.__getitem__))
        return j, d[j]

    def _stuck(self, odom: Pose2, v: float, w: float) -> bool:
        """Commanded to move, but odometry moved < 5 cm / 3 deg for ``stuck_timeout_s``."""
        now = self.mission.now()
        still = self._still_odom
        if (
            still is None
            or still.distance_to(odom) > 0.05
            or abs(normalize_angle(odom.theta - still.theta)) > 0.05
            or (abs(v) < 1e-3 and abs(w) < 1e-3)
        ):
            self._still_odom, self._moving_since = odom, None
            return False
        if self._moving_since is None:
            self._moving_since = now
        return now - self._moving_since > self.params.stuck_timeout_s

    def _submit_alignment(self, what: str, fn: Any) -> Any:
        """The rewinder's registrations as this leaf's jobs: on a robot off the tick thread
        (the tick keeps commanding the robot, guarded, while ICP runs); in lock-step with the
        simulator at submission, due ``executive.lockstep_job_ticks`` later."""
        return self.submit_job(what, lambda token: fn())

    def terminate(self, new_status: Status) -> None:
        rewinder = getattr(self, "_rewinder", None)
        if rewinder is not None:
            rewinder.cancel_jobs()
        super().terminate(new_status)
        self.stop_robot()


def _pose_list(p: Pose2) -> list[float]:
    """A pose for the event log: ``[x, y, theta]``, mm / 0.1 mrad."""
    return [round(p.x, 4), round(p.y, 4), round(p.theta, 5)]
