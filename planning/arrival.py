"""Arrival check: is the start really where the map says the robot now is?

A map-based return ends when the *map* pose is within the home tolerance of the start. A map
bent by a false loop closure along a tunnel passes the path-local consistency test (homing
paper III-B) and still puts the start in the wrong place: in issue 15's catacomb mission the
return ended 1.23 m off and was reported home. The one observation that does not depend on
the map is the start itself: the first keyframe's cloud and scan were taken there, before
any SLAM. This module registers the robot's current data with them, as a loop closure with the start
that does not trust the map:

1. **Lidar scans, 2D, wide** (when both have one; 360 degrees, so the robot's heading does
   not matter): a correlative scan match (Olson 2009,
   `perception.scan_matching.correlative_search_peaks`) within ``search_xy_m`` /
   ``search_theta_rad`` of the map's guess finds offsets far beyond ICP's basin, then
   point-to-line ICP (`perception.scan_matching.icp_2d`) from it and from the map's guess,
   accepted with the SLAM's loop-closure guards (fitness, RMSE, information, a clear
   best-to-second peak).
2. **Depth clouds, 3D** (`perception.registration.register`, the rewind's guarded
   point-to-plane ICP) of the current cloud onto the first keyframe's, from the map's guess
   and from every accepted scan alignment. The cameras see only [-45, 45] deg: the caller
   turns the robot to the start's heading first.

Accepted alignments that disagree by more than ``agree_m`` are ambiguous and nothing is
claimed; otherwise a full 3D alignment gives the check's numbers, else a full scan one.

The verdict (`ArrivalVerdict`): ``CONFIRMED`` (an accepted alignment agrees with the map, or
puts the robot within the tolerance of the start), ``OFFSET`` (an accepted full alignment
puts the robot more than ``tolerance_m`` from the start *and* more than
``discrepancy_m`` from where the map says: the start is not where the map says), or
``UNVERIFIED`` (no cloud, no trustworthy or an ambiguous alignment, or only a partial one
in a featureless corridor, which cannot confirm the along-axis position).

Frames: the first keyframe's base frame at its odometry pose is the start frame (odometry,
map and start frame coincide at the start); poses here are in it unless named otherwise.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.config import RegistrationConfig, SlamConfig
from perception.geometry import FloatArray, Pose2, normalize_angle, se2_to_se3
from perception.observation import LaserScan
from perception.registration import register
from planning.config import PlanningConfig

__all__ = ["ArrivalCheck", "ArrivalVerdict", "check_arrival", "local_path_home"]


class ArrivalVerdict(enum.StrEnum):
    CONFIRMED = "confirmed"
    OFFSET = "offset"
    UNVERIFIED = "unverified"


def _pose_list(p: Pose2 | None) -> list[float] | None:
    return None if p is None else [p.x, p.y, p.theta]


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(slots=True)
class ArrivalCheck:
    """One arrival check and its numbers (the mission result carries them).

    :param t: mission time of the check, s.
    :param verdict: `ArrivalVerdict`.
    :param reason: one sentence with the numbers.
    :param map_pose: where the map says the robot is (start frame).
    :param measured_pose: where the alignment with the first keyframe puts it (start frame),
        or ``None`` when nothing was accepted.
    :param offset_m: distance of ``measured_pose`` from the start, m (``None``: not measured).
    :param map_offset_m: distance of ``map_pose`` from the start, m.
    :param discrepancy_m: distance between ``measured_pose`` and ``map_pose``, m.
    :param accepted: an alignment passed the registration guards (fully or partially).
    :param partial: the alignment used constrained only some directions (a corridor).
    :param fitness: ICP fitness of the alignment used, [0, 1] (0: none).
    :param rmse_m: its inlier RMSE, m (``None``: none).
    :param constrained_dofs: planar directions it constrained (0-3).
    :param scan_score: correlative scan-match score of its best pose, [0, 1] (``None``: no
        scans); ``scan_second_score``: best score at least 0.5 m from it (ambiguity).
    :param icp_from: ``"map"`` or ``"scan"``: the initial guess of the alignment used.
    """

    t: float
    verdict: ArrivalVerdict
    reason: str
    map_pose: Pose2
    measured_pose: Pose2 | None = None
    offset_m: float | None = None
    map_offset_m: float = 0.0
    discrepancy_m: float | None = None
    accepted: bool = False
    partial: bool = False
    fitness: float = 0.0
    rmse_m: float | None = None
    constrained_dofs: int = 0
    scan_score: float | None = None
    scan_second_score: float | None = None
    icp_from: str | None = None
    tolerance_m: float = 0.3
    candidates: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "verdict": self.verdict.value,
            "reason": self.reason,
            "map_pose": _pose_list(self.map_pose),
            "measured_pose": _pose_list(self.measured_pose),
            "offset_m": _finite(self.offset_m),
            "map_offset_m": _finite(self.map_offset_m),
            "discrepancy_m": _finite(self.discrepancy_m),
            "accepted": self.accepted,
            "partial": self.partial,
            "fitness": self.fitness,
            "rmse_m": _finite(self.rmse_m),
            "constrained_dofs": self.constrained_dofs,
            "scan_score": _finite(self.scan_score),
            "scan_second_score": _finite(self.scan_second_score),
            "icp_from": self.icp_from,
            "tolerance_m": self.tolerance_m,
            "candidates": list(self.candidates),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ArrivalCheck:
        """Inverse of `to_dict` (a resumed mission's recorded checks)."""

        def pose(v: Any) -> Pose2 | None:
            return None if v is None else Pose2(*map(float, v))

        return cls(
            t=float(d["t"]),
            verdict=ArrivalVerdict(d["verdict"]),
            reason=str(d.get("reason", "")),
            map_pose=pose(d.get("map_pose")) or Pose2(),
            measured_pose=pose(d.get("measured_pose")),
            offset_m=d.get("offset_m"),
            map_offset_m=float(d.get("map_offset_m") or 0.0),
            discrepancy_m=d.get("discrepancy_m"),
            accepted=bool(d.get("accepted", False)),
            partial=bool(d.get("partial", False)),
            fitness=float(d.get("fitness", 0.0)),
            rmse_m=d.get("rmse_m"),
            constrained_dofs=int(d.get("constrained_dofs", 0)),
            scan_score=d.get("scan_score"),
            scan_second_score=d.get("scan_second_score"),
            icp_from=d.get("icp_from"),
            tolerance_m=float(d.get("tolerance_m", 0.3)),
            candidates=list(d.get("candidates", [])),
        )


def _scan_xy(scan: LaserScan | None) -> FloatArray:
    """Scan endpoints (M, 2) where the scan is dense enough for a local line fit: a point
    with fewer than two others within 0.25 m (far along a corridor wall, where beams 1 deg
    apart land metres apart) gets its normal from the opposite wall and would pretend to
    constrain the corridor's axis."""
    if scan is None:
        return np.zeros((0, 2))
    from scipy.spatial import cKDTree

    xy = scan.points()
    if len(xy) < 3:
        return xy
    counts = np.asarray(cKDTree(xy).query_ball_point(xy, 0.25, return_length=True))
    return np.asarray(xy[counts >= 3])


def _visible_fitness(
    src_in_tgt: FloatArray, tgt_scan: LaserScan, tgt_xy: FloatArray, inlier_m: float
) -> tuple[float, int]:
    """Share of the source points the target's scan should have seen that it did see.

    A source point (target frame) is *expected* when it lies within the target scan's free
    space or on its boundary (its range from the target's origin at most that bearing's
    range + ``inlier_m``; a beam without return saw free space to its maximum range); it
    is *matched* when a target point is within ``inlier_m``. Points the target could not
    see (behind a corner from it) count neither way: arriving down a side gallery, most of
    what the robot sees was never visible from the start.

    :returns: (matched / expected, expected).
    """
    from scipy.spatial import cKDTree

    ang = np.asarray(tgt_scan.angles_rad, dtype=np.float64)
    rng = np.where(tgt_scan.valid_mask(), tgt_scan.ranges_m, tgt_scan.range_max_m)
    order = np.argsort(ang)
    ang, rng = ang[order], np.asarray(rng, dtype=np.float64)[order]
    if len(ang) < 2 or len(src_in_tgt) == 0 or len(tgt_xy) == 0:
        return 0.0, 0
    b = np.arctan2(src_in_tgt[:, 1], src_in_tgt[:, 0])
    r = np.hypot(src_in_tgt[:, 0], src_in_tgt[:, 1])
    k = np.clip(np.searchsorted(ang, b), 1, len(ang) - 1)
    k = np.where(np.abs(b - ang[k - 1]) < np.abs(b - ang[k]), k - 1, k)
    step = float(np.median(np.diff(ang)))
    covered = np.abs(b - ang[k]) <= 1.5 * step
    expected = covered & (r <= rng[k] + inlier_m) & (r < tgt_scan.range_max_m)
    n = int(expected.sum())
    if n == 0:
        return 0.0, 0
    d, _ = cKDTree(tgt_xy).query(src_in_tgt[expected], k=1)
    return float(np.mean(d <= inlier_m)), n


@dataclass(slots=True)
class _Candidate:
    method: str  # "cloud" (3D point-to-plane ICP) or "scan" (2D point-to-line ICP)
    init: str  # "map" or "scan" (the correlative match) or "scan icp"
    delta: Pose2  # pose of the robot in the first keyframe's frame
    accepted: bool  # every guard passed (a full alignment)
    fitness: float
    rmse_m: float
    constrained_dofs: int
    reason: str
    score: float | None = None  # `_Fit.score` of ``delta`` (accepted ones)

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "score": self.score,
            "from": self.init,
            "accepted": self.accepted,
            "fitness": self.fitness,
            "rmse_m": _finite(self.rmse_m),
            "constrained_dofs": self.constrained_dofs,
            "reason": self.reason,
            # a rejected alignment's transform is noise (ICP may have diverged): not shown
            "delta": _pose_list(self.delta) if self.accepted or self.constrained_dofs else None,
        }


