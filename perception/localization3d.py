"""Monte Carlo localization in 6D in a 3D map (depth-camera paper III-C).

"The pose x = (x, y, z, phi, theta, psi) [...] we combine 3D range data from the depth
camera [...], attitude data provided by an inertial measurement unit (IMU) [...] and
odometry data [...] p(o_t | x_t) = p(r_t | x_t) p(z~_t | x_t) p(phi~_t | x_t)
p(theta~_t | x_t)" (eq. 2):

- motion: the planar odometry model of `perception.localization.MonteCarloLocalizer` for
  x, y and yaw; the 3D odometry's height change plus noise growing with the travel for z;
  the IMU's change of roll and pitch plus a small random walk for roll and pitch (a tracked
  robot tilts by the ramp's incline within its own length: a random walk alone cannot
  follow, the particles would all be left at the old attitude);
- range beams ``p(r | x)``: depth beams sampled half from the ground and half from the rest
  (the paper's sampling, by height in the robot frame), plus lidar beams; each is cast from
  the particle's 6D pose in a dense voxel grid of the OctoMap's occupied voxels around the
  robot (sphere tracing on its distance transform, numba) and compared with the measured
  range through a Gaussian with a uniform floor (as the planar model);
- height ``p(z~ | x)``: the base sits on the floor (for a humanoid the paper measures the
  torso above the ground plane; for a tracked robot that height is zero): a Gaussian on the
  particle's height above the map's floor under it;
- attitude ``p(phi~ | x) p(theta~ | x)``: Gaussians on the IMU's roll and pitch.

The voxel grid is rebuilt around the estimate when the map changes (`set_map`) or the robot
leaves its inner half. Frames: the map frame (z up, gravity-aligned); beams in the base frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.config import LocalizationConfig
from perception.errors import PerceptionError
from perception.geometry import FloatArray, Pose2, Pose3, normalize_angles
from perception.localization import MonteCarloLocalizer
from perception.observation import LaserScan, Observation

__all__ = ["Beams3D", "MonteCarloLocalizer3D", "VoxelField", "sample_beams_3d"]

#: initial spread: x, y, z (m), roll, pitch, yaw (rad)
SPREAD_6D = (0.05, 0.05, 0.02, 0.01, 0.01, 0.02)


class VoxelField:
    """A dense occupancy grid of voxel centres around ``centre`` and its distance transform.

    :param occupied_xyz: (M, 3) occupied voxel centres, map frame, m.
    :param centre: (3,) where the field is centred.
    :param half_xy_m, half_z_m: half extents of the box, m.
    :param resolution_m: voxel size (the OctoMap's).
    """

    def __init__(
        self,
        occupied_xyz: FloatArray,
        centre: FloatArray,
        half_xy_m: float,
        half_z_m: float,
        resolution_m: float,
    ) -> None:
        from scipy.ndimage import distance_transform_edt

        res = float(resolution_m)
        c = np.asarray(centre, dtype=np.float64)
        half = np.array([half_xy_m, half_xy_m, half_z_m])
        self.origin = np.floor((c - half) / res) * res  # on the voxel grid
        self.shape_xyz = np.ceil(2 * half / res).astype(np.int64) + 1
        self.resolution_m = res
        self.centre = c
        p = np.asarray(occupied_xyz, dtype=np.float64).reshape(-1, 3)
        idx = np.floor((p - self.origin) / res).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < self.shape_xyz), axis=1)
        idx = idx[ok]
        nx, ny, nz = (int(v) for v in self.shape_xyz)
        occ = np.zeros((nz, ny, nx), dtype=bool)
        occ[idx[:, 2], idx[:, 1], idx[:, 0]] = True
        self.occupied = int(ok.sum())
        if occ.any():
            dist = distance_transform_edt(~occ)
        else:
            dist = np.full(occ.shape, 1e9)
        # distance from each voxel centre to the nearest occupied one, in voxels, [z, y, x]
        self.dist = np.ascontiguousarray(dist, dtype=np.float32)

    def covers(self, xyz: FloatArray, margin_m: float) -> bool:
        """``xyz`` lies at least ``margin_m`` inside the box (horizontally)."""
        lo = self.origin[:2] + margin_m
        hi = self.origin[:2] + self.shape_xyz[:2] * self.resolution_m - margin_m
        p = np.asarray(xyz, dtype=np.float64)
        return bool(np.all(p[:2] >= lo) and np.all(p[:2] <= hi))


@njit(cache=True, inline="always")
def _march3(dist, gx, gy, gz, dx, dy, dz, limit):  # type: ignore[no-untyped-def]
    # sphere tracing in voxel units: from a voxel at distance d from the nearest occupied
    # centre the ray may advance d - 1 without entering an occupied voxel; inf = no hit
    nz, ny, nx = dist.shape
    t = 0.0
    while t <= limit:
        x = gx + t * dx
        y = gy + t * dy
        z = gz + t * dz
        c = math.floor(x)
        r = math.floor(y)
        l = math.floor(z)  # noqa: E741
        if c < 0 or c >= nx or r < 0 or r >= ny or l < 0 or l >= nz:
            return np.inf
        d = dist[l, r, c]
        if d == 0.0:
            return t
        t += d - 1.0 if d > 1.5 else 0.4
    return np.inf


@njit(cache=True)
def _loglik3(  # type: ignore[no-untyped-def]
    dist, origin, res, P, b_o, b_d, b_r, sigma, z_hit, z_rand_density, cutoff
):
    n = P.shape[0]
    nb = b_r.shape[0]
    out = np.zeros(n)
    norm = z_hit / (sigma * math.sqrt(2.0 * math.pi))
    inv2s2 = 0.5 / (sigma * sigma)
    inv_res = 1.0 / res
    cut_cells = cutoff * inv_res
    for i in range(n):
        x, y, z, roll, pitch, yaw = P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4], P[i, 5]
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        r00 = cy * cp
        r01 = cy * sp * sr - sy * cr
        r02 = cy * sp * cr + sy * sr
        r10 = sy * cp
        r11 = sy * sp * sr + cy * cr
        r12 = sy * sp * cr - cy * sr
        r20 = -sp
        r21 = cp * sr
        r22 = cp * cr
        acc = 0.0
        for b in range(nb):
            ox = r00 * b_o[b, 0] + r01 * b_o[b, 1] + r02 * b_o[b, 2] + x
            oy = r10 * b_o[b, 0] + r11 * b_o[b, 1] + r12 * b_o[b, 2] + y
            oz = r20 * b_o[b, 0] + r21 * b_o[b, 1] + r22 * b_o[b, 2] + z
            dx = r00 * b_d[b, 0] + r01 * b_d[b, 1] + r02 * b_d[b, 2]
            dy = r10 * b_d[b, 0] + r11 * b_d[b, 1] + r12 * b_d[b, 2]
            dz = r20 * b_d[b, 0] + r21 * b_d[b, 1] + r22 * b_d[b, 2]
            rc = b_r[b] * inv_res
            rh = _march3(
                dist,
                (ox - origin[0]) * inv_res,
                (oy - origin[1]) * inv_res,
                (oz - origin[2]) * inv_res,
                dx,
                dy,
                dz,
                rc + cut_cells,
            )
            e = (rc - rh) * res if rh != np.inf else cutoff
            acc += math.log(norm * math.exp(-e * e * inv2s2) + z_rand_density)
        out[i] = acc
    return out


class Beams3D:
    """Sampled beams in the base frame: origins (B, 3), unit directions (B, 3), ranges (B,)."""

    __slots__ = ("dirs", "origins", "ranges_m")

    def __init__(self, origins: FloatArray, dirs: FloatArray, ranges_m: FloatArray) -> None:
        self.origins = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
        self.dirs = np.ascontiguousarray(dirs, dtype=np.float64).reshape(-1, 3)
        self.ranges_m = np.ascontiguousarray(ranges_m, dtype=np.float64).reshape(-1)

    def __len__(self) -> int:
        return int(self.ranges_m.shape[0])


def sample_beams_3d(
    config: LocalizationConfig,
    rng: np.random.Generator,
    cloud_base: FloatArray | None,
    scan: LaserScan | None,
    camera_base: FloatArray,
    lidar_height_m: float,
) -> Beams3D:
    """Depth beams from the cameras' centre to sampled cloud points, half of them ground
    (below ``ground_height_m`` in the robot frame, paper III-C) and half the rest (up to
    ``max_point_height_m``), ``config.beams`` in all, plus ``config.lidar_beams`` lidar
    beams in the scan plane. NaN/inf points and no-return beams are dropped."""
    origins, dirs, ranges = [], [], []
    cam = np.asarray(camera_base, dtype=np.float64)
    if cloud_base is not None and len(cloud_base):
        pts = np.asarray(cloud_base, dtype=np.float64)
        pts = pts[np.isfinite(pts).all(axis=1)]
        ground = pts[:, 2] < config.ground_height_m
        other = (~ground) & (pts[:, 2] <= config.max_point_height_m)
        gi, oi = np.flatnonzero(ground), np.flatnonzero(other)
        n_o = min(len(oi), max(config.beams - min(len(gi), config.beams // 2), 0))
        n_g = min(len(gi), config.beams - n_o)
        sel = np.concatenate(
            [
                rng.choice(oi, n_o, replace=False) if n_o else np.zeros(0, dtype=np.int64),
                rng.choice(gi, n_g, replace=False) if n_g else np.zeros(0, dtype=np.int64),
            ]
        ).astype(np.int64)
        v = pts[sel] - cam
        r = np.linalg.norm(v, axis=1)
        ok = r > 0.05
        origins.append(np.tile(cam, (int(ok.sum()), 1)))
        dirs.append(v[ok] / r[ok, None])
        ranges.append(r[ok])
    if scan is not None and config.lidar_beams > 0:
        valid = np.flatnonzero(scan.valid_mask())
        k = min(len(valid), config.lidar_beams)
        if k:
            sel = np.sort(rng.choice(valid, k, replace=False))
            a = scan.angles_rad[sel]
            origins.append(np.tile([0.0, 0.0, lidar_height_m], (k, 1)))
            dirs.append(np.column_stack([np.cos(a), np.sin(a), np.zeros(k)]))
            ranges.append(scan.ranges_m[sel])
    if not ranges:
        return Beams3D(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    return Beams3D(np.vstack(origins), np.vstack(dirs), np.concatenate(ranges))


class MonteCarloLocalizer3D(MonteCarloLocalizer):
    """Particle filter over (x, y, z, roll, pitch, yaw) in a `perception.levels.LevelMap`.

    ``particles`` holds the planar part (x, y, yaw) as in the planar filter; ``attitude``
    (N, 3) holds z, roll and pitch of the same particles.

    :param config: particles, beams, noise and likelihood parameters.
    :param rng: the random generator.
    :param camera_base: (3,) the depth cameras' optical centre in the base frame, m.
    :param lidar_height_m: the lidar's scan plane in the base frame, m.
    """

    def __init__(
        self,
        config: LocalizationConfig | None = None,
        rng: np.random.Generator | None = None,
        camera_base: FloatArray | None = None,
        lidar_height_m: float = 0.3,
    ) -> None:
        super().__init__(config, rng)
        self.camera_base = (
            np.array([0.0, 0.0, 0.4]) if camera_base is None else np.asarray(camera_base, float)
        )
        self.lidar_height_m = float(lidar_height_m)
        self.attitude = np.zeros((0, 3))
        self.level_map: Any = None
        self.field: VoxelField | None = None
        self._last_odom_z: float | None = None
        self._pending_dz = 0.0
        self._imu: tuple[float, float] | None = None
        self._imu_used: tuple[float, float] | None = None  # at the last prediction

    # --- map ------------------------------------------------------------------------------
    def set_map(self, level_map: Any) -> None:
        """Localize in ``level_map`` (a `perception.levels.LevelMap`) from now on."""
        self.level_map = level_map
        self.field = None
        if len(self.particles):
            self._field_around(self.estimate3())

    def _field_around(self, pose: Pose3) -> None:
        cfg = self.config
        self.field = VoxelField(
            self.level_map.occupied_voxels(),
            np.array([pose.x, pose.y, pose.z + 0.5]),
            cfg.field_half_size_m,
            cfg.field_half_height_m,
            self.level_map.resolution_m,
        )

    def reset(  # type: ignore[override]
        self,
        level_map: Any,
        pose: Pose3,
        spread: tuple[float, float, float, float, float, float] = SPREAD_6D,
    ) -> None:
        """Initialise around ``pose`` with Gaussian spreads (x, y, z m; roll, pitch, yaw rad)."""
        n = self.config.particles
        r = self.rng
        self.particles = np.column_stack(
            [
                pose.x + r.normal(0.0, spread[0], n),
                pose.y + r.normal(0.0, spread[1], n),
                normalize_angles(pose.yaw + r.normal(0.0, spread[5], n)),
            ]
        )
        self.attitude = np.column_stack(
            [
                pose.z + r.normal(0.0, spread[2], n),
                pose.roll + r.normal(0.0, spread[3], n),
                pose.pitch + r.normal(0.0, spread[4], n),
            ]
        )
        self.weights = np.full(n, 1.0 / n)
        self._last_odom = None
        self._last_odom_z = None
        self._pending = Pose2()
        self._pending_dz = 0.0
        self._imu = self._imu_used = None
        self._moved_m = self._turned_rad = 0.0
        self.level_map = level_map
        self._field_around(pose)

    def _reindex(self, idx: NDArray[np.int64]) -> None:
        self.attitude = self.attitude[idx]

    # --- filter steps ------------------------------------------------------------------------
    def predict3(
        self, odom_delta: Pose2, dz_m: float, d_attitude: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        """Planar odometry model (`MonteCarloLocalizer.predict`) plus the height change
        ``dz_m`` with noise ``motion_z_sigma`` per metre, and the change of roll and pitch
        ``d_attitude`` (the IMU's since the last prediction) with a small random walk."""
        self.predict(odom_delta)
        cfg = self.config
        n = len(self.particles)
        d = math.hypot(odom_delta.x, odom_delta.y)
        a = self.attitude
        a[:, 0] += dz_m + self.rng.normal(0.0, cfg.motion_z_sigma * d + 1e-4, n)
        a[:, 1:] += np.asarray(d_attitude) + self.rng.normal(
            0.0, cfg.motion_attitude_sigma_rad, (n, 2)
        )

    def log_likelihood3(self, beams: Beams3D) -> NDArray[np.float64]:
        """(N,) log p(o | x) (eq. 2): beams, height above the floor, IMU roll and pitch."""
        if self.field is None:
            raise PerceptionError("MonteCarloLocalizer3D has no map (call reset)")
        cfg = self.config
        n = len(self.particles)
        P = np.column_stack(
            [self.particles[:, 0], self.particles[:, 1], self.attitude, self.particles[:, 2]]
        )  # x, y, z, roll, pitch, yaw
        ll = np.zeros(n)
        if len(beams):
            r_max = float(beams.ranges_m.max()) + 1.0
            ll += _loglik3(
                self.field.dist,
                self.field.origin,
                self.field.resolution_m,
                np.ascontiguousarray(P),
                beams.origins,
                beams.dirs,
                beams.ranges_m,
                cfg.sigma_hit_m,
                cfg.z_hit,
                cfg.z_rand / r_max,
                4.0 * cfg.sigma_hit_m,
            )
        ll *= cfg.likelihood_exponent
        # the base sits on the floor: height above the map's floor under each particle
        floor = self.level_map.floor_heights_at(P[:, :2], P[:, 2])
        e = np.where(np.isfinite(floor), P[:, 2] - floor, 0.0)
        ll += -0.5 * (e / cfg.height_sigma_m) ** 2
        if self._imu is not None:
            er = normalize_angles(P[:, 3] - self._imu[0])
            ep = normalize_angles(P[:, 4] - self._imu[1])
            ll += -0.5 * ((er / cfg.imu_sigma_rad) ** 2 + (ep / cfg.imu_sigma_rad) ** 2)
        return ll

    def step3(self, obs: Observation) -> Pose3:
        """One tick (as `MonteCarloLocalizer.step`, in 6D): accumulate odometry (planar and
        its height change), correct after ``update_min_distance_m`` / ``update_min_angle_rad``
        once a cloud or scan arrived; returns :meth:`estimate3`."""
        if obs.odom_z_m is not None:
            if self._last_odom_z is not None:
                self._pending_dz += float(obs.odom_z_m) - self._last_odom_z
            self._last_odom_z = float(obs.odom_z_m)
        if obs.imu is not None:
            self._imu = (float(obs.imu.roll_rad), float(obs.imu.pitch_rad))
        cfg = self.config
        if self._take(obs):
            d_att = (0.0, 0.0)
            if self._imu is not None and self._imu_used is not None:
                d_att = (self._imu[0] - self._imu_used[0], self._imu[1] - self._imu_used[1])
            self._imu_used = self._imu
            self.predict3(self._pending, self._pending_dz, d_att)
            self._pending = Pose2()
            self._pending_dz = 0.0
            self._moved_m = self._turned_rad = 0.0
            est = self.estimate3()
            if self.field is None or not self.field.covers(
                np.array([est.x, est.y, est.z]), 0.5 * cfg.field_half_size_m
            ):
                self._field_around(est)
            beams = sample_beams_3d(
                cfg, self.rng, self._cloud, self._scan, self.camera_base, self.lidar_height_m
            )
            self._scan = None
            self._cloud = None
            self.apply_log_likelihood(self.log_likelihood3(beams))
        return self.estimate3()

    # --- outputs --------------------------------------------------------------------------
    def estimate3(self) -> Pose3:
        """Weighted mean 6D pose (circular means of the angles), pending odometry included."""
        planar = self.estimate()
        w = self.weights
        a = self.attitude
        z = float((w * a[:, 0]).sum()) + self._pending_dz
        roll = math.atan2(float((w * np.sin(a[:, 1])).sum()), float((w * np.cos(a[:, 1])).sum()))
        pitch = math.atan2(float((w * np.sin(a[:, 2])).sum()), float((w * np.cos(a[:, 2])).sum()))
        return Pose3.from_pose2(planar, z, roll, pitch)
