"""The kinematic simulator robot (`SimRobot`), the embedded default `Robot` backend.

Motion (per physics step of ``config.simulator.dt_s``):
- the commanded body velocity is clipped to the velocity limits and approached within the
  acceleration limits (the tracks' speed, which the encoders measure);
- tracked drive: the true motion adds track slip and a systematic curvature bias
  (``NoiseConfig``); odometry integrates the track motion scaled by ``1 + scale_bias``;
- synchro drive (sonar mapping paper 3.1): commanded straight lines are arcs of curvature
  ``1/r = A sin(phi + B)`` where phi is the drive (wheel) direction relative to the chassis
  (the chassis keeps its initial orientation, so phi is the commanded rotation since the
  start); odometry does not see the arc; its random errors are the tracks' scaled down
  (``NoiseConfig.synchro_*_factor``: its wheels roll instead of skidding);
- a circular footprint is checked against the ground-truth grid (clearance map); a step that
  would overlap a wall is refused, the robot stops, and a new contact counts as a collision;
- in a world with height (`terrain.Terrain`) the robot drives on one level at a time: the
  tracks' travel runs along the floor (its horizontal part is the travel times the cosine of
  the pitch), height, roll and pitch follow the floor under the tracks
  (`Terrain.attitude`), the footprint is checked against the level's walls (cells not free
  or lower than ``robot.height_m``), and on a ramp, whose cells belong to two levels, the
  robot continues on whichever level leaves it the more clearance. The sensors tilt with
  it. Odometry is then 3D: the tracks' travel projected with the IMU's pitch (bias and
  noise, ``sensors.imu``) into x, y and z; the IMU's roll and pitch are in every
  `Observation`.

Ground truth stays inside (``true_pose_world``, ``ground_truth()`` in the start frame) and is
never put in an `Observation`. Sensors are cast lazily in `read()` when due at their rates,
all rays of a tick in one ``RaycastingScene.cast_rays`` call. Two random generators (motion
and sensors, both from the seed) keep the trajectory independent of how often one reads.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mission.config import AriadneConfig
from mission.errors import RobotError
from mission.faults import FaultSpec, parse_faults
from mission.hardware.sim.sensors import DepthCameraRig, Lidar, SonarRing
from mission.hardware.sim.world import (
    World,
    boxes_to_triangles,
    is_generated,
    load_world,
    wall_clearance_m,
)
from perception.geometry import Pose2, Pose3, normalize_angle, rotation_rpy
from perception.grid import FREE, OCCUPIED, GridMap
from perception.observation import ImuReading, Observation

_EPS_S = 1e-9
# A contact ends once the robot is this far clear of the wall (hysteresis, so creeping along
# or pushing against a wall counts as one collision, not one per physics step).
_CONTACT_RELEASE_M = 0.15  # > one cell of clearance-map quantisation


class SimClock:
    """Simulated mission time; advances only in `SimRobot.step`."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def now(self) -> float:
        return self.t_s


