"""Parameter models of the perception algorithms.

Each model is one concern; `mission.config.AriadneConfig` composes them under one root.
They live here (not in `mission`) so a researcher can call the algorithms with typed
parameters without the executive. Every model forbids unknown keys.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class StrictModel(BaseModel):
    """Base for all configuration models: unknown keys are errors, assignment is validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class TransientFilterConfig(StrictModel):
    """Offline removal of transient (dynamic) scan points: "seen through" evidence.

    Free-space carving of dynamic objects (Hähnel et al. 2003, "Map building with mobile
    robots in dynamic environments": beams that pass through a point are evidence that it
    was dynamic): an endpoint of scan k is transient when at least ``min_see_through_scans`` scans
    taken more than ``min_separation_s`` away from k see *through* it (their beam towards it
    reads longer than its distance + ``see_through_margin_m``), no endpoint of another time
    lies within ``confirm_radius_m`` of it, and it lies in a run of beam-adjacent such
    endpoints at most ``max_run_length_m`` long (a person, not a wall). Used by
    :func:`perception.offline_slam.build_map_from_log` only, never on a live mission.
    """

    enabled: bool = Field(True, description="apply the filter in offline map building")
    min_separation_s: float = Field(
        30.0, ge=0, description="evidence only from scans taken more than this apart"
    )
    see_through_margin_m: float = Field(
        0.3, ge=0, description="a beam sees through a point if its range exceeds d + this"
    )
    min_see_through_scans: int = Field(3, ge=1, description="scans seeing through a point")
    confirm_radius_m: float = Field(
        0.2, gt=0, description="an other-time endpoint this close confirms a point (kept)"
    )
    max_range_m: float = Field(
        8.0, gt=0, description="points and beams beyond this are not used (Consist's range)"
    )
    max_run_length_m: float = Field(
        0.8, gt=0, description="runs of transient candidates longer than this are kept"
    )
    max_beam_gap: int = Field(
        2, ge=1, description="candidates this many beams apart or less form one run"
    )


