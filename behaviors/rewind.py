"""Trajectory rewind leaf (homing paper III-C) around `planning.rewind.TrajectoryRewinder`."""

from __future__ import annotations

from typing import Any

from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.params import BehaviourParams
from behaviors.registry import register
from perception.geometry import Pose2


class RewindParams(BehaviourParams):
    use_icp: bool | None = Field(
        None, description="correct each step by ICP (default rewind.use_icp); off = odometry only"
    )


@register
class RewindTrajectory(AriadneBehaviour):
    """Drive home without the map by rewinding the recorded trajectory.

    The rewinder subsamples the keyframe trajectory (1 m / 10 deg), drives backwards to
    each pose in reverse order and corrects the odometry by aligning the current cloud with
    the one recorded there (homing paper III-C, eq. 2); home within ``rewind.d_max_m``.

    Reads ``world.keyframes`` (the trajectory and clouds recorded so far; or, for a
    resumed mission, ``mission.rewind_state["keyframes"]``), ``mission.observation``,
    ``config`` (rewind, registration, controller, robot); writes ``mission`` (homing
    decision ``rewind``, ``rewind_pose``, ``rewind_summary``, ``rewind_state``); commands
    ``robot``. RUNNING while rewinding; SUCCESS when the rewinder reports done; FAILURE
    when it reports a failure (reason in the feedback). ``terminate()`` stops the robot.
    """

    kind = "RewindTrajectory"
    Params = RewindParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def initialise(self) -> None:
        from planning.rewind import TrajectoryRewinder

        p: RewindParams = self.params  # type: ignore[assignment]
        cfg = self.config
        mission = self.mission
        reason = "map inconsistent along the path home"
        if mission.last_consistency is not None and mission.last_consistency.consistent:
            reason = "map-based return failed"
        elif mission.last_consistency is None:
            reason = "no map check (rewind tree or fallback)"
        mission.start_homing("rewind", reason=reason)
        keyframes: Any = mission.rewind_state.get("keyframes")
        if keyframes is None:
            keyframes = list(self.world.keyframes)
            mission.rewind_state["keyframe_ids"] = [int(k.id) for k in keyframes]
        rewind_cfg = cfg.rewind
        if p.use_icp is not None and p.use_icp != rewind_cfg.use_icp:
            rewind_cfg = rewind_cfg.model_copy(update={"use_icp": p.use_icp})
        self._rewinder = TrajectoryRewinder(
            keyframes, rewind_cfg, cfg.registration, cfg.controller, cfg.robot
        )
        correction = mission.rewind_state.get("correction")
        if correction is not None and hasattr(self._rewinder, "_T_est_odom"):
            # resumed mission: keep the odometry correction the rewinder had reached
            # (TrajectoryRewinder has no public setter; see the executive's report)
            self._rewinder._T_est_odom = Pose2(*correction)
        mission.rewind_state.setdefault("started_s", mission.now())
        mission.log("rewind_started", keyframes=len(keyframes), resumed=mission.resumed)

    def update(self) -> Status:
        mission = self.mission
        obs = mission.observation
        if obs is None:
            return self.running("waiting for an observation")
        v, w = self._rewinder.step(obs, mission.dt_s)
        mission.rewind_pose = self._rewinder.estimate()
        mission.rewind_summary = dict(self._rewinder.summary())
        report = self._rewinder.report
        if report:
            mission.rewind_state["last_keyframe_id"] = int(report[-1].keyframe_id)
        c = self._rewinder.correction
        mission.rewind_state["correction"] = [c.x, c.y, c.theta]
        if self._rewinder.failed:
            self.robot.stop()
            mission.log("rewind_failed", reason=str(self._rewinder.failed))
            return self.fail(f"rewind failed: {self._rewinder.failed}")
        if self._rewinder.done:
            self.robot.stop()
            mission.log("rewind_done", **mission.rewind_summary)
            return self.succeed("home by rewind")
        self.robot.command(v, w)
        s = mission.rewind_summary
        return self.running(
            f"rewinding: {s.get('steps', 0)} steps, {s.get('accepted', 0)} ICP corrections"
        )

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()