class _Rate:
    """A sensor due every ``period_s``; the first reading at t = 0."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.next_s = 0.0

    def due(self, t_s: float) -> bool:
        return t_s >= self.next_s - _EPS_S

    def fire(self, t_s: float) -> None:
        self.next_s = (math.floor(t_s / self.period_s + 1e-6) + 1) * self.period_s


def _approach(current: float, target: float, max_delta: float) -> float:
    return current + max(-max_delta, min(max_delta, target - current))


class SimRobot:
    """Simulated tracked (or synchro-drive) robot in a `World`; implements `Robot`.

    :param config: the whole configuration (robot, sensors, simulator, executive sections).
    :param world: the world; loaded from ``config.simulator.world``/``seed`` when ``None``.
    """

    #: cast level depth cameras in a flat static world by plan-view columns
    #: (`mission.hardware.sim.raycast`); False: every ray by Open3D (a comparison's peer)
    column_casting: bool = True

    def __init__(self, config: AriadneConfig, world: World | None = None) -> None:
        self.config = config
        sim = config.simulator
        if world is None:
            world = load_world(sim.world, sim.seed)
            if is_generated(sim.world):
                world.wall_height_m = sim.wall_height_m
        self.world = world
        self.seed = int(sim.seed)
        self.clock = SimClock()
        self._rng_motion = np.random.default_rng([self.seed, 11])
        self._rng_sensor = np.random.default_rng([self.seed, 22])
        self.faults: list[FaultSpec] = parse_faults(sim.faults)
        # Ground truth (world frame) and odometry (odom frame == start frame, starts at 0).
        s = world.start
        self._true = [s.x, s.y, s.theta]
        self._odom = [0.0, 0.0, 0.0]
        self._synchro_phi = 0.0  # drive direction relative to the chassis (synchro only)
        self._cmd = (0.0, 0.0)
        self._v = 0.0
        self._w = 0.0
        self.collisions = 0
        self._in_contact = False
        self.distance_travelled_m = 0.0
        self._closed = False
        # Static world + dynamic obstacles: private grid, clearance and scene once one appears.
        self._grid = world.grid
        self._clearance = world.clearance_m()
        self._scene: Any = None
        self.obstacles: list[tuple[float, float, float]] = []
        self._pending_obstacles = sorted(
            range(len(sim.dynamic_obstacles)), key=lambda i: sim.dynamic_obstacles[i][2]
        )
        # Sensors and their schedules.
        sensors = config.sensors
        self._depth = DepthCameraRig(sensors.depth_cameras)
        self._lidar = Lidar(sensors.lidar) if sensors.lidar.enabled else None
        self._sonar = SonarRing(sensors.sonar) if sensors.sonar.enabled else None
        self._depth_rate = _Rate(sensors.depth_rate_hz)
        self._lidar_rate = _Rate(sensors.lidar.rate_hz)
        self._sonar_rate = _Rate(sensors.sonar.rate_hz)
        n_max = (
            self._depth.n_rays
            + (self._lidar.n_rays if self._lidar else 0)
            + (self._sonar.n_rays if self._sonar else 0)
        )
        self._ray_buf = np.zeros((n_max, 6), dtype=np.float32)
        # plan-view column groups of the depth rays, () when they do not share any
        self._columns: tuple[Any, ...] | None = None
        self._depth_z: tuple[Any, Any] | None = None  # the depth rays' (oz, dz), float32
        self._group_buf: Any = None  # a ray of each column, world frame (_cast_depth_at)
        self._wall_cells: Any = None
        self.terrain = world.terrain
        if self.terrain is not None:
            self._init_terrain()
        self._apply_obstacles_due()

    def _init_terrain(self) -> None:
        terrain = self.terrain
        s = self.world.start
        self._level = int(self.world.start_level)
        if not (0 <= self._level < len(terrain.levels)):
            raise RobotError(f"start level {self._level} does not exist")
        imu = self.config.sensors.imu
        # separate streams: the flat worlds' draws are untouched, and the readings do not
        # depend on how often one reads
        self._rng_imu = np.random.default_rng([self.seed, 33])
        self._rng_imu_read = np.random.default_rng([self.seed, 44])
        b = np.random.default_rng([self.seed, 55]).standard_normal(2) * imu.bias_sigma_rad
        self._imu_bias = (float(b[0]), float(b[1]))
        self._odom_z = 0.0
        self._att = list(terrain.attitude(self._level, s.x, s.y, s.theta))
        if not all(math.isfinite(v) for v in self._att):
            raise RobotError(f"start ({s.x:.2f}, {s.y:.2f}) is not on level {self._level}")
        self._z0 = self._att[0]
        self._level_clearance = [
            terrain.clearance_m(k, self.config.robot.height_m) for k in range(len(terrain.levels))
        ]
        self._clearance = self._level_clearance[self._level]
        # evaluation only (ground truth): time on each level, entries into an underpass
        self.level_time_s = [0.0] * len(terrain.levels)
        self.underpass_entries = 0
        self._under = [terrain.under_other_level(k) for k in range(len(terrain.levels))]
        self._in_underpass = False

    # --- Robot protocol -----------------------------------------------------------------
    def command(self, linear_mps: float, angular_radps: float) -> None:
        """Set the body velocity target (forward m/s, counter-clockwise rad/s)."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
            raise RobotError(f"non-finite velocity command ({linear_mps}, {angular_radps})")
        r = self.config.robot
        self._cmd = (
            max(-r.max_linear_mps, min(r.max_linear_mps, float(linear_mps))),
            max(-r.max_angular_radps, min(r.max_angular_radps, float(angular_radps))),
        )

    def stop(self) -> None:
        self._cmd = (0.0, 0.0)

    def close(self) -> None:
        self.stop()
        self._closed = True

    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds in physics steps of at most ``config.simulator.dt_s``."""
        if dt_s <= 0:
            return
        n = max(1, math.ceil(dt_s / self.config.simulator.dt_s - 1e-9))
        h = dt_s / n
        t0 = self.clock.t_s
        for i in range(n):
            self._physics(h, t0 + i * h)
            self.clock.t_s = t0 + (i + 1) * h
            if self.terrain is not None:
                self.level_time_s[self._level] += h
            if self._pending_obstacles:
                self._apply_obstacles_due()

    def read(self) -> Observation:
        """Odometry now; a cloud/scan/sonar reading when that sensor is due (and not dropped)."""
        t = self.clock.t_s
        want_depth = self._depth.n_rays > 0 and self._depth_rate.due(t)
        want_lidar = self._lidar is not None and self._lidar_rate.due(t)
        want_sonar = self._sonar is not None and self._sonar_rate.due(t)
        for rate, want in (
            (self._depth_rate, want_depth),
            (self._lidar_rate, want_lidar),
            (self._sonar_rate, want_sonar),
        ):
            if want:
                rate.fire(t)
        if any(f.kind == "sensor-dropout" and f.active(t) for f in self.faults):
            want_depth = want_lidar = want_sonar = False
        cloud, scan, sonar = self.cast_sensors(want_depth, want_lidar, want_sonar)
        obs = Observation(
            stamp_s=t,
            T_odom_base=Pose2(*self._odom),
            cloud_base=cloud,
            scan=scan,
            sonar=sonar,
            extras={"battery_fraction": self.battery_fraction(), "bumper": self._in_contact},
        )
        if self.terrain is not None:
            obs.odom_z_m = self._odom_z
            obs.imu = self.imu_reading()
        return obs

    def imu_reading(self) -> ImuReading:
        """Roll and pitch now as the IMU reads them: truth + the seed's bias + noise."""
        imu = self.config.sensors.imu
        n = self._rng_imu_read.standard_normal(2) * imu.noise_sigma_rad
        _, roll, pitch = self._att
        return ImuReading(
            roll + self._imu_bias[0] + float(n[0]), pitch + self._imu_bias[1] + float(n[1])
        )

    # --- ground truth and bookkeeping ----------------------------------------------------
    @property
    def true_pose_world(self) -> Pose2:
        return Pose2(*self._true)

    def ground_truth(self) -> Pose2:
        """True pose in the start frame (== the map/odometry frame at mission start)."""
        return self.world.start.inverse() @ Pose2(*self._true)

    def ground_truth3(self) -> Pose3:
        """True 6D pose in the start frame: the planar part of `ground_truth`, the height
        above the start, and roll and pitch (gravity-referenced); zeros in a flat world."""
        if self.terrain is None:
            return Pose3.from_pose2(self.ground_truth())
        z, roll, pitch = self._att
        return Pose3.from_pose2(self.ground_truth(), z - self._z0, roll, pitch)

    @property
    def level(self) -> int:
        """The level the robot is on (0 in a flat world)."""
        return self._level if self.terrain is not None else 0

    def true_pose3_world(self) -> Pose3:
        """True 6D pose in the world frame."""
        x, y, th = self._true
        if self.terrain is None:
            return Pose3(x, y, 0.0, 0.0, 0.0, th)
        z, roll, pitch = self._att
        return Pose3(x, y, z, roll, pitch, th)

    def odometry(self) -> Pose2:
        return Pose2(*self._odom)

    @property
    def grid(self) -> GridMap:
        """Ground-truth grid including the dynamic obstacles placed so far (world frame)."""
        return self._grid

    def battery_fraction(self) -> float:
        cap = self.config.executive.battery_capacity_s
        return max(0.0, 1.0 - self.clock.t_s / cap)

    # --- motion ----------------------------------------------------------------------------
    def _physics(self, h: float, t_s: float) -> None:
        r = self.config.robot
        noise = self.config.simulator.noise
        v0, w0 = self._v, self._w
        self._v = _approach(v0, self._cmd[0], r.max_linear_accel_mps2 * h)
        self._w = _approach(w0, self._cmd[1], r.max_angular_accel_radps2 * h)
        # Always draw the same number of normals per step: the noise stream is then a
        # function of the step count only (bit-identical replays, resumable).
        z = self._rng_motion.standard_normal(3)
        # Trapezoid: exact for the constant-acceleration ramps.
        d = 0.5 * (v0 + self._v) * h
        dth = 0.5 * (w0 + self._w) * h
        if d == 0.0 and dth == 0.0:
            return
        k = noise.slip_burst_factor if self._slip_burst(t_s) else 1.0
        ad, ath = abs(d), abs(dth)
        # the synchro drive's random errors are a fraction of the tracks' (NoiseConfig)
        s_lin, s_ang, s_head, scale_bias = noise.drive_profile(r.drive)
        d_true = d + z[0] * k * s_lin * math.sqrt(ad)
        dth_true = dth + z[1] * k * s_ang * math.sqrt(ath)
        dth_true += z[2] * k * s_head * math.sqrt(ad)
        if r.drive == "synchro":
            # sonar mapping paper 3.1: straight drives are arcs, 1/r = A sin(phi + B).
            a, b = r.synchro_curvature_amplitude_per_m, r.synchro_curvature_phase_rad
            dth_true += a * math.sin(self._synchro_phi + b) * d_true
        else:
            dth_true += noise.curvature_bias_per_m * ad
        if self.terrain is not None:
            self._move_on_terrain(d, dth, d_true, dth_true, scale_bias)
            return
        x, y, th = self._true
        mid = th + 0.5 * dth_true
        nx, ny = x + d_true * math.cos(mid), y + d_true * math.sin(mid)
        if not self._footprint_free(nx, ny, x, y):
            # A collision stops the robot: no motion, no odometry, tracks at rest.
            if not self._in_contact:
                self.collisions += 1
            self._in_contact = True
            self._v = self._w = 0.0
            return
        if self._in_contact and self._clearance_at(nx, ny) >= r.radius_m + _CONTACT_RELEASE_M:
            self._in_contact = False  # moved clear: the next contact is a new collision
        self._true = [nx, ny, normalize_angle(th + dth_true)]
        self.distance_travelled_m += abs(d_true)
        d_odo = d * (1.0 + scale_bias)
        ox, oy, oth = self._odom
        omid = oth + 0.5 * dth
        self._odom = [
            ox + d_odo * math.cos(omid),
            oy + d_odo * math.sin(omid),
            normalize_angle(oth + dth),
        ]
        self._synchro_phi = normalize_angle(self._synchro_phi + dth)

    def _move_on_terrain(
        self, d: float, dth: float, d_true: float, dth_true: float, scale_bias: float
    ) -> None:
        """One physics step on a world with height (module docstring)."""
        r = self.config.robot
        x, y, th = self._true
        _, _, pitch = self._att
        mid = th + 0.5 * dth_true
        horizontal = d_true * math.cos(pitch)  # the tracks run along the floor
        nx, ny = x + horizontal * math.cos(mid), y + horizontal * math.sin(mid)
        level, c_new = self._terrain_step(nx, ny, x, y)
        if level is None:
            if not self._in_contact:
                self.collisions += 1
            self._in_contact = True
            self._v = self._w = 0.0
            return
        if self._in_contact and c_new >= r.radius_m + _CONTACT_RELEASE_M:
            self._in_contact = False
        if level != self._level:
            self._level = level
            self._clearance = self._level_clearance[level]
        nth = normalize_angle(th + dth_true)
        self._true = [nx, ny, nth]
        self._att = list(self.terrain.attitude(level, nx, ny, nth))
        row, col = self.terrain.cell(nx, ny)
        inside = bool(self._under[level][row, col])
        if inside and not self._in_underpass:
            self.underpass_entries += 1
        self._in_underpass = inside
        self.distance_travelled_m += abs(d_true)
        # odometry: the tracks' travel along the floor, projected with the IMU's pitch
        imu = self.config.sensors.imu
        p_meas = (
            pitch + self._imu_bias[1] + float(self._rng_imu.standard_normal()) * imu.noise_sigma_rad
        )
        d_odo = d * (1.0 + scale_bias)
        ox, oy, oth = self._odom
        omid = oth + 0.5 * dth
        h_odo = d_odo * math.cos(p_meas)
        self._odom = [
            ox + h_odo * math.cos(omid),
            oy + h_odo * math.sin(omid),
            normalize_angle(oth + dth),
        ]
        self._odom_z -= d_odo * math.sin(p_meas)  # nose up (pitch < 0) climbs
        self._synchro_phi = normalize_angle(self._synchro_phi + dth)

    def level_report(
        self, surfaces_xyz_map: Any = None, grid_map: GridMap | None = None
    ) -> list[dict[str, Any]]:
        """Per level (evaluation, ground truth): the time spent on it and the share of its
        own cells (`Terrain.own_cells`: on no other level) the robot's map holds — the floor
        surfaces of a 3D map (``surfaces_xyz_map``, (M, 3) map frame) at the true height,
        or else the free cells of a 2D map (``grid_map``)."""
        t = self.terrain
        if t is None:
            return []
        s = self.world.start
        if surfaces_xyz_map is not None:
            p = np.asarray(surfaces_xyz_map, dtype=np.float64).reshape(-1, 3)
            xy = s.transform_points(p[:, :2])
            cov = t.coverage(np.column_stack([xy, p[:, 2] + self._z0]))
        else:
            h, w = t.shape
            free = np.zeros(t.shape, dtype=bool)
            if grid_map is not None:
                yy, xx = np.mgrid[0:h, 0:w]
                wx = t.origin_xy[0] + (xx.ravel() + 0.5) * t.resolution_m
                wy = t.origin_xy[1] + (yy.ravel() + 0.5) * t.resolution_m
                rc = grid_map.world_to_cell(s.inverse().transform_points(np.column_stack([wx, wy])))
                inb = grid_map.in_bounds(rc)
                f = np.zeros(h * w, dtype=bool)
                f[inb] = grid_map.data[rc[inb, 0], rc[inb, 1]] == 0
                free = f.reshape(h, w)
            cov = []
            for k in range(len(t.levels)):
                own = t.own_cells(k)
                n = int(own.sum())
                cov.append(float((free & own).sum()) / n if n else 0.0)
        return [
            {"level": k, "name": lv.name, "coverage": round(cov[k], 4),
             "time_s": round(self.level_time_s[k], 2)}
            for k, lv in enumerate(t.levels)
        ]  # fmt: skip

    def _level_clearance_at(self, level: int, x: float, y: float) -> float:
        cl = self._level_clearance[level]
        t = self.terrain
        row, col = t.cell(x, y)
        h, w = cl.shape
        if not (0 <= row < h and 0 <= col < w):
            return -math.inf
        return float(cl[row, col])

    def _terrain_step(self, nx: float, ny: float, x: float, y: float) -> tuple[int | None, float]:
        """The level the robot is on after moving to (nx, ny), and its clearance there;
        ``(None, c)`` when the footprint would overlap a wall of every candidate level."""
        t = self.terrain
        cur = self._level
        cands = [cur] + [j for j in t.levels_at(x, y) if j != cur and t.shared(j, cur, x, y)]
        best, best_c = cur, -math.inf
        for j in cands:
            c = self._level_clearance_at(j, nx, ny)
            if c > best_c:
                best, best_c = j, c
        if best_c >= self.config.robot.radius_m:
            return best, best_c
        c_new = self._level_clearance_at(cur, nx, ny)
        if c_new > self._level_clearance_at(cur, x, y):  # touching: moving away is allowed
            return cur, c_new
        return None, c_new

    def _slip_burst(self, t_s: float) -> bool:
        return any(f.kind == "slip-burst" and f.active(t_s) for f in self.faults)

    def _clearance_at(self, x: float, y: float) -> float:
        g = self._grid
        col = math.floor((x - g.origin_xy[0]) / g.resolution_m)
        row = math.floor((y - g.origin_xy[1]) / g.resolution_m)
        h, w = self._clearance.shape
        if not (0 <= row < h and 0 <= col < w):
            return -math.inf
        return float(self._clearance[row, col])

    def _footprint_free(self, nx: float, ny: float, x: float, y: float) -> bool:
        c_new = self._clearance_at(nx, ny)
        if c_new >= self.config.robot.radius_m:
            return True
        # Already touching (e.g. an obstacle appeared on the robot): allow moving away.
        return c_new > self._clearance_at(x, y)

    # --- dynamic obstacles -----------------------------------------------------------------
    def add_obstacle(self, x: float, y: float, half_size_m: float) -> None:
        """Place a square box obstacle (world frame, metres) seen by collisions and sensors."""
        if not (math.isfinite(x) and math.isfinite(y) and half_size_m > 0):
            raise RobotError(f"invalid obstacle ({x}, {y}, {half_size_m})")
        self.obstacles.append((float(x), float(y), float(half_size_m)))
        self._rebuild_obstacles()

    def _apply_obstacles_due(self) -> None:
        obs = self.config.simulator.dynamic_obstacles
        half = self.config.simulator.obstacle_half_size_m
        while (
            self._pending_obstacles
            and obs[self._pending_obstacles[0]][2] <= self.clock.t_s + _EPS_S
        ):
            i = self._pending_obstacles.pop(0)
            self.add_obstacle(obs[i][0], obs[i][1], half)

    def _rebuild_obstacles(self) -> None:
        import open3d as o3d

        if self.terrain is not None:
            self._rebuild_obstacles_terrain()
            return
        g = self.world.grid
        data = g.data.copy()
        res = g.resolution_m
        lo = np.array([[x - h, y - h, 0.0] for x, y, h in self.obstacles])
        hi = np.array([[x + h, y + h, self.world.wall_height_m] for x, y, h in self.obstacles])
        for (x0, y0, _), (x1, y1, _) in zip(lo, hi, strict=True):
            c0 = max(0, math.floor((x0 - g.origin_xy[0]) / res))
            c1 = min(data.shape[1], math.ceil((x1 - g.origin_xy[0]) / res))
            r0 = max(0, math.floor((y0 - g.origin_xy[1]) / res))
            r1 = min(data.shape[0], math.ceil((y1 - g.origin_xy[1]) / res))
            data[r0:r1, c0:c1] = OCCUPIED
        self._grid = GridMap(data, res, g.origin_xy)
        self._clearance = wall_clearance_m(data != 0, res)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(self.world.mesh())
        v, t = boxes_to_triangles(lo, hi, bottoms=False)  # on the floor, as the walls
        scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(v)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(t.astype(np.uint32))),
        )
        self._scene = scene

    def _rebuild_obstacles_terrain(self) -> None:
        """Obstacle boxes standing on the lowest level at their place, 1 m high; a wall of
        every level in their cells."""
        import open3d as o3d

        from mission.hardware.sim.world import wall_clearance_m

        t = self.terrain
        res = t.resolution_m
        lo, hi = [], []
        blocked = np.zeros(t.shape, dtype=bool)
        for x, y, h in self.obstacles:
            lv = t.levels_at(x, y)
            z0 = t.floor_at(lv[0], x, y) if lv else 0.0
            lo.append([x - h, y - h, z0])
            hi.append([x + h, y + h, z0 + 1.0])
            c0 = max(0, math.floor((x - h - t.origin_xy[0]) / res))
            c1 = min(t.shape[1], math.ceil((x + h - t.origin_xy[0]) / res))
            r0 = max(0, math.floor((y - h - t.origin_xy[1]) / res))
            r1 = min(t.shape[0], math.ceil((y + h - t.origin_xy[1]) / res))
            blocked[r0:r1, c0:c1] = True
        hgt = self.config.robot.height_m
        self._level_clearance = [
            wall_clearance_m(~t.passable(k, hgt) | blocked, res) for k in range(len(t.levels))
        ]
        self._clearance = self._level_clearance[self._level]
        g = self.world.grid
        self._grid = GridMap(np.where(blocked, OCCUPIED, g.data).astype(np.int8), res, g.origin_xy)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(self.world.mesh())
        v, tri = boxes_to_triangles(np.array(lo), np.array(hi))
        scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(v)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(tri.astype(np.uint32))),
        )
        self._scene = scene

    # --- sensors ---------------------------------------------------------------------------
    def cast_sensors(
        self, want_depth: bool, want_lidar: bool, want_sonar: bool
    ) -> tuple[Any, Any, Any]:
        """(cloud_base | None, scan | None, sonar | None) at the true pose now, ignoring the
        sensor schedules (`read` decides what is due). One ray cast for all requested sensors.
        """
        if not (want_depth or want_lidar or want_sonar):
            return None, None, None
        import open3d as o3d

        pose = Pose2(*self._true)
        parts: list[tuple[str, Any]] = []
        if want_depth:
            parts.append(("depth", self._depth))
        if want_lidar and self._lidar is not None:
            parts.append(("lidar", self._lidar))
        if want_sonar and self._sonar is not None:
            parts.append(("sonar", self._sonar))
        spans = {}
        n = 0
        R = t = None
        if self.terrain is not None:
            z, roll, pitch = self._att
            R = rotation_rpy(roll, pitch, pose.theta)
            t = np.array([pose.x, pose.y, z])
        # the depth rays by plan-view columns (mission.hardware.sim.raycast), the others
        # (lidar, sonar: few rays, the sonar reads normals) by Open3D
        by_columns = want_depth and R is None and self._columns_castable()
        for key, sensor in parts:
            m = sensor.n_rays
            if by_columns and key == "depth":
                pass  # only a ray of each column is filled (_cast_depth_at)
            elif R is not None and t is not None:
                sensor.fill_rays_3d(R, t, self._ray_buf[n : n + m])
            else:
                sensor.fill_rays(pose, self._ray_buf[n : n + m])
            spans[key] = (n, n + m)
            n += m
        rays = self._ray_buf[:n]
        depth_hit = None
        skip = 0  # rays Open3D does not cast (the depth rig's, first)
        if by_columns:
            a, skip = spans.pop("depth")
            depth_hit = self._cast_depth_at(pose)
        cloud = scan = sonar = None
        ans: Any = None
        t_hit = np.zeros(n, dtype=np.float32)
        if spans:
            scene = self._scene if self._scene is not None else self.world.raycasting_scene()
            ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays[skip:]))
            t_hit[skip:] = ans["t_hit"].numpy()
        if depth_hit is not None:
            cloud = self._depth.cloud_base(depth_hit, self._rng_sensor)
        if "depth" in spans:
            a, b = spans["depth"]
            cloud = self._depth.cloud_base(t_hit[a:b], self._rng_sensor)
        if "lidar" in spans and self._lidar is not None:
            a, b = spans["lidar"]
            scan = self._lidar.scan(t_hit[a:b], self._rng_sensor)
        if "sonar" in spans and self._sonar is not None:
            a, b = spans["sonar"]
            normals = ans["primitive_normals"].numpy()[a - skip : b - skip]
            sonar = self._sonar.scan(t_hit[a:b], normals, rays[a:b, 3:6], self._rng_sensor)
        return cloud, scan, sonar

    def _columns_castable(self) -> bool:
        """Whether the depth rays go by plan-view columns: a flat world without dynamic
        obstacles (its walls are the grid's cells) and a rig whose rays share plan-view
        rays (level cameras: a column a ray); else Open3D casts them."""
        if self._columns is None:
            from mission.hardware.sim.raycast import column_groups

            group, first = column_groups(self._depth.origins_base, self._depth.dirs_base)
            ok = self.column_casting and 8 * first.size <= group.size
            self._columns = (group, first) if ok else ()
            self._wall_cells = np.ascontiguousarray(self.world.grid.data != FREE)
        return bool(self._columns) and self.terrain is None and self._scene is None

    def _cast_depth_at(self, pose: Pose2) -> Any:
        """`_cast_depth_columns` of the depth rig's rays at the planar world pose ``pose``,
        filling only a ray of each column (the rays' heights and vertical directions are
        the rig's own in a flat world): the same rays, the same distances."""
        from mission.hardware.sim.raycast import cast_groups

        assert self._columns  # _columns_castable() said so
        group, first = self._columns
        if self._depth_z is None:
            self._depth_z = self._depth.z_columns()
        oz, dz = self._depth_z
        if self._group_buf is None:
            self._group_buf = np.zeros((first.shape[0], 6), dtype=np.float32)
        return cast_groups(
            self._depth.fill_rows(pose, first, self._group_buf),
            oz,
            dz,
            group,
            *self._wall_grid_args(),
            np.empty(group.shape[0], dtype=np.float32),
        )

    def _cast_depth_columns(self, rays: Any) -> Any:
        """(N,) float32 hit distances of the depth rig's (N, 6) world-frame rays (as
        Open3D's ``t_hit``; inf beyond the rig's farthest valid depth)."""
        from mission.hardware.sim.raycast import cast_columns

        assert self._columns  # _columns_castable() said so
        group, first = self._columns
        return cast_columns(
            rays, group, first, *self._wall_grid_args(), np.empty(rays.shape[0], dtype=np.float32)
        )

    def _wall_grid_args(self) -> tuple[Any, float, float, float, float, float]:
        """The column casters' world arguments: wall cells, grid origin x, y and resolution
        (m), wall height (m), and the depth beyond which nothing reads (m)."""
        g = self.world.grid
        return (
            self._wall_cells,
            float(g.origin_xy[0]),
            float(g.origin_xy[1]),
            float(g.resolution_m),
            float(self.world.wall_height_m),
            float(self._depth.max_z.max()) + 1.0,  # farther is no reading (cloud_base)
        )

    # --- resume ----------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """JSON-serialisable snapshot: time, poses, velocities, rng states, counters."""
        return {
            "version": 1,
            "world": self.world.name,
            "seed": self.seed,
            "time_s": self.clock.t_s,
            "true_pose_world": list(self._true),
            "odom_pose": list(self._odom),
            "synchro_phi": self._synchro_phi,
            "command": list(self._cmd),
            "velocity": [self._v, self._w],
            "collisions": self.collisions,
            "in_contact": self._in_contact,
            "distance_travelled_m": self.distance_travelled_m,
            "rng_motion": self._rng_motion.bit_generator.state,
            "rng_sensor": self._rng_sensor.bit_generator.state,
            "next_due_s": [
                self._depth_rate.next_s,
                self._lidar_rate.next_s,
                self._sonar_rate.next_s,
            ],
            "obstacles": [list(o) for o in self.obstacles],
            "pending_obstacles": list(self._pending_obstacles),
            **(
                {
                    "terrain": {
                        "level": self._level,
                        "attitude": list(self._att),
                        "odom_z": self._odom_z,
                        "rng_imu": self._rng_imu.bit_generator.state,
                        "rng_imu_read": self._rng_imu_read.bit_generator.state,
                        "level_time_s": list(self.level_time_s),
                        "underpass_entries": self.underpass_entries,
                        "in_underpass": self._in_underpass,
                    }
                }
                if self.terrain is not None
                else {}
            ),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue exactly from a `get_state` snapshot (same world and configuration)."""
        try:
            self.clock.t_s = float(state["time_s"])
            self._true = [float(v) for v in state["true_pose_world"]]
            self._odom = [float(v) for v in state["odom_pose"]]
            self._synchro_phi = float(state.get("synchro_phi", 0.0))
            cmd = state["command"]
            self._cmd = (float(cmd[0]), float(cmd[1]))
            self._v, self._w = (float(v) for v in state["velocity"])
            self.collisions = int(state["collisions"])
            self._in_contact = bool(state["in_contact"])
            self.distance_travelled_m = float(state["distance_travelled_m"])
            self._rng_motion.bit_generator.state = state["rng_motion"]
            self._rng_sensor.bit_generator.state = state["rng_sensor"]
            nd = state["next_due_s"]
            self._depth_rate.next_s, self._lidar_rate.next_s, self._sonar_rate.next_s = (
                float(nd[0]),
                float(nd[1]),
                float(nd[2]),
            )
            obstacles = [(float(o[0]), float(o[1]), float(o[2])) for o in state["obstacles"]]
            self._pending_obstacles = [int(i) for i in state["pending_obstacles"]]
            if self.terrain is not None:
                ts = state["terrain"]
                self._level = int(ts["level"])
                self._att = [float(v) for v in ts["attitude"]]
                self._odom_z = float(ts["odom_z"])
                self._rng_imu.bit_generator.state = ts["rng_imu"]
                self._rng_imu_read.bit_generator.state = ts["rng_imu_read"]
                self.level_time_s = [float(v) for v in ts.get("level_time_s", self.level_time_s)]
                self.underpass_entries = int(ts.get("underpass_entries", 0))
                self._in_underpass = bool(ts.get("in_underpass", False))
                self._clearance = self._level_clearance[self._level]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise RobotError(f"simulator state: missing or invalid field ({exc})") from None
        self.obstacles = obstacles
        if obstacles:
            self._rebuild_obstacles()
        elif self.terrain is not None:
            hgt = self.config.robot.height_m
            self._level_clearance = [
                self.terrain.clearance_m(k, hgt) for k in range(len(self.terrain.levels))
            ]
            self._clearance = self._level_clearance[self._level]
            self._grid = self.world.grid
            self._scene = None
        else:
            self._grid = self.world.grid
            self._clearance = self.world.clearance_m()
            self._scene = None
