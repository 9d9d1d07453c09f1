"""Pose-graph SLAM over keyframes with GTSAM (homing paper IV).

"Its SLAM system is a pose graph-based system that aligns the depth images ... loop
closure hypotheses are generated based on the similarity of local maps stored in the nodes
of the graph" (homing paper IV). Here, per keyframe k:

1. **Odometry edge, refined by scan matching**: the scan of k is aligned (point-to-line ICP,
   :mod:`perception.scan_matching`) to the local map of the last few keyframes, starting at
   the odometry prediction and with the odometry as a Gaussian prior, so degenerate
   geometry falls back to odometry. Accepted on fitness / RMSE / bounded correction; the
   edge's information is the ICP Hessian plus the odometry prior. When ICP from the
   prediction fails, a correlative search (Olson 2009) in a small window around it gives
   ICP a second start: odometry can be ~10 degrees off in a turn on the spot (ACES), which
   puts far points outside the ICP gate. Otherwise plain odometry.
2. **Loop-closure candidates** by proximity in the current estimate, excluding the last
   ``loop_closure_min_separation`` keyframes; each is **verified** by registration (ICP from
   the estimate, a correlative search when that fails) of local maps around both nodes and
   accepted only on fitness, RMSE and the smallest eigenvalue of its information
   (covariance check) before it enters the graph, with a robust (Cauchy) noise model.
   The candidate radius and the correlative window grow with the path travelled since the
   candidate (``loop_closure_drift_fraction``, capped), so a late return to the start with
   metres of drift is still found; a widened search must beat its best peak away from the
   winner by a margin (``loop_closure_max_ambiguity``, Olson 2009) and demands more overlap.
   The search is for a pair the estimate may have metres off: not where a satisfied closure
   already ties the two places, at most ``loop_closure_max_searches`` per keyframe; a
   keyframe stops at ``loop_closure_max_accepted`` closures (its other candidates come
   again from the next keyframes). Before ICP, a pre-check rules out a pair whose local
   maps overlap too little at the estimate, within a gate grown with the drift of the path
   that ties the pair in the graph (`PoseGraphSlam._verify`).
3. **Optimisation**: iSAM2 incrementally (or batch Levenberg-Marquardt on loop closures).

:meth:`PoseGraphSlam.inject_false_loop_closure` adds a wrong constraint on purpose, as the
paper's experiments did ("after we manually introduced a fault in the SLAM system (by
adding incorrect constraints)", homing paper IV).
"""

from __future__ import annotations

import heapq
import logging
import math
import re
import time
from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from perception.config import SlamConfig
from perception.errors import PerceptionError
from perception.g2o_io import GraphEdge, PoseGraph2D, write_g2o
from perception.geometry import FloatArray, Pose2, normalize_angle
from perception.scan_matching import (
    FINE_THETA_STEP_RAD,
    MatchResult,
    MatchTarget,
    correlative_search_peaks,
    correlative_search_runner_up,
    icp_2d,
    loop_closure_icp,
    voxel_thin,
)

log = logging.getLogger(__name__)

#: the finest step of the loop-closure search's coarse pass (`correlative_search_peaks`):
#: an estimate moved by less is searched at the same poses (`_searched_recently`)
_SEARCH_STEP_M = 0.1
_SEARCH_STEP_RAD = math.radians(2.0)

#: loop-closure targets kept (`PoseGraphSlam._loop_target`; ~50 kB each)
_TARGET_CACHE = 512
#: maps of held places kept (`PoseGraphSlam._held_target`)
_HELD_CACHE = 16


class SolverFailure(PerceptionError):
    """The optimiser's solution is unusable (NaN, diverged); contained inside SLAM."""


@dataclass(slots=True)
class SlamStats:
    keyframes: int = 0
    scan_matches_accepted: int = 0
    scan_matches_rejected: int = 0
    #: searched matches past the correction bound whose coarse runner-up, refined, lost
    scan_matches_disambiguated: int = 0
    scan_matches_searched: int = 0  # accepted after a correlative search
    loop_closures_tried: int = 0
    loop_closures_accepted: int = 0
    loop_closures_rejected: int = 0
    # pairs rejected before, their estimate not moved since (or near one that held little)
    loop_closures_skipped: int = 0
    # verifications whose ICP from the estimate the pre-check ruled out (`_verify`)
    loop_closures_prechecked: int = 0
    loop_closures_unsearched: int = 0  # verified by ICP alone: the place just searched
    # of those, by the per-keyframe search budget (`loop_closure_max_searches`)
    loop_closures_over_budget: int = 0
    # of those, as the pass is registered to the map by a closure just accepted (`_registered`)
    loop_closures_registered: int = 0
    loop_closures_redundant: int = 0  # global pass: pairs a satisfied closure already ties
    loop_closures_deferred: int = 0  # candidates left after `loop_closure_max_accepted`
    estimate_reads_leaf: int = 0  # updates that read the new node's pose only (`_optimize`)
    false_loop_closures: int = 0
    solver_failures: int = 0  # contained numerical failures of the optimiser (issue 22)
    loop_closures_dropped: int = 0  # by the containment
    scan_matches_replaced: int = 0  # by odometry, by the containment
    revisit_tries: int = 0  # scans tested against a place the graph already holds
    revisits: int = 0  # of those, localized there (no keyframe made)
    revisits_contradicted: int = 0  # matched, but the scan saw through the map there
    revisit_rejections: dict[str, int] = field(default_factory=dict)  # why not held, per reason
    optimisation_time_s: float = 0.0
    front_end_time_s: float = 0.0
    rejection_reasons: dict[str, int] = field(default_factory=dict)
    # Work done, deterministic (issue 16: the per-scan cost as counts, not only as CPU time,
    # which a shared machine makes noisy): registrations run (ICP of a scan match, a
    # localization or a loop-closure verification; correlative searches), iSAM2 updates
    # and what they cost the Bayes tree (`gtsam.ISAM2Result`: variables relinearized and
    # re-eliminated, Kaess et al. 2012 sec. 4-5), whole-estimate reads
    icp_runs: int = 0
    correlative_searches: int = 0
    isam2_updates: int = 0
    isam2_relinearized: int = 0
    isam2_reeliminated: int = 0
    estimate_reads_full: int = 0
    #: keyframes whose update waited for the next one (loop-closure batching, `_may_defer`)
    updates_deferred: int = 0
    # What one registration costs (issue 16: does an ICP run cost more late, its local maps
    # grown by revisits?): iterations summed over every ICP run, and the points registered
    # by the loop-closure verifications (source: k's local map; target: j's, `_loop_target`)
    # and by the localizations in held places (target: the place's map, `_held_target`),
    # summed; per run, divide by ``loop_closures_tried`` or ``revisit_tries``
    icp_iterations: int = 0
    loop_source_points: int = 0
    loop_target_points: int = 0
    held_target_points: int = 0


def seen_through(
    scan_xy: FloatArray, mapped_xy: FloatArray, max_range_m: float, margin_m: float
) -> int:
    """How many ``mapped_xy`` points a scan sees through (free-space evidence against them).

    Both (M, 2) / (K, 2) in the scan's frame, m. A mapped point within ``max_range_m`` and
    inside the scan's angular span is seen through when the scan's returns on both sides of
    its bearing (the nearest beam left and right, no gap between them) read more than
    ``margin_m`` past it: the beams passed where the map has a surface (the homing paper's
    consistency idea, III-B, per point). Bearings without a return never count.
    """
    if len(scan_xy) < 2 or len(mapped_xy) == 0:
        return 0
    a = np.arctan2(scan_xy[:, 1], scan_xy[:, 0])
    order = np.argsort(a)
    a, r = a[order], np.hypot(scan_xy[order, 0], scan_xy[order, 1])
    b = np.arctan2(mapped_xy[:, 1], mapped_xy[:, 0])
    q = np.hypot(mapped_xy[:, 0], mapped_xy[:, 1])
    gap = 3.0 * float(np.median(np.diff(a))) if len(a) > 2 else 0.05
    keep = (q <= max_range_m) & (b > a[0]) & (b < a[-1])
    b, q = b[keep], q[keep]
    hi = np.searchsorted(a, b)
    lo = hi - 1
    close = (b - a[lo] <= gap) & (a[hi] - b <= gap)  # beams on both sides, no gap between
    through = close & (r[lo] > q + margin_m) & (r[hi] > q + margin_m)
    return int(np.count_nonzero(through))