def _scan_candidates(
    src: FloatArray,
    tgt: FloatArray,
    tgt_scan: LaserScan,
    guess: Pose2,
    slam: SlamConfig,
    search_xy_m: float,
    search_theta_rad: float,
    check: ArrivalCheck,
    min_visible_fitness: float = 0.85,
) -> list[_Candidate]:
    """Point-to-line ICP of the current scan onto the first keyframe's, from the map's guess
    and from a wide correlative match, with the SLAM's loop-closure guards (this is a loop
    closure with the start that does not trust the map). The overlap may also be judged
    on what the start could see (`_visible_fitness` >= ``min_visible_fitness``, on at least
    a quarter of the points)."""
    from perception.scan_matching import MatchTarget, correlative_search_peaks, loop_closure_icp

    target = MatchTarget.build(tgt)
    start, best, second = correlative_search_peaks(src, tgt, guess, search_xy_m, search_theta_rad)
    check.scan_score, check.scan_second_score = float(best), float(second)
    out = []
    for init_name, init in (("map", guess), ("scan", start)):
        res = loop_closure_icp(src, target, init, slam)
        wide = init_name == "scan"  # look-alikes: more overlap, a clear peak (Olson 2009)
        need = slam.loop_closure_min_fitness + (0.1 if wide else 0.0)
        vis, n_vis = _visible_fitness(
            res.T_target_source.transform_points(src), tgt_scan, tgt, slam.scan_match_inlier_m
        )
        seen_ok = vis >= min_visible_fitness and n_vis >= max(40, len(src) // 4)
        if res.fitness < need and not seen_ok:
            reason = (
                f"low fitness {res.fitness:.2f} < {need:.2f} ({vis:.2f} of the {n_vis} points"
                f" the start could see)"
            )
        elif res.rmse_m > slam.loop_closure_max_rmse_m:
            reason = f"high RMSE {res.rmse_m:.3f} m > {slam.loop_closure_max_rmse_m:.3f} m"
        elif res.min_eigenvalue < slam.loop_closure_min_eigenvalue:
            reason = f"degenerate: information eigenvalue {res.min_eigenvalue:.0f} 1/m^2"
        elif wide and best > 0 and second / best > slam.loop_closure_max_ambiguity:
            reason = f"ambiguous: second peak {second / best:.2f} of the best"
        else:
            reason = "ok"
        out.append(
            _Candidate(
                "scan",
                init_name,
                res.T_target_source,
                reason == "ok",
                float(res.fitness),
                float(res.rmse_m),
                3 if reason == "ok" else 0,
                reason,
            )
        )
    return out


class _Fit:
    """How well the current scan and cloud fit the first keyframe's at a pose.

    :param src_xy: (N, 2) current scan points; ``tgt_xy`` the first keyframe's.
    :param cloud: (M, 3) current cloud or None; ``start_cloud`` the first keyframe's.
    """

    def __init__(
        self,
        src_xy: FloatArray,
        tgt_xy: FloatArray,
        slam: SlamConfig,
        cloud: FloatArray | None,
        start_cloud: FloatArray | None,
        registration: RegistrationConfig,
    ) -> None:
        from perception.registration import prepare_cloud
        from perception.scan_matching import MatchTarget

        self.slam, self.registration = slam, registration
        self.src_xy = src_xy
        self.target = MatchTarget.build(tgt_xy) if len(tgt_xy) >= 3 and len(src_xy) >= 3 else None
        self.src = self.tgt = None
        if cloud is not None and start_cloud is not None:
            self.src = prepare_cloud(cloud, registration, normals=registration.method == "gicp")
            self.tgt = prepare_cloud(start_cloud, registration)

    def score(self, pose: Pose2) -> float:
        """Sum over the sensors of ``fitness - rmse / max_rmse`` at ``pose`` (the first
        keyframe's frame): the scan's inlier share and point-to-line RMS (SLAM inlier
        distance and RMSE bound), the cloud's Open3D fitness and inlier RMSE (registration
        correspondence distance and RMSE bound)."""
        total = 0.0
        if self.target is not None:
            p = pose.transform_points(self.src_xy)
            d, j = self.target.tree.query(
                p, k=1, distance_upper_bound=self.slam.scan_match_inlier_m
            )
            ok = np.isfinite(d)
            if ok.any():
                r = ((p[ok] - self.target.points[j[ok]]) * self.target.normals[j[ok]]).sum(axis=1)
                rmse = float(np.sqrt(np.mean(r * r)))
                total += float(ok.mean()) - rmse / self.slam.loop_closure_max_rmse_m
        if self.src is not None and self.tgt is not None:
            from open3d.pipelines import registration as reg

            e = reg.evaluate_registration(
                self.src.pcd, self.tgt.pcd, self.registration.max_correspondence_m, se2_to_se3(pose)
            )
            if e.fitness > 0:
                total += float(e.fitness) - float(e.inlier_rmse) / self.registration.max_rmse_m
        return total


def _cloud_candidate(
    fit: _Fit,
    init_name: str,
    init: Pose2,
    registration: RegistrationConfig,
) -> _Candidate:
    assert fit.src is not None and fit.tgt is not None
    res = register(fit.src, fit.tgt, se2_to_se3(init), registration)
    delta = res.delta if res.accepted else res.partial_delta
    return _Candidate(
        "cloud",
        init_name,
        delta if delta is not None else res.delta,
        res.accepted,
        float(res.fitness),
        float(res.inlier_rmse_m),
        int(res.constrained_dofs) if delta is not None else 0,
        res.reason if delta is None or res.accepted else f"partial: {res.reason}",
    )


def check_arrival(
    cloud_base: FloatArray | None,
    scan: LaserScan | None,
    start_cloud: FloatArray | None,
    start_scan: LaserScan | None,
    start_pose: Pose2,
    map_pose: Pose2,
    registration: RegistrationConfig,
    slam: SlamConfig | None = None,
    t: float = 0.0,
    tolerance_m: float = 0.3,
    discrepancy_m: float = 0.3,
    search_xy_m: float = 2.0,
    search_theta_rad: float = math.radians(30.0),
    agree_m: float = 0.2,
    ambiguity_margin: float = 0.15,
) -> ArrivalCheck:
    """Align the robot's current data with the first keyframe's (module docstring).

    :param cloud_base: (N, 3) current depth cloud, base frame (``None``: none).
    :param scan: current lidar scan, base frame (``None``: none).
    :param start_cloud: (M, 3) the first keyframe's cloud, its base frame.
    :param start_scan: the first keyframe's scan.
    :param start_pose: the first keyframe's pose (its odometry pose: the start frame).
    :param map_pose: where the map says the robot is, same frame.
    :param registration: cloud ICP method and guards (the rewind's).
    :param slam: scan matching settings and loop-closure guards (default `SlamConfig`).
    :param tolerance_m: home when the measured pose is within this of the start, m.
    :param discrepancy_m: ``OFFSET`` needs the measured pose this far from the map's, m.
    :param search_xy_m: half-width of the scan match's window around the map's guess, m.
    :param search_theta_rad: half-width of its heading window, rad.
    :param agree_m: accepted alignments farther apart than this are told apart by how well
        both sensors fit at each (`_Fit.score`), m.
    :param ambiguity_margin: ...and ambiguous when the runner-up's score is within this.
    """
    slam = slam if slam is not None else SlamConfig()
    guess = start_pose.inverse() @ map_pose  # the map's pose of the robot in the start's frame
    check = ArrivalCheck(
        t=t,
        verdict=ArrivalVerdict.UNVERIFIED,
        reason="",
        map_pose=map_pose,
        map_offset_m=map_pose.distance_to(start_pose),
        tolerance_m=tolerance_m,
    )
    candidates: list[_Candidate] = []
    src, tgt = _scan_xy(scan), _scan_xy(start_scan)
    if len(src) >= 20 and len(tgt) >= 20:
        assert start_scan is not None
        scans = _scan_candidates(
            src, tgt, start_scan, guess, slam, search_xy_m, search_theta_rad, check
        )
        candidates += scans
    clouds = (
        cloud_base is not None
        and len(cloud_base) > 0
        and start_cloud is not None
        and len(start_cloud) > 0
    )
    fit = _Fit(
        src,
        tgt,
        slam,
        cloud_base if clouds else None,
        start_cloud if clouds else None,
        registration,
    )
    if clouds:
        inits = [("map", guess)] + [
            (f"scan icp from {c.init}", c.delta) for c in candidates if c.accepted
        ]
        for name, init in inits:
            candidates.append(_cloud_candidate(fit, name, init, registration))
    if not candidates:
        check.reason = "neither a cloud nor a scan to compare with the first keyframe's"
        return check
    full = [c for c in candidates if c.accepted]
    # Each accepted pose is scored by how well *both* sensors fit there (ICP can converge
    # away from a better fit: in a corridor its coarse pass slides along the axis); the
    # best stands unless a pose farther than agree_m fits almost as well (ambiguous).
    # Rounded: numpy's SIMD sums differ in the last bit between processes (array
    # alignment), and two candidates that converged to the same pose must tie the same way
    # (max keeps the first) in every process, or a campaign's rows stop being reproducible.
    scores = {id(c): round(fit.score(c.delta), 9) for c in full}
    for c in full:
        c.score = scores[id(c)]
    check.candidates = [c.to_dict() for c in candidates]
    chosen = max(full, key=lambda c: scores[id(c)]) if full else None
    if chosen is not None:
        rival = [
            c
            for c in full
            if c.delta.distance_to(chosen.delta) > agree_m
            and scores[id(c)] >= scores[id(chosen)] - ambiguity_margin
        ]
        if rival:
            b = rival[0]
            check.reason = (
                f"ambiguous: the {chosen.method} alignment from {chosen.init} and the"
                f" {b.method} one from {b.init} are {chosen.delta.distance_to(b.delta):.2f} m"
                f" apart and fit about as well (scores {scores[id(chosen)]:.2f},"
                f" {scores[id(b)]:.2f})"
            )
            return check
    if chosen is None:
        partial = [
            c for c in candidates if c.method == "cloud" and c.init == "map" and c.constrained_dofs
        ]
        chosen = partial[0] if partial else None
    if chosen is None:
        reasons = "; ".join(f"{c.method} from {c.init}: {c.reason}" for c in candidates)
        check.reason = f"no alignment with the first keyframe accepted ({reasons})"
        return check
    measured = start_pose @ chosen.delta
    check.measured_pose = measured
    check.accepted = True
    check.partial = not chosen.accepted
    check.fitness, check.rmse_m = chosen.fitness, chosen.rmse_m
    check.constrained_dofs = chosen.constrained_dofs
    check.icp_from = f"{chosen.method} from {chosen.init}"
    check.offset_m = measured.distance_to(start_pose)
    check.discrepancy_m = measured.distance_to(map_pose)
    heading = round(math.degrees(normalize_angle(measured.theta - map_pose.theta)))
    numbers = (
        f"{check.offset_m:.2f} m from the start by the first keyframe's {chosen.method}, the"
        f" map said {check.map_offset_m:.2f} m ({check.discrepancy_m:.2f} m and {heading:.0f}"
        f" deg apart; {chosen.method} ICP fitness {check.fitness:.2f}, RMSE"
        f" {check.rmse_m:.3f} m)"
    )
    off = check.offset_m > tolerance_m and check.discrepancy_m > discrepancy_m
    if off:
        check.verdict = ArrivalVerdict.OFFSET
        how = (
            ""
            if not check.partial
            else f" (partial alignment, {check.constrained_dofs} of 3 directions)"
        )
        check.reason = f"the start is not where the map says{how}: {numbers}"
    elif check.partial:
        check.reason = (
            f"agrees where it can tell ({check.constrained_dofs} of 3 directions, a featureless"
            f" place): {numbers}"
        )
    else:
        check.verdict = ArrivalVerdict.CONFIRMED
        check.reason = f"home confirmed: {numbers}"
    return check


def local_path_home(
    measured: Pose2,
    scan: LaserScan | None,
    start_pose: Pose2,
    start_scan: LaserScan | None,
    robot_radius_m: float,
    planning: PlanningConfig | None = None,
    resolution_m: float = 0.05,
) -> FloatArray | None:
    """A way from the measured pose to the start on a local map of just the two scans.

    The map return's map is wrong here (that is why the check found an offset); the first
    keyframe's scan and the current one, placed by the check's alignment, are not: a
    log-odds grid of the two (`perception.occupancy.OccupancyGrid2D`) and A* with the
    robot's footprint give the last part, when the start is not in a straight line.

    :returns: (N, 2) path in the start frame from ``measured`` to ``start_pose``, or
        ``None`` (no scans, or no way in what the two scans show).
    """
    from perception.occupancy import OccupancyGrid2D
    from planning.astar import plan_on_grid
    from planning.errors import PlanningError

    if scan is None or start_scan is None:
        return None
    occ = OccupancyGrid2D(resolution_m, max_range_m=min(start_scan.range_max_m, 8.0))
    occ.insert_scans([start_pose, measured], [start_scan, scan])
    try:
        res = plan_on_grid(
            occ.to_gridmap(),
            (measured.x, measured.y),
            (start_pose.x, start_pose.y),
            robot_radius_m,
            planning,
        )
    except PlanningError:
        return None
    return np.asarray(res.path_xy, dtype=np.float64)
