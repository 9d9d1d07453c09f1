#!/usr/bin/env python
"""Where a simulated mission's CPU time goes: per subsystem, without a profiler's overhead.

Wraps the mission's main entry points (world model update and its keyframe parts, SLAM,
OctoMap, the keyframe store, the simulator's sensors, the tree tick and its leaves, the
costmap, frontier selection, the path follower, the telemetry snapshot) with CPU-time
accumulators, runs one mission in this process and prints each one's CPU seconds and share
of the whole (nested entries overlap their parents).

    .venv/bin/python scripts/mission_budget.py                     # make demo's mission
    .venv/bin/python scripts/mission_budget.py --tree explore_only --time 600   # make bench's
    .venv/bin/python scripts/mission_budget.py --thread ...   # the mission thread's CPU only
    .venv/bin/python scripts/mission_budget.py --record DIR ...  # and keep its recording
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: (module, attribute path) of the timed entry points
ENTRIES = [
    ("perception.world_model", "WorldModel.update"),
    ("perception.slam", "PoseGraphSlam.add_keyframe"),
    ("perception.slam", "PoseGraphSlam._try_loop_closures"),
    ("perception.octomap3d", "OctoMap3D.insert_cloud"),
    ("perception.keyframes", "KeyframeStore.add"),
    ("perception.world_model", "WorldModel.obstacle_grid"),
    ("perception.world_model", "WorldModel.rebuild_maps"),
    ("mission.hardware.sim.robot", "SimRobot.read"),
    ("mission.executive", "Executive._snapshot"),
    ("mission.executive", "Executive._write_state"),
    ("mission.recording", "Recorder.write_state"),
    ("py_trees.behaviour", "Behaviour.tick_once"),
    ("behaviors.exploration", "Explore.update"),
    ("behaviors.maps", "costmap_for"),
    ("planning.frontiers", "FrontierExplorer.next_goal"),
    ("planning.controller", "PathFollower.compute"),
    ("behaviors.homing", "PlanPathHome.update"),
    ("behaviors.homing", "CheckPathConsistency.update"),
    ("behaviors.homing", "FollowPath.update"),
    ("perception.octomap3d", "remove_floor"),
    ("perception.octomap3d", "OctoMap3D._update_projection"),
    ("mission.hardware.sim.robot", "SimRobot.cast_sensors"),
    ("planning.safety", "LocalSafety.observe"),
    ("planning.safety", "LocalSafety.guard"),
    ("behaviors.maps", "clearance_for"),
    ("behaviors.exploration", "Explore._select_goal"),
    ("perception.occupancy", "OccupancyGrid2D.to_gridmap"),
    ("perception.octomap3d", "OctoMap3D.overlay"),
    ("planning.frontiers", "frontier_goals"),
    ("planning.frontiers", "_search"),
    ("planning.frontiers", "_Search.goals"),
    ("planning.costmap", "ClearanceProbe.from_grid"),
    ("planning.costmap", "Costmap.from_grid"),
    ("planning.frontiers", "frontier_mask"),
    ("planning.frontiers", "reachable_mask"),
    ("planning.frontiers", "nearest_candidates"),
    ("planning.frontiers", "score_frontiers"),
    ("planning.astar", "plan"),
    ("perception.keyframes", "compact_cloud"),
    ("perception.keyframes", "write_pcd"),
    ("perception.occupancy", "OccupancyGrid2D.insert_scan"),
    ("mission.hardware.sim.robot", "SimRobot.step"),
    ("behaviors.drive", "drive"),
]


#: the CPU clock of the accumulators: the process's (default) or, with ``--thread``, the
#: mission thread's alone (the recorder's and sender's threads left out)
_clock = time.process_time


def _wrap(acc: dict[str, float], module: str, qualname: str) -> None:
    owner: Any = importlib.import_module(module)
    *path, name = qualname.split(".")
    for part in path:
        owner = getattr(owner, part, None)
    fn = getattr(owner, name, None)
    if fn is None:  # an older checkout (a peer) without this entry point
        print(f"  (no {module}.{qualname} here: not timed)")
        return

    @functools.wraps(fn)
    def timed(*args: Any, **kwargs: Any) -> Any:
        c0 = _clock()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[qualname] = acc.get(qualname, 0.0) + _clock() - c0

    setattr(owner, name, timed)
    # functions imported by name into their users' modules are timed there too
    users = {
        "behaviors.maps": ("behaviors.exploration", "behaviors.homing"),
        "behaviors.drive": ("behaviors.exploration", "behaviors.homing"),
    }
    for user in users.get(module, ()):
        mod = importlib.import_module(user)
        if getattr(mod, name, None) is fn:
            setattr(mod, name, timed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="office")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tree", default="default")
    ap.add_argument("--time", type=float, default=None, help="mission (and exploration) limit, s")
    ap.add_argument(
        "--thread", action="store_true", help="the mission thread's CPU time, not the process's"
    )
    ap.add_argument(
        "--record",
        type=Path,
        default=None,
        help="keep the mission's recording here (e.g. for scripts/compare_recordings.py)",
    )
    args = ap.parse_args()
    global _clock
    if args.thread:
        _clock = time.thread_time
    c_start = _clock()
    acc: dict[str, float] = {}
    for module, qualname in ENTRIES:
        _wrap(acc, module, qualname)
    from mission.runner import RunOptions, run_mission

    with tempfile.TemporaryDirectory(prefix="ariadne-budget-") as tmp:
        cfg = None
        if args.time is not None:
            cfg = Path(tmp) / "c.yaml"
            cfg.write_text(
                f"executive:\n  mission_time_limit_s: {args.time}\n  explore_time_s: {args.time}\n"
            )
        w0 = time.perf_counter()
        r = run_mission(
            RunOptions(
                world=args.world,
                seed=args.seed,
                tree=args.tree,
                config_path=cfg,
                record_dir=args.record if args.record is not None else Path(tmp) / "rec",
            )
        )
        wall = time.perf_counter() - w0
    total = _clock() - c_start
    print(
        f"{r.outcome}: {r.mission_time_s:.1f} s mission, {r.keyframes} keyframes;"
        f" CPU {total:.1f} s (imports and start-up included), wall {wall:.1f} s"
    )
    for name, cpu in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"  {name:36s} {cpu:7.2f} s  {100.0 * cpu / total:5.1f} %")


if __name__ == "__main__":
    main()
