"""Statistical map consistency test (Mazuran et al. 2014, "Consist"), full and path-local.

Homing paper III-A (the test) and III-B (restricted to the scans along the way home);
DESIGN.md "Map consistency test". Steps, each citing where it comes from:

1. Free-space polygon per scan (Consist's rule): viewpoint + beam endpoints in bearing order;
   beams without a return (invalid in ``LaserScan.valid_mask()``: CARMEN's 81.9 m / saturation
   marker / 0 / NaN) are skipped so the polygon cuts straight across them; real readings
   longer than ``max_range_m`` are clamped to it (and then do not count as occluding points).
2. Inconsistency distance d(p) of an endpoint p of scan A inside B's polygon: distance from p
   to B's boundary (the two viewpoint rays count as edges); pooled over A-in-B and B-in-A.
3. Pairs: bounding boxes overlap and >= ``min_occluding_points`` occluding points; the
   ``outliers_dropped`` largest d are dropped; the pair statistic is the mean of the rest.
4. Per-scan noise (mu, sigma^2) from the "incremental" map (scans at their odometry poses),
   over the neighbours in the window [i - W, i + W): sigma^2 = max of the pairs' sample
   variances, mu = max over pairs of (mean - z_{1-noise_alpha} * sqrt(sigma^2 / n)), both
   floored by the half-normal prior with s^2 = ``prior_variance_m2`` (Consist's
   HypothesisTester, incremental parameters).
5. Pairwise z-test (homing III-A): z = (mean d - mu) / sqrt(sigma^2 / n) with (mu, sigma^2)
   of whichever scan of the pair has the larger mu + 3 sigma; the pair fails if
   z > Phi^-1(1 - alpha).
6. Cascaded binomial test per scan (homing paper eq. 1): r tested pairs, k failed; the scan
   is inconsistent if k > xi_hat(r), xi_hat = min{xi : P(Binom(r, p) > xi) <= alpha'}.

Scans are first subsampled (``subsample_distance_m`` / ``subsample_angle_rad`` on the map
poses). With ``path_xy`` only the scans whose viewpoint lies within
``path_margin_factor * max_range_m`` of the path are tested (homing paper III-B); their noise
parameters still come from their trajectory neighbours.

The heavy loops are numba kernels: the noise estimate's window pairs in
:mod:`._pair_kernel` (pair by pair), the pairwise stage's bounds in :mod:`._sweep` (polygon
by polygon over one grid of all points), the pairs that stay undecided back in the pair
kernel; both find d(p) with the one boundary walk of :mod:`._geometry`. Pairs that clearly pass (or, in the noise
estimate, clearly stay under the prior) are decided from upper bounds of d(p) without the
exact distances; every figure of the result is the same as with the exact statistics of all
pairs (see the kernel modules).

Modules: :mod:`.statistics` (half-normal moments, z-test, binomial cut-off),
:mod:`.selection` (subsampling, path-local selection), :mod:`.polygons` (free-space polygons),
:mod:`.pairs` (the pairwise stage), :mod:`.noise` (per-scan noise and its cache),
:mod:`.check` (:func:`check_consistency` and its result) and :mod:`.footprint` (Ariadne's
addition for the path-local check of a mission: the map against the robot's own
trajectory, no obstacle where the robot was).
"""

from perception.consistency.check import (
    ConsistencyResult,
    ScanStatistics,
    check_consistency,
    warmup,
)
from perception.consistency.footprint import FootprintResult, footprint_test
from perception.consistency.noise import NoiseCache, estimate_noise
from perception.consistency.pairs import (
    MODE_EXACT,
    MODE_NOISE,
    MODE_TEST,
    PairStatistics,
    pair_statistics,
)
from perception.consistency.polygons import (
    LocalPolygon,
    PlacedPolygons,
    PolygonCache,
    bbox_overlap_pairs,
    local_arrays,
    place_polygons,
    scan_polygon,
)
from perception.consistency.selection import distance_to_path, subsample_indices
from perception.consistency.statistics import (
    binomial_cutoff,
    binomial_cutoffs,
    half_normal_moments,
    z_statistic,
    z_threshold,
)

__all__ = [
    "MODE_EXACT",
    "MODE_NOISE",
    "MODE_TEST",
    "ConsistencyResult",
    "FootprintResult",
    "LocalPolygon",
    "NoiseCache",
    "PairStatistics",
    "PlacedPolygons",
    "PolygonCache",
    "ScanStatistics",
    "bbox_overlap_pairs",
    "binomial_cutoff",
    "binomial_cutoffs",
    "check_consistency",
    "distance_to_path",
    "estimate_noise",
    "footprint_test",
    "half_normal_moments",
    "local_arrays",
    "pair_statistics",
    "place_polygons",
    "scan_polygon",
    "subsample_indices",
    "warmup",
    "z_statistic",
    "z_threshold",
]