@njit(cache=True)
def _graph_distances(
    path_m: np.ndarray, ptr: np.ndarray, to: np.ndarray, src: int, reach: float,
    targets: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Dijkstra from node ``src`` over a pose graph's nodes ``0 .. N-1``: consecutive nodes
    joined by the difference of their odometry path lengths ``path_m`` (N,), m; the loop
    closures (adjacency lists ``to[ptr[n]:ptr[n + 1]]``) by 0. Returns (N,) distances, m,
    exact for the nodes ``targets`` (the search stops once they are all settled; no
    target: every node), ``inf`` beyond ``reach`` (not explored)."""
    n = path_m.size
    dist = np.full(n, np.inf)
    dist[src] = 0.0
    wanted = np.zeros(n, dtype=np.bool_)
    for t in targets:
        wanted[t] = True
    left = int(wanted.sum())
    heap = [(0.0, src)]
    while heap:
        d, a = heapq.heappop(heap)
        if d > dist[a]:
            continue
        if wanted[a]:
            wanted[a] = False
            left -= 1
            if left == 0:
                break
        for b in (a - 1, a + 1):
            if 0 <= b < n:
                nd = d + abs(path_m[b] - path_m[a])
                if nd < dist[b] and nd <= reach:
                    dist[b] = nd
                    heapq.heappush(heap, (nd, b))
        for q in range(ptr[a], ptr[a + 1]):
            b = to[q]
            if d < dist[b]:
                dist[b] = d
                heapq.heappush(heap, (d, b))
    return dist


@njit(cache=True)
def _tie_distances(
    poses: np.ndarray, path_m: np.ndarray, ij: np.ndarray, delta: np.ndarray,
    info: np.ndarray, src: int, reach: float, scale2: float, targets: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """`_graph_distances` from ``src`` over the loop closures ``ij`` (M, 2) whose residual
    at the estimate ``poses`` (N, 3), against their measurements ``delta`` (M, 3), has a
    Mahalanobis norm (``info`` (M, 3, 3)) squared below ``scale2`` (`_within_noise`)."""
    n, m = path_m.size, ij.shape[0]
    ok = np.zeros(m, dtype=np.bool_)
    deg = np.zeros(n + 1, dtype=np.int64)
    r = np.empty(3)
    for e in range(m):
        a, b = ij[e, 0], ij[e, 1]
        c, s = math.cos(poses[a, 2]), math.sin(poses[a, 2])
        dx, dy = poses[b, 0] - poses[a, 0], poses[b, 1] - poses[a, 1]
        ex, ey = c * dx + s * dy, -s * dx + c * dy
        eth = (poses[b, 2] - poses[a, 2] + math.pi) % (2.0 * math.pi) - math.pi
        c, s = math.cos(delta[e, 2]), math.sin(delta[e, 2])
        dx, dy = ex - delta[e, 0], ey - delta[e, 1]
        r[0], r[1] = c * dx + s * dy, -s * dx + c * dy
        r[2] = (eth - delta[e, 2] + math.pi) % (2.0 * math.pi) - math.pi
        q = 0.0
        for u in range(3):
            for v in range(3):
                q += r[u] * info[e, u, v] * r[v]
        if q < scale2:
            ok[e] = True
            deg[a + 1] += 1
            deg[b + 1] += 1
    ptr = np.cumsum(deg)
    fill = ptr[:-1].copy()
    to = np.empty(ptr[-1], dtype=np.int64)
    for e in range(m):
        if ok[e]:
            a, b = ij[e, 0], ij[e, 1]
            to[fill[a]] = b
            fill[a] += 1
            to[fill[b]] = a
            fill[b] += 1
    return _graph_distances(path_m, ptr, to, src, reach, targets)


def _rotate_information(info: FloatArray, theta: float) -> FloatArray:
    """Information of ``(x, y, theta)`` in the map frame -> in a frame rotated by ``theta``.

    A perturbation ``d_local`` of the relative pose moves the map pose by
    ``A d_local`` with ``A = blockdiag(R(theta), 1)``, so ``I_local = A^T I_map A``.
    """
    c, s = math.cos(theta), math.sin(theta)
    A = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    info_local: FloatArray = A.T @ info @ A
    return info_local


def _sym(m: FloatArray) -> FloatArray:
    return 0.5 * (m + m.T)


class PoseGraphSlam:
    """A 2D pose graph with a scan-matching front end and GTSAM back end.

    Node ``k`` is keyframe ``k``. Node 0 is anchored at ``T_map_start`` (the map frame is the
    odometry frame at mission start, interfaces.md).

    :param config: :class:`~perception.config.SlamConfig`.
    """

    def __init__(self, config: SlamConfig, T_map_start: Pose2 | None = None) -> None:
        import gtsam

        self._gtsam = gtsam
        self.config = config
        self.T_map_start = T_map_start
        self.stats = SlamStats()
        self.edges: list[GraphEdge] = []
        self._odom: list[Pose2] = []
        self._points: list[np.ndarray] = []  # per node, (M, 2) float32, base frame
        # per node: (parent node, motion parent -> node without scan matching); (-1, I) for 0
        self._parent: list[tuple[int, Pose2]] = []
        self._poses = np.zeros((0, 3))  # current estimate, (N, 3)
        self._path_length = np.zeros(0)  # odometry path length at each node, m
        self._z = np.zeros(0)  # height of each node (levels), m
        self._loop_pairs: list[tuple[int, int]] = []  # accepted loop closures (j, k)
        self._loops_at: dict[int, list[int]] = {}  # the same, k -> [j, ...]
        # the same with their measurements, k -> [(j, T_j_k), ...] (`_confirmed`)
        self._ties: dict[int, list[tuple[int, Pose2]]] = {}
        # and their edges, in the order accepted, with their nodes (M, 2), measurements
        # (M, 3) and information (M, 3, 3) as arrays (`_tie_lengths`; capacity doubled)
        self._closures: list[GraphEdge] = []
        self._closure_ij = np.zeros((0, 2), dtype=np.int64)
        self._closure_delta = np.zeros((0, 3))
        self._closure_info = np.zeros((0, 3, 3))
        # The graph is kept as Python objects: edges [0, _n_committed) are in the solver,
        # the rest are pending until the next successful update (they can still be dropped
        # or replaced when the update fails, see `_contain`).
        self._factors: list[Any] = []  # gtsam factor of each edge (parallel to `edges`)
        self._prior: Any = None
        self._n_committed = 0  # edges in the solver
        self._n_good = 0  # nodes in the last good estimate (poses[:_n_good])
        self._isam: gtsam.ISAM2 | None = self._new_isam() if config.optimizer == "isam2" else None
        self._isam_stale = False  # the solver must be rebuilt from the graph before use
        self._retry_at = 0  # after an unrecovered failure: next node to try a rebuild at
        self._poison_next = False  # fault injection: the next keyframe's factors are ill-posed
        self.events: list[dict[str, object]] = []  # contained solver failures, oldest first
        self._pending_events: list[dict[str, object]] = []  # not yet taken by pop_events
        self.version = 0
        self._last_lc_node = -(10**9)
        # loop-closure targets (`_loop_target`): node -> (its window's poses, points, target),
        # the most recently used last
        self._targets: OrderedDict[int, tuple[FloatArray, FloatArray, MatchTarget | None]] = (
            OrderedDict()
        )
        # held places' maps (`_held_target`): nodes -> (their poses, points, target)
        self._held_maps: OrderedDict[
            tuple[int, ...], tuple[FloatArray, FloatArray, MatchTarget | None]
        ] = OrderedDict()
        # rejected loop-closure pairs (j, k) -> the relative estimate T_j_k they were tried at
        self._rejected: dict[tuple[int, int], Pose2] = {}
        # candidate node j -> (keyframe k, estimate T_j_k) of its newest rejected search
        self._searched: dict[int, tuple[int, Pose2]] = {}
        # where the last localization in a held place failed (`localize`), None after one held
        self._revisit_failed: Pose2 | None = None
        # candidate node j -> [(keyframe k, estimate T_j_k, fitness)] of its verifications
        # online that failed for fitness (`_failed_nearby`), the last loop_closure_window
        # keyframes' only (`_record_failed`), and their (k, j) in the order recorded
        self._failed: dict[int, list[tuple[int, Pose2, float]]] = {}
        self._failed_order: deque[tuple[int, int]] = deque()

    # --- read access --------------------------------------------------------------------
    def __len__(self) -> int:
        return self._poses.shape[0]

    def poses(self) -> FloatArray:
        """(N, 3) current estimate, map frame (a copy)."""
        return self._poses.copy()

    def pose(self, k: int) -> Pose2:
        return Pose2.from_array(self._poses[k])

    def parent(self, k: int) -> tuple[int, Pose2]:
        """``(j, T_j_k)``: the node ``k`` follows and the motion from it measured without
        scan matching (odometry; after a stretch localized in a held place, see
        :meth:`localize`, the localization plus the odometry since). ``(-1, identity)`` for
        node 0."""
        return self._parent[k]

    def points(self, k: int) -> np.ndarray:
        """Thinned scan points of node ``k``, (M, 2) base frame."""
        return self._points[k].astype(np.float64)

    # --- noise models -------------------------------------------------------------------
    def _odom_information(self) -> FloatArray:
        c = self.config
        return np.diag(
            [c.odometry_sigma_xy_m**-2, c.odometry_sigma_xy_m**-2, c.odometry_sigma_theta_rad**-2]
        )

    def _noise(self, info: FloatArray, robust: bool) -> Any:  # a gtsam noise model
        gtsam = self._gtsam
        base = gtsam.noiseModel.Gaussian.Information(_sym(info))
        if not robust or self.config.robust_kernel == "none":
            return base
        k = self.config.robust_kernel_scale
        est = (
            gtsam.noiseModel.mEstimator.Cauchy.Create(k)
            if self.config.robust_kernel == "cauchy"
            else gtsam.noiseModel.mEstimator.Huber.Create(k)
        )
        return gtsam.noiseModel.Robust.Create(est, base)

    def _factor(self, edge: GraphEdge) -> Any:
        d = edge.delta
        return self._gtsam.BetweenFactorPose2(
            edge.i,
            edge.j,
            self._gtsam.Pose2(d.x, d.y, d.theta),
            self._noise(edge.information, edge.robust),
        )

    def _add_edge(self, edge: GraphEdge) -> None:
        self.edges.append(edge)
        self._factors.append(self._factor(edge))

    # --- local maps ---------------------------------------------------------------------
    def _local_points(self, nodes: Sequence[int], frame: Pose2) -> FloatArray:
        """Points of ``nodes`` at their current estimates, expressed in ``frame`` (map->frame)."""
        if not len(nodes):
            return np.zeros((0, 2))
        inv = frame.inverse()
        # Every node's points moved by its pose in one pass over the stacked points: the
        # same operations per point as `Pose2.transform_points` node by node (the same
        # bits), without a Python call and three temporaries per node (revisit checks
        # gather 60 nodes). The poses ``inv @ self.pose(n)`` are composed here on floats,
        # the same operations in the same order as `Pose2.__matmul__` and the heading
        # normalised as `Pose2` does (the same bits), without a `Pose2` per node: that
        # was half of this method's cost late in a long log (FR079: 3,643 of the last
        # tenth's 4,670 `pose` calls), where a revisit's map gathers 60 nodes.
        ci, si, ith = math.cos(inv.theta), math.sin(inv.theta), inv.theta
        c_l, s_l, x_l, y_l = [], [], [], []
        for x, y, th in self._poses[np.asarray(nodes, dtype=np.int64)].tolist():
            t = normalize_angle(ith + normalize_angle(th))
            c_l.append(math.cos(t))
            s_l.append(math.sin(t))
            x_l.append(inv.x + ci * x - si * y)
            y_l.append(inv.y + si * x + ci * y)
        counts = [self._points[n].shape[0] for n in nodes]
        c = np.repeat(c_l, counts)
        s = np.repeat(s_l, counts)
        tx = np.repeat(x_l, counts)
        ty = np.repeat(y_l, counts)
        p = np.concatenate([self._points[n] for n in nodes]).astype(np.float64)
        out = np.empty_like(p)
        out[:, 0] = c * p[:, 0] - s * p[:, 1] + tx
        out[:, 1] = s * p[:, 0] + c * p[:, 1] + ty
        return voxel_thin(out, self.config.scan_voxel_m)

    # --- main entry ---------------------------------------------------------------------
    def add_keyframe(
        self,
        T_odom_base: Pose2,
        points_base: FloatArray,
        parent: tuple[int, Pose2] | None = None,
        z_m: float = 0.0,
    ) -> int:
        """Add a node for a keyframe with raw odometry ``T_odom_base`` and 2D scan points.

        :param points_base: (M, 2) scan endpoints in the base frame (NaN rows dropped).
        :param parent: ``(node j, T_j_k)``: the node the new one follows and the motion from
            it, measured without this scan (the world model passes the node it was last
            localized against, see :meth:`localize`, with the motion since). Default: the
            previous node and the odometry since it.
        :param z_m: the keyframe's height (multi-level worlds): loop closures and revisits
            only involve keyframes within ``loop_closure_max_dz_m`` in height, so that a
            gallery is never matched with the corridor below it. 0 for a planar robot.
        :returns: the node id.
        :raises PerceptionError: ``parent`` names a node that does not exist.
        """
        t0 = time.perf_counter()
        gtsam = self._gtsam
        cfg = self.config
        pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        pts = voxel_thin(pts, cfg.scan_voxel_m)
        k = len(self._odom)
        if k and parent is None:
            parent = (k - 1, self._odom[k - 1].between(T_odom_base))
        if parent is not None and not 0 <= parent[0] < k:
            raise PerceptionError(f"parent node {parent[0]} of node {k} does not exist")
        self._odom.append(T_odom_base)
        self._points.append(pts.astype(np.float32))
        self._parent.append(parent if parent is not None else (-1, Pose2.identity()))
        step = 0.0 if k == 0 else self._odom[k - 1].distance_to(T_odom_base)
        prev_len = self._path_length[-1] if k else 0.0
        self._path_length = np.append(self._path_length, prev_len + step)
        self._z = np.append(self._z, float(z_m))
        if k == 0:
            # the map frame is the odometry frame at mission start (interfaces.md)
            pose = self.T_map_start if self.T_map_start is not None else T_odom_base
            prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))
            self._prior = gtsam.PriorFactorPose2(0, gtsam.Pose2(pose.x, pose.y, pose.theta), prior)
        else:
            assert parent is not None
            j, d_odom = parent
            prev = self.pose(j)
            pred = prev @ d_odom
            pose, edge = self._odometry_edge(k, j, prev, pred, d_odom, pts)
            if self._poison_next:
                edge = self._poison(edge)
            self._add_edge(edge)
        self._poses = np.vstack([self._poses, pose.as_array()[None]])
        self.stats.keyframes = k + 1
        self.stats.front_end_time_s += time.perf_counter() - t0
        if cfg.loop_closure and cfg.frontend == "graph_slam" and k % cfg.loop_closure_every == 0:
            self._try_loop_closures(k)
        poisoned = self._poison_next and k > 0
        if poisoned:
            self._poison_next = False
            self._add_poisoned_loop_closure(k)
        if not poisoned and self._may_defer(k):
            # the new node at its edge's prediction, which is what the leaf update of
            # iSAM2 gives it (`_leaf_update`); the pending factors go in with the next update
            self.stats.updates_deferred += 1
            self.version += 1
        else:
            # Gauss-Newton steps beyond the update's one for a closure that pulls the estimate
            # (a return metres off); one the estimate satisfies within its noise is already
            # linearized near its solution (Kaess et al. 2012, sec. 5: relinearization is
            # needed where the estimate moved)
            pulled = poisoned or any(
                "loop_closure" in e.kind and not self._within_noise(e)
                for e in self.edges[self._n_committed :]
            )
            self._optimize(extra_iterations=2 if pulled else 0)
        return k

    def _within_noise(self, e: GraphEdge) -> bool:
        """Does the estimate satisfy the constraint ``e`` within its noise (Mahalanobis
        distance of its residual below ``robust_kernel_scale``, the quadratic part of the
        robust kernel)?"""
        d = e.delta.between(self.pose(e.i).between(self.pose(e.j)))
        v = np.array([d.x, d.y, d.theta])
        return bool(float(v @ e.information @ v) < self.config.robust_kernel_scale**2)

    def _may_defer(self, k: int) -> bool:
        """May keyframe ``k``'s update wait, batched with the next ones'?

        Loop-closure batching (issue 16): an iSAM2 update holding a loop closure
        re-eliminates the cliques on the paths from both of its nodes to the root of the
        Bayes tree, i.e. the whole loop, and reads the whole estimate (Kaess et al. 2012,
        iSAM2, sec. 4: the cost of an update is that of the variables it marks, not of the
        factors it adds); k closures added in one update cost about one. In a place
        revisited, most closures accepted are ones the estimate already satisfies, each
        next to one accepted a keyframe or two before (ACES: 35-55 a late tenth of the log
        against 9 in the first). A closure whose residual at the estimate is within its
        noise (Mahalanobis distance below ``robust_kernel_scale``, the kernel's quadratic
        part) moves the estimate by less than its own uncertainty, so the decisions of the
        next keyframes (candidates, ICP starts, held places) can be made on the estimate
        without it. They wait while every pending closure is so satisfied, for at most
        ``loop_closure_batch_keyframes`` keyframes; one that is not (the first closure of
        a return, the estimate metres off) goes in at once with those waiting, as do any
        pending factors when the graph is read by `optimize_batch`, the global passes or
        a fault injection (they call `_optimize`). Incremental updates without closures are
        not deferred (a leaf update costs the new node only). A looser bound (0.1 m and
        2 degrees, the search's step) deferred closures still pulling the estimate by a
        degree or two, and a bag and the log of the same data then took different closures
        (ACES's first 1,000 lines: 203 against 85 transient points). Missions see it too:
        the pose lacks the waiting closures, each within its noise, for at most that many
        keyframes."""
        n = self.config.loop_closure_batch_keyframes
        if n <= 0 or self._isam is None or self._isam_stale or self._n_good == 0:
            return False
        if k - self._n_good + 1 >= n:  # the oldest node waiting: n keyframes are enough
            return False
        closures = 0
        for e in self.edges[self._n_committed :]:
            if e.kind == "loop_closure":
                if not self._within_noise(e):
                    return False
                closures += 1
            elif e.kind not in ("scan_match", "odometry"):
                return False
        return closures > 0

    def _odometry_edge(
        self, k: int, j: int, prev: Pose2, pred: Pose2, d_odom: Pose2, pts: FloatArray
    ) -> tuple[Pose2, GraphEdge]:
        """The edge parent ``j`` -> ``k``: the scan matched to the local map, or odometry."""
        cfg = self.config
        odom_info = self._odom_information()
        if cfg.scan_matching and cfg.frontend == "graph_slam" and pts.shape[0] >= 10:
            if j == k - 1:
                nodes = list(range(max(0, k - cfg.local_map_keyframes), k))
            else:  # after a stretch localized in a held place: the map around the parent
                near = self._nodes_near(pred, cfg.revisit_radius_m + 1.0, k, float(self._z[k]))
                nodes = sorted(set(near[: cfg.local_map_keyframes]) | {j})
            tgt_pts = self._local_points(nodes, Pose2.identity())  # map frame
            if tgt_pts.shape[0] >= 10:
                target = MatchTarget.build(tgt_pts)
                # the odometry prior is on the relative motion: rotate it into the map frame
                prior_info = _rotate_information(odom_info, -prev.theta)

                def match(
                    start: Pose2, reach_m: float, reach_rad: float
                ) -> tuple[MatchResult, bool]:
                    self.stats.icp_runs += 1
                    res = icp_2d(
                        pts,
                        target,
                        start,
                        cfg.scan_match_max_correspondence_m,
                        cfg.scan_match_iterations,
                        cfg.scan_match_inlier_m,
                        cfg.scan_match_point_sigma_m,
                        prior=(pred, prior_info),
                    )
                    self.stats.icp_iterations += res.iterations
                    corr = pred.between(res.T_target_source)
                    ok = (
                        res.fitness >= cfg.scan_match_min_fitness
                        and res.rmse_m <= cfg.scan_match_max_rmse_m
                        and math.hypot(corr.x, corr.y) <= reach_m
                        and abs(corr.theta) <= reach_rad
                    )
                    return res, ok

                res, ok = match(
                    pred, cfg.scan_match_max_correction_m, cfg.scan_match_max_correction_rad
                )
                # Accepted but holding little of the scan: possibly a local minimum next to
                # the true alignment (FR079 keyframe 900: odometry 8 deg off in a turn on
                # the spot, ICP stopped 6.4 deg short at fitness 0.54, the true alignment
                # holds 0.95). The search below is tried too; the better-held result wins.
                weak = ok and res.fitness < cfg.scan_match_confident_fitness
                first = res
                if (not ok or weak) and (
                    cfg.scan_match_search_xy_m > 0 or cfg.scan_match_search_theta_rad > 0
                ):
                    # ICP from the prediction failed or held little. Odometry can be ~10 deg off in a
                    # turn on the spot (ACES): far points then miss the ICP gate and ICP
                    # settles in a local minimum; and FR079's raw odometry integrates reverse
                    # driving as forward (ODOM tv < 0, pose moving ahead): a 2x step error.
                    # A correlative search (Olson 2009) around the prediction, its window
                    # grown with the step, gives ICP a start inside its basin.
                    # Likewise the rotation window grows with the odometry's own turn:
                    # wheel odometry's heading error scales with the turn (MIT CSAIL: up to
                    # 20 degrees off in a 46 degree step between two scans, FLASER poses
                    # that lag and then jump), beyond a fixed window.
                    step = math.hypot(d_odom.x, d_odom.y)
                    window = cfg.scan_match_search_xy_m + cfg.scan_match_search_step_factor * step
                    window_rad = (
                        cfg.scan_match_search_theta_rad
                        + cfg.scan_match_search_turn_factor * abs(d_odom.theta)
                    )
                    self.stats.correlative_searches += 1
                    start, best, second, runner_up = correlative_search_runner_up(
                        pts, tgt_pts, pred, window, window_rad
                    )
                    reach = (
                        max(cfg.scan_match_max_correction_m, window + 0.1),
                        max(cfg.scan_match_max_correction_rad, window_rad + math.radians(2.0)),
                    )
                    res, ok = match(start, *reach)
                    corr = pred.between(res.T_target_source)
                    if ok and (
                        math.hypot(corr.x, corr.y) > cfg.scan_match_max_correction_m
                        or abs(corr.theta) > cfg.scan_match_max_correction_rad
                    ):
                        # a correction beyond the normal bound: only a clear winner (best vs
                        # second-best peak, Olson 2009), not a slide along a corridor
                        ok = best > 0 and second / best <= cfg.scan_match_max_ambiguity
                        if not ok and best > 0 and runner_up is not None:
                            # The coarse grid is blurred with the window (a scan-less gap of
                            # 8.7 s and 88 deg on MIT CSAIL: 0.37 m cells, runner-up 0.92 of
                            # the best): refine the runner-up too. A look-alike holds under
                            # ICP nearly as well as the winner; a flank or a wrong heading
                            # does not (there: fitness 0.30 against 0.71).
                            alt, _ = match(runner_up, *reach)
                            same = alt.T_target_source.is_close(
                                res.T_target_source, tol_m=0.1, tol_rad=math.radians(2.0)
                            )
                            ok = same or (alt.fitness <= cfg.scan_match_max_ambiguity * res.fitness)
                            if ok:
                                self.stats.scan_matches_disambiguated += 1
                    if weak and not (ok and res.fitness > first.fitness):
                        res, ok = first, True  # the search found nothing better held
                    elif ok:
                        self.stats.scan_matches_searched += 1
                if ok:
                    self.stats.scan_matches_accepted += 1
                    pose = res.T_target_source
                    # ICP information is of the map-frame pose of k; express it in k's frame
                    info = _rotate_information(res.information, pose.theta) + odom_info
                    return pose, GraphEdge(j, k, prev.between(pose), info, "scan_match")
                self.stats.scan_matches_rejected += 1
        return pred, GraphEdge(j, k, d_odom, odom_info, "odometry")

    def _nodes_near(self, at: Pose2, radius_m: float, upto: int, z_m: float = 0.0) -> list[int]:
        """Nodes ``< upto`` within ``radius_m`` of ``at`` (current estimate) and within
        ``loop_closure_max_dz_m`` of height ``z_m`` (levels), nearest first."""
        P = self._poses[:upto]
        d = np.hypot(P[:, 0] - at.x, P[:, 1] - at.y)
        same_level = np.abs(self._z[:upto] - z_m) <= self.config.loop_closure_max_dz_m
        near = np.flatnonzero((d <= radius_m) & same_level)
        return [int(i) for i in near[np.argsort(d[near], kind="stable")]]

    def localize(
        self, points_base: FloatArray, pred: Pose2, upto: int | None = None, z_m: float = 0.0
    ) -> tuple[int, Pose2] | None:
        """Register a scan against the map of a place the graph already holds (issue 22's
        rule for a graph the size of the place, not of the run).

        The sonar mapping paper's idea (3.2): where the robot re-enters an area that is
        already mapped, the scan is matched against that (static) map to correct the pose
        instead of adding to it. The place is held when nodes older than
        ``upto`` (default: all but the last ``loop_closure_min_separation``; a revisit, not
        the trail just driven) lie within
        ``revisit_radius_m`` of the prediction, and the scan, matched to their local map by
        ICP from ``pred``, adds no new information: at least ``revisit_min_fitness`` of its
        points fall on the map, with the RMSE and correction bounds of a scan match (in a
        corridor, corrected across it only: `_localization`), and
        it sees through no more than ``revisit_max_see_through`` of what the older nodes
        within ``revisit_check_radius_m`` mapped (`seen_through`: a bent map, e.g. after a
        wrong loop closure, is re-observed by new keyframes, where the consistency test
        can see it). Then no keyframe is needed: the caller keeps the pose and makes the
        next keyframe, if any, a child of the node returned. After a failed attempt none is
        tried within ``revisit_retry_m`` of where it failed (``retry`` in
        ``revisit_rejections``): a budget per distance travelled, not per keyframe.

        :param points_base: (M, 2) scan endpoints, base frame, m.
        :param pred: the predicted map pose of the base.
        :param upto: only nodes ``< upto`` are the held place (the world model passes the
            first node within ``revisit_min_path_m`` of driving: a node count alone would
            keep the end of the first pass out of reach while no keyframes are made).
        :param z_m: the robot's height (levels): only nodes of its level are the place.
        :returns: ``(node j, T_j_base)`` (the nearest such node and the base pose in its
            frame), or ``None`` when the scan should make a keyframe.
        """
        cfg = self.config
        last = len(self) - cfg.loop_closure_min_separation if upto is None else min(upto, len(self))
        if (
            not cfg.revisit_skip
            or cfg.frontend != "graph_slam"
            or last <= 0
            or len(self) < cfg.revisit_min_keyframes
        ):
            return None
        near = self._nodes_near(pred, cfg.revisit_radius_m, last, z_m)
        if not near:  # new ground (or only the trail just driven)
            return None
        failed = self._revisit_failed
        if failed is not None and failed.distance_to(pred) < cfg.revisit_retry_m:
            # A scan that did not fit the held map (people, clutter the map lacks, a view
            # it never had) is followed by scans of nearly the same view: not tried again
            # until the robot has moved on (the budget per distance, issue 16).
            r = self.stats.revisit_rejections
            r["retry"] = r.get("retry", 0) + 1
            return None
        pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 2)
        pts = voxel_thin(pts[np.isfinite(pts).all(axis=1)], cfg.scan_voxel_m)
        if pts.shape[0] < 20:
            return None
        t0 = time.perf_counter()
        nodes: set[int] = set()
        for j in near[:3]:  # the map of the place: the nearest nodes and their neighbours
            nodes.update(self._window(j))
        tgt, target = self._held_target(sorted(n for n in nodes if n < last))
        self.stats.revisit_tries += 1
        T, reason = self._localization(pts, tgt, pred, target)
        if not reason:
            assert T is not None
            around = self._nodes_near(pred, cfg.revisit_check_radius_m, last, z_m)
            mapped = self._local_points(around[:60], T)
            through = seen_through(pts, mapped, cfg.revisit_check_range_m, 0.3)
            if through > max(cfg.revisit_max_see_through * len(mapped), 5):
                reason = "seen_through"
                self.stats.revisits_contradicted += 1
        self.stats.front_end_time_s += time.perf_counter() - t0
        if reason:
            r = self.stats.revisit_rejections
            r[reason] = r.get(reason, 0) + 1
            self._revisit_failed = pred
            return None
        assert T is not None
        self._revisit_failed = None
        self.stats.revisits += 1
        j = near[0]
        return j, self.pose(j).between(T)

    def _held_target(self, nodes: list[int]) -> tuple[FloatArray, MatchTarget | None]:
        """The map of a held place (`localize`): ``nodes``' points in the map frame and
        their match target (``None`` below 20 points).

        Kept while those nodes' poses are unchanged (compared exactly: the map is a
        function of them), in a small LRU: the scans of a revisit test the same place one
        after the other, and neither a localization nor a keyframe added without a loop
        closure (a leaf update, `_leaf_update`) moves an older node."""
        key = tuple(nodes)
        poses = self._poses[nodes]
        hit = self._held_maps.get(key)
        if hit is not None and np.array_equal(hit[0], poses):
            self._held_maps.move_to_end(key)
            return hit[1], hit[2]
        tgt = self._local_points(nodes, Pose2.identity())
        target = MatchTarget.build(tgt) if tgt.shape[0] >= 20 else None
        self._held_maps[key] = (poses.copy(), tgt, target)
        if len(self._held_maps) > _HELD_CACHE:
            self._held_maps.popitem(last=False)
        return tgt, target

    def _localization(
        self, pts: FloatArray, tgt: FloatArray, pred: Pose2, target: MatchTarget | None = None
    ) -> tuple[Pose2 | None, str]:
        """ICP of the scan ``pts`` (base frame) to the held map ``tgt`` (map frame; its
        match target ``target`` when the caller has it) from ``pred``: the corrected map
        pose, or why not (``fitness``, ``rmse``, ``correction``, ``degenerate``,
        ``too_few_points``).

        In a corridor the scan fixes the pose across it and the heading but not along it
        (the smallest eigenvalue of the translational information below
        ``loop_closure_min_eigenvalue``): the correction is then applied across only and
        the pose along the corridor stays the prediction (odometry since the last
        localization), as a scan-match edge with its odometry prior would have it. Only a
        scan constraining no direction (open space) is ``degenerate``.
        """
        cfg = self.config
        if tgt.shape[0] < 20:
            return None, "too_few_points"
        self.stats.icp_runs += 1
        res = icp_2d(
            pts,
            target if target is not None else MatchTarget.build(tgt),
            pred,
            cfg.scan_match_max_correspondence_m,
            cfg.scan_match_iterations,
            cfg.scan_match_inlier_m,
            cfg.scan_match_point_sigma_m,
        )
        self.stats.icp_iterations += res.iterations
        self.stats.held_target_points += tgt.shape[0]
        T = res.T_target_source
        if res.fitness < cfg.revisit_min_fitness:
            return None, "fitness"
        if res.rmse_m > cfg.scan_match_max_rmse_m:
            return None, "rmse"
        if res.min_eigenvalue < cfg.loop_closure_min_eigenvalue:
            w, V = np.linalg.eigh(_sym(np.asarray(res.information)[:2, :2]))
            if w[-1] < cfg.loop_closure_min_eigenvalue:
                return None, "degenerate"
            v = V[:, 0]  # the direction the scan does not fix, map frame
            dt = np.array([T.x - pred.x, T.y - pred.y])
            dt -= v * float(v @ dt)
            T = Pose2(pred.x + float(dt[0]), pred.y + float(dt[1]), T.theta)
        corr = pred.between(T)
        if (
            math.hypot(corr.x, corr.y) > cfg.scan_match_max_correction_m
            or abs(corr.theta) > cfg.scan_match_max_correction_rad
        ):
            return None, "correction"
        return T, ""

    # --- loop closures ------------------------------------------------------------------
    def _window(self, k: int, back_only: bool = False) -> list[int]:
        w = self.config.loop_closure_window
        hi = k if back_only else min(len(self) - 1, k + w)
        return list(range(max(0, k - w), hi + 1))

    def _try_loop_closures(
        self,
        k: int,
        grow_radius: bool = True,
        spread: int | None = None,
        max_candidates: int | None = None,
        ties: dict[int, list[tuple[int, Pose2]]] | None = None,
    ) -> bool:
        """Verify loop-closure candidates for node ``k``; True when one was accepted.

        A pair whose places a satisfied closure already ties (`_confirmed`) is verified by
        ICP alone online, and not at all in the offline global pass, which passes
        ``ties`` (the loop closures of the estimate by later node) and looks for the loops
        the online pass missed. At most ``loop_closure_max_searches`` correlative searches
        per keyframe (the first candidates that need one), and no more candidates once
        ``loop_closure_max_accepted`` closures were accepted."""
        cfg = self.config
        last = k - cfg.loop_closure_min_separation
        if last < 0:
            return False
        P = self._poses
        d = np.hypot(P[: last + 1, 0] - P[k, 0], P[: last + 1, 1] - P[k, 1])
        # drift grows with the path travelled since node j: so does the search radius
        travelled = self._path_length[k] - self._path_length[: last + 1]
        growth = cfg.loop_closure_drift_fraction * travelled if grow_radius else 0.0 * travelled
        radius = np.minimum(cfg.loop_closure_radius_m + growth, cfg.loop_closure_max_radius_m)
        same_level = np.abs(self._z[: last + 1] - self._z[k]) <= cfg.loop_closure_max_dz_m
        cand = np.flatnonzero((d <= radius) & same_level)
        # a pair already constrained (within the local-map window) is not tried again
        w = cfg.loop_closure_window
        near_k = [j for kk in range(k - w, k + w + 1) for j in self._loops_at.get(kk, ())]
        if near_k:
            done = np.zeros(last + 1, dtype=bool)
            for j in near_k:
                done[max(0, j - w) : j + w + 1] = True
            cand = cand[~done[cand]]
        if cand.size == 0:
            return False
        # nearest relative to the expected drift first: an old node 3 m away after 100 m of
        # travel is a better hypothesis than a recent one 1 m away
        cand = cand[np.argsort(d[cand] / radius[cand])]
        chosen: list[int] = []
        spread = cfg.loop_closure_window if spread is None else spread
        n_max = cfg.loop_closure_max_candidates if max_candidates is None else max_candidates
        for c in cand.tolist():  # spread the candidates out along the trajectory
            if all(abs(c - o) > spread for o in chosen):
                chosen.append(c)
            if len(chosen) >= n_max:
                break
        # and always the oldest node in reach: closing the largest loop matters most
        oldest = int(cand.min())
        if all(abs(oldest - o) > cfg.loop_closure_window for o in chosen):
            chosen.append(oldest)
        Tk = self.pose(k)
        src: FloatArray | None = None  # k's local map, made when a pair is verified
        accepted = 0
        global_pass = ties is not None
        searches = 0
        registered: bool | None = None  # `_registered(k)`, asked when a search is due
        # `_tie_lengths(k, chosen)`, computed at the first verification
        ties_m: dict[int, float] | None = None
        for n_tried, j in enumerate(chosen):
            if accepted >= cfg.loop_closure_max_accepted:
                # The budget's other half: one closure ties the place, and the candidates
                # left (other passes through it) come again from the next keyframes, with
                # the estimate this closure has moved (`_loops_at` excludes only the pass
                # just closed). FR079: 382 closures instead of 477, 0.0428 m RPE (0.0434).
                self.stats.loop_closures_deferred += len(chosen) - n_tried
                break
            Tj = self.pose(j)
            init = Tj.between(Tk)
            if self._rejected_at(j, k, init) or (not global_pass and self._failed_nearby(j, k)):
                self.stats.loop_closures_skipped += 1
                continue
            confirmed = self._confirmed(j, k, self._ties if ties is None else ties)
            if confirmed and global_pass:
                # the pass looks for loops the online pass missed (`close_loops_globally`);
                # a closure of the estimate already ties these two places and the estimate
                # satisfies it: another is redundant (FR079: 151 of the pass's 170)
                self.stats.loop_closures_redundant += 1
                continue
            self.stats.loop_closures_tried += 1
            if src is None:
                src = self._local_points(self._window(k, back_only=True), Tk)
            tgt, target = self._loop_target(j)
            window = max(cfg.loop_closure_search_xy_m, float(radius[j]) - cfg.loop_closure_radius_m)
            search = not self._searched_recently(j, k) and not confirmed
            if search and registered is None:
                registered = not global_pass and self._registered(k)
            if search and registered:
                search = False
                self.stats.loop_closures_registered += 1
            if search and searches >= cfg.loop_closure_max_searches:
                # The budget: the candidates come nearest first relative to their drift
                # radius, and where a search closes a loop it is nearly always this
                # keyframe's first (FR079: 7 of 873 searches online closed one, 5 of them
                # the first; the others were found by ICP from the next keyframes, once the
                # first closure had moved the estimate). Most searches look for a place
                # behind a wall or seen from the other side, which no window finds.
                search = False
                self.stats.loop_closures_over_budget += 1
            self.stats.loop_closures_unsearched += int(not search)
            if ties_m is None:
                ties_m = self._tie_lengths(k, chosen, self._precheck_reach())
            res, reason, searched, fitness = self._verify(
                src, tgt, init, window, target, search, precheck_m=self._precheck_gate(ties_m[j])
            )
            searches += int(searched)
            if reason:
                self._rejected[(j, k)] = init
                if reason == "fitness" and fitness is not None and not global_pass:
                    self._record_failed(j, k, init, fitness)
                if searched:
                    self._searched[j] = (k, init)
                self.stats.loop_closures_rejected += 1
                self.stats.rejection_reasons[reason] = (
                    self.stats.rejection_reasons.get(reason, 0) + 1
                )
                continue
            assert res is not None
            cov = np.linalg.inv(res.information + 1e-9 * np.eye(3))
            cov += np.diag(
                [cfg.loop_closure_sigma_xy_m**2] * 2 + [cfg.loop_closure_sigma_theta_rad**2]
            )
            info = np.linalg.inv(cov)
            self._add_edge(GraphEdge(j, k, res.T_target_source, info, "loop_closure", robust=True))
            self._loop_pairs.append((j, k))
            self._loops_at.setdefault(k, []).append(j)
            self._ties.setdefault(k, []).append((j, res.T_target_source))
            self._append_closure(self.edges[-1])
            self.stats.loop_closures_accepted += 1
            accepted += 1
        return accepted > 0

    def _registered(self, k: int) -> bool:
        """Is keyframe ``k``'s pass registered to the map: a loop closure accepted in the
        last ``loop_closure_window`` keyframes (its local map) that the estimate satisfies
        within its noise (`_within_noise`)?

        Then the estimate around ``k`` is as good as the map's there, and a candidate ICP
        from the estimate cannot align is another pass the map holds apart from the one
        just closed (behind a wall, seen from the other side), not drift a window would
        find: no correlative search for it online (the global passes search at the final
        estimate). FR079: 153 of 347 online searches came within 4 keyframes of an
        accepted closure, none closed a loop. A closure the estimate does not satisfy yet
        (the first of a return metres off, which the robust kernel discounts) leaves the
        searches on: ACES's return to the start closes from them.
        """
        w = self.config.loop_closure_window
        for e in reversed(self.edges):
            if e.kind == "loop_closure" and k - w <= e.j <= k and self._within_noise(e):
                return True
            if e.kind in ("scan_match", "odometry") and e.j < k - w:
                return False  # sequential edges come in node order: older from here on
        return False

    def _append_closure(self, e: GraphEdge) -> None:
        """Keep the loop closure ``e`` for `_tie_lengths` (its rows of the arrays)."""
        n = len(self._closures)
        if n == self._closure_ij.shape[0]:  # full: double the capacity
            cap = max(64, 2 * n)
            self._closure_ij = np.resize(self._closure_ij, (cap, 2))
            self._closure_delta = np.resize(self._closure_delta, (cap, 3))
            self._closure_info = np.resize(self._closure_info, (cap, 3, 3))
        self._closure_ij[n] = (e.i, e.j)
        self._closure_delta[n] = e.delta.as_array()
        self._closure_info[n] = e.information
        self._closures.append(e)

    def _tie_lengths(self, k: int, nodes: Sequence[int], reach_m: float) -> dict[int, float]:
        """For each of ``nodes``: the length (m of odometry path) of the shortest path from
        ``k`` to it in the pose graph, its sequential chain weighing the path travelled
        between consecutive nodes and each loop closure the estimate satisfies within
        its noise (`_within_noise`) nothing; ``inf`` beyond ``reach_m``.

        The relative estimate of two nodes is as good as the constraints that tie them:
        a closure measures the relative pose of its two nodes (to its noise), and each
        metre of scan-matched chain drifts by ``loop_closure_drift_fraction`` (the model
        that grows the candidate radius), so the drift of the pair is at most that
        fraction of this length (`_precheck_gate`). Dijkstra from ``k``, bounded by
        ``reach_m`` (`_tie_distances`, which also tests the closures in one pass).
        """
        n = len(self._closures)
        dist = _tie_distances(
            self._poses, np.ascontiguousarray(self._path_length[: len(self)]),
            self._closure_ij[:n], self._closure_delta[:n], self._closure_info[:n], int(k),
            float(reach_m), self.config.robust_kernel_scale**2, np.asarray(nodes, dtype=np.int64),
        )  # fmt: skip
        return {int(j): float(dist[j]) for j in nodes}

    def _precheck_reach(self) -> float:
        """The longest tie (m of path) a pre-check gate is made for (`_precheck_gate`)."""
        cfg = self.config
        if cfg.loop_closure_drift_fraction <= 0:
            return 0.0
        return (
            cfg.loop_closure_search_xy_m - cfg.scan_match_inlier_m
        ) / cfg.loop_closure_drift_fraction

    def _precheck_gate(self, tie_m: float) -> float | None:
        """The gate of the pre-check (`_verify`), m, for a pair that constraints tie along
        ``tie_m`` of path (`_tie_lengths`), or ``None`` (no pre-check):
        ``scan_match_inlier_m`` plus the drift of that path
        (``loop_closure_drift_fraction``), at least ICP's correspondence gate
        (``scan_match_max_correspondence_m``); no pre-check where that exceeds
        ``loop_closure_search_xy_m`` (1.0 m: 30 m of path at 0.03).

        Where the pair's relative estimate is off by at most that drift, ICP from it moves
        ``k``'s points by about that much, and the fraction of them within the gate bounds
        what they hold within the inlier distance after it. A pair no satisfied closure
        ties within that path is verified in full: ACES's return to the start closes from
        ICP runs that corrected the estimate by 0.9-1.3 m, holding 0.15-0.22 of the points
        within 0.3 m at the estimate, and from searches of places the estimate had 0.1 of
        the points on (a closure satisfied 2.3 m back had tied the pass to another part of
        the map).
        """
        cfg = self.config
        if cfg.loop_closure_drift_fraction <= 0:
            return None
        gate = cfg.scan_match_inlier_m + cfg.loop_closure_drift_fraction * tie_m
        if gate > cfg.loop_closure_search_xy_m:
            return None
        return max(cfg.scan_match_max_correspondence_m, gate)

    def _searched_recently(self, j: int, k: int) -> bool:
        """Was the place of candidate ``j`` searched, and rejected, from just before ``k``?

        A correlative search of ``(j, k)`` looks for ``k``'s local map (its keyframes
        ``k - w .. k``, ``w = loop_closure_window``) in ``j``'s (``j - w .. j + w``) within a
        window around their relative estimate. When a candidate ``j2`` within ``w // 2``
        nodes of ``j`` was searched from ``k2`` at most ``w // 2`` keyframes before ``k``,
        the two searches share more than half of both local maps' scans, and where the
        estimate ``T_j2_k2`` has not moved since by the search's finest step (0.1 m, the
        coarse pass's 2 degrees), they cover the same poses: the search would see mostly
        what the rejected one saw (FR079: ~1 in 70 searches closes a loop; a place
        revisited is searched from every second keyframe that tries it instead of every
        one). ICP from the estimate still runs; a place is searched again once the robot
        has moved on by more than half a local map, or the estimate has moved.
        """
        h = self.config.loop_closure_window // 2
        for j2 in range(j - h, j + h + 1):
            rec = self._searched.get(j2)
            if rec is None or not 0 < k - rec[0] <= h:
                continue
            d = rec[1].between(self.pose(j2).between(self.pose(rec[0])))
            if math.hypot(d.x, d.y) < _SEARCH_STEP_M and abs(d.theta) < _SEARCH_STEP_RAD:
                return True
        return False

    def _record_failed(self, j: int, k: int, init: Pose2, fitness: float) -> None:
        """Record that the online verification of ``(j, k)`` from ``init`` failed for
        fitness, holding ``fitness`` (`_failed_nearby`), and forget the records no later
        keyframe reads: those of keyframes ``loop_closure_window`` or more before ``k``
        (online keyframes come in order), so the records stay bounded by the window."""
        self._failed.setdefault(j, []).append((k, init, fitness))
        self._failed_order.append((k, j))
        w = self.config.loop_closure_window
        while self._failed_order and self._failed_order[0][0] <= k - w:
            k2, j2 = self._failed_order.popleft()
            recs = [r for r in self._failed.get(j2, ()) if r[0] != k2]
            if recs:
                self._failed[j2] = recs
            else:
                self._failed.pop(j2, None)

    def _failed_nearby(self, j: int, k: int) -> bool:
        """Did a verification of a pair sharing most of ``(j, k)``'s local maps find them
        barely overlapping, at the estimate that still stands?

        The budget per place (issue 16): a verification of ``(j2, k2)`` holding less than
        ``loop_closure_retry_fitness`` of ``k2``'s local map (its keyframes
        ``k2 - w .. k2``) on ``j2``'s is not repeated for ``j`` within ``w // 2`` nodes of
        ``j2`` from the next keyframes ``k2 < k < k2 + w`` (``w = loop_closure_window``):
        their local maps share most of their scans with those that barely overlapped, and
        with the relative estimate ``T_j2_k2`` unmoved by the search's finest step (as
        `_searched_recently`) ICP starts where it failed. Most candidates in a building
        revisited many times are such pairs: another pass behind a wall or seen from the
        other side (FR079: 1,601 of 1,921 online verifications failed for fitness, median
        0.24; of the 992 that this rule skips, 9 had been accepted, those places closed from
        the keyframes after). The place is verified again once the robot has moved on by a
        local map, or the estimate has moved.
        """
        cfg = self.config
        if cfg.loop_closure_retry_fitness <= 0:
            return False
        h, w = cfg.loop_closure_window // 2, cfg.loop_closure_window
        for j2 in range(j - h, j + h + 1):
            for k2, init2, fitness in self._failed.get(j2, ()):
                if not 0 < k - k2 < w or fitness >= cfg.loop_closure_retry_fitness:
                    continue
                d = init2.between(self.pose(j2).between(self.pose(k2)))
                if math.hypot(d.x, d.y) < _SEARCH_STEP_M and abs(d.theta) < _SEARCH_STEP_RAD:
                    return True
        return False

    def _confirmed(self, j: int, k: int, ties: dict[int, list[tuple[int, Pose2]]]) -> bool:
        """Does a loop closure of the estimate tie the places of ``j`` and ``k``, and the
        estimate satisfy it to the search's finest step (0.1 m, 2 degrees)?

        A closure ``(j2, k2)`` with ``j2`` and ``k2`` within ``2 * loop_closure_window``
        nodes of ``j`` and ``k`` measures the relative pose of the two places; the pair's
        estimate is that closure composed with the short scan-matched chains on either
        side. Where the estimate agrees with it, ``T_j_k`` is right to centimetres and
        ICP from it is inside its basin: a failed ICP means the two local maps do not
        overlap (the other side of a wall, a different view), which a search cannot
        change. The offline global pass (`close_loops_globally`) searches where the
        estimate can be metres off: places no closure ties yet (a return the online
        pass never closed, ACES's first 940 s), or one the estimate does not satisfy
        yet (a closure the robust kernel still discounts). FR079: none of the 1,196
        searches of its global passes closed a loop, 523 of them confirmed. Online the
        same holds (the closures accepted so far, `_ties`): on FR079 the searches of
        confirmed pairs online (371 of 1,245) closed none.
        """
        span = 2 * self.config.loop_closure_window
        for k2 in range(k - span, k + span + 1):
            for j2, delta in ties.get(k2, ()):
                if abs(j2 - j) > span:
                    continue
                d = delta.between(self.pose(j2).between(self.pose(k2)))
                if math.hypot(d.x, d.y) < _SEARCH_STEP_M and abs(d.theta) < _SEARCH_STEP_RAD:
                    return True
        return False

    def _rejected_at(self, j: int, k: int, init: Pose2) -> bool:
        """Was the pair ``(j, k)`` rejected before at (nearly) this relative estimate?

        The verification (`_verify`) is a function of the pair's relative estimate ``init``
        and of the two local maps; re-running it where the estimate has not moved by more
        than the finest resolution of the search (the scan thinning cell ``scan_voxel_m``
        in translation, the fine correlative step of 0.5 degree in rotation) gives the
        same answer at the same cost. The offline global passes (`close_loops_globally`)
        otherwise re-verify every pair tried online or in the previous pass (FR079: 3,272
        of 7,357 verifications, 4 of them accepted on the second try).
        """
        prev = self._rejected.get((j, k))
        if prev is None:
            return False
        d = prev.between(init)
        return (
            math.hypot(d.x, d.y) < self.config.scan_voxel_m and abs(d.theta) < FINE_THETA_STEP_RAD
        )

    def _loop_target(self, j: int) -> tuple[FloatArray, MatchTarget | None]:
        """The local map of node ``j``'s window in ``j``'s frame, and its match target
        (``None`` below 20 points).

        Kept while the window's poses are unchanged (compared exactly: the local map is a
        function of them): the offline global pass (`close_loops_globally`) tries the same
        nodes for many later ones at one estimate, and online the keyframes of a revisit
        try the same old nodes one after the other, whose poses an incremental update
        without a loop closure leaves as they were. At most `_TARGET_CACHE` of them.
        """
        nodes = self._window(j)
        poses = self._poses[nodes]
        hit = self._targets.get(j)
        if hit is not None and hit[0].shape == poses.shape and np.array_equal(hit[0], poses):
            self._targets.move_to_end(j)
            return hit[1], hit[2]
        tgt = self._local_points(nodes, self.pose(j))
        # normals on first use: a pair the pre-check rules out never needs them (`_verify`)
        target = MatchTarget.build(tgt, lazy=True) if tgt.shape[0] >= 20 else None
        self._targets[j] = (poses.copy(), tgt, target)
        self._targets.move_to_end(j)
        if len(self._targets) > _TARGET_CACHE:
            self._targets.popitem(last=False)
        return tgt, target

    def _verify(
        self,
        src: FloatArray,
        tgt: FloatArray,
        init: Pose2,
        window_m: float,
        target: MatchTarget | None = None,
        search: bool = True,
        precheck_m: float | None = None,
    ) -> tuple[MatchResult | None, str, bool, float | None]:
        """Register ``src`` (frame k) to ``tgt`` (frame j) from ``init``: the result, ''
        if accepted (else why not), whether a correlative search ran, and the fitness the
        verification held (at most, when the pre-check below ruled it out: then no
        result). ``target``: ``tgt``'s match target when the caller has it; ``search``: a
        correlative search when ICP from ``init`` fails (`_searched_recently`).

        **Pre-check** (issue 16: the verifications of pairs no closure ties, most of a
        long loopy log's, homing paper IV's hypotheses "verified" by registration): given
        ``precheck_m``, the gate `_precheck_gate` makes from the drift of the path that
        ties the pair in the graph, ICP from ``init`` is not run when fewer than
        ``loop_closure_min_fitness`` and ``loop_closure_retry_fitness`` of ``src``'s
        points lie within the gate of a ``tgt`` point at ``init``: it would fail for
        fitness and be recorded as holding little (`_failed_nearby`); a search, when due,
        runs as after a failed ICP. Why: fitness counts the points within
        ``scan_match_inlier_m`` of ``tgt`` at ICP's solution; where the solution moves no
        point by more than the gate less that distance (the pair's drift, at least 0.2
        m) from ``init``, each of them lay within the gate at ``init``, so the fraction
        within it bounds the fitness. One pass of nearest neighbours on the bucket grid,
        against ICP's ~12 iterations and the target's normals (`MatchTarget.build` lazy),
        which a ruled-out pair never needs. ACES, FR079 and MIT CSAIL build the same
        trajectory and graph to the bit with and without it (FR079: 295 of 1,290 online
        verifications and 650 of 1,456 in the global passes without ICP); a gate of 0.3
        m for every pair would have ruled out ACES's return to the start (ICP from 0.15 of
        the points within 0.3 m, corrected by 1.3 m), whose tie is the whole loop.
        """
        cfg = self.config
        if src.shape[0] < 20 or tgt.shape[0] < 20:
            return None, "too_few_points", False, None
        self.stats.loop_source_points += src.shape[0]
        self.stats.loop_target_points += tgt.shape[0]
        target = target if target is not None else MatchTarget.build(tgt, lazy=True)
        can_search = cfg.loop_closure_search_xy_m > 0 or cfg.loop_closure_search_theta_rad > 0
        # The pre-check (docstring): ICP from the estimate cannot hold enough
        bound = 1.0 if precheck_m is None else target.overlap(src, init, precheck_m)
        # below the retry fitness too: the verification would be recorded as holding little
        # either way (`_failed_nearby`), so the next keyframes decide as after a full one
        floor = cfg.loop_closure_min_fitness
        if cfg.loop_closure_retry_fitness > 0:
            floor = min(floor, cfg.loop_closure_retry_fitness)
        ruled_out = bound < floor
        if ruled_out:
            self.stats.loop_closures_prechecked += 1
            if not (search and can_search):
                return None, "fitness", False, bound

        def run(start: Pose2) -> MatchResult:
            self.stats.icp_runs += 1
            res = loop_closure_icp(src, target, start, cfg)
            self.stats.icp_iterations += res.iterations
            return res

        good = False
        if not ruled_out:
            res = run(init)
            good = (
                res.fitness >= cfg.loop_closure_min_fitness
                and res.rmse_m <= cfg.loop_closure_max_rmse_m
            )
        searched = False
        best = second = 0.0
        if not good and search and can_search:
            self.stats.correlative_searches += 1
            start, best, second = correlative_search_peaks(
                src, tgt, init, window_m, cfg.loop_closure_search_theta_rad
            )
            res = run(start)
            searched = True
        corr = init.between(res.T_target_source)
        # a wide search finds more look-alikes: demand more overlap from its result
        wide = searched and window_m > cfg.loop_closure_search_xy_m + 1e-9
        if res.fitness < cfg.loop_closure_min_fitness + (0.1 if wide else 0.0):
            return res, "fitness", searched, res.fitness
        if res.rmse_m > cfg.loop_closure_max_rmse_m:
            return res, "rmse", searched, res.fitness
        if res.min_eigenvalue < cfg.loop_closure_min_eigenvalue:
            return res, "degenerate", searched, res.fitness
        # best vs second-best peak of the correlative search (Olson 2009): a wide window
        # over repetitive structure has look-alike peaks; only a clear winner is trusted
        if wide and best > 0 and second / best > cfg.loop_closure_max_ambiguity:
            return res, "ambiguous", searched, res.fitness
        reach = window_m if searched else cfg.loop_closure_search_xy_m
        if (
            math.hypot(corr.x, corr.y) > reach + 0.3
            or abs(corr.theta) > cfg.loop_closure_search_theta_rad + 0.1
        ):
            return res, "too_far", searched, res.fitness
        return res, "", searched, res.fitness

    # --- fault injection ----------------------------------------------------------------
    def inject_false_loop_closure(self, offset_m: float) -> GraphEdge:
        """Add a wrong loop closure on purpose (homing paper IV's fault).

        Between the newest node k and the nearest older node j (excluding the last
        ``loop_closure_min_separation``; the oldest available node when none is near), the
        constraint claims k is ``offset_m`` to the left of where the estimate has it (in
        j's frame), with a strong, non-robust noise model, so the optimised map is bent.

        :raises PerceptionError: fewer than two keyframes.
        """
        n = len(self)
        if n < 2:
            raise PerceptionError("cannot inject a false loop closure with fewer than 2 keyframes")
        k = n - 1
        last = max(0, k - self.config.loop_closure_min_separation)
        P = self._poses
        d = np.hypot(P[: last + 1, 0] - P[k, 0], P[: last + 1, 1] - P[k, 1])
        j = int(np.argmin(d)) if last > 0 else 0
        true_rel = self.pose(j).between(self.pose(k))
        wrong = Pose2(0.0, float(offset_m), 0.0) @ true_rel
        s = self.config.false_loop_closure_sigma_m
        info = np.diag([s**-2, s**-2, (s / 2.0) ** -2])
        edge = GraphEdge(j, k, wrong, info, "false_loop_closure", robust=False)
        self._add_edge(edge)
        self.stats.false_loop_closures += 1
        log.warning("injected a false loop closure %d->%d, offset %.2f m", j, k, offset_m)
        self._optimize(extra_iterations=3)
        return edge

    def inject_solver_failure(self) -> None:
        """Make the next keyframe's update numerically ill-posed on purpose (fault injection).

        The next keyframe's scan-match (or odometry) edge loses its information, as a
        degenerate match without an odometry prior would, and a loop closure to the nearest
        older node that constrains nothing either is added with it: GTSAM then fails for
        real ("Indeterminate linear system": the new node is unconstrained), and `_contain`
        must drop the loop closure, then replace the edge by odometry, to recover (issue 22).
        """
        self._poison_next = True

    @staticmethod
    def _vanished(info: FloatArray) -> FloatArray:
        """The information of a degenerate constraint: nothing left (all zero)."""
        return np.zeros_like(np.asarray(info, dtype=np.float64))

    def _poison(self, edge: GraphEdge) -> GraphEdge:
        kind = "scan_match" if edge.kind == "odometry" else edge.kind  # replaceable by odometry
        return GraphEdge(edge.i, edge.j, edge.delta, self._vanished(edge.information), kind)

    def _add_poisoned_loop_closure(self, k: int) -> None:
        last = max(0, k - self.config.loop_closure_min_separation)
        P = self._poses
        j = int(np.argmin(np.hypot(P[: last + 1, 0] - P[k, 0], P[: last + 1, 1] - P[k, 1])))
        if j == k:
            return
        info = self._vanished(np.diag([1e4, 1e4, 1e4]))
        self._add_edge(GraphEdge(j, k, self.pose(j).between(self.pose(k)), info, "loop_closure"))
        log.warning("fault: ill-posed factors added at keyframe %d (solver failure)", k)

    # --- back end -----------------------------------------------------------------------
    def _new_isam(self) -> Any:  # a gtsam.ISAM2; a method so that a test can make it fail
        return self._gtsam.ISAM2(gtsam_params(self._gtsam, self.config))

    def _values(self, poses: FloatArray, start: int = 0) -> Any:  # gtsam.Values
        v = self._gtsam.Values()
        for i, (x, y, th) in enumerate(poses[start:].tolist(), start=start):
            v.insert(i, self._gtsam.Pose2(x, y, th))
        return v

    def _graph(self, start: int = 0, with_prior: bool = True) -> Any:  # NonlinearFactorGraph
        g = self._gtsam.NonlinearFactorGraph()
        if with_prior and self._prior is not None:
            g.add(self._prior)
        for f in self._factors[start:]:
            g.add(f)
        return g

    def _check_estimate(self, poses: FloatArray, reference: FloatArray) -> None:
        """Reject a solution that is not finite or that threw nodes far away (divergence).

        :raises SolverFailure: with the reason.
        """
        if poses.shape[0] != reference.shape[0]:
            raise SolverFailure(f"estimate has {poses.shape[0]} poses, expected {len(reference)}")
        if not np.isfinite(poses).all():
            raise SolverFailure("non-finite estimate (NaN)")
        n = min(self._n_good, poses.shape[0])
        if n:
            jump = float(np.hypot(*(poses[:n, :2] - reference[:n, :2]).T).max())
            if jump > self.config.max_update_jump_m:
                raise SolverFailure(
                    f"did not converge: a node moved {jump:.1f} m in one update"
                    f" (> slam.max_update_jump_m {self.config.max_update_jump_m:g} m)"
                )

    def _solve_from_scratch(self, initial: FloatArray) -> FloatArray:
        """The whole graph from ``initial`` (N, 3): a fresh iSAM2 (batch elimination) or LM."""
        gtsam = self._gtsam
        if self._isam is None:
            return self._lm(initial)
        isam = self._new_isam()
        self._isam_update(isam, self._graph(), self._values(initial))
        self._isam_update(isam)
        self.stats.estimate_reads_full += 1
        poses = gtsam.utilities.extractPose2(isam.calculateEstimate()).reshape(-1, 3)
        self._check_estimate(poses, initial)
        self._isam = isam
        self._isam_stale = False
        return np.asarray(poses)

    def _lm(self, initial: FloatArray) -> FloatArray:
        gtsam = self._gtsam
        params = lm_params(self.config.lm_max_iterations, self.config.lm_relative_error_tol, gtsam)
        graph, values = self._graph(), self._values(initial)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        est = opt.optimize()
        poses = np.asarray(gtsam.utilities.extractPose2(est).reshape(-1, 3))
        self._check_estimate(poses, initial)
        e0, e1 = graph.error(values), graph.error(est)
        if not (math.isfinite(e1) and e1 <= e0 * (1 + 1e-9) + 1e-9):
            raise SolverFailure(f"did not converge: LM error {e0:.6g} -> {e1:.6g}")
        return poses

    def _commit(self, poses: FloatArray) -> None:
        self._poses = np.array(poses, dtype=np.float64).reshape(-1, 3)
        self._n_committed = len(self.edges)
        self._n_good = self._poses.shape[0]
        self.version += 1

    def _optimize(self, extra_iterations: int = 0) -> None:
        """Bring the new nodes and edges into the estimate; a numerical failure is contained.

        iSAM2 incrementally (batch LM on loop closures with ``optimizer: lm``). Whatever the
        solver raises (GTSAM's "Indeterminate linear system", a NaN or a diverged estimate)
        goes to `_contain`, never to the caller.
        """
        gtsam = self._gtsam
        t0 = time.perf_counter()
        pending = len(self.edges) > self._n_committed or len(self) > self._n_good
        try:
            if not pending:
                pass
            elif self._isam is not None and self._isam_stale:
                if len(self) >= self._retry_at:
                    self._commit(self._solve_from_scratch(self._poses))
            elif self._isam is not None:
                new = self._graph(self._n_committed, with_prior=self._n_good == 0)
                res = self._isam_update(self._isam, new, self._values(self._poses, self._n_good))
                for _ in range(extra_iterations):
                    self._isam_update(self._isam)
                if extra_iterations == 0 and self._leaf_update(res):
                    # only the new node moved: read its pose, not the whole estimate
                    # (calculateEstimate and its conversion are O(nodes) per keyframe)
                    p = self._isam.calculateEstimatePose2(self._n_good)
                    poses = self._poses.copy()
                    poses[self._n_good] = (p.x(), p.y(), p.theta())
                    if not np.isfinite(poses[self._n_good]).all():
                        raise SolverFailure("non-finite estimate (NaN)")
                    self.stats.estimate_reads_leaf += 1
                else:
                    self.stats.estimate_reads_full += 1
                    est = gtsam.utilities.extractPose2(self._isam.calculateEstimate())
                    poses = np.asarray(est).reshape(-1, 3)
                    self._check_estimate(poses, self._poses)
                self._commit(poses)
            elif extra_iterations > 0:
                self._commit(self._lm(self._poses))
            else:
                self._commit(self._poses)  # LM back end: optimised on loop closures only
        except (RuntimeError, SolverFailure) as exc:
            self._contain(exc)
        self.stats.optimisation_time_s += time.perf_counter() - t0

    def _isam_update(self, isam: Any, graph: Any = None, values: Any = None) -> Any:
        """``isam.update(graph, values)`` (no arguments: one more relinearization and
        elimination step on what it holds), its work counted (`SlamStats`); returns the
        ``gtsam.ISAM2Result``."""
        res = isam.update() if graph is None else isam.update(graph, values)
        st = self.stats
        st.isam2_updates += 1
        st.isam2_relinearized += int(res.getVariablesRelinearized())
        st.isam2_reeliminated += int(res.getVariablesReeliminated())
        return res

    def _leaf_update(self, result: Any) -> bool:
        """Did the iSAM2 update ``result`` (a ``gtsam.ISAM2Result``) add one new node as a
        leaf, leaving every other node's estimate as it was?

        True when the pending factors are one sequential edge (parent -> the one new node)
        and iSAM2 re-eliminated only the keys of those factors (its marked keys, which
        include every variable it relinearized, are the new factors' keys): a new variable
        tied by one factor adds no information about the others, so their solution is
        unchanged (Kaess et al. 2012, iSAM2, sec. 4-5: only the marked variables' cliques
        and the path to the root are re-eliminated; the back-substitution reproduces the
        old deltas there, to its wildfire threshold of 1e-3).
        """
        n_new = len(self) - self._n_good
        if n_new != 1 or self._n_good == 0 or len(self.edges) - self._n_committed != 1:
            return False
        e = self.edges[-1]
        if "loop_closure" in e.kind or e.j != self._n_good:
            return False
        return set(result.getMarkedKeys()) <= set(result.getObservedKeys())

    def _contain(self, exc: BaseException) -> None:
        """Recover from a failed update (issue 22): find the factor that made the system
        ill-posed, drop or weaken it, roll back to the last good estimate, record an event.

        Suspects are the pending factors (those of this update): first any with a
        non-finite or rank-deficient information, then the new loop closures (newest
        first; dropped), then the new scan-match edges (replaced by plain odometry). After
        each step the solver is rebuilt from the whole graph, starting from the last good
        estimate with the new nodes predicted along their (remaining) sequential edges,
        and the first solution that passes `_check_estimate` is kept. When none does, the
        new nodes stay at that prediction (dead reckoning on the last good estimate) and
        the rebuild is retried later, at growing intervals.
        """
        error = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "near variable" in str(exc):  # GTSAM names the variable on the next line
            error = " ".join(str(exc).split("\n\n")[0].split())
        self.stats.solver_failures += 1
        node = len(self) - 1
        log.warning("SLAM update at keyframe %d failed: %s", node, error)

        def bad_info(e: GraphEdge) -> bool:
            info = np.asarray(e.information, dtype=np.float64)
            if not np.isfinite(info).all():
                return True
            w = np.linalg.eigvalsh(_sym(info))
            return bool(w[0] <= 1e-12 * max(w[-1], 1e-300))

        new_edges = self.edges[self._n_committed :]
        # GTSAM names the variable it was eliminating: the culprit may be an edge of an
        # earlier update that only now meets the elimination (an ill-conditioned system)
        m = re.search(r"near variable\s+(\d+)", str(exc))
        var = int(m.group(1)) if m else None
        named = [e for e in reversed(self.edges) if var is not None and var in (e.i, e.j)]
        loops = [e for e in reversed(new_edges) if "loop_closure" in e.kind]
        loops += [e for e in named if "loop_closure" in e.kind]
        matches = [e for e in reversed(new_edges) if e.kind == "scan_match"]
        matches += [e for e in named if e.kind == "scan_match"]
        order: list[GraphEdge] = []
        for e in [e for e in loops + matches if bad_info(e)] + loops + matches:
            if not any(e is o for o in order):
                order.append(e)
        order = order[: self.config.containment_max_attempts]
        actions: list[dict[str, object]] = []
        recovered = False
        for e in order:
            i = next(n for n in range(len(self.edges)) if self.edges[n] is e)
            rec: dict[str, object] = {"kind": e.kind, "i": e.i, "j": e.j}
            if "loop_closure" in e.kind:
                rec["action"] = "dropped"
                del self.edges[i], self._factors[i]
                tied = self._ties.get(e.j, [])
                tied[:] = [t for t in tied if t[0] != e.i]
                kept = [c for c in self._closures if c is not e]
                self._closures = []
                for c in kept:
                    self._append_closure(c)
                self.stats.loop_closures_dropped += 1
            else:
                rec["action"] = "replaced by odometry"
                j, d_odom = self._parent[e.j]
                if j != e.i:  # not the edge from its parent: the raw odometry between them
                    d_odom = self._odom[e.i].between(self._odom[e.j])
                odo = GraphEdge(e.i, e.j, d_odom, self._odom_information())
                self.edges[i], self._factors[i] = odo, self._factor(odo)
                self.stats.scan_matches_replaced += 1
            actions.append(rec)
            initial = self._predict_pending()
            try:
                self._commit(self._solve_from_scratch(initial))
                recovered = True
                break
            except (RuntimeError, SolverFailure) as again:
                log.info("still failing after %s: %s", rec, str(again).splitlines()[0])
        if not recovered:
            self._poses = self._predict_pending()
            self._isam_stale = self._isam is not None
            misses = sum(1 for ev in self.events if not ev["recovered"])
            self._retry_at = len(self) + 2 ** min(misses, 8)
            self.version += 1
        event: dict[str, object] = {
            "event": "slam_solver_failure",
            "keyframe": node,
            "error": error,
            "factors": actions,
            "recovered": recovered,
            "estimate": "optimised without the factors" if recovered else "dead reckoning",
        }
        self.events.append(event)
        self._pending_events.append(event)

    def _predict_pending(self) -> FloatArray:
        """The last good estimate, the newer nodes chained along their parents' edges."""
        P = self._poses.copy()
        seq = {(e.i, e.j): e for e in self.edges if "loop_closure" not in e.kind}
        for n in range(max(self._n_good, 1), P.shape[0]):
            j, d_odom = self._parent[n]
            e = seq.get((j, n))
            d = e.delta if e is not None else d_odom
            P[n] = (Pose2.from_array(P[j]) @ d).as_array()
        return P

    def pop_events(self) -> list[dict[str, object]]:
        """Solver-failure events since the last call (the executive records them)."""
        out, self._pending_events = self._pending_events, []
        return out

    def optimize_batch(self) -> float:
        """Full Levenberg-Marquardt from the current estimate; returns the time, s.

        A failure (or an LM run that does not improve the error) keeps the current
        estimate and records a ``slam_solver_failure`` event with ``stage: batch``.
        """
        t0 = time.perf_counter()
        if len(self):
            self._optimize()  # anything pending first (contained)
            try:
                poses = self._lm(self._poses)
                if self._isam is not None:
                    # restart iSAM2 from the batch solution so later increments agree with it
                    self._solve_from_scratch(poses)
                self._commit(poses)
            except (RuntimeError, SolverFailure) as exc:
                self.stats.solver_failures += 1
                event: dict[str, object] = {
                    "event": "slam_solver_failure",
                    "stage": "batch",
                    "keyframe": len(self) - 1,
                    "error": str(exc).strip().splitlines()[0] if str(exc).strip() else "",
                    "factors": [],
                    "recovered": True,
                    "estimate": "kept the incremental estimate",
                }
                self.events.append(event)
                self._pending_events.append(event)
                log.warning("batch optimisation failed, incremental estimate kept: %s", exc)
        dt = time.perf_counter() - t0
        self.stats.optimisation_time_s += dt
        return dt

    def close_loops_globally(self, every: int = 2, grow_radius: bool = True) -> int:
        """Offline pass: with the final estimate, try loop closures for every ``every``-th
        node again (fixed radius, pairs already closed skipped), then re-optimise.

        Online, a loop is found only if the drift at the time is inside the search
        radius; afterwards the estimate is better, so missed closures become findable.
        :returns: the number of loop closures added.
        """
        before = self.stats.loop_closures_accepted
        # the loop closures in the estimate, by their later node: where one ties the
        # places of a pair and the estimate satisfies it, no search (`_confirmed`)
        ties: dict[int, list[tuple[int, Pose2]]] = {}
        for e in self.edges[: self._n_committed]:
            if e.kind == "loop_closure":
                ties.setdefault(e.j, []).append((e.i, e.delta))
        for k in range(self.config.loop_closure_min_separation, len(self), every):
            # one candidate per earlier pass through the area
            self._try_loop_closures(
                k,
                grow_radius=grow_radius,
                spread=self.config.loop_closure_min_separation,
                max_candidates=2 * self.config.loop_closure_max_candidates,
                ties=ties,
            )
        added = self.stats.loop_closures_accepted - before
        if added:
            self.optimize_batch()
        return added

    def vertices(self) -> dict[int, Pose2]:
        return {i: self.pose(i) for i in range(len(self))}

    def export_g2o(self, path: str | Path) -> Path:
        """Write the current estimate and all constraints as a g2o file."""
        return write_g2o(path, self.vertices(), self.edges)


def gtsam_params(gtsam: Any, config: SlamConfig) -> Any:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(config.isam2_relinearize_threshold)
    params.relinearizeSkip = config.isam2_relinearize_skip
    return params


def lm_params(max_iterations: int = 50, relative_error_tol: float = 1e-6, gtsam: Any = None) -> Any:
    """GTSAM Levenberg-Marquardt settings of the batch back end.

    Sparse Cholesky on the multifrontal (Bayes-tree) elimination with a COLAMD ordering:
    the fastest of GTSAM's solvers on 2D pose graphs (a pose chain with loop closures; on
    1,000 Manhattan poses METIS and QR are 10-100 % slower). The relative-decrease test
    stops LM once an iteration improves the error by less than ``relative_error_tol`` (a
    converged SLAM graph: 1-5 iterations); ``max_iterations`` bounds a bad start.
    """
    if gtsam is None:
        import gtsam
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_error_tol)
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    params.setOrderingType("COLAMD")
    return params


def pose_graph_factors(graph: PoseGraph2D, fix: int | None = None) -> tuple[Any, Any]:
    """GTSAM factor graph and initial values of a :class:`~perception.g2o_io.PoseGraph2D`.

    One ``BetweenFactorPose2`` per edge with its information as a Gaussian noise model, and
    a tight prior anchoring vertex ``fix`` (default: the smallest id) at its initial pose.

    :returns: ``(gtsam.NonlinearFactorGraph, gtsam.Values)``.
    """
    import gtsam

    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    for vid, p in graph.vertices.items():
        v.insert(vid, gtsam.Pose2(p.x, p.y, p.theta))
    anchor = min(graph.vertices) if fix is None else fix
    p0 = graph.vertices[anchor]
    g.add(
        gtsam.PriorFactorPose2(
            anchor,
            gtsam.Pose2(p0.x, p0.y, p0.theta),
            gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5])),
        )
    )
    for e in graph.edges:
        d = e.delta
        g.add(
            gtsam.BetweenFactorPose2(
                e.i,
                e.j,
                gtsam.Pose2(d.x, d.y, d.theta),
                gtsam.noiseModel.Gaussian.Information(_sym(np.asarray(e.information))),
            )
        )
    return g, v


def optimize_factors(factors: Any, values: Any, params: Any = None) -> tuple[Any, int]:
    """Batch LM on a GTSAM graph from ``values`` (:func:`lm_params` by default).

    :returns: ``(gtsam.Values estimate, iterations)``.
    """
    import gtsam

    opt = gtsam.LevenbergMarquardtOptimizer(factors, values, params or lm_params(gtsam=gtsam))
    est = opt.optimize()
    return est, int(opt.iterations())


def optimize_pose_graph(
    graph: PoseGraph2D, max_iterations: int = 100, fix: int | None = None
) -> tuple[dict[int, Pose2], float, float]:
    """Batch Levenberg-Marquardt on a :class:`~perception.g2o_io.PoseGraph2D`.

    :param fix: vertex anchored with a tight prior (default: the smallest id).
    :returns: ``(optimised vertices, initial error, final error)`` (GTSAM's 0.5 * chi^2).
    """
    g, v = pose_graph_factors(graph, fix)
    est, _ = optimize_factors(g, v, lm_params(max_iterations))
    out = {}
    for k in graph.vertices:
        p = est.atPose2(k)
        out[int(k)] = Pose2(p.x(), p.y(), p.theta())
    return out, float(g.error(v)), float(g.error(est))
