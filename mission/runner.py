"""Set up and run a mission (``ariadne run``) or continue one (``ariadne resume``).

`run_mission` builds the effective configuration from the options, validates the tree
before anything moves, creates the recording, the robot and the world model, and hands
them to the `Executive`. `resume_mission` rebuilds the same from a recording after the
process died: configuration and (expanded) tree from the directory, the simulator's
physical state from ``state.json`` (true pose, odometry, noise generator), the world model
by replaying the recorded keyframes (re-applying an injected fault at the same keyframe),
and the mission context (consistency results, rewind progress and odometry correction);
then homing continues — exploration is over for a resumed mission.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from behaviors.context import ConsistencyRecord, MissionContext, RewindProgress
from behaviors.loader import NodeSpec, TreeProblem, expanded_yaml, load_tree_spec, tree_from_text
from mission.config import AriadneConfig, dump_config, load_config, overrides
from mission.errors import MissionError
from mission.executive import Executive, MissionResult, Progress, default_record_dir
from mission.recording import Recorder, pose_from, read_state
from perception.errors import InputError
from perception.observation import Observation

log = logging.getLogger(__name__)


@dataclass
class RunOptions:
    """``ariadne run`` options; ``None`` keeps the configuration's value."""

    world: str | None = None
    seed: int | None = None
    tree: str | None = None
    faults: list[str] = field(default_factory=list)
    explore_time_s: float | None = None
    config_path: Path | None = None
    record_dir: Path | None = None
    robot: str = "sim"
    crash_at_s: float | None = None
    progress: Callable[[Progress], None] | None = None
    #: telemetry observers (`mission.telemetry.Observer`) besides the built-in ones
    observers: list[Any] = field(default_factory=list)
    #: stream live to a spawned Rerun viewer (``--view``) / to a viewer at this URL
    view: bool = False
    view_connect: str | None = None


def effective_config(options: RunOptions) -> AriadneConfig:
    """Configuration file + environment, then the command-line options on top."""
    base = load_config(options.config_path)
    faults = [*base.simulator.faults, *options.faults] if options.faults else None
    explore = options.explore_time_s
    if explore is None and "explore_time_s" not in base.executive.model_fields_set:
        # a world that needs more than the default budget declares its own
        from mission.hardware.sim.world import world_explore_time_s

        explore = world_explore_time_s(options.world or base.simulator.world)
    extra = overrides(
        options.world,
        None if options.seed is None else int(options.seed),
        simulator={"faults": faults},
        executive={
            "tree": options.tree,
            "explore_time_s": None if explore is None else float(explore),
        },
    )
    return load_config(options.config_path, overrides=extra) if extra else base


def parse_faults(config: AriadneConfig) -> list[Any]:
    from mission.faults import parse_fault

    return [parse_fault(s) for s in config.simulator.faults]


def mission_observers(
    robot: Any,
    kind: str,
    extra: list[Any] | None = None,
    *,
    config: AriadneConfig | None = None,
    rrd_path: Path | None = None,
    view: bool = False,
    view_connect: str | None = None,
) -> list[Any]:
    """The telemetry observers of a mission: Rerun (``rrd_path`` when
    ``telemetry.record_rrd``, and the live viewer), the backend's own (ROS 2 publishers
    with ``--robot ros2``), then ``extra``. The recording and progress observers are added
    by the `Executive` itself."""
    observers: list[Any] = []
    rrd = rrd_path if config is not None and config.telemetry.record_rrd else None
    if rrd is not None or view or view_connect:
        from mission.viewer.rerun_observer import rerun_observer

        observers.append(
            rerun_observer(
                rrd,
                spawn=view and not view_connect,
                connect_url=view_connect,
                cloud_voxel_m=config.telemetry.cloud_voxel_m if config is not None else 0.2,
            )
        )
    if kind == "ros2":
        from mission.hardware.ros2 import Ros2Robot

        if isinstance(robot, Ros2Robot):
            observers.extend(robot.telemetry_observers())
    observers.extend(extra or [])
    return observers


def _world_model(config: AriadneConfig, storage_dir: Path) -> Any:
    from perception.world_model import WorldModel

    return WorldModel(
        config, storage_dir=storage_dir, rng=np.random.default_rng(config.simulator.seed)
    )


