"""Map-based homing leaves: plan home, check the map along the plan, follow it home.

Homing paper III: plan A* home assuming the map is consistent (`PlanPathHome`), test the
consistency of the scans along that path only (`CheckPathConsistency`, III-B), and if it
holds execute the plan with a standard navigation stack (`FollowPath`: pure pursuit,
replanning only when a map update invalidates the path, depth-camera paper III-D, and
optionally Monte Carlo localization in the map, depth-camera paper III-C).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from py_trees.common import Status
from pydantic import Field

from behaviors.base import AriadneBehaviour
from behaviors.context import ConsistencyRecord, PlanHome
from behaviors.drive import drive
from behaviors.jobs import CancelToken
from behaviors.maps import (
    build_costmap,
    cached_costmap,
    costmap_for,
    plan_xy,
    planner_for,
    store_costmap,
    trajectory_xy,
)
from behaviors.params import BehaviourParams, NoParams
from behaviors.registry import register
from perception.errors import PerceptionError
from perception.geometry import Pose2
from planning.errors import PlanningError


@register
class PlanPathHome(AriadneBehaviour[NoParams]):
    """Plan the shortest path home on the current map (A*, homing paper III).

    Reads ``world`` (``obstacle_grid()``, ``pose()``, ``map_version``), ``config``
    (robot radius, planning); writes ``mission.plan_home`` (a `PlanHome`).
    The costmap (when this map version has none yet) and A* run as a job
    (`behaviors.jobs`): RUNNING until it is done (in lock-step simulation the result comes
    within the tick); SUCCESS with a plan; FAILURE when A* finds no path or the job fails
    (the reason in the feedback). Pre-empted, the job is cancelled.
    """

    kind = "PlanPathHome"
    Params = NoParams
    READS = ("world", "config")
    WRITES = ("mission",)

    def initialise(self) -> None:
        self.cancel_job()
        self._version = -1

    def _submit(self) -> Status | None:
        """Start the job from snapshots taken now; a status if it cannot start."""
        mission, world, cfg = self.mission, self.world, self.config
        pose = world.pose()
        home = mission.start_pose
        start, goal = (pose.x, pose.y), (home.x, home.y)
        self._version = version = int(world.map_version)
        costmap = cached_costmap(mission, version)
        try:
            grid = world.obstacle_grid() if costmap is None else None
            # the way back, should the map rule the start out (planning.retreat): a
            # snapshot taken now, like the grid
            retreat = trajectory_xy(world, cfg.planning.retreat_max_m + 1.0)
        except (PlanningError, PerceptionError) as exc:
            return self.fail(f"no path home: {exc}")

        def plan_home(token: CancelToken) -> tuple[Any, Any, PlanningError | None]:
            cm = costmap if costmap is not None else build_costmap(grid, cfg)
            token.check()
            try:
                return cm, plan_xy(cm, start, goal, retreat), None
            except PlanningError as exc:  # no path: the costmap is still worth keeping
                return cm, None, exc

        self.submit_job("A* home", plan_home)
        return None

    def update(self) -> Status:
        job = self.job_step(self._submit, "planning the path home")
        if isinstance(job, Status):
            return job
        mission = self.mission
        try:
            costmap, result, error = job.result()
        except (PlanningError, PerceptionError) as exc:
            return self.fail(f"no path home: {exc}")
        except Exception as exc:  # a failed job is a failed leaf, with the reason
            mission.log("plan_home_error", reason=f"{type(exc).__name__}: {exc}")
            return self.fail(f"planning home failed: {type(exc).__name__}: {exc}")
        store_costmap(mission, self._version, costmap)
        if error is not None:
            return self.fail(f"no path home: {error}")
        mission.plan_home = PlanHome(
            path_xy=np.asarray(result.path_xy, dtype=float),
            length_m=float(result.length_m),
            t=mission.now(),
            map_version=self._version,
            result=result,
        )
        if result.retreat_m > 0:
            return self.succeed(
                f"path home planned: {result.length_m:.1f} m, backing out "
                f"{result.retreat_m:.1f} m along the trajectory first"
            )
        return self.succeed(f"path home planned: {result.length_m:.1f} m")


@register
class CheckPathConsistency(AriadneBehaviour[NoParams]):
    """Test the map consistency along the planned path home (homing paper III-B).

    Reads ``mission.plan_home`` (from `PlanPathHome`), ``world.scans_for_consistency()``,
    ``world.grid()`` and ``world.keyframe_poses()``, ``config.consistency``; appends a
    `ConsistencyRecord` to ``mission.consistency_checks`` and logs a ``consistency_check``
    event. Two tests near the path, both must pass: the paper's pairwise test of the scans,
    and the map against the robot's own trajectory (`perception.consistency.footprint`: no
    obstacle cell within ``consistency.footprint_fraction`` of the robot's radius of a
    keyframe pose, where the robot was).
    The test runs as a job (`behaviors.jobs`): RUNNING until it is done (in lock-step
    simulation the result comes within the tick); SUCCESS when the scans near the path are
    consistent; FAILURE when they are not, when there is no plan to check, or when the test
    could not run (the reason in the feedback). Pre-empted, the test is cancelled between
    its stages and its result is never applied.
    """

    kind = "CheckPathConsistency"
    Params = NoParams
    READS = ("world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        from perception.consistency import warmup

        # load (or, in a fresh checkout, compile) the test's kernels while the mission
        # starts, not inside the first periodic check (which waits for them if need be)
        warmup.start()

    def initialise(self) -> None:
        self.cancel_job()

    def _submit(self) -> Status | None:
        from perception.consistency import check_consistency, footprint_test

        mission = self.mission
        plan = mission.plan_home
        if plan is None:
            return self.fail("no path home to check (run PlanPathHome first)")
        world = self.world
        poses_map, scans, poses_odom, ids = world.scans_for_consistency()
        config = self.config.consistency
        path_xy = plan.path_xy
        self._plan, self._t = plan, mission.now()
        clearance = config.footprint_fraction * self.config.robot.radius_m
        # on levels the tests stay 2D per level: scans pair only within a height band, and
        # the grid (the projection at the robot's level) is held against the keyframes
        # standing on that level only (a floor above is not a wall below)
        heights = world.keyframe_heights(ids)
        footprint = None
        if clearance > 0.0:
            on_level = world.keyframes_on_level(config.level_band_m)
            kf_xy = world.keyframe_poses()[:, :2]  # at the grid's estimate (ids = indices)
            if on_level is not None:
                kf_xy = kf_xy[on_level]
            footprint = (world.grid(), kf_xy, on_level)

        def check(token: CancelToken) -> Any:
            # homing paper III-B: only scans within path_margin_factor * max range of the path
            pairs = check_consistency(
                poses_map, scans, poses_odom, config, path_xy=path_xy, ids=ids,
                cancel=token.check, heights_m=heights,
            )  # fmt: skip
            if footprint is None:
                return pairs, None
            token.check()
            grid, kf_xy, kf_ids = footprint
            body = footprint_test(
                grid,
                kf_xy,
                kf_ids,
                clearance,
                path_xy=path_xy,
                margin_m=config.path_margin_factor * config.max_range_m,
            )
            return pairs, body

        self.submit_job("consistency check", check)
        return None

    def update(self) -> Status:
        job = self.job_step(self._submit, "checking the path home")
        if isinstance(job, Status):
            return job
        mission = self.mission
        try:
            result, body = job.result()
        except PerceptionError as exc:
            # not known to be consistent: the conservative answer (rewind) is FAILURE
            mission.log("consistency_check_error", reason=str(exc))
            return self.fail(f"consistency check could not run: {exc}")
        except Exception as exc:  # a failed job is a failed check, with the reason
            reason = f"{type(exc).__name__}: {exc}"
            mission.log("consistency_check_error", reason=reason)
            return self.fail(f"consistency check failed: {reason}")
        violations = [] if body is None else list(body.violations)
        record = ConsistencyRecord(
            t=self._t,
            consistent=bool(result.consistent) and not violations,
            scans=int(result.scans),
            time_s=float(result.time_s),
            pairs_tested=int(result.pairs_tested),
            pairs_failed=int(result.pairs_failed),
            inconsistent_scans=[int(i) for i in result.inconsistent_scans],
            path_length_m=self._plan.length_m,
            footprint_violations=violations,
        )
        mission.consistency_checks.append(record)
        mission.log("consistency_check", **record.to_dict())
        verdict = "consistent" if record.consistent else "INCONSISTENT"
        message = (
            f"path home {verdict}: {record.scans} scans, {record.pairs_failed}/"
            f"{record.pairs_tested} pairs failed, {record.time_s * 1e3:.0f} ms"
        )
        if violations and body is not None:
            message += f"; {body.describe()}"
        return self.succeed(message) if record.consistent else self.fail(message)


class FollowPathParams(BehaviourParams):
    localization: Literal["slam", "mcl"] = Field(
        "slam", description="pose source: the SLAM pose or Monte Carlo localization in the map"
    )
    tolerance_m: float | None = Field(
        None, gt=0, description="home within this, m (executive.home_tolerance_m)"
    )
    stuck_timeout_s: float = Field(
        40.0, gt=0, description="FAILURE without 0.2 m of progress for this long, s"
    )
    max_plan_failures: int = Field(
        20, ge=1, description="FAILURE after this many failed (re)plans in a row"
    )


@register
class FollowPath(AriadneBehaviour[FollowPathParams]):
    """Drive home along ``mission.plan_home`` on the map, replanning when needed.

    Reads ``world`` (pose, maps, ``map_version``), ``config`` (controller, robot,
    planning, localization, executive), ``mission`` (plan, observation, clock); writes
    ``mission`` (homing decision ``map``, new plans); commands ``robot``.
    Starts with the plan that was checked (``mission.plan_home``); a
    `planning.replanning.Replanner` re-plans only when a map update blocks the rest of
    the path or the robot left it (depth-camera paper III-D), on the home cost-to-go
    field it keeps and repairs (`planning.replanning.HomeField`: a replan costs
    milliseconds, not a new search). With
    ``localization: mcl`` the pose comes from Monte Carlo localization in the map built so
    far (depth-camera paper III-C) instead of the SLAM pose.
    RUNNING while driving; SUCCESS within ``tolerance_m`` of home; FAILURE after
    ``max_plan_failures`` failed plans in a row or without progress for
    ``stuck_timeout_s``. ``terminate()`` stops the robot.
    """

    kind = "FollowPath"
    Params = FollowPathParams
    READS = ("robot", "world", "config")
    WRITES = ("mission",)

    def setup(self, **kwargs: Any) -> None:
        from planning.replanning import warmup

        warmup.start()  # the home field's kernels load while the mission starts

    def initialise(self) -> None:
        from planning.controller import PathFollower
        from planning.footprint import Footprint
        from planning.replanning import Replanner

        p = self.params
        cfg = self.config
        mission = self.mission
        mission.start_homing("map", reason="path home consistent: following it on the map")
        self._follower = PathFollower(cfg.controller, cfg.robot, Footprint.of(cfg))
        # replans repair the home cost-to-go field (D* Lite) instead of searching again; a
        # start the map rules out recovers through the planner (backing out, planning.retreat)
        self._replanner = Replanner(cfg.planning, planner=planner_for(self.world), incremental=True)
        home = mission.start_pose
        self._replanner.set_goal((home.x, home.y))
        plan = mission.plan_home
        if plan is not None and plan.result is not None:
            self._replanner.plan = plan.result  # execute the path that was checked
            self._follower.set_path(plan.result.path_xy)
        self._plan_failures = 0
        self._best_d = math.inf
        self._best_t = mission.now()
        self._localizer: Any = None
        self._levels = getattr(self.world, "levels", None)
        if p.localization == "mcl" and cfg.localization.enabled:
            if self._levels is not None:
                # on levels: 6D MCL in the 3D map (depth-camera paper III-C)
                from perception.localization3d import MonteCarloLocalizer3D

                cams = getattr(getattr(cfg, "sensors", None), "depth_cameras", None) or []
                lidar = getattr(getattr(cfg, "sensors", None), "lidar", None)
                self._localizer = MonteCarloLocalizer3D(
                    cfg.localization,
                    mission.rng,
                    np.array([0.0, 0.0, cams[0].height_m if cams else 0.4]),
                    float(getattr(lidar, "height_m", 0.3)),
                )
                self._localizer.reset(self._levels.map, self.world.pose3())
            else:
                from perception.localization import MonteCarloLocalizer

                self._localizer = MonteCarloLocalizer(cfg.localization, mission.rng)
                self._localizer.reset(self.world.grid(), self.world.pose())
            self._mcl_version = int(self.world.map_version)
            self._mcl_map_s = mission.now()

    def _pose(self) -> Pose2:
        if self._localizer is None:
            pose: Pose2 = self.world.pose()
            return pose
        mission = self.mission
        version = int(self.world.map_version)
        if version != self._mcl_version and mission.now() - self._mcl_map_s >= 5.0:
            # the map grows while driving home: localize in the newest one (particles kept)
            levels = self._levels
            self._localizer.set_map(levels.map if levels is not None else self.world.grid())
            self._mcl_version, self._mcl_map_s = version, mission.now()
        obs = mission.observation
        if self._levels is not None:
            loc3 = self._localizer
            est3 = loc3.step3(obs) if obs is not None else loc3.estimate3()
            planar: Pose2 = est3.planar
            return planar
        est: Pose2 = self._localizer.step(obs) if obs is not None else self._localizer.estimate()
        return est

    def _keep_plan_valid(self, pose: Pose2) -> bool:
        """Replan if the map invalidated the path; False when no plan is available."""
        mission = self.mission
        version = int(self.world.map_version)
        try:
            costmap = costmap_for(self.world, self.config, mission)
            force = self._follower.done  # stopped short of home: plan again from here
            changed = self._replanner.update(costmap, (pose.x, pose.y), version, force=force)
        except (PlanningError, PerceptionError) as exc:
            self._plan_failures += 1
            mission.log("replan_failed", reason=str(exc), failures=self._plan_failures)
            return False
        self._plan_failures = 0
        result = self._replanner.plan
        if changed and result is not None:
            mission.plan_home = PlanHome(
                np.asarray(result.path_xy, dtype=float),
                float(result.length_m),
                mission.now(),
                version,
                result,
            )
            self._follower.set_path(result.path_xy)
            self._best_d = float(result.length_m)  # measured on the new path from here on
            mission.log(
                "replanned", reason=self._replanner.last_reason, length_m=float(result.length_m)
            )
        return True

    def update(self) -> Status:
        p = self.params
        mission = self.mission
        now = mission.now()
        pose = self._pose()
        home = mission.start_pose
        d = math.hypot(pose.x - home.x, pose.y - home.y)
        tol = p.tolerance_m or self.config.executive.home_tolerance_m
        if d <= tol:
            self.robot.stop()
            return self.succeed(f"home by map: {d:.2f} m from the start")
        # progress = the remaining path getting shorter (not the straight-line distance:
        # the way home may lead away from the start first, around a loop)
        remaining = float(getattr(self._follower, "remaining_m", d))
        if remaining < self._best_d - 0.2:
            self._best_d, self._best_t = remaining, now
        elif now - self._best_t > p.stuck_timeout_s:
            self.robot.stop()
            return self.fail(
                f"no progress for {p.stuck_timeout_s:.0f} s ({remaining:.1f} m of path left)"
            )
        if not self._keep_plan_valid(pose):
            self.robot.stop()
            if self._plan_failures >= p.max_plan_failures:
                return self.fail(f"no path home after {self._plan_failures} attempts")
            return self.running(f"replanning ({self._plan_failures} failed)")
        costmap = costmap_for(self.world, self.config, mission)  # cached for this map version
        clearance = float(costmap.clearance_xy([(pose.x, pose.y)])[0])
        v, w = self._follower.compute(pose, mission.dt_s, clearance)
        drive(self.robot, mission, self.config, v, w)
        return self.running(f"homing by map: {d:.1f} m to go")

    def terminate(self, new_status: Status) -> None:
        self.stop_robot()
