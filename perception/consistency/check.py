"""The consistency test itself (module docstring of :mod:`perception.consistency`): scan
selection, noise, pairwise z-tests and the cascaded binomial test per scan, and its result."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.config import ConsistencyConfig
from perception.consistency.noise import NoiseCache, cached_noise, estimate_noise
from perception.consistency.pairs import MODE_TEST, bounded_test_statistics, pair_statistics
from perception.consistency.polygons import (
    PolygonCache,
    bbox_overlap_pairs,
    place_polygons,
    scan_polygon,
)
from perception.consistency.selection import distance_to_path, subsample_indices
from perception.consistency.statistics import binomial_cutoffs, z_threshold
from perception.errors import InputError
from perception.geometry import FloatArray
from perception.observation import LaserScan
from perception.warmup import Warmup

log = logging.getLogger(__name__)


@dataclass(slots=True)
class ScanStatistics:
    """Per tested scan: id, noise (mu m, sigma^2 m^2), pairs tested r, failed k, cut-off xi."""

    ids: list[int]
    noise_mean_m: FloatArray
    noise_var_m2: FloatArray
    pairs: np.ndarray
    failed: np.ndarray
    cutoff: np.ndarray


@dataclass(slots=True)
class ConsistencyResult:
    """Outcome of :func:`check_consistency`.

    :param consistent: no tested scan failed the cascaded test.
    :param scans: number of scans tested (after subsampling and path selection).
    :param pairs_tested: pairs with enough occluding points.
    :param pairs_failed: of those, pairs failing the z-test.
    :param inconsistent_scans: ids of the scans failing the cascaded test.
    :param path_xy: (M, 2) the path the test was restricted to, or None (full test).
    :param time_s: wall time of the test itself (polygons, noise estimate, pairwise stage,
        cascade), excluding parsing and subsampling.
    :param cpu_time_s: process CPU time of the same (robust to a loaded machine).
    :param tested_ids: ids of the tested scans.
    :param unusable_scans: ids of scans skipped as unusable (non-finite pose, fewer than two
        valid beams: all no-return, all NaN ...).
    :param candidate_pairs: pairs whose bounding boxes overlap.
    :param failed_pairs: (F, 2) ids of the failed pairs.
    :param scan_stats: per-scan statistics of the tested scans.
    """

    consistent: bool
    scans: int
    pairs_tested: int
    pairs_failed: int
    inconsistent_scans: list[int]
    path_xy: FloatArray | None
    time_s: float
    tested_ids: list[int] = field(default_factory=list)
    unusable_scans: list[int] = field(default_factory=list)
    candidate_pairs: int = 0
    failed_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    scan_stats: ScanStatistics | None = None
    cpu_time_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-pair arrays)."""
        return {
            "consistent": self.consistent,
            "scans": self.scans,
            "pairs_tested": self.pairs_tested,
            "pairs_failed": self.pairs_failed,
            "inconsistent_scans": list(self.inconsistent_scans),
            "time_s": self.time_s,
            "cpu_time_s": self.cpu_time_s,
            "candidate_pairs": self.candidate_pairs,
            "unusable_scans": list(self.unusable_scans),
            "path_xy": None if self.path_xy is None else np.asarray(self.path_xy).tolist(),
        }


