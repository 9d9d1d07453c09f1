"""Guarded point-cloud registration with Open3D (homing paper III-C).

`register` aligns a *source* cloud onto a *target* cloud, starting from an initial guess
(odometry, in the rewind), with point-to-plane ICP, Generalized ICP or point-to-point ICP
and a robust kernel, and returns the SE(3) transform together with its projection onto the
plane and the evidence needed to trust it: fitness, inlier RMSE and the information matrix.

The paper uses NICP; Open3D's point-to-plane ICP / GICP with a robust kernel is the closest
available variant (GICP is the method NICP extends). An alignment is accepted only if all
guards pass (`RegistrationConfig`): enough valid points, fitness, inlier RMSE, the
smallest planar eigenvalue of the point-to-plane information (a featureless corridor leaves
the along-corridor translation unconstrained) and the size of the correction relative to
the initial guess. A rejected alignment is still returned, with ``accepted=False`` and the
reason, so the caller can report it and keep its own estimate.

Frames: the returned ``T_target_source`` maps source points into the target frame. For the
rewind, source = the current cloud c_t (base frame now), target = the stored cloud c_j (base
frame at waypoint j), so ``T_target_source`` is the pose of the robot now in the frame of
waypoint j, i.e. ``Δp`` of paper eq. 2 once projected to SE(2).
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from perception.config import RegistrationConfig
from perception.errors import DataError

if TYPE_CHECKING:
    from perception.scan_matching import MatchTarget
from perception.geometry import FloatArray, Pose2, normalize_angle, se2_to_se3, se3_to_se2

logger = logging.getLogger(__name__)

# Open3D orders 6-DOF information / twist as (rx, ry, rz, tx, ty, tz). The planar DOFs of a
# base-frame cloud (z up) are x, y and yaw.
PLANAR_DOFS: tuple[int, int, int] = (3, 4, 2)


@dataclass(slots=True)
class PreparedCloud:
    """A cloud downsampled and with normals estimated as configured (reusable as a target).

    :param points: (N, 3) float64 points after downsampling, in the cloud's own frame.
    :param pcd: the Open3D legacy point cloud with normals.
    :param dropped_points: non-finite input points removed before downsampling.
    :param input_points: number of input points (before filtering and downsampling).
    :param coarse_pcd: the cloud at ``coarse_voxel_m`` with normals (coarse pass), or None.
    """

    points: FloatArray
    pcd: Any
    dropped_points: int = 0
    input_points: int = 0
    coarse_pcd: Any = None


@dataclass(slots=True)
class RegistrationResult:
    """The outcome of one alignment.

    :param T_target_source: (4, 4) SE(3) transform mapping source points into the target
        frame (the initial guess when the alignment was not attempted).
    :param delta: its projection onto the plane (x, y, yaw); paper eq. 2's ``Δp``.
    :param fitness: fraction of source points with a correspondence within
        ``max_correspondence_m`` (Open3D's fitness), in [0, 1].
    :param inlier_rmse_m: RMSE of those correspondences, metres.
    :param information: (6, 6) point-to-plane information ``Σ JᵀJ`` at the result, ordered
        (rx, ry, rz, tx, ty, tz) like Open3D, per unit residual variance.
    :param min_eigenvalue: smallest eigenvalue of the planar block (x, y, yaw) of
        ``information`` divided by the number of correspondences (so it does not depend on
        the voxel size or cloud density): the mean share of a unit normal that constrains
        the weakest planar direction; small means a degenerate (e.g. corridor) alignment.
    :param accepted: every guard passed.
    :param reason: ``"ok"`` or the first guard that failed, as a readable sentence.
    :param time_s: wall time of the whole call, seconds.
    :param correction: ``delta`` relative to the planar initial guess (``init⁻¹ ∘ delta``).
    :param correspondences: number of inlier correspondences.
    :param information_point_to_point: (6, 6) Open3D
        ``get_information_matrix_from_point_clouds`` at the result (point-to-point form; its
        translation block is ``N·I`` and so cannot reveal a corridor — kept for reference).
    :param source_points: source points after downsampling.
    :param target_points: target points after downsampling.
    :param constrained_dofs: number of planar directions (eigenvectors of the per-
        correspondence (x, y, yaw) information) at or above ``min_information_eigenvalue``:
        3 for a room, 2 in a straight corridor (its axis is unconstrained), 0 when not run.
    :param partial_delta: for an alignment rejected *only* as degenerate, ``delta`` with the
        correction of the initial guess restricted to the constrained directions (the
        unconstrained ones keep the initial guess), when that restricted correction passes
        the size guards; None otherwise. In a corridor this corrects across the corridor
        and the heading and leaves the along-corridor position to odometry, the
        eigen-analysis of the sonar mapping paper 3.2 applied to ICP's information.
    """

    T_target_source: FloatArray
    delta: Pose2
    fitness: float
    inlier_rmse_m: float
    information: FloatArray
    min_eigenvalue: float
    accepted: bool
    reason: str
    time_s: float
    correction: Pose2 = field(default_factory=Pose2)
    correspondences: int = 0
    information_point_to_point: FloatArray = field(default_factory=lambda: np.zeros((6, 6)))
    source_points: int = 0
    target_points: int = 0
    constrained_dofs: int = 0
    partial_delta: Pose2 | None = None


def _as_points(points: ArrayLike, name: str) -> tuple[FloatArray, int]:
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise DataError(f"registration: {name} must have shape (N, 3), got {a.shape}")
    finite = np.isfinite(a).all(axis=1)
    dropped = int(a.shape[0] - np.count_nonzero(finite))
    if dropped:
        a = a[finite]
    return np.ascontiguousarray(a), dropped


def prepare_cloud(
    points: ArrayLike | PreparedCloud,
    config: RegistrationConfig,
    normals: bool = True,
    downsampled_m: float = 0.0,
) -> PreparedCloud:
    """Drop non-finite points, voxel-downsample and estimate normals as configured.

    :param points: (N, 3) points in any frame (metres), or an already prepared cloud
        (returned unchanged).
    :param normals: estimate normals (and the coarse cloud); a point-to-plane *source*
        needs neither, a target always does.
    :param downsampled_m: ``points`` are already voxel-downsampled at this voxel (a stored
        keyframe cloud, `perception.keyframes.compact_cloud`): when it is at least
        ``config.voxel_size_m`` they are used as they are (downsampling them again on a
        shifted grid would merge neighbouring voxels' points).
    :raises DataError: when ``points`` does not have shape (N, 3).
    """
    if isinstance(points, PreparedCloud):
        return points
    import open3d as o3d

    raw = np.asarray(points)
    a, dropped = _as_points(raw, "points")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a))
    if config.voxel_size_m > 0 and len(a) and downsampled_m < config.voxel_size_m:
        pcd = pcd.voxel_down_sample(config.voxel_size_m)
    if normals and len(pcd.points) >= 3:
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=config.normal_radius_m, max_nn=config.normal_max_nn
            )
        )
    coarse = None
    if config.coarse_voxel_m > 0 and len(pcd.points) >= 3:
        coarse = pcd.voxel_down_sample(config.coarse_voxel_m)
    if coarse is not None and normals:
        coarse.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=2.0 * config.coarse_voxel_m, max_nn=config.normal_max_nn
            )
        )
    if dropped:
        logger.debug("registration: dropped %d non-finite points", dropped)
    return PreparedCloud(
        points=np.asarray(pcd.points),
        pcd=pcd,
        dropped_points=dropped,
        input_points=int(raw.shape[0]) if raw.ndim == 2 else 0,
        coarse_pcd=coarse,
    )


def _robust_kernel(config: RegistrationConfig) -> Any:
    from open3d.pipelines import registration as reg

    k = config.kernel_scale_m
    if config.robust_kernel == "tukey":
        return reg.TukeyLoss(k=k)
    if config.robust_kernel == "huber":
        return reg.HuberLoss(k=k)
    if config.robust_kernel == "cauchy":
        return reg.CauchyLoss(k=k)
    return reg.L2Loss()


def point_to_plane_information(
    source_in_target: FloatArray, target_normals: FloatArray
) -> FloatArray:
    """``Σ JᵀJ`` of the point-to-plane residual ``nᵀ(R p + t − q)`` at the solution.

    :param source_in_target: (K, 3) matched source points already in the target frame.
    :param target_normals: (K, 3) unit normals of their target correspondences.
    :returns: (6, 6) information ordered (rx, ry, rz, tx, ty, tz) like Open3D; the row of
        one correspondence is ``[p × n, n]``.
    """
    J = np.hstack([np.cross(source_in_target, target_normals), target_normals])
    info: FloatArray = J.T @ J
    return info


def planar_min_eigenvalue(information: FloatArray, correspondences: int = 1) -> float:
    """Smallest eigenvalue of the (x, y, yaw) block of a (6, 6) Open3D-ordered information,
    divided by ``correspondences`` (the mean information one correspondence contributes)."""
    idx = np.array(PLANAR_DOFS)
    block = information[np.ix_(idx, idx)]
    lam = float(np.linalg.eigvalsh(0.5 * (block + block.T))[0])
    return lam / max(int(correspondences), 1)


def _correction(init: Pose2, delta: Pose2) -> Pose2:
    return init.inverse() @ delta


def constrained_correction(
    init: Pose2, delta: Pose2, information: FloatArray, correspondences: int, min_eigenvalue: float
) -> tuple[Pose2, int]:
    """``delta`` with its correction of ``init`` kept only along well-constrained directions.

    ICP linearises the alignment as a left perturbation in the target frame, ``T = exp(ξ)
    T_init`` with the information ``H`` of ξ = (x, y, yaw). In the eigenbasis of ``H`` the
    cost decouples, so the best correction restricted to the directions whose eigenvalue per
    correspondence is at least ``min_eigenvalue`` is ``V_c V_cᵀ ξ`` (the others are left at
    the initial guess).

    :param init: the planar initial guess (pose of the source in the target frame).
    :param delta: the ICP result (same frame).
    :param information: (6, 6) Open3D-ordered information at the result.
    :param correspondences: inlier correspondences (the information is divided by these).
    :param min_eigenvalue: per-correspondence eigenvalue a direction needs to be corrected.
    :returns: the restricted ``delta`` and the number of constrained directions (0-3).
    """
    idx = np.array(PLANAR_DOFS)
    block = information[np.ix_(idx, idx)] / max(int(correspondences), 1)
    lam, vec = np.linalg.eigh(0.5 * (block + block.T))
    keep = vec[:, lam >= min_eigenvalue]
    left = delta @ init.inverse()  # exp(ξ) of the linearisation, target frame
    xi = np.array([left.x, left.y, left.theta])
    xi_c = keep @ (keep.T @ xi)
    return Pose2(float(xi_c[0]), float(xi_c[1]), float(xi_c[2])) @ init, int(keep.shape[1])


def register(
    source_points: ArrayLike | PreparedCloud,
    target_points: ArrayLike | PreparedCloud,
    T_init: ArrayLike,
    config: RegistrationConfig,
) -> RegistrationResult:
    """Align ``source_points`` onto ``target_points`` starting from ``T_init`` (guarded).

    With ``config.deterministic`` Open3D runs this alignment on one thread: its parallel
    reductions sum in a varying order, which changes the result in the last bits from run
    to run and so breaks "a simulated mission is deterministic for its seed" once a rewind
    runs. Open3D's thread setting is restored afterwards (the simulator's ray casting keeps
    its threads).
    """
    if not config.deterministic:
        return _register(source_points, target_points, T_init, config)
    from open3d import utility

    threads = utility.get_max_threads()
    utility.set_max_threads(1)
    try:
        return _register(source_points, target_points, T_init, config)
    finally:
        utility.set_max_threads(threads)


def _register(
    source_points: ArrayLike | PreparedCloud,
    target_points: ArrayLike | PreparedCloud,
    T_init: ArrayLike,
    config: RegistrationConfig,
) -> RegistrationResult:
    """`register` itself (on Open3D's current threads).

    :param source_points: (N, 3) source cloud in its own frame, metres (non-finite points
        are dropped and counted), or a `PreparedCloud`.
    :param target_points: (M, 3) target cloud in its own frame, or a `PreparedCloud` (cache
        stored clouds this way: downsampling and normals are then done once).
    :param T_init: (4, 4) initial guess of ``T_target_source`` (odometry in the rewind).
    :param config: method, kernel, downsampling and the acceptance guards.
    :returns: a `RegistrationResult`; never raises for a poor alignment (``accepted=False``).
    :raises DataError: malformed input shapes or a non-finite ``T_init``.
    """
    from open3d.pipelines import registration as reg

    t0 = time.perf_counter()
    T0 = np.asarray(T_init, dtype=np.float64)
    if T0.shape != (4, 4) or not np.isfinite(T0).all():
        raise DataError(f"registration: T_init must be a finite 4x4 matrix, got {T0.shape}")
    init2 = se3_to_se2(T0)
    src = prepare_cloud(source_points, config, normals=config.method == "gicp")
    tgt = prepare_cloud(target_points, config)
    if 0 < config.max_source_points < len(src.points):
        # an even, deterministic thinning: ICP cost is linear in the source points, the
        # accuracy comes from the dense target
        keep = np.linspace(0, len(src.points) - 1, config.max_source_points).astype(np.int64)
        thinned = src.pcd.select_by_index(keep.tolist())
        src = PreparedCloud(
            points=np.asarray(thinned.points),
            pcd=thinned,
            dropped_points=src.dropped_points,
            input_points=src.input_points,
            coarse_pcd=src.coarse_pcd,
        )

    def rejected(reason: str) -> RegistrationResult:
        return _not_attempted(T0.copy(), init2, reason, t0, len(src.points), len(tgt.points))

    if len(src.points) < config.min_points or len(tgt.points) < config.min_points:
        return rejected(
            f"too few points (source {len(src.points)}, target {len(tgt.points)}"
            f" < {config.min_points})"
        )

    criteria = reg.ICPConvergenceCriteria(
        relative_fitness=config.relative_fitness,
        relative_rmse=config.relative_rmse,
        max_iteration=config.max_iterations,
    )
    kernel = _robust_kernel(config)
    T_start = T0
    if (
        src.coarse_pcd is not None
        and tgt.coarse_pcd is not None
        and len(src.coarse_pcd.points) >= config.min_points
        and len(tgt.coarse_pcd.points) >= config.min_points
    ):
        # Coarse pass: wider correspondences on sparser clouds widen the basin of
        # convergence (slip bursts leave larger odometry errors than the fine pass reaches).
        coarse = reg.registration_icp(
            src.coarse_pcd,
            tgt.coarse_pcd,
            config.coarse_max_correspondence_m,
            T0,
            reg.TransformationEstimationPointToPlane(
                reg.TukeyLoss(k=config.coarse_max_correspondence_m / 2.0)
            ),
            reg.ICPConvergenceCriteria(
                relative_fitness=config.relative_fitness,
                relative_rmse=config.relative_rmse,
                max_iteration=config.coarse_iterations,
            ),
        )
        if np.isfinite(coarse.transformation).all() and len(coarse.correspondence_set):
            T_start = np.array(coarse.transformation, dtype=np.float64)
    if config.method == "gicp":
        # Generalized ICP (Segal et al.), the plane-to-plane model NICP builds on.
        result = reg.registration_generalized_icp(
            src.pcd,
            tgt.pcd,
            config.max_correspondence_m,
            T_start,
            reg.TransformationEstimationForGeneralizedICP(
                epsilon=config.gicp_epsilon, kernel=kernel
            ),
            criteria,
        )
    elif config.method == "point_to_plane":
        result = reg.registration_icp(
            src.pcd,
            tgt.pcd,
            config.max_correspondence_m,
            T_start,
            reg.TransformationEstimationPointToPlane(kernel),
            criteria,
        )
    else:
        # Open3D's point-to-point estimation has no robust kernel (closed-form SVD).
        result = reg.registration_icp(
            src.pcd,
            tgt.pcd,
            config.max_correspondence_m,
            T_start,
            reg.TransformationEstimationPointToPoint(),
            criteria,
        )

    T = np.array(result.transformation, dtype=np.float64)
    corr = np.asarray(result.correspondence_set, dtype=np.int64).reshape(-1, 2)
    if len(corr):
        p = src.points[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
        n = np.asarray(tgt.pcd.normals)[corr[:, 1]]
        information = point_to_plane_information(p, n)
    else:
        information = np.zeros((6, 6))
    info_p2p = np.asarray(
        reg.get_information_matrix_from_point_clouds(
            src.pcd, tgt.pcd, config.max_correspondence_m, T
        ),
        dtype=np.float64,
    )

    rmse = float(result.inlier_rmse) if len(corr) else math.inf
    return _judged(
        T,
        init2,
        float(result.fitness),
        rmse,
        information,
        len(corr),
        config,
        t0,
        info_p2p,
        len(src.points),
        len(tgt.points),
    )


def _not_attempted(
    T: FloatArray, delta: Pose2, reason: str, t0: float, source_points: int, target_points: int
) -> RegistrationResult:
    """An alignment not attempted (too few points): the initial guess, rejected."""
    return RegistrationResult(
        T_target_source=T,
        delta=delta,
        fitness=0.0,
        inlier_rmse_m=math.inf,
        information=np.zeros((6, 6)),
        min_eigenvalue=0.0,
        accepted=False,
        reason=reason,
        time_s=time.perf_counter() - t0,
        source_points=source_points,
        target_points=target_points,
    )


def _judged(
    T: FloatArray,
    init2: Pose2,
    fitness: float,
    rmse: float,
    information: FloatArray,
    correspondences: int,
    config: RegistrationConfig,
    t0: float,
    info_p2p: FloatArray,
    source_points: int,
    target_points: int,
) -> RegistrationResult:
    """The acceptance guards applied to an alignment's result (3D clouds or 2D scans)."""
    delta = se3_to_se2(T)
    correction = _correction(init2, delta)
    min_eig = planar_min_eigenvalue(information, correspondences)
    corr_m = math.hypot(correction.x, correction.y)
    corr_rad = abs(normalize_angle(correction.theta))
    # Guards, in order of how fundamental the failure is.
    degenerate = False
    if not np.isfinite(T).all():
        reason = "non-finite transform"
    elif fitness < config.min_fitness:
        reason = f"low fitness {fitness:.3f} < {config.min_fitness:.3f}"
    elif rmse > config.max_rmse_m:
        reason = f"high inlier RMSE {rmse:.3f} m > {config.max_rmse_m:.3f} m"
    elif min_eig < config.min_information_eigenvalue:
        degenerate = True
        reason = (
            f"degenerate: planar information eigenvalue {min_eig:.4f}"
            f" < {config.min_information_eigenvalue:.4f} per correspondence"
        )
    elif corr_m > config.max_correction_m:
        reason = f"correction {corr_m:.3f} m > {config.max_correction_m:.3f} m"
    elif corr_rad > config.max_correction_rad:
        reason = (
            f"correction {math.degrees(corr_rad):.1f} deg"
            f" > {math.degrees(config.max_correction_rad):.1f} deg"
        )
    else:
        reason = "ok"
    constrained, partial = 0, None
    if correspondences and np.isfinite(T).all():
        restricted, constrained = constrained_correction(
            init2, delta, information, correspondences, config.min_information_eigenvalue
        )
        if degenerate and constrained > 0:
            c = _correction(init2, restricted)
            if (
                math.hypot(c.x, c.y) <= config.max_correction_m
                and abs(normalize_angle(c.theta)) <= config.max_correction_rad
            ):
                partial = restricted
    return RegistrationResult(
        T_target_source=T,
        delta=delta,
        fitness=fitness,
        inlier_rmse_m=rmse,
        information=information,
        min_eigenvalue=min_eig,
        accepted=reason == "ok",
        reason=reason,
        time_s=time.perf_counter() - t0,
        correction=correction,
        correspondences=correspondences,
        information_point_to_point=info_p2p,
        source_points=source_points,
        target_points=target_points,
        constrained_dofs=constrained,
        partial_delta=partial,
    )


def register_scan(
    source_xy: ArrayLike,
    target: MatchTarget,
    init: Pose2,
    config: RegistrationConfig,
) -> RegistrationResult:
    """Align a 2D lidar scan onto a stored one with the guards of `register` (in 2D).

    For a robot without depth cameras the rewind has only its 2D scans: a scan extruded to
    a wall strip leaves height, roll and pitch unconstrained in 3D ICP, so the scans are
    aligned in the plane instead, by point-to-line ICP (`perception.scan_matching.icp_2d`,
    the 2D case of point-to-plane ICP), and judged like a cloud alignment: fitness within
    ``max_correspondence_m``, inlier RMSE, the smallest planar eigenvalue of the same
    point-to-plane information per correspondence (a corridor is degenerate along its axis
    and gets the partial correction), and the correction's size.

    :param source_xy: (N, 2) current scan endpoints in the base frame now, metres
        (non-finite points dropped); thinned to ``voxel_size_m`` here.
    :param target: the stored scan (base frame at the waypoint) with normals, from
        `scan_target`.
    :param init: initial guess of the source's pose in the target frame (odometry).
    :returns: a `RegistrationResult` whose ``T_target_source`` is the planar result lifted
        to SE(3); never raises for a poor alignment.
    """
    from perception.scan_matching import icp_2d

    t0 = time.perf_counter()
    src = _thinned_xy(source_xy, config)
    n_src, n_tgt = len(src), len(target.points)
    if n_src < config.min_points or n_tgt < config.min_points:
        reason = f"too few points (source {n_src}, target {n_tgt} < {config.min_points})"
        return _not_attempted(se2_to_se3(init), init, reason, t0, n_src, n_tgt)
    res = icp_2d(
        src,
        target,
        init,
        max_correspondence_m=config.coarse_max_correspondence_m,
        iterations=max(config.max_iterations, 30),
        inlier_m=config.max_correspondence_m,
        huber_m=config.kernel_scale_m,
    )
    # the same point-to-plane information as a cloud's, from the 2D correspondences (z = 0)
    T2 = res.T_target_source
    p = T2.transform_points(src)
    d, j = target.tree.query(p, k=1, distance_upper_bound=config.max_correspondence_m)
    ok = np.isfinite(d)
    corr = int(ok.sum())
    if corr:
        p3 = np.column_stack([p[ok], np.zeros(corr)])
        n3 = np.column_stack([target.normals[j[ok]], np.zeros(corr)])
        information = point_to_plane_information(p3, n3)
        rmse = float(np.sqrt(np.mean(d[ok] ** 2)))  # point to point, as Open3D's
    else:
        information, rmse = np.zeros((6, 6)), math.inf
    return _judged(
        se2_to_se3(T2),
        init,
        corr / n_src,
        rmse,
        information,
        corr,
        config,
        t0,
        np.zeros((6, 6)),
        n_src,
        n_tgt,
    )


def scan_target(points_xy: ArrayLike, config: RegistrationConfig) -> MatchTarget:
    """A stored scan's endpoints (N, 2), base frame, m, thinned to ``voxel_size_m`` and
    with normals: the target of `register_scan` (build once per waypoint)."""
    from perception.scan_matching import MatchTarget

    return MatchTarget.build(_thinned_xy(points_xy, config))


def _thinned_xy(points_xy: ArrayLike, config: RegistrationConfig) -> FloatArray:
    """(N, 2) points without the non-finite ones, thinned to ``config.voxel_size_m``."""
    from perception.scan_matching import voxel_thin

    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return voxel_thin(pts, config.voxel_size_m) if config.voxel_size_m > 0 else pts


def read_point_cloud(path: str | os.PathLike[str]) -> FloatArray:
    """Read a PCD/PLY file into an (N, 3) float64 array (non-finite points kept).

    :raises DataError: when the file is missing, unreadable or holds no points.
    """
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such point cloud file")
    pcd = o3d.io.read_point_cloud(p, remove_nan_points=False)
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.size == 0:
        raise DataError(f"{p}: point cloud is empty or unreadable")
    return pts