class MappingConfig(StrictModel):
    """Keyframes, virtual scans and occupancy maps (homing paper III-B; depth-camera III-A/B)."""

    keyframe_distance_m: float = Field(0.25, gt=0, description="new keyframe after this travel")
    keyframe_angle_rad: float = Field(math.radians(10.0), gt=0, description="or this rotation")
    keyframe_cloud_wait_s: float = Field(
        1.0, ge=0, description="wait up to this long for a depth frame once a keyframe is due"
    )
    keyframe_cloud_voxel_m: float | None = Field(
        None,
        ge=0,
        description="keyframe clouds are stored voxel-downsampled to this, m (compressed PCD;"
        " null: the registration voxel, what the rewind aligns; 0: full clouds)",
    )
    grid_resolution_m: float = Field(0.05, gt=0, description="2D occupancy cell size")
    grid_max_range_m: float = Field(
        8.0, gt=0, description="ranges beyond this only trace free space up to it"
    )
    grid_rebuild_threshold_m: float = Field(
        0.03, ge=0, description="rebuild the grid when a keyframe moved more than this"
    )
    log_odds_hit: float = Field(0.85, gt=0)
    log_odds_miss: float = Field(-0.4, lt=0)
    log_odds_min: float = Field(-2.0, lt=0)
    log_odds_max: float = Field(3.5, gt=0)
    scan_height_m: float = Field(
        0.30, description="height of the virtual scan line above the floor"
    )
    scan_band_m: float = Field(0.05, gt=0, description="half-width of the virtual scan band")
    virtual_scan_bins: int = Field(180, ge=8, description="bearing bins of a virtual scan")
    virtual_scan_fov_rad: float = Field(
        math.pi / 2, gt=0, le=2 * math.pi, description="bins span [-fov/2, fov/2] (III-B)"
    )
    virtual_scan_max_range_m: float = Field(4.5, gt=0)
    octomap_resolution_m: float = Field(0.1, gt=0, description="voxel size (cost ~ 1/res)")
    octomap_max_range_m: float = Field(4.5, gt=0, description="rays longer than this are cut")
    octomap_prob_hit: float = Field(0.7, gt=0.5, lt=1, description="P(n|z) of an endpoint")
    octomap_prob_miss: float = Field(0.4, gt=0, lt=0.5, description="P(n|z) along a beam")
    octomap_clamp_min: float = Field(0.12, gt=0, lt=0.5, description="clamping probability")
    octomap_clamp_max: float = Field(0.97, gt=0.5, lt=1, description="clamping probability")
    robot_height_m: float = Field(
        0.5, gt=0, description="obstacles below this height block the robot"
    )
    floor_normal_min_z: float = Field(0.85, ge=0, le=1, description="|n_z| above this is floor")
    floor_height_max_m: float = Field(0.08, description="floor points lie below this height")
    normal_radius_m: float = Field(0.15, gt=0, description="neighbourhood of normal estimation")
    use_octomap: bool = True
    octomap_band_only: bool = Field(
        True,
        description="rays to points above the robot's height band end one voxel layer above it:"
        " the flat world's 2D obstacles read the band alone (issue 19 speed)",
    )
    octomap_band_block_max_mb: float = Field(
        256.0,
        gt=0,
        description="a band-only map keeps its voxels in a dense block over the explored"
        " area (8 B a voxel: 40 m x 30 m at 0.1 m ~8 MB); a block that would grow past this"
        " hands its voxels to OctoMap's sparse tree, which the map continues in (the same"
        " voxels; slower insertion): a mine hundreds of metres across stays within memory",
    )
    levels: Literal["auto", "on", "off"] = Field(
        "auto",
        description="multi-level mapping (3D map projected at the robot's level, 6D keyframes);"
        " auto: on when the odometry is 3D",
    )
    step_height_m: float = Field(
        0.1, gt=0, description="neighbouring floors closer than this in height are one level"
    )
    max_incline_deg: float = Field(20.0, gt=0, lt=90, description="steeper floors are blocked")
    obstacle_clearance_m: float = Field(
        0.12, ge=0, description="voxels up to this above the floor belong to it (levels)"
    )
    start_floor_radius_m: float = Field(
        1.0, ge=0, description="the floor is known this far around the start (levels)"
    )
    floor_gap_m: float = Field(
        0.7,
        ge=0,
        description="unseen gaps up to this between floors of one level are floor (levels):"
        " the cameras' blind zone in front of the robot",
    )
    transients: TransientFilterConfig = Field(
        default_factory=TransientFilterConfig,
        description="offline map building (`ariadne map build`) only: transient points",
    )


