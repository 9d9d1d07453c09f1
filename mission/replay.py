"""Offline replay of a bag (`ariadne replay`): the offline pipeline of ``ariadne map build``.

Pipeline: `BagRobot.observations()` (odometry interpolated at each scan/cloud) -> the one
offline SLAM pipeline that map build runs on a log (`perception.offline_slam.OfflineSlam`:
keyframes, pose-graph SLAM, the final batch and global loop closures, the transient filter,
every scan between keyframes registered to its keyframes, the map consistency test at the
same settings: homing paper III-B over all keyframes) -> a recording directory in the
TEAM.md layout: config.yaml, events.jsonl, odometry.tum, trajectory.tum (= slam.tum),
keyframes/, graph.g2o, map.pgm/map.yaml, state.json (and comparison.json when a reference
map is given). A bag written from a log (`mission.hardware.bag.write_bag_from_log`) thus
gives map build's map, trajectory and verdict.

TUM rows carry the bag's own stamps (each sensor message's header stamp, as map build's carry
the log's), so ``ariadne map evaluate`` scores a replay against published relations.

Partial results are results (issue 22, `perception.offline`): the files are rewritten every
``flush_period_s`` of wall time while the bag is read, and a replay that fails half-way or is
stopped (``stop``, Ctrl-C) writes the trajectories, map, graph and keyframes of what it read,
with ``completed: false``, the reason and ``observations`` processed in ``state.json`` (the
final batch, the transient filter, the consistency test and the comparison are skipped then).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.config import AriadneConfig, dump_config
from mission.hardware.bag import BagRobot
from mission.map_compare import MapComparison, compare_maps
from perception.errors import DataError
from perception.offline_slam import ConsistencySummary, OfflineSlam, write_state

log = logging.getLogger(__name__)


@dataclass
class ReplayResult(ConsistencySummary):
    """What `replay_bag` produced (also written to ``OUT/state.json``); the consistency
    test's fields come from `perception.offline_slam.ConsistencySummary`."""

    bag: str
    out_dir: str
    topics: dict[str, str]
    message_counts: dict[str, int]
    duration_s: float
    observations: int
    keyframes: int
    odometry_length_m: float
    map_shape: tuple[int, int]
    map_resolution_m: float
    occupied_cells: int
    free_cells: int
    time_s: float
    skipped: dict[str, int] = field(default_factory=dict)
    comparison: dict[str, Any] | None = None
    #: the whole bag was read and every step ran; else ``reason`` says why not (an error
    #: escaping the pipeline, or ``interrupted (SIGINT)``) and the files hold what was read
    completed: bool = True
    reason: str = ""
    #: primary sensor messages in the bag (each an observation when odometry covers it)
    observations_total: int | None = None
    #: the run stopped on bad input (a truncated bag...): the command exits 2, else 1
    input_error: bool = False
    #: contained SLAM solver failures (`perception.slam.PoseGraphSlam` events)
    slam_failures: list[dict[str, Any]] = field(default_factory=list)
    #: where the TUM stamps come from: ``header`` (the messages' own) or ``bag`` (relative)
    stamps: str = "header"
    #: observations fed to SLAM (the others' scans had no valid range)
    observations_used: int = 0
    #: what the transient filter removed (`perception.offline_slam.TransientSummary`)
    transient_points_removed: int = 0
    transient_scans_affected: int = 0
    transient_keyframes: dict[int, int] = field(default_factory=dict)


def _offline_slam(config: AriadneConfig, out: Path, seed: int, clouds: bool) -> OfflineSlam:
    """The offline pipeline of ``ariadne map build`` with this configuration; the OctoMap
    only when the bag has clouds (a laser-only bag maps as a laser log does)."""
    mapping = config.mapping
    if mapping.use_octomap and not clouds:
        mapping = mapping.model_copy(update={"use_octomap": False})
    cams = config.sensors.depth_cameras
    # Keyframe clouds go to out/keyframes (TEAM.md recording layout).
    return OfflineSlam(
        out,
        mapping,
        config.slam,
        config.registration,
        config.map_matching,
        sensor_height_m=float(cams[0].height_m) if cams else None,
        rng=np.random.default_rng(seed),
    )


def replay_bag(
    bag_path: str | Path,
    out_dir: str | Path,
    config: AriadneConfig | None = None,
    topics: Mapping[str, str] | None = None,
    reference_yaml: str | Path | None = None,
    seed: int = 0,
    stop: Callable[[], str | None] | None = None,
    flush_period_s: float = 60.0,
    progress: Callable[[int, int | None], object] | None = None,
) -> ReplayResult:
    """Build the map of a bag, test its consistency and write a recording to ``out_dir``.

    :param topics: role -> topic overrides (``odom``, ``scan``, ``cloud``).
    :param reference_yaml: optional map_server YAML to compare the map with (`compare_maps`).
    :param stop: polled after every observation; a reason stops the replay there with
        partial results (`perception.offline.stop_on_signals` for Ctrl-C).
    :param flush_period_s: rewrite the files this often while reading, wall time s (<= 0:
        only at the end).
    :param progress: called as ``progress(observations read, primary messages in the bag)``.
    :raises DataError: bad bag before anything was read (see `BagRobot`), no observation
        at all, or an unreadable reference map.
    """
    t_start = time.perf_counter()
    config = config or AriadneConfig()
    out = Path(out_dir)
    # Open (and validate) the bag before anything is written.
    with BagRobot(bag_path, topics=topics, config=config) as bag:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.yaml").write_text(dump_config(config))
        with (out / "events.jsonl").open("w") as events:
            return _replay(
                bag,
                out,
                config,
                reference_yaml,
                seed,
                events,
                t_start,
                stop,
                flush_period_s,
                progress,
            )


