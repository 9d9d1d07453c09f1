"""Monte Carlo localization in a 2D occupancy map (depth-camera paper III-C, planar).

The paper tracks a humanoid's 6D pose with MCL: an odometry motion model, range beams
sampled sparsely from the depth image (half from the ground, half from non-ground points),
per-beam likelihoods by ray casting in the map compared with the measured range through a
Gaussian, beams assumed independent (eq. 2). For a planar tracked robot the state is
(x, y, theta) and the map is the 2D occupancy grid built so far:

- motion: the odometry model of Probabilistic Robotics (Thrun et al., table 5.6) with
  noise parameters ``alpha_motion = (a1, a2, a3, a4)``;
- non-ground depth points and lidar beams: "hit" beams; the expected range is the first
  occupied cell along the ray from the particle, the likelihood
  ``z_hit * N(r - r_hat; 0, sigma) + z_rand / r_max``;
- ground depth points: the floor is 3D information a 2D map does not hold, but seeing the
  floor at horizontal range r means the map is free along that ray up to r: the error is
  ``max(0, r - r_hat)`` (a wall in front of a visible floor point is penalised);
- resampling: low-variance (systematic) when the effective sample size
  ``1 / sum(w^2)`` drops below ``resample_ess_fraction * N``.

Ray casting runs in numba (DDA over the grid, ``cache=True``); a likelihood-field model
(EDT of the map, O(1) per beam) is available as ``model="likelihood_field"``.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from perception.config import LocalizationConfig
from perception.errors import DataError, PerceptionError
from perception.geometry import Pose2, normalize_angle, normalize_angles
from perception.grid import GridMap
from perception.observation import LaserScan, Observation

__all__ = ["Beams", "MonteCarloLocalizer", "expected_ranges", "sample_beams"]

log = logging.getLogger(__name__)

KIND_HIT = 0  # the beam ends on an obstacle (non-ground depth point, lidar return)
KIND_FREE = 1  # the beam ends on the floor: free space up to its range


@njit(cache=True)
def _cast(occ, res, ox, oy, x, y, ang, limit):  # type: ignore[no-untyped-def]
    """Distance along the ray (x, y, ang) to the first occupied cell, or inf beyond ``limit``.

    Amanatides-Woo DDA over the grid; leaving the grid counts as no hit.
    """
    h, w = occ.shape
    gx = (x - ox) / res
    gy = (y - oy) / res
    c = math.floor(gx)
    r = math.floor(gy)
    if r < 0 or r >= h or c < 0 or c >= w:
        return np.inf
    if occ[r, c]:
        return 0.0
    dx = math.cos(ang)
    dy = math.sin(ang)
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = np.inf
    tdx = abs(1.0 / dx) if dx != 0.0 else inf
    tdy = abs(1.0 / dy) if dy != 0.0 else inf
    tmx = ((c + 1 - gx) if dx > 0 else (gx - c)) * tdx if dx != 0.0 else inf
    tmy = ((r + 1 - gy) if dy > 0 else (gy - r)) * tdy if dy != 0.0 else inf
    lim = limit / res
    while True:
        if tmx < tmy:
            t = tmx
            tmx += tdx
            c += step_c
        else:
            t = tmy
            tmy += tdy
            r += step_r
        if t > lim:
            return inf
        if r < 0 or r >= h or c < 0 or c >= w:
            return inf
        if occ[r, c]:
            return t * res


@njit(cache=True, inline="always")
def _march(dist_cells, gx, gy, dx, dy, limit_cells):  # type: ignore[no-untyped-def]
    """Like :func:`_cast`, by sphere tracing on the distance transform of the map.

    Everything in cell units: ``dist_cells`` (H, W) distance of each cell centre to the
    nearest obstacle centre, ray origin (gx, gy) = (x - ox, y - oy) / res, unit direction.
    From a cell at distance d the ray can advance d - 0.75 without entering an obstacle
    cell, so open space is crossed in a few steps; the first occupied cell (d == 0)
    reached is the hit (accuracy ~ 1/4 cell). Returns cells, or inf beyond ``limit_cells``.
    """
    h, w = dist_cells.shape
    t = 0.0
    while t <= limit_cells:
        c = math.floor(gx + t * dx)
        r = math.floor(gy + t * dy)
        if r < 0 or r >= h or c < 0 or c >= w:
            return np.inf
        d = dist_cells[r, c]
        if d == 0.0:
            return t
        t += d - 0.75 if d > 1.0 else 0.25
    return np.inf


@njit(cache=True)
def _raycast_loglik(  # type: ignore[no-untyped-def]
    dist_cells, res, ox, oy, particles, b_ang, b_rng, b_kind, sigma, z_hit, z_rand_density, cutoff
):
    n = particles.shape[0]
    nb = b_ang.shape[0]
    out = np.zeros(n)
    norm = z_hit / (sigma * math.sqrt(2.0 * math.pi))
    inv2s2 = 0.5 / (sigma * sigma)
    inv_res = 1.0 / res
    b_cells = b_rng * inv_res
    cut_cells = cutoff * inv_res
    for i in range(n):
        gx = (particles[i, 0] - ox) * inv_res
        gy = (particles[i, 1] - oy) * inv_res
        th = particles[i, 2]
        acc = 0.0
        for b in range(nb):
            rc = b_cells[b]
            a = th + b_ang[b]
            dx = math.cos(a)
            dy = math.sin(a)
            if b_kind[b] == 0:
                # hit beam: expected range by ray casting, no need to look past r + cutoff
                rh = _march(dist_cells, gx, gy, dx, dy, rc + cut_cells)
                e = (rc - rh) * res if rh != np.inf else cutoff
            else:
                # floor beam: the map must be free up to r
                rh = _march(dist_cells, gx, gy, dx, dy, rc)
                e = (rc - rh) * res if rh != np.inf else 0.0
            acc += math.log(norm * math.exp(-e * e * inv2s2) + z_rand_density)
        out[i] = acc
    return out


@njit(cache=True)
def _field_loglik(  # type: ignore[no-untyped-def]
    dist_cells, res, ox, oy, particles, b_ang, b_rng, b_kind, sigma, z_hit, z_rand_density, cutoff
):
    """Likelihood field: the error of a hit beam is its endpoint's distance to an obstacle."""
    h, w = dist_cells.shape
    n = particles.shape[0]
    nb = b_ang.shape[0]
    out = np.zeros(n)
    norm = z_hit / (sigma * math.sqrt(2.0 * math.pi))
    inv2s2 = 0.5 / (sigma * sigma)
    for i in range(n):
        x, y, th = particles[i, 0], particles[i, 1], particles[i, 2]
        acc = 0.0
        for b in range(nb):
            if b_kind[b] != 0:
                continue
            a = th + b_ang[b]
            px = x + b_rng[b] * math.cos(a)
            py = y + b_rng[b] * math.sin(a)
            c = math.floor((px - ox) / res)
            r = math.floor((py - oy) / res)
            e = cutoff
            if 0 <= r < h and 0 <= c < w:
                e = min(dist_cells[r, c] * res, cutoff)
            acc += math.log(norm * math.exp(-e * e * inv2s2) + z_rand_density)
        out[i] = acc
    return out