def _load_kernels() -> None:
    scan = LaserScan(np.array([-0.5, 0.0, 0.5]), np.array([1.0, 1.0, 1.0]), 0.01, 10.0)
    poly = scan_polygon(scan, 5.0)
    assert poly is not None
    placed = place_polygons([poly, poly], np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    PolygonCache([scan, scan], np.arange(2), 5.0).placed(np.arange(2), np.zeros((2, 3)))
    pair_statistics(placed, np.array([0]), np.array([1]), 1, 1)
    pair_statistics(
        placed, np.array([0]), np.array([1]), 1, 1, MODE_TEST, np.ones(1), np.ones(1), (2.0,)
    )
    bounded_test_statistics(
        placed, np.array([0]), np.array([1]), np.ones(1), np.ones(1), 2.0, ConsistencyConfig()
    )
    binomial_cutoffs(np.array([3]), 0.015, 0.01)


#: Load the compiled kernels (numba cache) once, outside any timing: ``warmup()`` waits
#: for them, ``warmup.start()`` loads them in the background (a leaf's setup).
warmup = Warmup(_load_kernels)


def check_consistency(
    poses_map: FloatArray,
    scans: Sequence[LaserScan],
    poses_odom: FloatArray | None,
    config: ConsistencyConfig,
    path_xy: FloatArray | None = None,
    ids: Sequence[int] | None = None,
    noise_cache: NoiseCache | None = None,
    cancel: Callable[[], None] | None = None,
    heights_m: FloatArray | None = None,
) -> ConsistencyResult:
    """Test the map made of ``scans`` at ``poses_map`` for consistency (module docstring).

    :param poses_map: (N, 3) laser poses ``[x, y, theta]`` in the map frame, trajectory order.
    :param scans: N scans in the laser frame.
    :param poses_odom: (N, 3) the same scans' laser poses by odometry alone (the incremental
        map for the noise estimate); None uses ``poses_map`` (weaker: the noise estimate
        then absorbs map errors).
    :param config: parameters (defaults are Consist's).
    :param path_xy: (M, 2) path in the map frame; only scans within
        ``path_margin_factor * max_range_m`` of it are tested (homing paper III-B).
    :param ids: N ids reported in the result (default: indices 0..N-1).
    :param noise_cache: re-use per-scan noise parameters between calls (ids must then
        identify scans for good, e.g. keyframe ids).
    :param cancel: called between the test's stages; it raises to stop a test nobody waits
        for any more (a pre-empted leaf's job: `behaviors.jobs.CancelToken.check`).
    :param heights_m: (N,) the scans' heights in the map frame (a robot on levels): the
        test stays 2D per level, only scans within ``config.level_band_m`` in height form
        pairs, so a gallery's walls are never tested against the corridor below; ``None``:
        one level.
    :raises InputError: inconsistent lengths or shapes.
    """
    warmup()  # the kernels (a leaf's setup may be loading them in the background)
    n = len(scans)
    pm = np.asarray(poses_map, dtype=np.float64)
    if pm.shape != (n, 3):
        raise InputError(f"poses_map has shape {pm.shape}, expected ({n}, 3) for {n} scans")
    po = pm if poses_odom is None else np.asarray(poses_odom, dtype=np.float64)
    if po.shape != (n, 3):
        raise InputError(f"poses_odom has shape {po.shape}, expected ({n}, 3) for {n} scans")
    hz = None if heights_m is None else np.asarray(heights_m, dtype=np.float64).reshape(-1)
    if hz is not None and hz.shape != (n,):
        raise InputError(f"heights_m has shape {hz.shape}, expected ({n},) for {n} scans")
    id_list = list(range(n)) if ids is None else [int(i) for i in ids]
    if len(id_list) != n:
        raise InputError(f"{len(id_list)} ids for {n} scans")
    path = None if path_xy is None else np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)

    warmup()  # first call of a process: kernels loaded here, not inside time_s
    # usable scans (finite poses, >= 2 valid beams), then the subsampled sequence
    finite = np.asarray(np.isfinite(pm).all(axis=1) & np.isfinite(po).all(axis=1))
    usable = [
        k
        for k in range(n)
        if finite[k]
        and np.count_nonzero(scans[k].valid_mask() & np.isfinite(scans[k].angles_rad)) >= 2
    ]
    usable_set = set(usable)
    unusable = [id_list[k] for k in range(n) if k not in usable_set]
    if unusable:
        # not a fault of the data: a scan in open space with nothing in range has no
        # polygon to test (a mission's periodic check met the same ones every 20 s, each
        # time a warning); the result lists them (`unusable_scans`), `ariadne check` says so
        log.info(
            "consistency: %d of %d scans skipped (fewer than 2 returns in range, or a"
            " non-finite pose)",
            len(unusable),
            n,
        )
    if usable:
        keep = subsample_indices(
            pm[usable], config.subsample_distance_m, config.subsample_angle_rad
        )
        seq = np.asarray(usable, dtype=np.int64)[keep]
    else:
        seq = np.zeros(0, dtype=np.int64)

    t1 = time.perf_counter()
    c1 = time.process_time()
    if path is not None and len(seq):
        margin = config.path_margin_factor * config.max_range_m
        targets = np.flatnonzero(distance_to_path(pm[seq, :2], path) <= margin)
    else:
        targets = np.arange(len(seq))
    tested_ids = [id_list[int(seq[t])] for t in targets]
    if len(targets) == 0:
        return ConsistencyResult(
            True, 0, 0, 0, [], path, time.perf_counter() - t1, tested_ids, unusable
        )
    kept = None if noise_cache is None else noise_cache.polygons
    polys = PolygonCache(scans, seq, config.max_range_m, id_list, kept)

    if cancel is not None:
        cancel()
    if noise_cache is None:
        mu, var = estimate_noise(polys, po[seq], targets, config)
    else:
        mu, var = cached_noise(noise_cache, polys, po[seq], seq, targets, id_list, config)
    if cancel is not None:
        cancel()

    # the sweep needs no raster; the few pairs it leaves undecided do without
    placed = polys.placed(targets, pm[seq[targets]], prefilters=False)
    pi, pj = bbox_overlap_pairs(placed.bbox)
    if hz is not None:
        h_t = hz[seq[targets]]
        same_level = np.abs(h_t[pi] - h_t[pj]) <= config.level_band_m
        pi, pj = pi[same_level], pj[same_level]
    # the scan with the larger mu + 3 sigma sets the pair's null distribution (Consist)
    score = mu + 3.0 * np.sqrt(var)
    use_j = score[pj] > score[pi]
    mu_p = np.where(use_j, mu[pj], mu[pi])
    var_p = np.where(use_j, var[pj], var[pi])
    zth = z_threshold(config.alpha)
    # MODE_TEST: pairs whose upper-bound mean stays clearly under the cut-off pass without
    # the exact distances; the others get them and the z-test below
    count, mean_drop, n_drop, exact = bounded_test_statistics(
        placed, pi, pj, mu_p, var_p, zth, config
    )
    tested = count >= config.min_occluding_points
    pi, pj, mean_drop, n_drop = pi[tested], pj[tested], mean_drop[tested], n_drop[tested]
    mu_p, var_p, exact = mu_p[tested], var_p[tested], exact[tested]
    z = np.full(len(pi), -np.inf)
    has = (n_drop > 0) & (exact != 0)
    z[has] = (mean_drop[has] - mu_p[has]) / np.sqrt(var_p[has] / n_drop[has])  # homing III-A
    failed = z > zth
    m = len(targets)
    r = np.bincount(pi, minlength=m) + np.bincount(pj, minlength=m)
    k = np.bincount(pi[failed], minlength=m) + np.bincount(pj[failed], minlength=m)
    xi = binomial_cutoffs(r, config.binomial_p, config.alpha_prime)
    bad = (r > 0) & (k > xi)  # homing paper eq. 1: more failures than xi_hat
    elapsed = time.perf_counter() - t1
    cpu = time.process_time() - c1
    bad_ids = [tested_ids[t] for t in np.flatnonzero(bad)]
    tid = np.asarray(tested_ids, dtype=np.int64)
    fp = np.column_stack([tid[pi[failed]], tid[pj[failed]]]).reshape(-1, 2)
    return ConsistencyResult(
        consistent=not bad_ids,
        scans=m,
        pairs_tested=int(tested.sum()),
        pairs_failed=int(failed.sum()),
        inconsistent_scans=bad_ids,
        path_xy=path,
        time_s=elapsed,
        cpu_time_s=cpu,
        tested_ids=tested_ids,
        unusable_scans=unusable,
        candidate_pairs=len(count),
        failed_pairs=fp,
        scan_stats=ScanStatistics(tested_ids, mu, var, r, k, xi),
    )
