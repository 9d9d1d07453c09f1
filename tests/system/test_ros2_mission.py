"""A whole mission across two processes over real DDS (loopback, private domain).

`ariadne sim serve --ros2` in one process, `ariadne run --robot ros2` in another; this test
process watches every topic. The sim publishes its depth cloud in a camera frame whose
mount is only on ``/tf_static`` (as a robot's robot_state_publisher does): the executive must
read it there. The mission's outputs are checked as RViz would see them: ``/map``, TF
``map -> odom``, ``/ariadne/plan``, ``/ariadne/keyframes``, ``/ariadne/consistency``. Then a
second executive is killed (SIGKILL) mid-mission and the simulated robot must stop within
the sim node's ``/cmd_vel`` timeout.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from mission.config import load_config
from tests.mission.test_ros2_support import TopicMonitor, domain_lock

pytestmark = [pytest.mark.ros2, pytest.mark.slow]

EXPLORE_S = 20.0  # short exploration budget keeps the real-time mission near a minute
RUN_TIMEOUT_S = 480.0  # a real-time mission; a machine loaded 10x over needs that long
CAMERA_FRAME = "camera_link"
# tilted down and turned: a mount used wrongly (or not at all) moves the floor off z = 0
CAMERA_MOUNT = [0.12, 0.05, 0.42, 0.0, 0.2, 0.3]


@pytest.fixture
def ros_domain() -> Iterator[int]:
    yield from domain_lock()


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ARIADNE_ROS2__DOMAIN_ID"] = str(domain)
    env["ARIADNE_ROS2__LOCALHOST_ONLY"] = "true"
    # a loaded machine takes longer than the default 15 s to start a process and discover
    env["ARIADNE_ROS2__STARTUP_TIMEOUT_S"] = "90"
    env.pop("ROS_LOCALHOST_ONLY", None)
    # the sim's clouds come in a camera frame known only from /tf_static
    env["ARIADNE_ROS2__SIM_CLOUD_FRAME"] = CAMERA_FRAME
    env["ARIADNE_ROS2__SIM_CLOUD_MOUNT"] = json.dumps(CAMERA_MOUNT)
    return env


def _ariadne(*args: str) -> list[str]:
    return [sys.executable, "-m", "mission.cli", *args]


def _monitor_topics() -> dict[str, type]:
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import OccupancyGrid, Odometry, Path
    from sensor_msgs.msg import BatteryState, LaserScan, PointCloud2
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    return {
        "/map": OccupancyGrid,
        "/ariadne/plan": Path,
        "/ariadne/keyframes": PointCloud2,
        "/ariadne/consistency": MarkerArray,
        "/odom": Odometry,
        "/points": PointCloud2,
        "/scan": LaserScan,
        "/cmd_vel": Twist,
        "/battery_state": BatteryState,
        "/ariadne/sim/ground_truth": Odometry,
        "/ariadne/sim/status": String,
        "/ariadne/status": String,
        "/ariadne/tree": String,
    }


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _true_speed(monitor: TopicMonitor) -> float:
    msg = monitor.last["/ariadne/sim/ground_truth"]
    return abs(msg.twist.twist.linear.x) + 0.3 * abs(msg.twist.twist.angular.z)  # type: ignore[attr-defined]


@pytest.mark.timeout(1200)
def test_mission_over_ros2_and_kill_stops_robot(ros_domain: int, tmp_path: Path) -> None:
    env = _env(ros_domain)
    cfg = load_config(None, environ=env)
    cwd = Path(__file__).resolve().parents[2]
    sim = subprocess.Popen(
        _ariadne("sim", "serve", "--ros2", "--world", "office", "--seed", "1"),
        env=env,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    monitor = TopicMonitor(cfg.ros2, _monitor_topics())
    tf = _TfWatch(monitor)
    try:
        # the sim node is up (world built, sensors publishing) before the executive starts:
        # on a loaded machine that takes longer than the executive's start-up timeout
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and sim.poll() is None:
            counts = monitor.counts()
            if counts["/odom"] and counts["/points"] and counts["/scan"]:
                break
            time.sleep(0.2)
        assert sim.poll() is None, sim.stderr.read()[-2000:] if sim.stderr else ""
        # --- 1. a whole mission over ROS 2 ---------------------------------------------------
        t0 = time.monotonic()
        run = subprocess.run(
            _ariadne(
                "run",
                "--robot",
                "ros2",
                "--world",
                "office",
                "--seed",
                "1",
                "--explore-time",
                str(EXPLORE_S),
                "--record",
                str(tmp_path / "mission"),
                "--json",
            ),
            env=env,
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=RUN_TIMEOUT_S,
        )
        t1 = time.monotonic()
        assert run.returncode == 0, run.stderr[-2000:]
        result = json.loads(run.stdout)
        assert result["outcome"] == "home", result["reason"]
        # Ground truth over /ariadne/sim/ground_truth: truly home (executive.verify_home_m).
        assert result["final_distance_to_start_m"] is not None
        assert result["final_distance_to_start_m"] <= cfg.executive.verify_home_m
        assert result["keyframes"] >= 10 and result["collisions"] == 0
        assert result["mission_time_s"] >= EXPLORE_S

        counts = monitor.counts()
        silent = [t for t, n in counts.items() if n == 0]
        assert not silent, f"silent topics: {silent} (counts {counts})"
        # Streams kept flowing during the whole mission (no topic silent for long; unloaded
        # the longest gap is ~0.4 s, the bound tolerates a heavily loaded machine). The
        # executive's own watchdog thread keeps /cmd_vel alive even while a tick is slow.
        gaps = {}
        for topic in ("/odom", "/scan", "/cmd_vel", "/ariadne/sim/ground_truth"):
            # from the executive's first command (start-up done) to the end of the mission
            t_first_cmd = next(t for t in monitor.times["/cmd_vel"] if t >= t0)
            gaps[topic] = monitor.max_gap_s(topic, t_first_cmd, t1 - 1.0)
            assert gaps[topic] < 10.0, f"{topic} silent for {gaps[topic]:.2f} s"
        status = json.loads(monitor.last["/ariadne/status"].data)  # type: ignore[attr-defined]
        # The last mission status the robot published: homing on the map (as the result says).
        assert status["mission"]["phase"] in ("homing", "done")
        assert status["mission"]["homing_mode"] == result["homing_mode"]
        assert status["mission"]["consistency_checks"] == len(result["consistency_checks"])
        tree = json.loads(monitor.last["/ariadne/tree"].data)  # type: ignore[attr-defined]
        assert tree["nodes"] and all({"name", "status"} <= set(n) for n in tree["nodes"])
        _check_outputs(monitor, tf, status, tmp_path / "mission", cfg)

        # --- 2. kill the executive mid-mission: the robot stops --------------------------------
        sim_status = json.loads(monitor.last["/ariadne/sim/status"].data)  # type: ignore[attr-defined]
        stops_before = len(sim_status["safety_stops"])
        victim = subprocess.Popen(
            _ariadne(
                "run",
                "--robot",
                "ros2",
                "--world",
                "office",
                "--seed",
                "1",
                "--explore-time",
                "120",
                "--record",
                str(tmp_path / "killed"),
                "--json",
            ),
            env=env,
            cwd=cwd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 90.0
            moving_since = None
            while time.monotonic() < deadline:
                time.sleep(0.05)
                if _true_speed(monitor) > 0.05:
                    moving_since = moving_since or time.monotonic()
                    if time.monotonic() - moving_since > 3.0:
                        break
                else:
                    moving_since = None
            assert moving_since is not None, "the second executive never drove"
            victim.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            victim.wait(timeout=10)
        finally:
            if victim.poll() is None:
                victim.kill()
        # The true speed drops to zero, and the sim node reports a cmd_vel-timeout stop.
        t_stopped = None
        while time.monotonic() < t_kill + 5.0:
            if _true_speed(monitor) < 1e-6:
                t_stopped = time.monotonic()
                break
            time.sleep(0.01)
        assert t_stopped is not None, "robot still moving 5 s after the executive was killed"
        time.sleep(1.0)
        sim_status = json.loads(monitor.last["/ariadne/sim/status"].data)  # type: ignore[attr-defined]
        stops = sim_status["safety_stops"][stops_before:]
        assert stops, "no cmd_vel-timeout stop reported by the sim node"
        timeout, dt = cfg.ros2.cmd_timeout_s, cfg.simulator.dt_s
        stop = stops[-1]
        # The robot drove on the dead executive's last command for at most the timeout plus
        # one physics step of simulated time (holds however busy the machine is), then it
        # decelerates at the robot's limit (0.5 m/s at 1 m/s^2: <= 0.5 s).
        assert timeout - 1e-6 <= stop["cmd_silent_s"]
        assert stop["sim_silent_s"] <= timeout + dt + 1e-6
        # Wall clock (unloaded, measured: commanded ~0.05 s after the timeout, at rest
        # ~0.8 s after the kill); the bound only guards against "never".
        assert t_stopped - t_kill <= timeout + 5.0
        assert _true_speed(monitor) < 1e-6  # and stays stopped
        print(
            f"ROS 2 mission: {result['mission_time_s']:.1f} s, home within "
            f"{result['final_distance_to_start_m']:.2f} m; kill -> stop "
            f"{t_stopped - t_kill:.2f} s (cmd_vel silent {stop['wall_silent_s']:.2f} s wall, {stop['sim_silent_s']:.2f} s sim at the stop); "
            f"max gaps {', '.join(f'{k} {v:.2f} s' for k, v in gaps.items())}; counts {counts}"
        )
    finally:
        monitor.close()
        _stop(sim)


class _TfWatch:
    """TF as RViz sees it: ``map -> odom`` on /tf, and /tf_static (latched: transient local)."""

    def __init__(self, monitor: TopicMonitor) -> None:
        import threading

        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        self._lock = threading.Lock()
        self.map_odom: list[object] = []
        self.static: dict[str, object] = {}
        node = monitor.session.node
        node.create_subscription(
            TFMessage,
            "/tf",
            self._on_tf,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
        )
        latched = QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        node.create_subscription(TFMessage, "/tf_static", self._on_static, latched)

    def _on_tf(self, msg: object) -> None:
        with self._lock:
            for t in msg.transforms:  # type: ignore[attr-defined]
                if t.header.frame_id == "map" and t.child_frame_id == "odom":
                    self.map_odom.append(t)

    def _on_static(self, msg: object) -> None:
        with self._lock:
            for t in msg.transforms:  # type: ignore[attr-defined]
                self.static[t.child_frame_id] = t


def _check_outputs(
    monitor: TopicMonitor, tf: _TfWatch, status: dict, recording: Path, cfg: object
) -> None:
    """The mission's ROS 2 outputs: frames, sizes, and agreement with the recording."""
    import numpy as np

    from mission.hardware.ros2_convert import pointcloud2_to_xyz
    from perception.grid import read_map_server

    # the camera mount reached the executive through /tf_static alone, and its clouds were used
    assert CAMERA_FRAME in tf.static
    mount = tf.static[CAMERA_FRAME].transform.translation  # type: ignore[attr-defined]
    assert (mount.x, mount.y, mount.z) == pytest.approx(tuple(CAMERA_MOUNT[:3]))
    assert status["unknown_frames"] == [] and status["counts"]["cloud"] > 10
    # keyframe clouds in the map frame: the floor lies at z = 0 (a mount unused, inverted or
    # without its tilt would put it 0.4 m lower or slanted)
    kf = monitor.last["/ariadne/keyframes"]
    assert kf.header.frame_id == "map" and kf.width > 100  # type: ignore[attr-defined]
    z = pointcloud2_to_xyz(kf)[:, 2]
    assert abs(float(np.percentile(z, 2))) < 0.06, np.percentile(z, [0, 2, 50])
    assert float(np.mean(z < -0.1)) < 0.01
    # TF map -> odom from SLAM, all along the mission
    with tf._lock:
        map_odom = list(tf.map_odom)
    assert len(map_odom) >= 50, len(map_odom)
    stamps = [t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec for t in map_odom]  # type: ignore[attr-defined]
    assert stamps == sorted(stamps)
    last_t = map_odom[-1].transform  # type: ignore[attr-defined]
    assert np.isfinite([last_t.translation.x, last_t.translation.y, last_t.rotation.w]).all()
    # ...and it is SLAM's correction of odometry: map->odom composed with the recording's
    # last odometry pose is its last SLAM pose (map->odom only moves on SLAM updates;
    # its size is the odometry drift, 1.2 m seen in 45 s on a loaded machine)
    from perception.geometry import Pose2
    from perception.trajectory_io import read_tum

    slam_tum, odom_tum = read_tum(recording / "slam.tum"), read_tum(recording / "odometry.tum")
    yaw = 2.0 * np.arctan2(last_t.rotation.z, last_t.rotation.w)
    map_odom_pose = Pose2(last_t.translation.x, last_t.translation.y, float(yaw))
    predicted = map_odom_pose @ Pose2(*map(float, odom_tum.poses[-1]))
    assert predicted.distance_to(Pose2(*map(float, slam_tum.poses[-1]))) < 0.15
    # /map: an OccupancyGrid in the map frame that agrees cell by cell with the recording's
    # final map where both know the cell (the map grows and moves a little afterwards)
    grid_msg = monitor.last["/map"]
    info = grid_msg.info  # type: ignore[attr-defined]
    assert grid_msg.header.frame_id == "map"  # type: ignore[attr-defined]
    assert info.resolution == pytest.approx(cfg.mapping.grid_resolution_m)  # type: ignore[attr-defined]
    data = np.asarray(grid_msg.data, dtype=np.int8).reshape(info.height, info.width)  # type: ignore[attr-defined]
    assert data.size > 1000 and set(np.unique(data)) <= set(range(-1, 101))
    final, _ = read_map_server(recording / "map.yaml")
    rows, cols = np.nonzero(data >= 0)
    x = info.origin.position.x + (cols + 0.5) * info.resolution
    y = info.origin.position.y + (rows + 0.5) * info.resolution
    fc = np.floor((x - final.origin_xy[0]) / final.resolution_m).astype(int)
    fr = np.floor((y - final.origin_xy[1]) / final.resolution_m).astype(int)
    inside = (fr >= 0) & (fr < final.data.shape[0]) & (fc >= 0) & (fc < final.data.shape[1])
    assert inside.mean() > 0.95
    theirs = final.data[fr[inside], fc[inside]]
    known = theirs >= 0
    ours = data[rows[inside], cols[inside]][known] >= 50
    agree = float(np.mean(ours == (theirs[known] >= 50)))
    assert agree > 0.95, f"/map agrees with map.pgm on {agree:.1%} of the known cells"
    # the plan home, in the map frame, ending at home
    plan = monitor.last["/ariadne/plan"]
    assert plan.header.frame_id == "map" and len(plan.poses) >= 2  # type: ignore[attr-defined]
    end = plan.poses[-1].pose.position  # type: ignore[attr-defined]
    assert np.hypot(end.x, end.y) < 0.15
    # the consistency markers: cleared, then the path tested, in the map frame
    markers = monitor.last["/ariadne/consistency"].markers  # type: ignore[attr-defined]
    assert markers[0].action == 3  # DELETEALL
    assert any(m.type == 4 and m.header.frame_id == "map" and len(m.points) >= 2 for m in markers)