@njit(cache=True)
def _cast_many(occ, res, ox, oy, x, y, th, angles, max_range):  # type: ignore[no-untyped-def]
    out = np.empty(angles.shape[0])
    for i in range(angles.shape[0]):
        out[i] = _cast(occ, res, ox, oy, x, y, th + angles[i], max_range)
    return out


def expected_ranges(
    grid: GridMap,
    pose: Pose2,
    angles_rad: NDArray[np.float64],
    max_range_m: float,
    threshold: int = 50,
) -> NDArray[np.float64]:
    """Exact (DDA) ranges from ``pose`` along ``pose.theta + angles_rad`` to the first cell
    >= ``threshold``; ``inf`` when nothing is hit within ``max_range_m`` (map frame)."""
    occ = np.ascontiguousarray(grid.data >= threshold).astype(np.uint8)
    ranges: NDArray[np.float64] = _cast_many(
        occ,
        grid.resolution_m,
        float(grid.origin_xy[0]),
        float(grid.origin_xy[1]),
        pose.x,
        pose.y,
        pose.theta,
        np.ascontiguousarray(angles_rad, dtype=np.float64),
        float(max_range_m),
    )
    return ranges


class Beams:
    """Sampled beams in the base frame: bearing (rad), horizontal range (m), kind."""

    __slots__ = ("angles_rad", "kinds", "ranges_m")

    def __init__(
        self, angles_rad: NDArray[np.float64], ranges_m: NDArray[np.float64], kinds: NDArray[Any]
    ) -> None:
        self.angles_rad = np.ascontiguousarray(angles_rad, dtype=np.float64)
        self.ranges_m = np.ascontiguousarray(ranges_m, dtype=np.float64)
        self.kinds = np.ascontiguousarray(kinds, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.angles_rad.shape[0])

    @staticmethod
    def concat(parts: list[Beams]) -> Beams:
        if not parts:
            return Beams(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
        return Beams(
            np.concatenate([p.angles_rad for p in parts]),
            np.concatenate([p.ranges_m for p in parts]),
            np.concatenate([p.kinds for p in parts]),
        )


def sample_beams(
    config: LocalizationConfig,
    rng: np.random.Generator,
    cloud_base: NDArray[np.float64] | None,
    scan: LaserScan | None,
) -> Beams:
    """Sparse beams for one correction.

    Depth-camera paper III-C: "uniformly sampling half the beams from non-ground parts and
    the other half from the ground" (``config.beams`` in total; if one part is short, the
    other fills in), plus ``config.lidar_beams`` lidar returns when a scan is given.
    NaN/inf points are dropped.
    """
    parts: list[Beams] = []
    if cloud_base is not None and len(cloud_base):
        pts = np.asarray(cloud_base, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise DataError(f"cloud_base must have shape (N, 3), got {pts.shape}")
        pts = pts[np.isfinite(pts).all(axis=1)]
        rng_xy = np.hypot(pts[:, 0], pts[:, 1])
        pts, rng_xy = pts[rng_xy > 0.05], rng_xy[rng_xy > 0.05]
        # pre-filter by height in the robot frame (the paper then fits floor planes)
        ground = pts[:, 2] < config.ground_height_m
        other = (~ground) & (pts[:, 2] <= config.max_point_height_m)
        gi, oi = np.flatnonzero(ground), np.flatnonzero(other)
        n_o = min(len(oi), max(config.beams - min(len(gi), config.beams // 2), 0))
        n_g = min(len(gi), config.beams - n_o)
        sel_o = rng.choice(oi, n_o, replace=False) if n_o else np.zeros(0, dtype=np.int64)
        sel_g = rng.choice(gi, n_g, replace=False) if n_g else np.zeros(0, dtype=np.int64)
        for sel, kind in ((sel_o, KIND_HIT), (sel_g, KIND_FREE)):
            if len(sel):
                parts.append(
                    Beams(
                        np.arctan2(pts[sel, 1], pts[sel, 0]),
                        rng_xy[sel],
                        np.full(len(sel), kind, dtype=np.int64),
                    )
                )
    if scan is not None and config.lidar_beams > 0:
        valid = np.flatnonzero(scan.valid_mask())
        k = min(len(valid), config.lidar_beams)
        if k:
            sel = np.sort(rng.choice(valid, k, replace=False))
            parts.append(
                Beams(scan.angles_rad[sel], scan.ranges_m[sel], np.zeros(k, dtype=np.int64))
            )
    return Beams.concat(parts)


def low_variance_resample(
    weights: NDArray[np.float64], rng: np.random.Generator
) -> NDArray[np.int64]:
    """Systematic resampling (Probabilistic Robotics table 4.4): (N,) indices."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    cum = np.cumsum(weights)
    cum[-1] = 1.0
    return np.searchsorted(cum, positions, side="left")


class MonteCarloLocalizer:
    """Particle filter over (x, y, theta) in a 2D occupancy map.

    :param config: particles, beams, noise and likelihood parameters.
    :param rng: the random generator (explicit; no global state).

    Typical loop: ``reset(grid, pose)`` once, then per tick either ``step(obs)`` (odometry
    deltas and corrections handled inside, correcting after ``update_min_distance_m`` /
    ``update_min_angle_rad`` of motion), or ``predict(delta)`` / ``correct(obs)`` by hand.
    """

    def __init__(
        self, config: LocalizationConfig | None = None, rng: np.random.Generator | None = None
    ) -> None:
        self.config = config if config is not None else LocalizationConfig.model_validate({})
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.particles = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self.grid: GridMap | None = None
        self._occ: NDArray[np.uint8] | None = None
        self._dist: NDArray[np.float32] | None = None
        self._last_odom: Pose2 | None = None
        self._pending = Pose2()
        self._moved_m = 0.0
        self._turned_rad = 0.0
        self._scan: LaserScan | None = None
        self._cloud: NDArray[np.float64] | None = None
        self.updates = 0
        self.resamples = 0

    # --- map and initialisation ---------------------------------------------------------
    def set_map(self, grid: GridMap) -> None:
        """Use ``grid`` (map frame) from now on; particles are kept."""
        if grid.data.size == 0:
            raise DataError("localization map is empty")
        ox, oy = grid.origin_xy
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise DataError(f"localization map origin is not finite: ({ox}, {oy})")
        self.grid = grid
        from scipy.ndimage import distance_transform_edt

        self._occ = np.ascontiguousarray(grid.data >= self.config.occupied_threshold).astype(
            np.uint8
        )
        if self._occ.any():
            dist = distance_transform_edt(self._occ == 0)
        else:
            dist = np.full(self._occ.shape, 1e9)
        # distance to the nearest obstacle in *cells*, float32 (half the memory traffic)
        self._dist = np.ascontiguousarray(dist, dtype=np.float32)

    def reset(
        self,
        grid: GridMap,
        pose: Pose2,
        spread: float | tuple[float, float, float] = (0.05, 0.05, 0.02),
    ) -> None:
        """Initialise around ``pose`` with Gaussian ``spread`` (sigma_x m, sigma_y m, sigma_theta rad)."""
        self.set_map(grid)
        s = (spread, spread, spread) if isinstance(spread, int | float) else spread
        n = self.config.particles
        self.particles = np.column_stack(
            [
                pose.x + self.rng.normal(0.0, s[0], n),
                pose.y + self.rng.normal(0.0, s[1], n),
                normalize_angles(pose.theta + self.rng.normal(0.0, s[2], n)),
            ]
        )
        self.weights = np.full(n, 1.0 / n)
        self._last_odom = None
        self._pending = Pose2()
        self._moved_m = self._turned_rad = 0.0

    # --- filter steps -------------------------------------------------------------------
    def predict(self, odom_delta: Pose2) -> None:
        """Move every particle by a noisy ``odom_delta`` (base frame, ``T_prev_now``).

        Probabilistic Robotics table 5.6 (sample_motion_model_odometry); driving backwards
        is handled by flipping the first rotation by pi and negating the translation.
        """
        if len(self.particles) == 0:
            raise PerceptionError("MonteCarloLocalizer.predict called before reset")
        a1, a2, a3, a4 = self.config.alpha_motion
        dx, dy, dth = odom_delta.x, odom_delta.y, odom_delta.theta
        trans = math.hypot(dx, dy)
        rot1 = math.atan2(dy, dx) if trans > 1e-4 else 0.0
        if abs(rot1) > math.pi / 2:  # reversing
            rot1 = normalize_angle(rot1 - math.pi)
            trans = -trans
        rot2 = normalize_angle(dth - rot1)
        n = len(self.particles)
        r = self.rng
        sd_r1 = math.sqrt(a1 * rot1**2 + a2 * trans**2)
        sd_t = math.sqrt(a3 * trans**2 + a4 * (rot1**2 + rot2**2))
        sd_r2 = math.sqrt(a1 * rot2**2 + a2 * trans**2)
        h1 = rot1 - r.normal(0.0, sd_r1, n) if sd_r1 > 0 else np.full(n, rot1)
        ht = trans - r.normal(0.0, sd_t, n) if sd_t > 0 else np.full(n, trans)
        h2 = rot2 - r.normal(0.0, sd_r2, n) if sd_r2 > 0 else np.full(n, rot2)
        p = self.particles
        th = p[:, 2] + h1
        p[:, 0] += ht * np.cos(th)
        p[:, 1] += ht * np.sin(th)
        p[:, 2] = normalize_angles(th + h2)

    def log_likelihood(self, beams: Beams) -> NDArray[np.float64]:
        """(N,) log p(beams | particle) (eq. 2 of the paper, beams independent)."""
        if self.grid is None or self._occ is None:
            raise PerceptionError("MonteCarloLocalizer has no map (call reset)")
        cfg = self.config
        if len(beams) == 0:
            return np.zeros(len(self.particles))
        r_max = float(beams.ranges_m.max()) + 1.0
        z_rand = cfg.z_rand / r_max
        cutoff = 4.0 * cfg.sigma_hit_m
        g = self.grid
        args = (
            g.resolution_m,
            float(g.origin_xy[0]),
            float(g.origin_xy[1]),
            np.ascontiguousarray(self.particles),
            beams.angles_rad,
            beams.ranges_m,
            beams.kinds,
            cfg.sigma_hit_m,
            cfg.z_hit,
            z_rand,
            cutoff,
        )
        assert self._dist is not None
        kernel = _field_loglik if cfg.model == "likelihood_field" else _raycast_loglik
        loglik: NDArray[np.float64] = kernel(self._dist, *args)
        return loglik

    def correct(self, obs: Observation) -> bool:
        """Weight the particles by ``obs`` (its cloud and/or scan); resample by ESS.

        :returns: False when the observation has no usable beam (nothing changes).
        """
        beams = sample_beams(self.config, self.rng, obs.cloud_base, obs.scan)
        return self.correct_beams(beams)

    def correct_beams(self, beams: Beams) -> bool:
        if len(beams) == 0:
            return False
        self.apply_log_likelihood(self.log_likelihood(beams) * self.config.likelihood_exponent)
        return True

    def apply_log_likelihood(self, ll: NDArray[np.float64]) -> None:
        """Weight the particles by ``exp(ll)`` (N,) and resample when the effective sample
        size drops below ``resample_ess_fraction`` (low variance); `_reindex` lets a
        subclass carry more state per particle through the resampling."""
        logw = np.log(np.maximum(self.weights, 1e-300)) + ll
        logw -= logw.max()
        w = np.exp(logw)
        total = w.sum()
        if not np.isfinite(total) or total <= 0:
            w = np.full(len(w), 1.0 / len(w))
        else:
            w /= total
        self.weights = w
        self.updates += 1
        ess = 1.0 / float((w**2).sum())
        if ess < self.config.resample_ess_fraction * len(w):
            idx = low_variance_resample(w, self.rng)
            self.particles = self.particles[idx]
            self._reindex(idx)
            self.weights = np.full(len(w), 1.0 / len(w))
            self.resamples += 1

    def _reindex(self, idx: NDArray[np.int64]) -> None:
        """Resampling picked particles ``idx``: nothing more to carry in the planar filter."""

    def _take(self, obs: Observation) -> bool:
        """Accumulate the odometry since the last tick, keep the newest scan and cloud;
        True when a correction is due (moved or turned enough, with data to weigh)."""
        odom = obs.T_odom_base
        if self._last_odom is not None:
            delta = self._last_odom.between(odom)
            self._pending = self._pending @ delta
            self._moved_m += math.hypot(delta.x, delta.y)
            self._turned_rad += abs(delta.theta)
        self._last_odom = odom
        if obs.scan is not None:
            self._scan = obs.scan
        if obs.cloud_base is not None:
            self._cloud = obs.cloud_base
        cfg = self.config
        return (
            self._moved_m >= cfg.update_min_distance_m
            or self._turned_rad >= cfg.update_min_angle_rad
        ) and (self._scan is not None or self._cloud is not None)

    def step(self, obs: Observation) -> Pose2:
        """One tick: predict from the odometry change since the last tick; correct once the
        robot moved ``update_min_distance_m`` / turned ``update_min_angle_rad`` since the last
        correction and a scan or cloud has arrived. Returns :meth:`estimate`."""
        cfg = self.config
        if self._take(obs):
            self.predict(self._pending)
            self._pending = Pose2()
            self._moved_m = self._turned_rad = 0.0
            beams = sample_beams(cfg, self.rng, self._cloud, self._scan)
            self._scan = None
            self._cloud = None
            self.correct_beams(beams)
        return self.estimate()

    # --- outputs ------------------------------------------------------------------------
    def estimate(self) -> Pose2:
        """Weighted mean pose (circular mean of the headings), including pending odometry."""
        if len(self.particles) == 0:
            raise PerceptionError("MonteCarloLocalizer.estimate called before reset")
        w = self.weights
        p = self.particles
        th = math.atan2(float((w * np.sin(p[:, 2])).sum()), float((w * np.cos(p[:, 2])).sum()))
        mean = Pose2(float((w * p[:, 0]).sum()), float((w * p[:, 1]).sum()), th)
        return mean @ self._pending

    def covariance(self) -> NDArray[np.float64]:
        """(3, 3) weighted covariance of (x, y, theta), heading residuals wrapped."""
        e = self.estimate()
        d = self.particles - np.array([e.x, e.y, e.theta])
        d[:, 2] = normalize_angles(d[:, 2])
        cov: NDArray[np.float64] = (self.weights[:, None] * d).T @ d
        return cov

    @property
    def n_eff(self) -> float:
        return 1.0 / float((self.weights**2).sum()) if len(self.weights) else 0.0

    def summary(self) -> dict[str, Any]:
        cov = self.covariance()
        return {
            "updates": self.updates,
            "resamples": self.resamples,
            "n_eff": self.n_eff,
            "sigma_xy_m": math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)),
        }
