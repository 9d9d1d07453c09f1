"""Offline replay of a bag (`ariadne replay`): map, consistency test, recording.

Pipeline: `BagRobot.observations()` (odometry interpolated at each scan/cloud) ->
`WorldModel.update` (keyframes, pose-graph SLAM, occupancy) -> the map consistency test over
all keyframes (`check_consistency`, homing paper III-B without the path restriction, since
there is no path home offline) -> a recording directory in the TEAM.md layout:
config.yaml, events.jsonl, odometry.tum, slam.tum, keyframes/, graph.g2o, map.pgm/map.yaml,
state.json (and comparison.json when a reference map is given).

TUM rows carry the bag's own stamps (each sensor message's header stamp, as map build's carry
the log's), so ``ariadne map evaluate`` scores a replay against published relations;
``slam.tum`` holds every observation at the final SLAM estimate (its keyframe's pose composed
with the odometry since that keyframe).

Partial results are results (issue 22, `perception.offline`): the files are rewritten every
``flush_period_s`` of wall time while the bag is read, and a replay that fails half-way or is
stopped (``stop``, Ctrl-C) writes the trajectories, map, graph and keyframes of what it read,
with ``completed: false``, the reason and ``observations`` processed in ``state.json`` (the
consistency test and the comparison are skipped then).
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
from perception.geometry import Pose2, poses_to_array

log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    """What `replay_bag` produced (also written to ``OUT/state.json``)."""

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
    consistent: bool | None
    scans_tested: int
    pairs_tested: int
    pairs_failed: int
    inconsistent_scans: list[int]
    consistency_time_s: float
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


def _make_world_model(config: AriadneConfig, storage_dir: Path, seed: int) -> Any:
    from perception.world_model import WorldModel

    # Keyframe clouds go to storage_dir/keyframes (TEAM.md recording layout).
    return WorldModel(config, storage_dir=storage_dir, rng=np.random.default_rng(seed))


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
    from perception.consistency import check_consistency
    from perception.grid import read_map_server
    from perception.offline import PeriodicFlush, feed, traceback_lines
    from perception.trajectory_io import write_tum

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
    world = _make_world_model(config, out, seed)
    track = _Track()

    def write_files() -> None:
        write_tum(out / "odometry.tum", track.stamps, poses_to_array(track.odom))
        write_tum(out / "slam.tum", track.stamps, track.corrected(world))
        world.flush(out)  # keyframes/index.jsonl, graph.g2o, map.pgm + map.yaml

    def step(obs: Any) -> None:
        kf = world.update(obs)
        track.add(obs, world)
        if kf is not None and kf.id % 25 == 0:
            event("keyframe", id=kf.id, stamp_s=kf.stamp_s)

    end = feed(
        bag.observations(),
        step,
        lambda: f"{bag_path}: observation {len(track.stamps) + 1}",
        stop,
        PeriodicFlush(write_files, flush_period_s),
        None if progress is None else (lambda done: progress(done, total)),
    )
    reason = end.reason
    if end.error is not None:
        # partial results are results (issue 22): keep what was read, say why it ended
        event("error", reason=reason, traceback=traceback_lines(end.error))
        if not track.stamps:
            raise end.error
        log.error("replay stopped early: %s", reason)
    n_obs = len(track.stamps)
    skipped = dict(info.skipped)
    if n_obs == 0:
        raise DataError(
            f"{bag_path}: no observations (no sensor message had odometry at its stamp)"
        )
    write_files()
    keyframes = world.keyframes
    grid = world.grid()
    event("map", shape=list(grid.data.shape), occupied=int(grid.occupied().sum()))

    poses_map, scans, poses_odom, ids = world.scans_for_consistency()
    consistent: bool | None = None
    pairs_tested = pairs_failed = 0
    inconsistent: list[int] = []
    c_time = 0.0
    scans_tested = len(scans)
    if len(scans) >= 2 and not reason:
        res = check_consistency(poses_map, scans, poses_odom, config.consistency, ids=ids)
        consistent = bool(res.consistent)
        pairs_tested, pairs_failed = int(res.pairs_tested), int(res.pairs_failed)
        inconsistent = [int(i) for i in res.inconsistent_scans]
        c_time = float(res.time_s)
        scans_tested = int(res.scans)
    event(
        "consistency",
        consistent=consistent,
        scans=scans_tested,
        pairs_tested=pairs_tested,
        pairs_failed=pairs_failed,
        inconsistent_scans=inconsistent,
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

    xy = poses_to_array(track.odom)[:, :2]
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
        consistent=consistent,
        scans_tested=scans_tested,
        pairs_tested=pairs_tested,
        pairs_failed=pairs_failed,
        inconsistent_scans=inconsistent,
        consistency_time_s=c_time,
        time_s=time.perf_counter() - t_start,
        skipped=skipped,
        comparison=comparison,
        completed=not reason,
        reason=reason,
        observations_total=None if total is None else int(total),
        input_error=end.input_error,
        slam_failures=[dict(ev) for ev in world.slam.events],
        stamps=track.stamp_kind,
    )
    (out / "state.json").write_text(json.dumps({"kind": "replay", **asdict(result)}, indent=2))
    if reason:
        event("stopped", reason=reason, observations=n_obs, time_s=result.time_s)
    else:
        event("done", time_s=result.time_s)
    return result


class _Track:
    """Per observation: the bag's stamp, raw odometry, and the keyframe its SLAM pose hangs
    off with the odometry since that keyframe (so `corrected` gives every observation at
    the final estimate, as map build's ``trajectory.tum``)."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.odom: list[Pose2] = []
        self.ref: list[int] = []  # keyframe id (-1: before the first keyframe)
        self.rel: list[tuple[float, float, float]] = []
        self.stamp_kind = "header"

    def add(self, obs: Any, world: Any) -> None:
        stamp = obs.extras.get("ros_stamp_s")
        if stamp is None:  # not from a bag reader: its own (relative) clock
            stamp, self.stamp_kind = obs.stamp_s, "bag"
        self.stamps.append(float(stamp))
        self.odom.append(obs.T_odom_base)
        kfs = world.keyframes
        if len(kfs):
            kf = kfs[len(kfs) - 1]
            self.ref.append(int(kf.id))
            d = kf.T_odom_base.between(obs.T_odom_base)
            self.rel.append((d.x, d.y, d.theta))
        else:
            self.ref.append(-1)
            self.rel.append((0.0, 0.0, 0.0))

    def corrected(self, world: Any) -> np.ndarray:
        """(N, 3) every observation at the current SLAM estimate (map frame)."""
        P = world.slam.poses()
        out = np.empty((len(self.stamps), 3))
        for i, (k, rel) in enumerate(zip(self.ref, self.rel, strict=True)):
            if k < 0:  # no keyframe yet: the map frame is the odometry frame at the start
                out[i] = self.odom[i].as_array()
            else:
                out[i] = (Pose2.from_array(P[k]) @ Pose2(*rel)).as_array()
        return out
