"""Offline replay of a bag (`ariadne replay`): map, consistency test, recording.

Pipeline: `BagRobot.observations()` (odometry interpolated at each scan/cloud) ->
`WorldModel.update` (keyframes, pose-graph SLAM, occupancy) -> the map consistency test over
all keyframes (`check_consistency`, homing paper III-B without the path restriction, since
there is no path home offline) -> a recording directory in the TEAM.md layout:
config.yaml, events.jsonl, odometry.tum, slam.tum, keyframes/, graph.g2o, map.pgm/map.yaml,
state.json (and comparison.json when a reference map is given).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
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
) -> ReplayResult:
    """Build the map of a bag, test its consistency and write a recording to ``out_dir``.

    :param topics: role -> topic overrides (``odom``, ``scan``, ``cloud``).
    :param reference_yaml: optional map_server YAML to compare the map with (`compare_maps`).
    :raises DataError: bad bag (see `BagRobot`) or an unreadable reference map.
    """
    t_start = time.perf_counter()
    config = config or AriadneConfig()
    out = Path(out_dir)
    # Open (and validate) the bag before anything is written.
    with BagRobot(bag_path, topics=topics, config=config) as bag:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.yaml").write_text(dump_config(config))
        with (out / "events.jsonl").open("w") as events:
            return _replay(bag, out, config, reference_yaml, seed, events, t_start)


def _replay(
    bag: BagRobot,
    out: Path,
    config: AriadneConfig,
    reference_yaml: str | Path | None,
    seed: int,
    events: Any,
    t_start: float,
) -> ReplayResult:
    from perception.consistency import check_consistency
    from perception.grid import read_map_server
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
    world = _make_world_model(config, out, seed)
    stamps: list[float] = []
    odom: list[Pose2] = []
    slam: list[Pose2] = []
    n_obs = 0
    for obs in bag.observations():
        n_obs += 1
        kf = world.update(obs)
        stamps.append(obs.stamp_s)
        odom.append(obs.T_odom_base)
        slam.append(world.pose())
        if kf is not None and kf.id % 25 == 0:
            event("keyframe", id=kf.id, stamp_s=kf.stamp_s)
    skipped = dict(info.skipped)
    if n_obs == 0:
        raise DataError(
            f"{bag_path}: no observations (no sensor message had odometry at its stamp)"
        )
    write_tum(out / "odometry.tum", stamps, poses_to_array(odom))
    write_tum(out / "slam.tum", stamps, poses_to_array(slam))
    keyframes = world.keyframes
    world.flush(out)  # keyframes/index.jsonl, graph.g2o, map.pgm + map.yaml
    grid = world.grid()
    event("map", shape=list(grid.data.shape), occupied=int(grid.occupied().sum()))

    poses_map, scans, poses_odom, ids = world.scans_for_consistency()
    consistent: bool | None = None
    pairs_tested = pairs_failed = 0
    inconsistent: list[int] = []
    c_time = 0.0
    scans_tested = len(scans)
    if len(scans) >= 2:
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
    if reference_yaml is not None:
        ref, _ = read_map_server(reference_yaml)
        cmp: MapComparison = compare_maps(grid, ref)
        comparison = asdict(cmp)
        comparison["T_ref_map"] = [cmp.T_ref_map.x, cmp.T_ref_map.y, cmp.T_ref_map.theta]
        comparison["reference"] = str(reference_yaml)
        (out / "comparison.json").write_text(json.dumps(comparison, indent=2))
        event("comparison", **comparison)

    xy = poses_to_array(odom)[:, :2]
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
    )
    (out / "state.json").write_text(json.dumps({"kind": "replay", **asdict(result)}, indent=2))
    event("done", time_s=result.time_s)
    return result