class SlamConfig(StrictModel):
    """Pose-graph SLAM with GTSAM (homing paper IV)."""

    frontend: Literal["graph_slam", "map_matching", "odometry"] = "graph_slam"
    scan_source: Literal["auto", "lidar", "virtual"] = Field(
        "auto", description="scan for matching: auto = lidar when present, else virtual scan"
    )
    scan_matching: bool = True
    scan_voxel_m: float = Field(0.05, gt=0, description="scan points thinned to this grid")
    scan_match_max_correspondence_m: float = Field(0.3, gt=0)
    scan_match_iterations: int = Field(20, ge=1)
    scan_match_min_fitness: float = Field(0.5, ge=0, le=1)
    scan_match_max_rmse_m: float = Field(0.08, gt=0)
    scan_match_inlier_m: float = Field(0.1, gt=0, description="fitness counts points this close")
    scan_match_point_sigma_m: float = Field(
        0.05, gt=0, description="per-point noise of the information matrix"
    )
    scan_match_max_correction_m: float = Field(0.5, gt=0, description="vs odometry, per edge")
    scan_match_max_correction_rad: float = Field(math.radians(15.0), gt=0)
    scan_match_search_xy_m: float = Field(
        0.3, ge=0, description="correlative search window when ICP from odometry fails"
    )
    scan_match_search_theta_rad: float = Field(math.radians(15.0), ge=0)
    scan_match_search_step_factor: float = Field(
        2.0, ge=0, description="search window grows by this factor of the odometry step"
    )
    scan_match_search_turn_factor: float = Field(
        0.5,
        ge=0,
        description="search window in rotation grows by this fraction of the odometry turn",
    )
    scan_match_confident_fitness: float = Field(
        0.7,
        ge=0,
        le=1,
        description="an accepted ICP match holding less of the scan is checked by the search too",
    )
    scan_match_max_ambiguity: float = Field(
        0.9, gt=0, le=1, description="corrections past the bound: max second / best peak"
    )
    local_map_keyframes: int = Field(8, ge=1, description="scans matched against, odometry edges")
    revisit_skip: bool = Field(
        True,
        description="no keyframe where the graph already holds the place: the scan is"
        " localized against the older nodes there instead (a graph the size of the place,"
        " not of the run; sonar mapping paper 3.2); the rewind drives"
        " WorldModel.rewind_keyframes, continuous across the stretches localized",
    )
    revisit_min_keyframes: int = Field(
        1000,
        ge=0,
        description="the revisit rule applies once the graph holds this many keyframes:"
        " below it every keyframe is kept (a graph this size costs little, and homing on it"
        " is what the acceptance sweeps measured); an hour in the same corridors stops"
        " growing the graph here",
    )
    revisit_min_path_m: float = Field(
        8.0, gt=0, description="nodes made less than this much driving ago are not a revisit"
    )
    revisit_radius_m: float = Field(
        1.0, gt=0, description="older nodes within this of the pose make a place 'held'"
    )
    revisit_min_fitness: float = Field(
        0.9, gt=0, le=1, description="fraction of the scan on the held map to skip a keyframe"
    )
    revisit_retry_m: float = Field(
        1.0,
        ge=0,
        description="after a localization in a held place failed, none is tried again until"
        " the robot is this far from where it failed (a keyframe is made meanwhile; FR079:"
        " 199 of 213 attempts within 1 m of a failed one failed too); 0: every keyframe",
    )
    revisit_check_radius_m: float = Field(
        4.0, gt=0, description="older nodes within this are the map the scan must not contradict"
    )
    revisit_check_range_m: float = Field(
        8.0, gt=0, description="mapped points farther than this from the scan are not checked"
    )
    revisit_max_see_through: float = Field(
        0.01,
        ge=0,
        le=1,
        description="fraction of the mapped points in view the scan may see through (>= 5)",
    )
    loop_closure: bool = True
    loop_closure_every: int = Field(2, ge=1, description="try loop closures every n keyframes")
    loop_closure_max_candidates: int = Field(4, ge=1)
    loop_closure_radius_m: float = Field(2.0, gt=0)
    loop_closure_drift_fraction: float = Field(
        0.03, ge=0, description="candidate radius grows by this fraction of the path between"
    )
    loop_closure_max_radius_m: float = Field(6.0, gt=0, description="cap of the grown radius")
    loop_closure_min_separation: int = Field(30, ge=1, description="keyframes to skip back")
    loop_closure_max_dz_m: float = Field(
        0.5, gt=0, description="keyframes further apart in height are never closed (levels)"
    )
    loop_closure_min_fitness: float = Field(0.5, ge=0, le=1)
    loop_closure_max_rmse_m: float = Field(0.08, gt=0)
    loop_closure_min_eigenvalue: float = Field(
        200.0, ge=0, description="smallest eigenvalue of the translational information, 1/m^2"
    )
    loop_closure_search_xy_m: float = Field(1.0, ge=0, description="correlative search window")
    loop_closure_search_theta_rad: float = Field(math.radians(20.0), ge=0)
    loop_closure_max_ambiguity: float = Field(
        0.9, gt=0, le=1, description="wide searches: max second-best / best correlative peak"
    )
    loop_closure_sigma_xy_m: float = Field(0.05, gt=0)
    loop_closure_sigma_theta_rad: float = Field(0.02, gt=0)
    loop_closure_window: int = Field(5, ge=0, description="+-neighbours in a loop local map")
    robust_kernel: Literal["cauchy", "huber", "none"] = "cauchy"
    robust_kernel_scale: float = Field(1.0, gt=0, description="in units of sigma")
    odometry_sigma_xy_m: float = Field(0.05, gt=0)
    odometry_sigma_theta_rad: float = Field(0.02, gt=0)
    false_loop_closure_sigma_m: float = Field(
        0.005, gt=0, description="noise of an injected wrong constraint (strong on purpose)"
    )
    optimizer: Literal["lm", "isam2"] = "isam2"
    lm_max_iterations: int = Field(50, ge=1, description="batch Levenberg-Marquardt bound")
    lm_relative_error_tol: float = Field(
        1e-6, gt=0, description="LM stops when an iteration improves the error by less"
    )
    isam2_relinearize_threshold: float = Field(0.01, gt=0)
    isam2_relinearize_skip: int = Field(
        10,
        ge=1,
        description="iSAM2 checks for nodes to relinearize every n-th update (GTSAM's default;"
        " Kaess et al. 2012, sec. 5): checked on every update, a loop closure relinearized"
        " most of the loop on each of its updates (FR079: 1,000-6,000 nodes per tenth of the"
        " log); the final batch optimisation starts from the estimate either way",
    )
    loop_closure_max_searches: int = Field(
        1,
        ge=0,
        description="correlative searches per keyframe's loop-closure candidates, at most"
        " (the nearest relative to their drift radius first; the others by ICP from the"
        " estimate)",
    )
    loop_closure_retry_fitness: float = Field(
        0.35,
        ge=0,
        le=1,
        description="a loop-closure verification that held less than this fraction of the"
        " scan is not repeated for the pairs sharing most of its local maps (the next"
        " keyframes' candidates near the same node) while their estimate stands; 0: always"
        " verified",
    )
    loop_closure_max_accepted: int = Field(
        1,
        ge=1,
        description="loop closures accepted per keyframe, at most: the candidates left are"
        " tried again from the next keyframes",
    )
    loop_closure_batch_keyframes: int = Field(
        10,
        ge=0,
        description="loop closures the estimate already satisfies (within robust_kernel_scale"
        " sigma) wait, with the keyframes after them, for one iSAM2 update within this many"
        " keyframes (an update holding a closure re-eliminates the loop; Kaess et al. 2012);"
        " 0: each closure's keyframe is updated at once",
    )
    max_update_jump_m: float = Field(
        25.0,
        gt=0,
        description="an update moving a node farther than this has diverged (contained as a"
        " solver failure)",
    )
    containment_max_attempts: int = Field(
        6, ge=1, description="factors dropped or replaced, at most, to recover from a failure"
    )