def run_mission(options: RunOptions) -> MissionResult:
    """Run one mission to its end; see `MissionResult`.

    :raises InputError: bad configuration, tree, world or fault (before anything moves).
    """
    # Open3D before any thread starts (kernel warm-up, jobs, the Rerun worker): its
    # __init__ iterates over sys.modules and fails if another thread imports meanwhile;
    # without its Plotly/Dash viewer (perception.open3d_import)
    from perception import open3d_import

    open3d_import.install()
    import open3d  # noqa: F401

    from mission.hardware.factory import make_robot

    config = effective_config(options)
    tree_warnings: list[TreeProblem] = []
    # every tree problem, before anything moves
    spec = load_tree_spec(config.executive.tree, tree_warnings)
    for w in tree_warnings:
        log.warning("%s:%d:%d: warning: %s", w.file, w.line, w.column, w.message)
    faults = parse_faults(config)
    record_dir = (
        Path(options.record_dir)
        if options.record_dir
        else default_record_dir(config.simulator.world, config.simulator.seed)
    )
    if record_dir.exists() and any(record_dir.iterdir()):
        raise InputError(f"--record {record_dir}: directory exists and is not empty")
    robot = make_robot(options.robot, config)
    try:
        recorder = Recorder(record_dir)
        recorder.write_text("config.yaml", dump_config(config))
        recorder.write_text("tree.yaml", expanded_yaml(spec))
        world = _world_model(config, record_dir)
        executive = Executive(
            config,
            spec,
            robot,
            world,
            recorder,
            faults=faults,
            progress=options.progress,
            crash_at_s=options.crash_at_s,
            robot_kind=options.robot,
            meta={
                "tree": config.executive.tree,
                "world": config.simulator.world,
                "seed": config.simulator.seed,
            },
            observers=mission_observers(
                robot,
                options.robot,
                options.observers,
                config=config,
                rrd_path=record_dir / "mission.rrd",
                view=options.view,
                view_connect=options.view_connect,
            ),
        )
        return executive.run()
    finally:
        robot.stop()
        robot.close()


# --- resume -----------------------------------------------------------------------------


def _replay_world(
    config: AriadneConfig, directory: Path, storage: Path, faults: list[dict[str, Any]]
) -> tuple[Any, list[Any]]:
    """A world model rebuilt by feeding the recorded keyframes again (same SLAM inputs)."""
    from perception.keyframes import KeyframeStore
    from perception.world_model import read_parents

    recorded = list(KeyframeStore.open(directory / "keyframes"))
    # the same graph again: each recorded keyframe after the parent it had (a keyframe made
    # after a stretch localized in a held place follows the node localized against)
    parents = read_parents(directory / "keyframes")
    world = _world_model(config, storage)
    pending = sorted(
        (f for f in faults if f.get("applied_at_s") is not None),
        key=lambda f: int(f.get("keyframes_at") or 0),
    )

    def apply(f: dict[str, Any]) -> None:
        if f.get("kind") == "solver-failure":
            world.inject_solver_failure()  # contained again at the same keyframe
        else:
            world.inject_false_loop_closure(float(f["value"]))

    for i, kf in enumerate(recorded):
        while pending and int(pending[0].get("keyframes_at") or 0) <= i:
            apply(pending.pop(0))
        cloud = kf.load_cloud() if kf.cloud_path is not None else None
        # the stored cloud is compact: keep it as stored, and the virtual scan made from
        # the full cloud, so the replayed keyframes are the recorded ones
        extras = {
            "recorded_cloud_voxel_m": kf.cloud_voxel_m,
            "recorded_virtual_scan": kf.virtual_scan,
        }
        obs = Observation(kf.stamp_s, kf.T_odom_base, cloud_base=cloud, scan=kf.scan, extras=extras)
        world.add_recorded_keyframe(obs, parents.get(kf.id))
    for f in pending:
        apply(f)
    world.pop_events()  # already recorded by the first run
    return world, recorded


def _forward_ground_truth(directory: Path, until_s: float | None) -> np.ndarray | None:
    path = directory / "ground_truth.tum"
    if until_s is None or not path.is_file():
        return None
    rows = []
    with path.open() as fh:
        for line in fh:
            parts = line.split()
            if len(parts) < 3:
                continue
            try:
                t, x, y = float(parts[0]), float(parts[1]), float(parts[2])
            except ValueError:
                continue
            if t < until_s:
                rows.append((x, y))
    return np.asarray(rows, dtype=float).reshape(-1, 2)


