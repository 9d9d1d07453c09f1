"""The tick never stalls (issue 18): a real-time mission over ROS 2 while consistency checks
of a large map (>= 0.5 s each) run as jobs.

`ariadne sim serve --ros2` runs in its own process (real DDS on loopback, a private domain);
this process runs the executive against it with `Ros2Robot` and the WorldModel, exploring
the office while a rate-limited ``CheckPathConsistency`` tests a large real map: the
world model's consistency input is the FR079 laser log (1,100 subsampled scans, ~1 s of CPU
per test on one core; the check and its kernels are the production ones). Measured, on the
wall clock: the tick period's 99th percentile and maximum, each check's duration, and the
e-stop's answer (``/ariadne/estop`` true -> the first zero ``/cmd_vel``) published while a
check runs. The same mission with the jobs in lock-step (the check inside the tick, as
before issue 18) is the baseline. Targets: tick period p99 <= 2x the configured period,
e-stop answered within one tick.

Real time and DDS: skipped unless benchmarks are enabled (``make bench``) and the ROS 2
wheels and ``../shared/data`` are there::

    .venv/bin/pytest tests/benchmarks/test_bench_realtime.py --benchmark-enable -p no:xdist -s
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")

from tests.mission.test_ros2_support import domain_lock

pytestmark = [pytest.mark.ros2, pytest.mark.slow]

MISSION_S = 40.0  # wall (= mission) seconds of each real-time run
CHECK_PERIOD_S = 4.0


@pytest.fixture
def ros_domain() -> Iterator[int]:
    yield from domain_lock()


class LargeMapWorld:
    """The live WorldModel, except that the consistency test reads a large recorded map
    (FR079: ~1 s per test). Everything else — SLAM, maps, pose — is the live one."""

    def __init__(self, inner: Any, poses_map: Any, scans: Any, poses_odom: Any) -> None:
        self._inner = inner
        self._data = (poses_map, scans, poses_odom, list(range(len(scans))))

    def scans_for_consistency(self, source: str = "auto") -> Any:
        return self._data

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


TREE = f"""
selector:
  name: until_time_is_up
  memory: false
  children:
    - MissionTimeExceeded: {{name: time_up, limit_s: {MISSION_S}}}
    - parallel:
        name: explore_and_check
        policy: success_on_one
        children:
          - Explore: {{replan_period_s: 2.0}}
          - success_is_running:
              name: keep_checking
              child:
                rate_limit:
                  name: every_check_period
                  period_s: {CHECK_PERIOD_S}
                  child:
                    failure_is_success:
                      name: verdict_does_not_matter
                      child: {{CheckPathConsistency: {{name: check_large_map}}}}