class ConsistencyConfig(StrictModel):
    """Mazuran et al. 2014 consistency test; defaults are those of the authors' "Consist" code."""

    alpha: float = Field(0.01, gt=0, lt=1, description="pairwise test significance")
    binomial_p: float = Field(0.015, gt=0, lt=1, description="Bernoulli rate of the cascade")
    alpha_prime: float = Field(0.01, gt=0, lt=1, description="cascaded test significance")
    min_occluding_points: int = Field(10, ge=1)
    outliers_dropped: int = Field(10, ge=0)
    noise_window: int = Field(20, ge=1, description="+-neighbours of the incremental map")
    noise_alpha: float = Field(
        0.05, gt=0, lt=1, description="significance of the incremental-map mean estimate"
    )
    prior_variance_m2: float = Field(
        0.03, gt=0, description="half-normal prior s^2 flooring the per-scan noise (Consist)"
    )
    max_range_m: float = Field(4.5, gt=0, description="ranges clamped here")
    path_margin_factor: float = Field(
        2.0, gt=0, description="scans within factor*max_range of path"
    )
    subsample_distance_m: float = Field(0.5, gt=0)
    subsample_angle_rad: float = Field(math.radians(10.0), gt=0)
    check_period_s: float = Field(20.0, gt=0, description="period of the path-local check")
    footprint_fraction: float = Field(
        0.5,
        ge=0,
        lt=1,
        description="the map is inconsistent where an obstacle cell lies closer to a keyframe"
        " pose than this fraction of the robot's physical radius (the robot was there;"
        " `perception.consistency.footprint`); 0 = pairwise test only",
    )
    level_band_m: float = Field(
        0.5,
        gt=0,
        description="scans (and keyframes, for the footprint test) further apart in height"
        " are on different levels",
    )