def _replay(
    bag: BagRobot,
    out: Path,
    config: AriadneConfig,
    reference_yaml: str | Path | None,
    seed: int,
    events: Any,
    t_start: float,
    stop: Callable[[], str | None] | None = None,
    flush_period_s: float = 60.0,
    progress: Callable[[int, int | None], object] | None = None,
) -> ReplayResult:
    from perception.grid import read_map_server
    from perception.offline import PeriodicFlush, feed, traceback_lines

    def event(kind: str, **data: Any) -> None:
        events.write(
            json.dumps({"t_s": time.perf_counter() - t_start, "event": kind, **data}) + "\n"
        )
        events.flush()

    bag_path = bag.path
    info = bag.info
    event(
        "bag",
        path=str(info.path),
        topics=info.topics,
        counts=info.counts,
        base_frame=info.base_frame,
        sensor_frames=info.sensor_frames,
        duration_s=info.duration_s,
    )
    primary = "scan" if "scan" in info.topics else "cloud"
    total = info.counts.get(primary)  # counts are per role
    run = _offline_slam(config, out, seed, clouds="cloud" in info.topics)
    stamp_kind = ["header"]

    def step(obs: Any) -> None:
        stamp = obs.extras.get("ros_stamp_s")
        if stamp is None:  # not from a bag reader: its own (relative) clock
            stamp, stamp_kind[0] = obs.stamp_s, "bag"
        kf = run.add(obs, stamp)
        if kf is not None and kf.id % 25 == 0:
            event("keyframe", id=kf.id, stamp_s=kf.stamp_s)

    end = feed(
        bag.observations(),
        step,
        lambda: f"{bag_path}: observation {len(run) + 1}",
        stop,
        PeriodicFlush(run.write, flush_period_s),
        None if progress is None else (lambda done: progress(done, total)),
    )
    reason = end.reason
    if end.error is not None:
        # partial results are results (issue 22): keep what was read, say why it ended
        event("error", reason=reason, traceback=traceback_lines(end.error))
        if not len(run):
            raise end.error
        log.error("replay stopped early: %s", reason)
    n_obs = len(run)
    skipped = dict(info.skipped)
    if n_obs == 0:
        raise DataError(
            f"{bag_path}: no observations (no sensor message had odometry at its stamp)"
        )
    if not reason:
        tf = run.finish()
        event("transients", points=tf.points_removed, keyframes=tf.by_keyframe)
    run.write(final=True)
    world = run.world
    keyframes = world.keyframes
    grid = world.grid()
    event("map", shape=list(grid.data.shape), occupied=int(grid.occupied().sum()))

    checked = ConsistencySummary() if reason else run.consistency(config.consistency)
    event(
        "consistency",
        consistent=checked.consistent,
        scans=checked.scans_tested,
        pairs_tested=checked.pairs_tested,
        pairs_failed=checked.pairs_failed,
        inconsistent_scans=checked.inconsistent_scans,
        max_range_m=checked.consistency_max_range_m,
    )

    comparison = None
    if reference_yaml is not None and not reason:
        ref, _ = read_map_server(reference_yaml)
        cmp: MapComparison = compare_maps(grid, ref)
        comparison = asdict(cmp)
        comparison["T_ref_map"] = [cmp.T_ref_map.x, cmp.T_ref_map.y, cmp.T_ref_map.theta]
        comparison["reference"] = str(reference_yaml)
        (out / "comparison.json").write_text(json.dumps(comparison, indent=2))
        event("comparison", **comparison)

    xy = run.odometry[:, :2]
    tf = run.transients
    result = ReplayResult(
        bag=str(bag_path),
        out_dir=str(out),
        topics=dict(info.topics),
        message_counts=dict(info.counts),
        duration_s=info.duration_s,
        observations=n_obs,
        keyframes=len(keyframes),
        odometry_length_m=float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        if len(xy) > 1
        else 0.0,
        map_shape=(int(grid.data.shape[0]), int(grid.data.shape[1])),
        map_resolution_m=float(grid.resolution_m),
        occupied_cells=int(grid.occupied().sum()),
        free_cells=int(grid.free().sum()),
        time_s=time.perf_counter() - t_start,
        skipped=skipped,
        comparison=comparison,
        completed=not reason,
        reason=reason,
        observations_total=None if total is None else int(total),
        input_error=end.input_error,
        slam_failures=[dict(ev) for ev in world.slam.events],
        stamps=stamp_kind[0],
        observations_used=run.used,
        transient_points_removed=tf.points_removed,
        transient_scans_affected=tf.scans_affected,
        transient_keyframes=dict(tf.by_keyframe),
        **asdict(checked),
    )
    write_state(out, "replay", result)
    if reason:
        event("stopped", reason=reason, observations=n_obs, time_s=result.time_s)
    else:
        event("done", time_s=result.time_s)
    return result