def resume_mission(
    directory: Path | str,
    robot_kind: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    force: bool = False,
    observers: list[Any] | None = None,
) -> MissionResult:
    """Continue homing from a recording whose process died.

    :raises InputError: not a recording, or the mission already ended (unless ``force``).
    """
    import open3d  # noqa: F401  (before any thread starts: see run_mission)

    from mission.hardware.factory import make_robot

    directory = Path(directory)
    state = read_state(directory)
    if state.get("outcome") and not force:
        raise InputError(
            f"{directory}: the mission already ended ({state['outcome']}); nothing to resume"
        )
    config = load_config(directory / "config.yaml")
    tree_path = directory / "tree.yaml"
    try:
        spec: NodeSpec = tree_from_text(tree_path.read_text(), source=str(tree_path))
    except OSError as exc:
        raise InputError(f"{tree_path}: cannot read the tree: {exc.strerror or exc}") from None
    kind = robot_kind or str(state.get("robot", "sim"))
    robot = make_robot(kind, config)
    try:
        if "sim" in state and hasattr(robot, "set_state"):
            robot.set_state(state["sim"])
        n = 1
        while (directory / f"resume-{n}").exists():
            n += 1
        storage = directory / f"resume-{n}"
        faults_state = list(state.get("faults", []))
        world, recorded = _replay_world(config, directory, storage, faults_state)
        mission = MissionContext(
            clock=robot.clock,
            start_time_s=float(state["start_time_s"]),
            rng=np.random.default_rng(int(config.simulator.seed) + 7919 + n),
        )
        mission.resumed = True
        mission.exploration_ended = True
        mission.exploration_complete = bool(state.get("exploration_complete", False))
        mission.exploration_outcome = state.get("exploration_outcome")
        mission.consistency_checks = [
            ConsistencyRecord(**{k: v for k, v in c.items()})
            for c in state.get("consistency_checks", [])
        ]
        rewind = RewindProgress.from_state(state.get("rewind_state"))
        if state.get("homing_mode") == "rewind" and rewind.keyframe_ids:
            by_id = {k.id: k for k in recorded}  # RewindTrajectory picks up from the
            # keyframe nearest to the robot; at the way back's poses (rewind_keyframes:
            # continuous across stretches localized in held places)
            way_back = {k.id: k.T_odom_base for k in world.rewind_keyframes()}
            rewind.keyframes = [
                replace(by_id[i], T_odom_base=way_back.get(i, by_id[i].T_odom_base))
                for i in rewind.keyframe_ids
                if i in by_id
            ]
            fwd = _forward_ground_truth(directory, rewind.started_s)
            if fwd is not None and len(fwd):
                rewind.forward_xy = np.asarray(fwd, dtype=float).reshape(-1, 2)
            mission.rewind_pose = pose_from(state.get("rewind_pose"))
            mission.homing_mode = "rewind"
            mission.phase = "homing"
            mission.homing_started_s = state.get("homing_started_s")
        mission.rewind_progress = rewind
        mission.rewind_summary = state.get("rewind_summary")
        if state.get("arrival_checks"):
            from planning.arrival import ArrivalCheck

            mission.arrival_checks = [ArrivalCheck.from_dict(c) for c in state["arrival_checks"]]
        recorder = Recorder(directory)
        fault_specs = []
        for f in faults_state:
            from mission.faults import FaultSpec

            fault_specs.append(FaultSpec(f["kind"], float(f["time_s"]), float(f["value"])))
        meta = dict(state.get("meta") or {})
        meta["resumed_from_tick"] = state.get("tick")
        executive = Executive(
            config,
            spec,
            robot,
            world,
            recorder,
            faults=fault_specs,
            mission=mission,
            progress=progress,
            robot_kind=kind,
            meta=meta,
            # the resumed part: its own file beside its keyframes (resume-N/mission.rrd)
            observers=mission_observers(
                robot, kind, observers, config=config, rrd_path=storage / "mission.rrd"
            ),
        )
        for rec, f in zip(executive.faults, faults_state, strict=False):
            rec.applied_at_s = f.get("applied_at_s")  # already in the replayed graph
            rec.keyframes_at = f.get("keyframes_at")
        # the first run's contained solver failures stay in the result (the replayed graph
        # contains them again without new events)
        executive.slam_failures = [dict(ev) for ev in state.get("slam_failures", [])]
        return executive.run()
    except KeyError as exc:
        raise MissionError(f"{directory}/state.json: missing {exc}") from None
    finally:
        robot.stop()
        robot.close()