class RegistrationConfig(StrictModel):
    """Open3D ICP used by the rewind and loop-closure verification (homing paper III-C).

    An alignment is accepted only if every guard passes: fitness, inlier RMSE, the smallest
    eigenvalue of the point-to-plane information in the planar DOFs (x, y, yaw; a
    featureless corridor leaves one of them unconstrained) and the size of the correction
    relative to the initial (odometry) guess.
    """

    method: Literal["point_to_plane", "gicp", "point_to_point"] = "point_to_plane"
    voxel_size_m: float = Field(0.1, ge=0, description="voxel downsampling; 0 = keep all")
    normal_radius_m: float = Field(0.25, gt=0, description="normal / covariance search radius")
    normal_max_nn: int = Field(15, ge=3, description="at most this many neighbours per normal")
    max_correspondence_m: float = Field(0.25, gt=0)
    max_iterations: int = Field(20, ge=1)
    max_source_points: int = Field(
        0, ge=0, description="thin the downsampled source to this many points; 0 = all"
    )
    coarse_voxel_m: float = Field(
        0.25, ge=0, description="coarse point-to-plane pass at this voxel first; 0 = off"
    )
    coarse_max_correspondence_m: float = Field(0.6, gt=0)
    coarse_iterations: int = Field(10, ge=1)
    relative_fitness: float = Field(1e-6, ge=0, description="ICP convergence criterion")
    relative_rmse: float = Field(1e-6, ge=0, description="ICP convergence criterion")
    gicp_epsilon: float = Field(1e-3, gt=0, description="GICP covariance regulariser")
    robust_kernel: Literal["tukey", "huber", "cauchy", "none"] = "tukey"
    kernel_scale_m: float = Field(0.1, gt=0)
    min_points: int = Field(30, ge=3, description="fewer valid points: not attempted")
    min_fitness: float = Field(0.3, ge=0, le=1)
    max_rmse_m: float = Field(0.08, gt=0)
    min_information_eigenvalue: float = Field(
        0.005,
        ge=0,
        description="smallest planar (x, y, yaw) eigenvalue of the point-to-plane information"
        " per correspondence (scale-free; a corridor gives ~0.001, a room > 0.02)",
    )
    max_correction_m: float = Field(
        1.0, gt=0, description="reject larger corrections of the initial guess"
    )
    max_correction_rad: float = Field(math.radians(30.0), gt=0)
    deterministic: bool = Field(
        True,
        description="run ICP on one Open3D thread: bit-identical results run to run (its"
        " parallel sums vary in the last bits otherwise)",
    )


class LocalizationConfig(StrictModel):
    """Monte Carlo localization (depth-camera paper III-C)."""

    particles: int = Field(500, ge=10)
    beams: int = Field(100, ge=4, description="depth beams per update, half ground (III-C)")
    lidar_beams: int = Field(60, ge=0, description="lidar beams per update when a scan exists")
    sigma_hit_m: float = Field(0.1, gt=0)
    z_hit: float = Field(0.9, gt=0, le=1, description="weight of the Gaussian hit model")
    z_rand: float = Field(0.1, ge=0, le=1, description="weight of the uniform random model")
    likelihood_exponent: float = Field(
        1.0, gt=0, le=1, description="<1 flattens the product of correlated beam likelihoods"
    )
    model: Literal["raycast", "likelihood_field"] = "raycast"
    alpha_motion: tuple[float, float, float, float] = (0.05, 0.05, 0.05, 0.05)
    resample_ess_fraction: float = Field(0.5, gt=0, le=1)
    ground_height_m: float = Field(0.06, description="depth points below this are floor")
    max_point_height_m: float = Field(1.8, gt=0, description="ignore depth points above this")
    update_min_distance_m: float = Field(0.1, ge=0, description="correct after this travel")
    update_min_angle_rad: float = Field(math.radians(6.0), ge=0, description="or this turn")
    occupied_threshold: int = Field(50, ge=1, le=100)
    enabled: bool = True
    # 6D (levels, `perception.localization3d`)
    height_sigma_m: float = Field(0.05, gt=0, description="the base's height above the floor")
    imu_sigma_rad: float = Field(math.radians(0.5), gt=0, description="IMU roll and pitch")
    motion_z_sigma: float = Field(0.02, ge=0, description="height noise per metre driven")
    motion_attitude_sigma_rad: float = Field(
        math.radians(0.3), ge=0, description="roll/pitch random walk per update"
    )
    field_half_size_m: float = Field(
        8.0, gt=0, description="half side of the voxel box the beams are cast in, m"
    )
    field_half_height_m: float = Field(3.0, gt=0, description="its half height, m")


