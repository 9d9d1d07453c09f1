"""Ray-cast sensors of the simulated robot: two depth cameras, a 2D lidar, a sonar ring.

Every sensor precomputes its rays in the base frame once (origin, direction); a frame only
rotates them by the robot's yaw, shifts them to its position, and the robot casts the rays of
all sensors due at a tick in ONE ``RaycastingScene.cast_rays`` call. Each sensor then turns
its slice of hit distances into a measurement in the base frame (origin on the floor under
the robot centre, x forward, z up, so z is the height above the floor).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit
from numpy.typing import NDArray

from mission.config import DepthCameraConfig, LidarConfig, SonarConfig
from perception.geometry import FloatArray, Pose2
from perception.observation import LaserScan


@njit(cache=True)
def _fill_common_origin(out, dx, dy, dz, ox, oy, oz, c32, s32):  # type: ignore[no-untyped-def]
    # One pass over the rays in float32 (the same operations as the numpy expression it
    # replaced, so the rays are bit-identical); ~10x faster for 38 400 depth rays.
    for i in range(out.shape[0]):
        out[i, 0] = ox
        out[i, 1] = oy
        out[i, 2] = oz
        out[i, 3] = c32 * dx[i] - s32 * dy[i]
        out[i, 4] = s32 * dx[i] + c32 * dy[i]
        out[i, 5] = dz[i]


@njit(cache=True)
def _depth_points(t_hit, idx, noise, coeff, dirs, origin):  # type: ignore[no-untyped-def]
    # z + N(0, (coeff z^2)^2) along each valid ray, then ray * z + origin (base frame).
    pts = np.empty((idx.shape[0], 3))
    for j in range(idx.shape[0]):
        i = idx[j]
        z = np.float64(t_hit[i])
        z = z + noise[j] * (coeff[i] * z * z)
        pts[j, 0] = dirs[i, 0] * z + origin[0]
        pts[j, 1] = dirs[i, 1] * z + origin[1]
        pts[j, 2] = dirs[i, 2] * z + origin[2]
    return pts


@njit(cache=True)
def _lidar_ranges(t_hit, noise, sigma, range_min, range_max):  # type: ignore[no-untyped-def]
    # The lidar's ranges in one pass, the numpy expression's operations per beam (so the
    # same values): t_hit + noise * sigma, inf where not finite or outside [min, max).
    n = t_hit.shape[0]
    out = np.empty(n)
    for i in range(n):
        r = np.float64(t_hit[i]) + noise[i] * sigma
        if not np.isfinite(r) or r >= range_max or r < range_min:
            r = np.inf
        out[i] = r
    return out


class RaySensor:
    """Rays fixed in the base frame: ``origins_base`` (N, 3) and ``dirs_base`` (N, 3)."""

    origins_base: FloatArray
    dirs_base: FloatArray
    _dx32: NDArray[np.float32] | None = None
    _dz32: NDArray[np.float32] | None = None
    #: the sensor of the rows last filled by `fill_rows` (keyed by the rows array)
    _rows_cache: dict[int, tuple[NDArray[np.int64], RaySensor]] | None = None

    @property
    def n_rays(self) -> int:
        return int(self.dirs_base.shape[0])

    def fill_rays(self, pose_world: Pose2, out: NDArray[np.float32]) -> NDArray[np.float32]:
        """Fill ``out`` (N, 6) float32 with this sensor's world-frame rays at ``pose_world``."""
        if self._dx32 is None:
            # float32 copies once: a frame then only touches half the memory.
            self._dx32 = np.ascontiguousarray(self.dirs_base[:, 0], dtype=np.float32)
            self._dy32 = np.ascontiguousarray(self.dirs_base[:, 1], dtype=np.float32)
            self._dz32 = np.ascontiguousarray(self.dirs_base[:, 2], dtype=np.float32)
            o = self.origins_base
            self._origin_common = bool(len(o)) and bool(np.all(o == o[0]))
        if self._origin_common:
            c, s = math.cos(pose_world.theta), math.sin(pose_world.theta)
            o = self.origins_base[0]
            _fill_common_origin(
                out,
                self._dx32,
                self._dy32,
                self._dz32,
                np.float32(c * o[0] - s * o[1] + pose_world.x),
                np.float32(s * o[0] + c * o[1] + pose_world.y),
                np.float32(o[2]),
                np.float32(c),
                np.float32(s),
            )
            return out
        return rays_in_world(self.origins_base, self.dirs_base, pose_world, out)

    def fill_rows(
        self, pose_world: Pose2, rows: NDArray[np.int64], out: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """Fill ``out`` (K, 6) float32 with rays ``rows`` (K,) of :meth:`fill_rays` (the same
        float32 values, computed for those rays alone)."""
        key = id(rows)
        sub = self._rows_cache.get(key) if self._rows_cache is not None else None
        if sub is None or sub[0] is not rows:
            sub = (rows, _SubRays(self.origins_base[rows], self.dirs_base[rows]))
            self._rows_cache = {key: sub}
        return sub[1].fill_rays(pose_world, out)

    def z_columns(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(oz (N,), dz (N,))`` float32: every ray's origin height and vertical direction
        as :meth:`fill_rays` writes them (the same at every planar pose)."""
        if self._dx32 is None:
            self.fill_rays(Pose2(0.0, 0.0, 0.0), np.empty((self.n_rays, 6), dtype=np.float32))
        if self._origin_common:
            oz = np.full(self.n_rays, np.float32(self.origins_base[0][2]), dtype=np.float32)
        else:
            oz = self.origins_base[:, 2].astype(np.float32)
        assert self._dz32 is not None
        return oz, self._dz32

    def fill_rays_3d(
        self, R_world_base: FloatArray, t_world_base: FloatArray, out: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """Fill ``out`` (N, 6) float32 with this sensor's world-frame rays for a spatial
        base pose (rotation (3, 3), translation (3,)): on a ramp the sensors tilt with the
        robot. Outputs stay in the base frame (`DepthCameraRig.cloud_base`, `Lidar.scan`).
        """
        R = np.asarray(R_world_base, dtype=np.float64)
        out[:, :3] = self.origins_base @ R.T + np.asarray(t_world_base, dtype=np.float64)
        out[:, 3:] = self.dirs_base @ R.T
        return out


class _SubRays(RaySensor):
    """Some rays of a sensor (`RaySensor.fill_rows`)."""

    def __init__(self, origins_base: FloatArray, dirs_base: FloatArray) -> None:
        self.origins_base = np.ascontiguousarray(origins_base)
        self.dirs_base = np.ascontiguousarray(dirs_base)


def rays_in_world(
    origins_base: FloatArray, dirs_base: FloatArray, pose_world: Pose2, out: NDArray[np.float32]
) -> NDArray[np.float32]:
    """Fill ``out`` (N, 6) float32 with world-frame rays ``[ox, oy, oz, dx, dy, dz]``.

    Direction lengths are kept (Open3D reports ``t_hit`` in units of the direction length).
    """
    c, s = math.cos(pose_world.theta), math.sin(pose_world.theta)
    ox, oy = origins_base[:, 0], origins_base[:, 1]
    dx, dy = dirs_base[:, 0], dirs_base[:, 1]
    out[:, 0] = c * ox - s * oy + pose_world.x
    out[:, 1] = s * ox + c * oy + pose_world.y
    out[:, 2] = origins_base[:, 2]
    out[:, 3] = c * dx - s * dy
    out[:, 4] = s * dx + c * dy
    out[:, 5] = dirs_base[:, 2]
    return out


class DepthCameraRig(RaySensor):
    """Forward depth cameras (homing paper IV: two Xtions yawed +-16 deg, 58 x 45 deg FOV).

    Pinhole model: pixel (u, v) has camera-frame direction ``(1, -(u - cx)/fx, -(v - cy)/fy)``
    (x optical axis, y left, z up), rotated by the camera pitch (positive looks down) and yaw.
    The optical-axis component is 1, so ``t_hit`` *is* the depth z; depth noise is
    ``N(0, (noise_z2_coeff z^2)^2)`` along the ray; readings outside
    ``[min_range_m, max_range_m]`` (or no hit) are dropped.
    """

    def __init__(self, cameras: Sequence[DepthCameraConfig]):
        origins, dirs, zmin, zmax, coeff = [], [], [], [], []
        for cam in cameras:
            w, h = cam.width_px, cam.height_px
            fx = (w / 2.0) / math.tan(cam.hfov_rad / 2.0)
            fy = (h / 2.0) / math.tan(cam.vfov_rad / 2.0)
            u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
            d_cam = np.column_stack(
                [np.ones(w * h), -(u.ravel() - w / 2.0) / fx, -(v.ravel() - h / 2.0) / fy]
            )
            cp, sp = math.cos(cam.pitch_rad), math.sin(cam.pitch_rad)
            cy, sy = math.cos(cam.yaw_rad), math.sin(cam.yaw_rad)
            r_pitch = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
            r_yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
            dirs.append(d_cam @ (r_yaw @ r_pitch).T)
            origins.append(np.tile([0.0, 0.0, cam.height_m], (w * h, 1)))
            zmin.append(np.full(w * h, cam.min_range_m))
            zmax.append(np.full(w * h, cam.max_range_m))
            coeff.append(np.full(w * h, cam.noise_z2_coeff))
        self.origins_base = np.vstack(origins) if origins else np.zeros((0, 3))
        self.dirs_base = np.vstack(dirs) if dirs else np.zeros((0, 3))
        self.min_z = np.concatenate(zmin) if zmin else np.zeros(0)
        self.max_z = np.concatenate(zmax) if zmax else np.zeros(0)
        self.noise_coeff = np.concatenate(coeff) if coeff else np.zeros(0)
        # Float32 range gates (t_hit is float32; inf and nan fail both comparisons).
        self._min_z32 = self.min_z.astype(np.float32)
        self._max_z32 = self.max_z.astype(np.float32)
        same = len(origins) > 0 and bool(np.all(self.origins_base == self.origins_base[0]))
        self._common_origin = self.origins_base[0].copy() if same else None

    def cloud_base(self, t_hit: NDArray[np.float32], rng: np.random.Generator) -> FloatArray:
        """(M, 3) float64 points in the base frame from the hit depths of this rig's rays."""
        idx = np.flatnonzero((t_hit >= self._min_z32) & (t_hit <= self._max_z32))
        noise = rng.standard_normal(idx.size)  # the same draws as ever: same clouds per seed
        if self._common_origin is not None:
            return _depth_points(  # type: ignore[no-any-return]
                t_hit, idx, noise, self.noise_coeff, self.dirs_base, self._common_origin
            )
        zv = t_hit[idx].astype(np.float64)
        zv += noise * (self.noise_coeff[idx] * zv * zv)
        pts = self.dirs_base[idx]
        pts *= zv[:, None]
        pts += self.origins_base[idx]
        return pts


class Lidar(RaySensor):
    """A planar lidar at ``height_m``: ``beams`` unit rays across ``fov_rad`` centred on +x."""

    def __init__(self, cfg: LidarConfig):
        self.cfg = cfg
        n = cfg.beams
        if cfg.fov_rad >= 2 * math.pi - 1e-9:
            # Full circle: beams at the centres of n equal sectors, symmetric about +x.
            angles = -math.pi + (np.arange(n) + 0.5) * (2 * math.pi / n)
        else:
            angles = np.linspace(-cfg.fov_rad / 2, cfg.fov_rad / 2, n)
        self.angles_rad: FloatArray = np.asarray(angles, dtype=np.float64)
        self.dirs_base = np.column_stack(
            [np.cos(self.angles_rad), np.sin(self.angles_rad), np.zeros(n)]
        )
        self.origins_base = np.tile([0.0, 0.0, cfg.height_m], (n, 1))

    def scan(self, t_hit: NDArray[np.float32], rng: np.random.Generator) -> LaserScan:
        cfg = self.cfg
        noise = rng.standard_normal(t_hit.size)  # the same draws as ever
        r = _lidar_ranges(t_hit, noise, cfg.noise_sigma_m, cfg.min_range_m, cfg.max_range_m)
        return LaserScan(self.angles_rad.copy(), r, cfg.min_range_m, cfg.max_range_m)


class SonarRing(RaySensor):
    """A ring of sonar transducers (sonar mapping paper, section 2: 24 Polaroid sensors).

    Each transducer's cone is sampled by ``rays_per_cone`` horizontal rays; the echo is the
    nearest hit among the rays whose incidence angle at the wall (angle between the ray and
    the surface normal) is at most ``specular_incidence_rad`` — steeper rays are reflected
    away (specular miss). No echo within ``max_range_m`` gives ``inf``.
    """

    def __init__(self, cfg: SonarConfig):
        self.cfg = cfg
        n, k = cfg.transducers, cfg.rays_per_cone
        self.angles_rad: FloatArray = normalize(np.arange(n, dtype=np.float64) * (2 * math.pi / n))
        offsets = np.linspace(-cfg.cone_rad / 2, cfg.cone_rad / 2, k) if k > 1 else np.zeros(1)
        a = (self.angles_rad[:, None] + offsets[None, :]).ravel()
        self.dirs_base = np.column_stack([np.cos(a), np.sin(a), np.zeros(a.size)])
        self.origins_base = np.tile([0.0, 0.0, cfg.height_m], (a.size, 1))

    def scan(
        self,
        t_hit: NDArray[np.float32],
        normals_world: NDArray[np.float32],
        dirs_world: NDArray[np.float32],
        rng: np.random.Generator,
    ) -> LaserScan:
        cfg = self.cfg
        r = t_hit.astype(np.float64)
        cos_inc = np.abs(np.einsum("ij,ij->i", normals_world, dirs_world))
        incidence = np.arccos(np.clip(cos_inc, 0.0, 1.0))
        ok = np.isfinite(r) & (incidence <= cfg.specular_incidence_rad) & (r <= cfg.max_range_m)
        r = np.where(ok, r, np.inf).reshape(cfg.transducers, -1).min(axis=1)
        r = r + rng.standard_normal(r.size) * cfg.noise_sigma_m
        r[~np.isfinite(r) | (r < cfg.min_range_m) | (r >= cfg.max_range_m)] = np.inf
        return LaserScan(self.angles_rad.copy(), r, cfg.min_range_m, cfg.max_range_m)


def normalize(a: NDArray[np.float64]) -> NDArray[np.float64]:
    from perception.geometry import normalize_angles

    return normalize_angles(a)