"""


def _large_map(data_dir: Path) -> tuple[Any, Any, Any, np.ndarray]:
    from perception.consistency import subsample_indices
    from perception.logs import load_scan_dataset

    log = data_dir / "carmen" / "freiburg-079-corrected.log.gz"
    if not log.is_file():
        pytest.skip(f"{log} not found")
    d = load_scan_dataset(log)
    seq = subsample_indices(d.poses_map, 0.5, math.radians(10.0))[:1100]
    pm, po = d.poses_map[seq], d.poses_odom[seq]
    return pm, [d.scans[i] for i in seq], po, pm[:, :2].copy()


def _run(domain: int, jobs: str, data: Any, tmp: Path) -> dict[str, Any]:
    """One real-time run: tick periods, checks, and the e-stop answer during a check."""
    from behaviors.context import PlanHome
    from behaviors.loader import tree_from_text
    from mission.config import load_config, overrides
    from mission.executive import Executive
    from mission.hardware.ros2 import Ros2Robot
    from perception.consistency import warmup
    from perception.world_model import WorldModel

    env = {
        "ARIADNE_ROS2__DOMAIN_ID": str(domain),
        "ARIADNE_ROS2__LOCALHOST_ONLY": "true",
    }
    cfg = load_config(
        None,
        environ=env,
        overrides=overrides(
            "office",
            1,
            executive={"jobs": jobs},
            consistency={"max_range_m": 8.0},
            ros2={"startup_timeout_s": 120.0},  # the simulator node starts slowly on a busy machine
        ),
    )
    sim_env = {**os.environ, **env}
    sim_env.pop("ROS_LOCALHOST_ONLY", None)
    cwd = Path(__file__).resolve().parents[2]
    sim = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "sim", "serve", "--ros2", "--world", "office",
         "--seed", "1"],
        env=sim_env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    from geometry_msgs.msg import Twist
    from std_msgs.msg import Bool

    from mission.hardware.ros2_session import Ros2Session, qos_profiles

    probe = Ros2Session(cfg.ros2, f"bench_{jobs}")
    cmds: list[tuple[float, float, float]] = []  # (receive time, v, w) of every /cmd_vel
    probe.node.create_subscription(
        Twist,
        cfg.ros2.cmd_vel_topic,
        lambda m: cmds.append((time.monotonic(), m.linear.x, m.angular.z)),
        qos_profiles(cfg.ros2, depth=50).sensor,
    )
    estop_pub = probe.node.create_publisher(
        Bool, cfg.ros2.estop_topic, qos_profiles(cfg.ros2).reliable
    )
    robot = Ros2Robot(cfg)
    try:
        warmup()
        pm, scans, po, path = data
        world = LargeMapWorld(WorldModel(cfg, storage_dir=tmp / jobs), pm, scans, po)
        ex = Executive(cfg, tree_from_text(TREE), robot, world, robot_kind="ros2")
        ex.mission.plan_home = PlanHome(path, float(len(path)), 0.0, 0)
        estop: dict[str, float] = {}

        def press_estop_during_a_check() -> None:
            # once two checks are done, wait for the next one to run while the robot drives
            # (the last command not zero), then press: the answer is the first zero after it
            t_give_up = time.monotonic() + MISSION_S
            while time.monotonic() < t_give_up:
                running = bool(ex.mission.jobs.active()) or jobs == "lockstep"
                driving = bool(cmds) and (cmds[-1][1] != 0.0 or cmds[-1][2] != 0.0)
                if len(ex.mission.consistency_checks) >= 2 and running and driving:
                    break
                time.sleep(0.002)
            else:
                return
            n0 = len(cmds)
            estop["pressed"] = time.monotonic()
            estop_pub.publish(Bool(data=True))
            while time.monotonic() < estop["pressed"] + 5.0:
                for t, v, w in cmds[n0:]:
                    if t >= estop["pressed"] and v == 0.0 and w == 0.0:
                        estop["answered"] = t
                        return
                time.sleep(0.001)

        presser = threading.Thread(target=press_estop_during_a_check, daemon=True)
        presser.start()
        result = ex.run()
        presser.join(timeout=10.0)
    finally:
        robot.close()
        probe.close()
        sim.terminate()
        try:
            sim.wait(timeout=15)
        except subprocess.TimeoutExpired:
            sim.kill()
    periods = np.diff(np.asarray(ex._tick_starts)) * 1e3
    assert len(periods) > 10, f"the mission ended after {result.ticks} ticks: {result.reason}"
    checks = [c.time_s for c in ex.mission.consistency_checks]
    return {
        "jobs": jobs,
        "ticks": result.ticks,
        "period_ms": 1e3 / cfg.executive.tick_hz,
        "period_p50_ms": float(np.percentile(periods, 50)),
        "period_p99_ms": float(np.percentile(periods, 99)),
        "period_max_ms": float(periods.max()),
        "checks": len(checks),
        "check_min_s": min(checks) if checks else math.nan,
        "check_mean_s": float(np.mean(checks)) if checks else math.nan,
        "estop_answer_ms": (
            1e3 * (estop["answered"] - estop["pressed"]) if "answered" in estop else math.inf
        ),
    }


def test_bench_tick_period_with_slow_checks_in_real_time(
    benchmark, ros_domain: int, data_dir: Path, tmp_path: Path
) -> None:
    if not benchmark.enabled:
        pytest.skip("real-time ROS 2 benchmark: run with --benchmark-enable (make bench)")
    data = _large_map(data_dir)
    rows: list[dict[str, Any]] = []

    def both() -> None:
        rows.append(_run(ros_domain, "threads", data, tmp_path))
        rows.append(_run(ros_domain, "lockstep", data, tmp_path))

    benchmark.pedantic(both, rounds=1, iterations=1)
    threads, blocking = rows
    benchmark.extra_info.update({"threads": threads, "in_the_tick": blocking})
    for r in rows:
        print(r)
    # the checks are the large ones (>= 0.5 s of wall time each) and there were several
    assert threads["checks"] >= 3 and threads["check_min_s"] >= 0.5, threads
    # the tick keeps its period while they run off the tick thread ...
    assert threads["period_p99_ms"] <= 2.0 * threads["period_ms"], threads
    # ... and the e-stop is answered within one tick
    assert threads["estop_answer_ms"] <= threads["period_ms"], threads
    # in the tick (before issue 18) the same checks stall it
    assert blocking["period_max_ms"] >= 500.0, blocking
