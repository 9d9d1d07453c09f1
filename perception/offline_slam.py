"""The one offline SLAM pipeline behind ``ariadne map build`` (CARMEN logs) and ``ariadne
replay`` (ROS 1 / ROS 2 bags) (issue 16).

A log and a bag of the same data must give the same map, trajectory and verdict, so both
commands feed their observations (``Observation``: raw odometry pose of the laser/base in
the odometry frame, scan in that frame) to one `OfflineSlam` and differ only in the reader:

1. every observation goes through `perception.world_model.WorldModel.update` (keyframes,
   scan matching, loop closures, iSAM2); one whose scan has no valid range (and no cloud)
   is not fed, its trajectory row follows the keyframe before it;
2. `OfflineSlam.finish`: the final batch optimisation and the global loop-closure passes,
   then the transient filter at the final poses (`perception.transients`, Hähnel et al.
   2003) on the keyframe scans before the map is rendered;
3. `OfflineSlam.corrected`: every observation at the final estimate -- its nearer keyframe
   composed with the odometry since, then (graph-SLAM front end) registered to the local
   map of its keyframes (`perception.scan_matching.register_to_keyframes`);
4. `OfflineSlam.write`: ``odometry.tum``, ``trajectory.tum`` (and the same rows as
   ``slam.tum``, the recording layout's name, which ``ariadne view`` and the campaign report
   read), ``graph.g2o``, ``map.pgm`` + ``map.yaml`` and ``keyframes/``;
5. `OfflineSlam.consistency`: the map consistency test (homing paper III-B over all
   keyframes; Mazuran et al. 2014) with `offline_consistency_config`: laser scans at
   Consist's 8 m laser range (`LASER_MAX_RANGE_M`), depth virtual scans at
   ``consistency.max_range_m`` -- what ``ariadne check OUT`` uses on the written directory.

TUM rows carry the data's own stamps (each caller passes them: the log's IPC stamps, the
messages' header stamps), in stamp order. Nothing here runs on a live mission.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from perception.config import (
    ConsistencyConfig,
    MapMatchingConfig,
    MappingConfig,
    RegistrationConfig,
    SlamConfig,
)
from perception.errors import DataError
from perception.geometry import FloatArray, Pose2
from perception.grid import write_map_server
from perception.observation import LaserScan, Observation

if TYPE_CHECKING:  # the world model (GTSAM, Open3D) loads when a pipeline is made
    from perception.keyframes import Keyframe
    from perception.world_model import WorldModel

log = logging.getLogger(__name__)

#: Consist's maximum range for laser scans (HypothesisTesterOptions.maxRange), m: the
#: consistency test of laser logs, bags and recordings tested on their lidar scans
LASER_MAX_RANGE_M = 8.0


def offline_consistency_config(config: ConsistencyConfig, virtual_scans: bool) -> ConsistencyConfig:
    """The consistency settings of an offline map: ``config`` with ``max_range_m`` at
    `LASER_MAX_RANGE_M` for laser scans, as configured (``consistency.max_range_m``, the
    depth cameras' reach) for virtual scans of depth clouds (homing paper III-B)."""
    if virtual_scans:
        return config
    return config.model_copy(update={"max_range_m": LASER_MAX_RANGE_M})


@dataclass(slots=True, kw_only=True)
class ConsistencySummary:
    """The consistency test of an offline map (``None`` verdict: not run -- a stopped run,
    fewer than two keyframes, or not asked for); the results of map build and replay carry
    these fields (subclasses)."""

    consistent: bool | None = None
    scans_tested: int = 0
    pairs_tested: int = 0
    pairs_failed: int = 0
    inconsistent_scans: list[int] = field(default_factory=list)
    consistency_time_s: float = 0.0
    consistency_max_range_m: float | None = None
    #: ``scan`` (the lidar scans SLAM used) or ``virtual`` (depth clouds' virtual scans)
    consistency_source: str = ""


@dataclass(slots=True)
class TransientSummary:
    """What the transient filter removed (`perception.transients`): endpoints invalidated,
    the number of keyframe scans they came from, keyframe id -> points removed, wall time s."""

    points_removed: int = 0
    scans_affected: int = 0
    by_keyframe: dict[int, int] = field(default_factory=dict)
    time_s: float = 0.0


class OfflineSlam:
    """The offline pipeline over a stream of observations (module docstring).

    :param out_dir: output directory; keyframes go to ``out_dir/keyframes``.
    :param mapping, slam, registration, map_matching: the configuration sections.
    :param sensor_height_m: depth cameras' optical centre height (OctoMap), m.
    :param rng: passed to `WorldModel` (reserved).
    """

    def __init__(
        self,
        out_dir: Path,
        mapping: MappingConfig,
        slam: SlamConfig,
        registration: RegistrationConfig | None = None,
        map_matching: MapMatchingConfig | None = None,
        sensor_height_m: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        from perception.world_model import WorldModel

        self.out = Path(out_dir)
        self.world: WorldModel = WorldModel(
            mapping=mapping,
            slam=slam,
            registration=registration,
            map_matching=map_matching,
            storage_dir=self.out,
            rng=rng,
            sensor_height_m=sensor_height_m,
        )
        #: per observation: output stamp (s), odometry pose (x, y, theta), scan or None,
        #: latest keyframe at or before it (-1: none yet), whether it made that keyframe
        self.stamps: list[float] = []
        self._odom: list[tuple[float, float, float]] = []
        self._obs_stamp: list[float] = []
        self._scans: list[LaserScan | None] = []
        self._kf_of: list[int] = []
        self._made: list[bool] = []
        #: the localization in a held place the pose followed then (`WorldModel.held`)
        self._held: list[tuple[int, Pose2, Pose2] | None] = []
        self.used = 0
        self.transients = TransientSummary()

    def __len__(self) -> int:
        return len(self.stamps)

    def add(self, obs: Observation, stamp_out_s: float) -> Keyframe | None:
        """Feed one observation; ``stamp_out_s`` is its stamp in the TUM files, s.

        Returns the keyframe it made, or ``None``. An error raised by SLAM leaves the
        observation out of the trajectory (partial results stop before it)."""
        scan = obs.scan
        has_data = (scan is not None and bool(scan.valid_mask().any())) or (
            obs.cloud_base is not None and len(obs.cloud_base) > 0
        )
        kf = self.world.update(obs) if has_data else None
        self.used += int(has_data)
        prev = self._kf_of[-1] if self._kf_of else -1
        self._kf_of.append(int(kf.id) if kf is not None else prev)
        self._made.append(kf is not None)
        self._held.append(self.world.held if kf is None else None)
        self.stamps.append(float(stamp_out_s))
        p = obs.T_odom_base
        self._odom.append((p.x, p.y, p.theta))
        self._obs_stamp.append(float(obs.stamp_s))
        self._scans.append(scan if has_data else None)
        return kf

    @property
    def odometry(self) -> FloatArray:
        """(N, 3) the raw odometry pose of every observation, odometry frame."""
        return np.array(self._odom, dtype=np.float64).reshape(-1, 3)

    def finish(self, final_batch: bool = True) -> TransientSummary:
        """After the last observation: the final batch optimisation and the global
        loop-closure passes (graph SLAM), then the transient filter (when
        ``mapping.transients.enabled``) on the keyframe scans at the final poses; the maps
        are re-rendered from the cleaned scans."""
        wm = self.world
        if final_batch:
            wm.slam.optimize_batch()
            if wm.slam_config.loop_closure and wm.slam_config.frontend == "graph_slam":
                for _ in range(2):  # missed loops are findable at the improved estimate
                    if not wm.slam.close_loops_globally():
                        break
        if wm.mapping.transients.enabled and len(wm.keyframes) > 1:
            from perception.transients import remove_transient_points

            t0 = time.perf_counter()
            kfs = wm.keyframes  # poses synced to the final estimate
            clean, removed = remove_transient_points(
                kfs.map_poses(), [k.scan for k in kfs], np.array([k.stamp_s for k in kfs]),
                wm.mapping.transients,
            )  # fmt: skip
            by_kf: dict[int, int] = {}
            for kf, scan, n_removed in zip(kfs, clean, removed, strict=True):
                if n_removed:
                    kfs.set_scan(kf.id, scan)
                    by_kf[int(kf.id)] = int(n_removed)
            if by_kf:
                wm.rebuild_maps()  # the grid from the cleaned scans
            self.transients = TransientSummary(
                int(removed.sum()), len(by_kf), by_kf, time.perf_counter() - t0
            )
        return self.transients

    def corrected(self, register: bool = False) -> FloatArray:
        """(N, 3) every observation at the current SLAM estimate, map frame: the nearer (in
        time) of the keyframes before and after it composed with the odometry between them
        (after a localization in a held place, `WorldModel.held`: that node's pose composed
        with the localization and the odometry since, as the mission's pose was);
        with ``register`` (graph SLAM with scan matching), each observation that did not
        make a keyframe is then registered to the local map of the keyframes around it
        (`perception.scan_matching.register_to_keyframes`: the odometry between keyframes
        can be degrees off) and keeps the composed pose when that match is rejected.
        Observations before the first keyframe are in the odometry frame (the map frame
        is the odometry frame at the start)."""
        wm = self.world
        kfs = wm.keyframes
        P = wm.slam.poses()
        odom = self.odometry
        n = len(self.stamps)
        out = odom.copy()
        nearest = np.full(n, -1, dtype=np.int64)
        for i in range(n):
            held = self._held[i]
            if held is not None:  # localized in a held place: the pose follows node j
                j, T_j_base, odom_then = held
                T = Pose2.from_array(P[j]) @ T_j_base @ odom_then.between(Pose2.from_array(odom[i]))
                out[i] = T.as_array()
                if self._scans[i] is not None:
                    nearest[i] = j
                continue
            k = self._kf_of[i]
            if k < 0:
                continue
            if k + 1 < len(kfs):
                nxt = kfs[k + 1]
                t = self._obs_stamp[i]
                if abs(nxt.stamp_s - t) < abs(kfs[k].stamp_s - t):
                    k += 1
            T = Pose2.from_array(P[k]) @ kfs[k].T_odom_base.between(Pose2.from_array(odom[i]))
            out[i] = T.as_array()
            if not self._made[i] and self._scans[i] is not None:
                nearest[i] = k
        cfg = wm.slam_config
        if register and cfg.frontend == "graph_slam" and cfg.scan_matching and (nearest >= 0).any():
            from perception.scan_matching import register_to_keyframes, scan_points

            empty = np.zeros((0, 2))
            pts = [
                scan_points(s) if nearest[i] >= 0 and s is not None else empty
                for i, s in enumerate(self._scans)
            ]
            out, _ = register_to_keyframes(
                pts, out, nearest, P, [wm.slam.points(k) for k in range(len(P))], cfg
            )
        return out

    def write(self, final: bool = False) -> dict[str, str]:
        """Write the trajectories (every observation, stamp order), graph, map and
        keyframes; ``final``: the trajectory registers the scans between keyframes.
        Returns the files written (name -> path)."""
        from perception.trajectory_io import write_tum

        stamps = np.asarray(self.stamps, dtype=np.float64)
        order = np.argsort(stamps, kind="stable")
        corrected = self.corrected(register=final)[order]
        files = {
            "odometry": str(
                write_tum(self.out / "odometry.tum", stamps[order], self.odometry[order])
            ),
            "trajectory": str(write_tum(self.out / "trajectory.tum", stamps[order], corrected)),
            "slam": str(write_tum(self.out / "slam.tum", stamps[order], corrected)),
        }
        self.world.flush(self.out)  # keyframes/index.jsonl, graph.g2o, map.pgm + map.yaml
        files.update(
            graph=str(self.out / "graph.g2o"),
            map=str(self.out / "map.yaml"),
            keyframes=str(self.out / "keyframes"),
        )
        return files

    def consistency(self, config: ConsistencyConfig) -> ConsistencySummary:
        """The map consistency test over all keyframes (`offline_consistency_config`)."""
        from perception.consistency import check_consistency

        kfs = list(self.world.keyframes)
        # as `WorldModel.scans_for_consistency` and ``ariadne check`` choose them
        virtual = bool(kfs) and sum(k.virtual_scan is not None for k in kfs) >= 0.9 * len(kfs)
        poses_map, scans, poses_odom, ids = self.world.scans_for_consistency(
            "virtual" if virtual else "scan"
        )
        cfg = offline_consistency_config(config, virtual)
        out = ConsistencySummary(
            scans_tested=len(scans),
            consistency_max_range_m=float(cfg.max_range_m),
            consistency_source="virtual" if virtual else "scan",
        )
        if len(scans) < 2:
            return out
        res = check_consistency(poses_map, scans, poses_odom, cfg, ids=ids)
        out.consistent = bool(res.consistent)
        out.scans_tested = int(res.scans)
        out.pairs_tested, out.pairs_failed = int(res.pairs_tested), int(res.pairs_failed)
        out.inconsistent_scans = [int(i) for i in res.inconsistent_scans]
        out.consistency_time_s = float(res.time_s)
        return out


def write_state(out: Path, kind: str, result: Any) -> Path:
    """``OUT/state.json``: ``{"kind": kind, **result}`` (a dataclass), what the run did."""
    path = Path(out) / "state.json"
    path.write_text(json.dumps({"kind": kind, **asdict(result)}, indent=2))
    return path


# --- map build: a CARMEN log -------------------------------------------------------------


@dataclass(slots=True)
class MapBuildResult(ConsistencySummary):
    """Summary of :func:`build_map_from_log` (the ``ariadne map build --json`` object, also
    ``OUT/state.json``); the consistency test's fields come from `ConsistencySummary`."""

    dataset: str
    out_dir: str
    scans_total: int
    scans_used: int
    keyframes: int
    skipped_lines: int
    skip_reasons: dict[str, int]
    scan_matches_accepted: int
    scan_matches_rejected: int
    loop_closures_accepted: int
    loop_closures_rejected: int
    loop_closure_rejection_reasons: dict[str, int]
    optimisation_time_s: float
    total_time_s: float
    stamps: str
    files: dict[str, str]
    frontend: str = "graph_slam"
    map_matching_attempts: int = 0
    map_matching_corrections: int = 0
    map_matching_corridor_corrections: int = 0
    #: endpoints invalidated by the transient filter (`perception.transients`), the number
    #: of keyframe scans they came from, which (keyframe id -> points) and the filter's
    #: wall time (s)
    transient_points_removed: int = 0
    transient_scans_affected: int = 0
    transient_keyframes: dict[int, int] = field(default_factory=dict)
    transient_filter_time_s: float = 0.0
    #: the whole log was processed and every step ran; else ``reason`` says why not (an
    #: error escaping the pipeline, ``interrupted (SIGINT)``) and the files hold the first
    #: ``scans_processed`` scans at the estimate of the time (no final batch, no filter)
    completed: bool = True
    reason: str = ""
    scans_processed: int = 0
    #: the run stopped on bad input: the command exits 2, else 1
    input_error: bool = False
    #: contained SLAM solver failures (`perception.slam.PoseGraphSlam` events)
    slam_failures: list[dict[str, Any]] = field(default_factory=list)


def ipc_stamps(path: Path, lines: list[int]) -> FloatArray | None:
    """IPC timestamps of the laser lines ``lines`` (1-based) of a CARMEN log, or ``None``.

    ``perception.logs`` reports the logger timestamp; ``.relations`` files refer to the IPC
    one (``FLASER n r1..rn x y theta ox oy otheta ipc host logger``), so it is re-read here.
    """
    from perception.logs import _open_text

    text = _open_text(path).splitlines()
    out = np.empty(len(lines))
    for i, ln in enumerate(lines):
        t = text[ln - 1].split()
        try:
            if t[0] == "FLASER":
                out[i] = float(t[int(t[1]) + 8])
            elif t[0] == "ROBOTLASER1":
                n = int(t[8])
                m = int(t[9 + n])
                out[i] = float(t[10 + n + m + 11])
            else:
                return None
        except (IndexError, ValueError):
            return None
    return out if np.isfinite(out).all() else None


def log_stamps(path: Path, recs: Any) -> tuple[FloatArray, str]:
    """The stamps of a log's laser records in its TUM files and bags: the IPC stamps (what
    ``.relations`` refer to) when every laser line has one (``"ipc"``), else the reader's
    (``"reader"``)."""
    ipc = [getattr(r, "ipc_stamp_s", None) for r in recs]
    if all(t is not None for t in ipc):  # the reader kept them (no second pass over the file)
        return np.array(ipc, dtype=np.float64), "ipc"
    ipc_reread = ipc_stamps(path, [r.line for r in recs])
    if ipc_reread is not None:
        return ipc_reread, "ipc"
    return np.array([r.stamp_s for r in recs], dtype=np.float64), "reader"


def build_map_from_log(
    dataset: Path | str,
    out_dir: Path | str,
    mapping: MappingConfig | None = None,
    slam: SlamConfig | None = None,
    final_batch: bool = True,
    map_matching: MapMatchingConfig | None = None,
    stop: Callable[[], str | None] | None = None,
    flush_period_s: float = 60.0,
    progress: Callable[[int, int], object] | None = None,
    registration: RegistrationConfig | None = None,
    consistency: ConsistencyConfig | None = None,
) -> MapBuildResult:
    """Run the offline pipeline (`OfflineSlam`) over a CARMEN log (raw odometry in,
    corrected trajectory out).

    Writes into ``out_dir``: ``map.pgm`` + ``map.yaml``, ``odometry.tum`` (the raw laser
    poses), ``trajectory.tum`` and ``slam.tum`` (every scan at its corrected pose),
    ``graph.g2o``, ``keyframes/`` and ``state.json`` (this result). TUM stamps are the log's
    IPC timestamps when every laser line has one, else the reader's (`log_stamps`).

    ``slam.frontend`` selects the method: ``graph_slam`` (scan matching + verified loop
    closures + GTSAM), ``odometry`` (the raw chain) or ``map_matching`` (sonar mapping paper
    3.2 over every scan, `perception.map_matching`; its ``graph.g2o`` is the chain of the
    corrected poses, there being no loop closures, and it runs outside `OfflineSlam`).

    With ``mapping.transients.enabled`` (the default) the keyframe scans are cleaned of
    transient points (people walking by) after the final optimisation (`OfflineSlam.finish`):
    ``map.pgm`` and the keyframe scans that ``ariadne check DIR`` tests hold no such points
    (their beams read NaN: ``invalid_beams`` in the index).

    With ``consistency`` the built map is tested (`OfflineSlam.consistency`, the settings
    ``ariadne replay`` uses) and the verdict is part of the result.

    Partial results are results (issue 22, `perception.offline`): the files are rewritten
    every ``flush_period_s`` of wall time (<= 0: only at the end) while the scans are fed,
    and a build that fails half-way or is stopped (``stop`` polled after every scan, e.g.
    `perception.offline.stop_on_signals` for Ctrl-C) writes the files of the scans it
    processed, at the estimate of the time, with ``completed: false`` and the reason.
    ``progress(scans processed, scans in the log)`` is called after every scan.

    :raises DataError: unreadable/empty log or no laser lines (CLI exit 2).
    """
    from perception.logs import read_carmen
    from perception.offline import PeriodicFlush, feed

    t0 = time.perf_counter()
    ds, out = Path(dataset), Path(out_dir)
    carmen = read_carmen(ds)
    mapping = mapping or MappingConfig(use_octomap=False)
    if mapping.use_octomap:
        mapping = mapping.model_copy(update={"use_octomap": False})  # 2D logs: no clouds
    out.mkdir(parents=True, exist_ok=True)
    recs = carmen.scans
    stamps, stamp_kind = log_stamps(ds, recs)
    if slam is not None and slam.frontend == "map_matching":
        return _build_map_matching_from_log(
            ds, out, carmen, mapping, map_matching, t0, stamps, stamp_kind
        )
    run = OfflineSlam(out, mapping, slam or SlamConfig(), registration, map_matching)

    current = [0]  # the scan being fed (an error's line)

    def step(i: int) -> None:
        current[0] = i
        r = recs[i]
        run.add(Observation(r.stamp_s, r.pose, scan=r.scan), stamps[i])

    end = feed(
        range(len(recs)),
        step,
        lambda: f"{ds}:{recs[current[0]].line}",
        stop,
        PeriodicFlush(lambda: run.write() if len(run.world.slam) else None, flush_period_s),
        None if progress is None else (lambda done: progress(done, len(recs))),
    )
    reason = end.reason
    if end.error is not None:
        # partial results are results (issue 22): keep the scans fed so far
        if not len(run.world.slam):
            raise end.error
        log.error("map build stopped early: %s", reason, exc_info=end.error)
    if len(run.world.slam) == 0:
        raise DataError(f"{ds}: no laser scan with a valid range")
    if not reason:
        run.finish(final_batch)
    # a stopped build writes the scans it processed, at the estimate of the time
    files = run.write(final=True)
    checked = (
        run.consistency(consistency)
        if consistency is not None and not reason
        else ConsistencySummary()
    )
    wm = run.world
    st = wm.slam.stats
    tf = run.transients
    result = MapBuildResult(
        dataset=str(ds),
        out_dir=str(out),
        scans_total=len(recs),
        scans_used=run.used,
        keyframes=len(wm.keyframes),
        skipped_lines=carmen.skipped_lines,
        skip_reasons=dict(carmen.skip_reasons),
        scan_matches_accepted=st.scan_matches_accepted,
        scan_matches_rejected=st.scan_matches_rejected,
        loop_closures_accepted=st.loop_closures_accepted,
        loop_closures_rejected=st.loop_closures_rejected,
        loop_closure_rejection_reasons=dict(st.rejection_reasons),
        optimisation_time_s=st.optimisation_time_s,
        total_time_s=time.perf_counter() - t0,
        stamps=stamp_kind,
        files=files,
        frontend=wm.slam_config.frontend,
        transient_points_removed=tf.points_removed,
        transient_scans_affected=tf.scans_affected,
        transient_keyframes=dict(tf.by_keyframe),
        transient_filter_time_s=tf.time_s,
        completed=not reason,
        reason=reason,
        scans_processed=len(run),
        input_error=end.input_error,
        slam_failures=[dict(ev) for ev in wm.slam.events],
        **asdict(checked),
    )
    files["state"] = str(write_state(out, "map build", result))
    return result


def _build_map_matching_from_log(
    ds: Path,
    out: Path,
    carmen: Any,
    mapping: MappingConfig,
    config: MapMatchingConfig | None,
    t0: float,
    stamps: FloatArray,
    stamp_kind: str,
) -> MapBuildResult:
    """`build_map_from_log` with the map-matching front-end (sonar mapping paper 3.2)."""
    from perception.g2o_io import GraphEdge, write_g2o
    from perception.map_matching import map_matching_run
    from perception.trajectory_io import write_tum

    recs = carmen.scans
    if not any(r.scan.valid_mask().any() for r in recs):
        raise DataError(f"{ds}: no laser scan with a valid range")
    corrected, grid, run = map_matching_run(carmen, config, mapping)
    odom = np.array([r.pose.as_array() for r in recs])
    order = np.argsort(stamps, kind="stable")
    files = {
        "odometry": str(write_tum(out / "odometry.tum", stamps[order], odom[order])),
        "trajectory": str(write_tum(out / "trajectory.tum", stamps[order], corrected[order])),
        "slam": str(write_tum(out / "slam.tum", stamps[order], corrected[order])),
    }
    poses = [Pose2.from_array(p) for p in corrected]
    info = np.diag([100.0, 100.0, 400.0])  # nominal: map matching gives no covariance
    edges = [
        GraphEdge(i, i + 1, poses[i].between(poses[i + 1]), info, "odometry")
        for i in range(len(poses) - 1)
    ]
    write_map_server(grid, out / "map.yaml")
    files["graph"] = str(write_g2o(out / "graph.g2o", dict(enumerate(poses)), edges))
    files["map"] = str(out / "map.yaml")
    result = MapBuildResult(
        dataset=str(ds),
        out_dir=str(out),
        scans_total=len(recs),
        scans_used=int(run.queued),
        keyframes=int(run.queued),
        skipped_lines=carmen.skipped_lines,
        skip_reasons=dict(carmen.skip_reasons),
        scan_matches_accepted=0,
        scan_matches_rejected=0,
        loop_closures_accepted=0,
        loop_closures_rejected=0,
        loop_closure_rejection_reasons={},
        optimisation_time_s=float(run.time_s),
        total_time_s=time.perf_counter() - t0,
        stamps=stamp_kind,
        files=files,
        frontend="map_matching",
        map_matching_attempts=int(run.attempts),
        map_matching_corrections=int(run.corrections),
        map_matching_corridor_corrections=int(run.corridor_corrections),
        scans_processed=len(recs),
    )
    files["state"] = str(write_state(out, "map build", result))
    return result


__all__ = [
    "LASER_MAX_RANGE_M",
    "ConsistencySummary",
    "MapBuildResult",
    "OfflineSlam",
    "TransientSummary",
    "build_map_from_log",
    "ipc_stamps",
    "log_stamps",
    "offline_consistency_config",
    "write_state",
]