class OdometryCalibrationConfig(StrictModel):
    """Synchro-drive odometry calibration (sonar mapping paper 3.1).

    The arc curvature of a commanded straight drive is modelled as
    ``1/r = A sin(phi + B) + C`` of the drive direction ``phi`` relative to the chassis.
    """

    enabled: bool = Field(default=False, description="apply the calibration to the odometry")
    calibration_file: str | None = Field(
        default=None, description="YAML written by ariadne calibrate"
    )
    amplitude_per_m: float = Field(default=0.0, description="A of 1/r = A sin(phi + B) + C, 1/m")
    phase_rad: float = Field(default=0.0, description="B, radians")
    offset_per_m: float = Field(default=0.0, description="C, constant curvature, 1/m")
    fit_offset: bool = Field(default=True, description="fit C as well as A, B")
    method: Literal["endpoint", "heading"] = "heading"
    directions: int = Field(
        default=12, ge=3, description="drive directions of the calibration pattern"
    )
    repetitions: int = Field(default=2, ge=1, description="straight drives per direction")
    drive_length_m: float = Field(default=3.0, gt=0, description="length of one calibration drive")
    drive_speed_mps: float = Field(default=0.3, gt=0)
    turn_speed_radps: float = Field(default=0.6, gt=0)


class MapMatchingConfig(StrictModel):
    """Temporary-vs-static map matching (sonar mapping paper 3.2)."""

    resolution_m: float = Field(default=0.1, gt=0, description="cell size of both maps")
    window_m: float = Field(default=4.0, gt=0, description="travel window of the temporary map")
    match_interval_m: float = Field(
        default=0.5, gt=0, description="try a correction after this travel"
    )
    scan_min_travel_m: float = Field(
        default=0.1, ge=0, description="queue a scan after this travel"
    )
    scan_min_rotation_rad: float = Field(default=math.radians(5.0), ge=0, description="or rotation")
    max_range_m: float = Field(
        default=8.0, gt=0, description="ranges beyond this are free-space only"
    )
    search_xy_m: float = Field(default=0.6, gt=0, description="cross-correlation bound on dx, dy")
    search_xy_drift_fraction: float = Field(
        default=0.0,
        ge=0,
        description="bound grows by this * travel since the last full correction (0: fixed)",
    )
    search_xy_min_m: float = Field(
        default=0.3, gt=0, description="bound right after a correction (when growing)"
    )
    search_theta_rad: float = Field(default=math.radians(4.0), ge=0, description="bound on dtheta")
    theta_step_rad: float = Field(default=math.radians(1.0), gt=0)
    min_rotation_gain: float = Field(
        default=0.0,
        ge=0,
        description="best rotation's peak must beat dtheta = 0 by this fraction, else deferred",
    )
    feature_blur_cells: float = Field(
        default=1.0, ge=0, description="Gaussian sigma on static edges"
    )
    min_features: int = Field(default=40, ge=1, description="edge cells needed in each map")
    min_overlap_fraction: float = Field(
        default=0.3, gt=0, le=1, description="temporary edges on known static cells"
    )
    min_match_fraction: float = Field(
        default=0.3, ge=0, le=1, description="peak score / temporary edge count"
    )
    peak_fraction: float = Field(
        default=0.8, gt=0, lt=1, description="correlation cells >= this * peak form the peak"
    )
    max_spread_m: float = Field(
        default=0.15,
        gt=0,
        description="peak std-dev along an eigenvector above this: defer that axis",
    )
    correction_gain: float = Field(
        default=1.0, gt=0, le=1, description="fraction of the offset applied"
    )
    queue_falloff_m: float = Field(
        default=8.0,
        gt=0,
        description="queued scans get factor 1 - distance/falloff of the correction",
    )
    log_odds_hit: float = Field(default=0.9, gt=0)
    log_odds_miss: float = Field(default=-0.4, lt=0)
    log_odds_clamp: float = Field(default=4.0, gt=0)
