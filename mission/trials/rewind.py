"""The rewind trial (issue 5; homing paper III-C / IV): drive a forward route through a
simulated world — steered on ground truth, as the paper's operator steered the robot —
recording keyframes, then rewind it with `TrajectoryRewinder` from the simulator state at
its end. The rewind sees only observations (odometry and clouds); ground truth picks the
route and evaluates, never estimates. ``scripts/rewind_sweep.py`` sweeps worlds and seeds
with it; ``tests/system/test_rewind_sim.py`` runs a small subset.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.config import AriadneConfig
from mission.faults import parse_fault
from mission.hardware.sim.robot import SimRobot
from mission.hardware.sim.world import World, load_world
from perception.geometry import Pose2, distance_to_polyline, poses_to_array
from perception.keyframes import KeyframeStore, stored_cloud_voxel_m
from perception.observation import LaserScan, Observation
from planning.astar import plan
from planning.controller import PathFollower
from planning.costmap import Costmap
from planning.errors import PlanningError, PlanningInputError
from planning.footprint import Footprint


@dataclass
class Forward:
    """A recorded forward run: keyframes, trajectories and the simulator state at its end."""

    world: World
    config: AriadneConfig
    route_world_xy: np.ndarray  # (N, 2) planned route, world frame
    keyframes: KeyframeStore
    odom: list[Pose2]
    truth: list[Pose2]  # start frame
    state: dict[str, Any]
    collisions: int
    length_m: float
    time_s: float


@dataclass
class TrialResult:
    world: str
    seed: int
    use_icp: bool
    success: bool
    done: bool
    failed: str | None
    final_error_m: float
    deviation_m: float
    max_deviation_m: float
    collisions: int
    forward_collisions: int
    route_length_m: float
    keyframes: int
    waypoints: int
    steps: int
    accepted: int
    rejected: int
    dropouts: int
    icp_mean_ms: float
    rewind_time_s: float
    wall_time_s: float
    faults: list[str] = field(default_factory=list)
    limited: int = 0  # ICP corrections the safety layer cut short
    backoffs: int = 0  # stalls / contacts that started a back-off and retry
    min_clearance_m: float | None = None  # true (ground truth) closest approach to a wall
    reasons: dict[str, int] = field(default_factory=dict)
    shortcuts: list[dict[str, Any]] = field(default_factory=list)  # loops skipped
    report: list[dict[str, Any]] = field(default_factory=list)
    rewind_truth: list[list[float]] = field(default_factory=list)
    rewind_odom: list[list[float]] = field(default_factory=list)


# --- forward route ------------------------------------------------------------------------
def choose_route(
    world: World,
    config: AriadneConfig,
    rng: np.random.Generator,
    min_length_m: float,
    max_length_m: float,
    tries: int = 200,
) -> np.ndarray:
    """A* route (world frame) from the start to a random free cell, length in the bounds.

    The operator keeps 0.1 m more than the footprint's margin from the walls and picks goals
    with at least 0.25 m to spare where the world has room for that; in galleries too tight
    for it (a 1.0 m tunnel leaves 0.2 m either side of a 0.6 m robot) the route is planned
    with the footprint itself (margin as a cost) to goals outside the margin.
    Ground truth is allowed here: it only picks where the operator drives.
    """
    r = config.robot.radius_m
    fp = Footprint.of(config)
    for radius, need in ((r + 0.1, r + 0.25), (r, fp.inflated_radius_m)):
        route = _route(world, config, rng, min_length_m, max_length_m, tries, radius, need)
        if route is not None:
            return route
    raise PlanningError(f"{world.name}: no route of {min_length_m}-{max_length_m} m found")


def _route(
    world: World,
    config: AriadneConfig,
    rng: np.random.Generator,
    min_length_m: float,
    max_length_m: float,
    tries: int,
    radius_m: float,
    goal_clearance_m: float,
) -> np.ndarray | None:
    costmap = Costmap.from_grid(world.grid, radius_m, config.planning.model_copy())
    cells = np.argwhere(costmap.traversable & (costmap.distance_m >= goal_clearance_m))
    if len(cells) == 0:
        return None
    start = (world.start.x, world.start.y)
    best: np.ndarray | None = None
    for _ in range(tries):
        rc = cells[rng.integers(len(cells))]
        goal = world.grid.cell_to_world(rc[None, :])[0]
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 0.3 * min_length_m:
            continue
        try:
            res = plan(costmap, start, goal)
        except (PlanningError, PlanningInputError):
            continue
        if min_length_m <= res.length_m <= max_length_m:
            return res.path_xy
        if res.length_m > max_length_m and best is None:
            best = res.path_xy
    if best is not None:  # cut a too-long route at max_length_m
        seg = np.hypot(*np.diff(best, axis=0).T)
        k = int(np.searchsorted(np.cumsum(seg), max_length_m)) + 1
        return best[: k + 1]
    return None


def _scan_or_empty(obs: Observation) -> LaserScan:
    if obs.scan is not None:
        return obs.scan
    return LaserScan(np.zeros(0), np.zeros(0), 0.0, 1.0)


def drive_forward(
    world_name: str,
    seed: int,
    config: AriadneConfig | None = None,
    min_length_m: float = 30.0,
    max_length_m: float = 60.0,
    keyframe_dir: Path | None = None,
    retrace_m: float = 0.0,
) -> Forward:
    """Plan and drive the forward route, recording keyframes (raw odometry + clouds).

    :param retrace_m: after the route, turn round, drive back this far along it, turn and
        drive it to its end again (a loop in the recording, as an exploration's
        back-and-forth makes one; 0: none), m.
    """
    cfg = (config or AriadneConfig()).model_copy(deep=True)
    cfg.simulator.world = world_name
    cfg.simulator.seed = seed
    world = load_world(world_name, seed)
    rng = np.random.default_rng([seed, 5])
    route = choose_route(world, cfg, rng, min_length_m, max_length_m)
    robot = SimRobot(cfg, world)
    T_start_world = world.start.inverse()
    route_start = T_start_world.transform_points(route)
    legs = [route_start]
    if retrace_m > 0.0:
        step = np.hypot(*np.diff(route_start, axis=0).T)
        back = np.concatenate([[0.0], np.cumsum(step[::-1])])  # from the end, m
        tail = route_start[len(route_start) - 1 - int(np.searchsorted(back, retrace_m)) :]
        legs += [tail[::-1].copy(), tail]
    follower = PathFollower(cfg.controller, cfg.robot)
    follower.set_path(legs[0], backwards=False)
    leg = 0
    # clouds stored as a mission stores them (compact at the registration voxel, unless
    # mapping.keyframe_cloud_voxel_m says otherwise)
    store = KeyframeStore(
        keyframe_dir, cloud_voxel_m=stored_cloud_voxel_m(cfg.mapping, cfg.registration)
    )
    dt = 1.0 / cfg.executive.tick_hz
    mcfg = cfg.mapping
    odom: list[Pose2] = []
    truth: list[Pose2] = []
    last_kf: Pose2 | None = None
    length = float(sum(np.hypot(*np.diff(p, axis=0).T).sum() for p in legs))
    t_limit = 4.0 * length / cfg.controller.max_linear_mps + 60.0
    final_wait = 0.0
    while robot.clock.now() < t_limit:
        obs = robot.read()
        odom.append(obs.T_odom_base)
        truth.append(robot.ground_truth())
        due = last_kf is None or (
            obs.T_odom_base.distance_to(last_kf) >= mcfg.keyframe_distance_m
            or abs(obs.T_odom_base.theta - last_kf.theta) >= mcfg.keyframe_angle_rad
        )
        if follower.done and leg + 1 < len(legs):
            leg += 1  # turn round and retrace (the follower turns in place first)
            follower.set_path(legs[leg], backwards=False)
        elif follower.done:
            # a last keyframe where the robot stopped (p_n), then hand over to the rewind
            if obs.cloud_base is not None and (
                last_kf is None or not obs.T_odom_base.is_close(last_kf, 1e-3, 1e-3)
            ):
                store.add(
                    obs.stamp_s,
                    obs.T_odom_base,
                    obs.T_odom_base,
                    _scan_or_empty(obs),
                    obs.cloud_base,
                )
                last_kf = obs.T_odom_base
                break
            final_wait += dt
            if final_wait > 2.0:
                break
        elif due and obs.cloud_base is not None:
            store.add(
                obs.stamp_s, obs.T_odom_base, obs.T_odom_base, _scan_or_empty(obs), obs.cloud_base
            )
            last_kf = obs.T_odom_base
        # the operator steers on the true pose (never seen by the rewind)
        v, w = follower.compute(robot.ground_truth(), dt)
        robot.command(v, w)
        robot.step(dt)
    robot.stop()
    return Forward(
        world=world,
        config=cfg,
        route_world_xy=route,
        keyframes=store,
        odom=odom,
        truth=truth,
        state=robot.get_state(),
        collisions=robot.collisions,
        length_m=length,
        time_s=robot.clock.now(),
    )


# --- rewind -------------------------------------------------------------------------------
def wall_distance(world: World, xy_world: np.ndarray, k: int = 16) -> np.ndarray:
    """Exact distance from each point (K, 2), world frame, to the nearest wall cell (a
    square, not its centre), m: the footprint touches a wall below its radius."""
    from scipy.spatial import cKDTree

    g = world.grid
    walls = np.argwhere(world.wall_mask())
    centres = g.cell_to_world(walls)
    tree = cKDTree(centres)
    kk = min(k, len(centres))
    _, idx = tree.query(xy_world, k=kk)
    idx = np.asarray(idx).reshape(len(xy_world), kk)
    half = 0.5 * g.resolution_m
    delta = np.abs(xy_world[:, None, :] - centres[idx]) - half
    d = np.hypot(*np.moveaxis(np.clip(delta, 0.0, None), -1, 0))
    return np.asarray(d.min(axis=1))


def rewind(
    fwd: Forward,
    use_icp: bool = True,
    faults: Sequence[str] = (),
    config: AriadneConfig | None = None,
    plot_path: Path | None = None,
    keep_trajectories: bool = False,
) -> TrialResult:
    """Rewind a recorded forward run from its end state; ``faults`` times are relative to
    the start of the rewind (e.g. ``"slip-burst@10:3"``)."""
    t_wall = time.perf_counter()
    cfg = (config or fwd.config).model_copy(deep=True)
    cfg.rewind.use_icp = use_icp
    robot = SimRobot(cfg, fwd.world)
    robot.set_state(fwd.state)
    t0 = robot.clock.now()
    for spec in faults:
        f = parse_fault(spec)
        robot.faults.append(type(f)(f.kind, t0 + f.time_s, f.value))
    from planning.rewind import TrajectoryRewinder

    rw = TrajectoryRewinder(
        list(fwd.keyframes),
        cfg.rewind,
        cfg.registration,
        cfg.controller,
        cfg.robot,
        footprint=Footprint.of(cfg),
    )
    dt = 1.0 / cfg.executive.tick_hz
    truth: list[Pose2] = []
    odom: list[Pose2] = []
    c0 = robot.collisions
    t_limit = t0 + 4.0 * fwd.length_m / cfg.controller.max_linear_mps + 120.0
    contact_s = 0.0
    failed: str | None = None
    while not (rw.done or rw.failed) and robot.clock.now() < t_limit:
        obs = robot.read()
        contact_s = contact_s + dt if obs.extras.get("bumper") else 0.0
        if contact_s > 10.0:  # pinned against a wall: this run is lost
            failed = "stuck against a wall for 10 s"
            break
        v, w = rw.step(obs, dt)
        robot.command(v, w)
        robot.step(dt)
        truth.append(robot.ground_truth())
        odom.append(obs.T_odom_base)
    robot.stop()
    if rw.failed is not None:
        failed = f"{rw.failed.reason.value}: {rw.failed.message}"
    elif not rw.done and failed is None:
        failed = "sweep time limit"
    fwd_xy = poses_to_array(fwd.truth)[:, :2]
    rw_xy = poses_to_array(truth)[:, :2] if truth else np.zeros((0, 2))
    dev = distance_to_polyline(rw_xy, fwd_xy) if len(rw_xy) else np.zeros(1)
    final = robot.ground_truth()
    final_err = math.hypot(final.x, final.y)
    collisions = robot.collisions - c0
    s = rw.summary()
    min_clear = None
    if truth:
        # the physical safety figure: centre-to-wall distance along the true rewind path
        world_xy = fwd.world.start.transform_points(poses_to_array(truth)[:, :2])
        min_clear = float(np.min(wall_distance(fwd.world, world_xy)))
    reasons: dict[str, int] = {}
    for st in rw.report:
        reasons[st.outcome.value] = reasons.get(st.outcome.value, 0) + 1
    icp_ms = [st.icp_time_s * 1e3 for st in rw.report if st.icp_time_s > 0]
    result = TrialResult(
        world=fwd.world.name,
        seed=fwd.config.simulator.seed,
        use_icp=use_icp,
        success=bool(rw.done and final_err <= cfg.rewind.d_max_m and collisions == 0),
        done=rw.done,
        failed=failed,
        final_error_m=final_err,
        deviation_m=float(np.mean(dev)),
        max_deviation_m=float(np.max(dev)),
        collisions=collisions,
        forward_collisions=fwd.collisions,
        route_length_m=fwd.length_m,
        keyframes=len(fwd.keyframes),
        waypoints=s["waypoints"],
        steps=s["steps"],
        accepted=s["accepted"],
        rejected=s["rejected"],
        dropouts=s["dropouts"],
        icp_mean_ms=float(np.mean(icp_ms)) if icp_ms else 0.0,
        rewind_time_s=robot.clock.now() - t0,
        wall_time_s=time.perf_counter() - t_wall,
        faults=list(faults),
        limited=int(s["limited"]),
        backoffs=int(s["backoffs"]),
        min_clearance_m=min_clear,
        reasons=reasons,
        shortcuts=list(s["shortcuts"]),
        report=[st.to_dict() for st in rw.report],
    )
    if keep_trajectories:
        result.rewind_truth = rw_xy.tolist()
        result.rewind_odom = poses_to_array(odom).tolist()
    if plot_path is not None:
        from planning.rewind_plot import plot_rewind

        plot_rewind(
            plot_path,
            forward_odom=poses_to_array(fwd.odom),
            rewind_odom=poses_to_array(odom),
            waypoints=poses_to_array(rw.waypoint_poses),
            corrected=poses_to_array([st.corrected for st in rw.report]),
            grid=fwd.world.grid,
            T_map_odom=fwd.world.start,
            forward_truth=fwd_xy,
            rewind_truth=rw_xy,
            accepted=[st.accepted for st in rw.report],
            title=(
                f"{fwd.world.name} seed {result.seed} {'ICP' if use_icp else 'odometry only'}:"
                f" final {final_err:.2f} m, deviation {result.deviation_m * 100:.1f} cm"
            ),
        )
    return result


def run_trial(
    world_name: str, seed: int, use_icp: bool = True, faults: Sequence[str] = (), **kw: Any
) -> TrialResult:
    """Forward run + one rewind (convenience for tests)."""
    fwd = drive_forward(world_name, seed, **kw)
    return rewind(fwd, use_icp=use_icp, faults=faults)
