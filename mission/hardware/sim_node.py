"""The simulator served as a ROS 2 node (`ariadne sim serve --ros2`).

Publishes (all stamped with ROS time; with ``ros2.use_sim_time`` the simulated time, which
is then also published on ``/clock``):
- ``odom_topic`` nav_msgs/Odometry: raw (drifting) odometry, ``odom_frame`` -> ``base_frame``,
  twist from consecutive odometry poses; every physics step;
- ``cloud_topic`` sensor_msgs/PointCloud2: depth points in ``base_frame``, at the depth rate
  (or in ``ros2.sim_cloud_frame``, mounted at ``sim_cloud_mount``, as a robot with a camera
  frame publishes them);
- ``/tf`` TF ``odom_frame -> base_frame`` with every odometry message, and ``/tf_static``
  (latched) the sensor mounts, as a robot's odometry driver and robot_state_publisher do;
- ``scan_topic`` sensor_msgs/LaserScan in ``base_frame``, at the lidar rate;
- ``ground_truth_topic`` nav_msgs/Odometry: the true pose in the start frame (evaluation only);
- ``battery_topic`` sensor_msgs/BatteryState: the simulated charge (``percentage``, 1 Hz);
- ``sim_status_topic`` std_msgs/String JSON: sim time, command age, safety stops,
  collisions and true distance travelled (evaluation only), twice a second.
Subscribes ``cmd_vel_topic`` geometry_msgs/Twist. When no Twist arrived for
``ros2.cmd_timeout_s`` (wall time, or simulated time / ``real_time_factor`` when the physics
catches up on a backlog faster than the wall clock) the node itself commands zero velocity:
that is what makes "killing the executive stops the robot" hold, since a killed process
publishes nothing.

Physics runs at ``real_time_factor`` x wall time in steps of ``simulator.dt_s``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.config import AriadneConfig
from mission.hardware.ros2_convert import (
    make_odometry_msg,
    make_transform_stamped,
    s_to_sec_nanosec,
    scan_to_laserscan_msg,
    set_header,
    transform_points,
    twist_to_velocity,
    xyz_to_pointcloud2,
    xyzrpy_to_matrix,
)
from mission.hardware.ros2_session import Ros2Session, qos_profiles
from perception.geometry import FloatArray, Pose2

log = logging.getLogger(__name__)

START_FRAME = "start"


@dataclass
class SimServeResult:
    """What a `serve` run did (returned when it ends)."""

    sim_time_s: float
    wall_time_s: float
    steps: int
    published: dict[str, int]
    commands_received: int
    cmd_timeouts: int
    safety_stops: list[dict[str, float]] = field(default_factory=list)
    collisions: int = 0
    domain_id: int = 0


class SimNode:
    """Wraps a lock-step robot (a `SimRobot`) as a real-time ROS 2 node.

    :param robot: the simulated robot (needs ``read/command/step/stop``; ``ground_truth()``
        is published when present).
    :param config: the whole configuration (``ros2`` topics/frames/timeouts, ``simulator.dt_s``).
    :param real_time_factor: simulated seconds per wall second (1 = real time).
    """

    def __init__(self, robot: Any, config: AriadneConfig, real_time_factor: float = 1.0) -> None:
        if not (real_time_factor > 0 and math.isfinite(real_time_factor)):
            raise ValueError(f"real-time factor must be > 0, got {real_time_factor}")
        self.robot = robot
        self.config = config
        self.rtf = float(real_time_factor)
        rc = config.ros2
        self._rc = rc
        self.dt_s = float(config.simulator.dt_s)
        self._session = Ros2Session(rc, "ariadne_sim")
        node = self._session.node
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import BatteryState, LaserScan, PointCloud2
        from std_msgs.msg import String

        # Reliable publishers match both reliable and best-effort (sensor-data) subscribers.
        qos = qos_profiles(rc, depth=5)
        pub_qos = qos.reliable
        self._pub_odom = node.create_publisher(Odometry, rc.odom_topic, pub_qos)
        self._pub_cloud = node.create_publisher(PointCloud2, rc.cloud_topic, pub_qos)
        self._pub_scan = node.create_publisher(LaserScan, rc.scan_topic, pub_qos)
        self._pub_gt = node.create_publisher(Odometry, rc.ground_truth_topic, pub_qos)
        self._pub_battery = node.create_publisher(BatteryState, rc.battery_topic, pub_qos)
        self._BatteryState = BatteryState
        self._pub_status = node.create_publisher(
            String,
            rc.sim_status_topic,
            qos.latched,
        )
        self._pub_clock = node.create_publisher(Clock, "/clock", 10) if rc.use_sim_time else None
        self._cloud_frame = rc.sim_cloud_frame or rc.base_frame
        self._T_cam_base: FloatArray | None = None
        if rc.sim_cloud_frame:
            self._T_cam_base = np.asarray(
                np.linalg.inv(xyzrpy_to_matrix(rc.sim_cloud_mount)), dtype=np.float64
            )
        self._pub_tf: Any = None
        self._TFMessage: Any = None
        try:
            from tf2_msgs.msg import TFMessage

            self._TFMessage = TFMessage
            self._pub_tf = node.create_publisher(
                TFMessage, "/tf", qos_profiles(rc, depth=100).reliable
            )
            self._pub_tf_static = node.create_publisher(TFMessage, "/tf_static", qos.latched)
        except ImportError:
            log.warning("tf2_msgs is not installed (scripts/setup.sh builds it): no TF")
        self._String = String
        self._Clock = Clock
        node.create_subscription(
            Twist,
            rc.cmd_vel_topic,
            self._on_cmd_vel,
            qos_profiles(rc, depth=10).reliable,
        )
        self._lock = threading.Lock()
        self._cmd = (0.0, 0.0)
        self._cmd_wall: float | None = None  # monotonic time of the last Twist
        self._cmd_sim_s: float | None = None  # simulated time of the last Twist
        self._cmd_received = 0
        self._timed_out = True  # no command yet: stand still
        self._cmd_timeouts = 0
        self._safety_stops: list[dict[str, float]] = []
        self._published = {"odom": 0, "cloud": 0, "scan": 0, "ground_truth": 0, "battery": 0}
        self._stop_event = threading.Event()
        self.sim_time_s = 0.0
        self.steps = 0
        self._prev_odom: Pose2 | None = None
        self._prev_true: Pose2 | None = None
        self._ros_t0 = self._session.now_s()

    @property
    def domain_id(self) -> int:
        return self._session.domain_id

    def _on_cmd_vel(self, msg: Any) -> None:
        v, w = twist_to_velocity(msg)
        with self._lock:
            self._cmd = (v, w)
            self._cmd_wall = time.monotonic()
            self._cmd_sim_s = self.sim_time_s
            self._cmd_received += 1

    def request_stop(self) -> None:
        """Make `serve` return after the current step (thread-safe)."""
        self._stop_event.set()

    # --- one physics step -------------------------------------------------------------------
    def _apply_command(self, now_mono: float) -> None:
        with self._lock:
            cmd, last, last_sim = self._cmd, self._cmd_wall, self._cmd_sim_s
        wall_silent = None if last is None else now_mono - last
        silent = wall_silent
        if silent is not None and last_sim is not None:
            # the robot's own clock counts too: catching up on a backlog (a busy machine)
            # runs several steps in one burst of wall time, and the robot must not drive on
            # a stale command for longer than the timeout of its (simulated) time
            silent = max(silent, (self.sim_time_s - last_sim) / self.rtf)
        if last is not None and silent is not None and silent <= self._rc.cmd_timeout_s:
            if self._timed_out:
                log.info("cmd_vel resumed")
            self._timed_out = False
            self.robot.command(*cmd)
            return
        if not self._timed_out:
            # The safety stop (module docstring): the commander went silent.
            self._timed_out = True
            self._cmd_timeouts += 1
            event = {
                "sim_time_s": self.sim_time_s,
                "wall_mono_s": now_mono,
                # the silence that stopped it: wall time, or the robot's simulated time
                # when a catch-up burst ran ahead of the wall clock
                "cmd_silent_s": float(silent if silent is not None else math.inf),
                "wall_silent_s": float(wall_silent if wall_silent is not None else math.inf),
                # simulated time the robot drove on the last command: what matters
                # physically, also when this process was descheduled for a while
                "sim_silent_s": (
                    math.inf if self._cmd_sim_s is None else self.sim_time_s - self._cmd_sim_s
                ),
            }
            self._safety_stops.append(event)
            log.warning("cmd_vel silent for %.2f s: stopping the robot", event["cmd_silent_s"])
        self.robot.stop()

    def _stamp(self) -> float:
        if self._rc.use_sim_time:
            return self.sim_time_s
        return self._ros_t0 + self.sim_time_s / self.rtf

    def _publish(self) -> None:
        rc = self._rc
        obs = self.robot.read()
        stamp = self._stamp()
        dt = self.dt_s
        pose = obs.T_odom_base
        v = w = 0.0
        if self._prev_odom is not None:
            d = self._prev_odom.between(pose)
            v, w = d.x / dt, d.theta / dt
        self._prev_odom = pose
        self._pub_odom.publish(make_odometry_msg(pose, v, w, rc.odom_frame, rc.base_frame, stamp))
        self._published["odom"] += 1
        if self._pub_tf is not None:
            tf = make_transform_stamped(rc.odom_frame, rc.base_frame, pose, stamp)
            self._pub_tf.publish(self._TFMessage(transforms=[tf]))
        if obs.cloud_base is not None:
            cloud = obs.cloud_base
            if self._T_cam_base is not None:
                cloud = transform_points(self._T_cam_base, cloud)
            self._pub_cloud.publish(xyz_to_pointcloud2(cloud, self._cloud_frame, stamp))
            self._published["cloud"] += 1
        if obs.scan is not None:
            self._pub_scan.publish(scan_to_laserscan_msg(obs.scan, rc.base_frame, stamp))
            self._published["scan"] += 1
        gt_fn = getattr(self.robot, "ground_truth", None)
        if gt_fn is not None:
            true = gt_fn()
            if true is not None:
                tv = tw = 0.0
                if self._prev_true is not None:
                    d = self._prev_true.between(true)
                    tv, tw = d.x / dt, d.theta / dt
                self._prev_true = true
                self._pub_gt.publish(
                    make_odometry_msg(true, tv, tw, START_FRAME, rc.base_frame, stamp)
                )
                self._published["ground_truth"] += 1
        battery = obs.extras.get("battery_fraction")
        if battery is not None and self.steps % 20 == 0:
            msg = self._BatteryState()
            set_header(msg.header, rc.base_frame, stamp)
            msg.percentage = float(battery)  # 0..1 (sensor_msgs/BatteryState)
            msg.present = True
            self._pub_battery.publish(msg)
            self._published["battery"] += 1
        if self._pub_clock is not None:
            msg = self._Clock()
            msg.clock.sec, msg.clock.nanosec = s_to_sec_nanosec(self.sim_time_s)
            self._pub_clock.publish(msg)

    def _publish_static(self) -> None:
        """The sensor mounts on /tf_static (latched: subscribers joining later get them)."""
        rc = self._rc
        if self._TFMessage is None or not rc.sim_cloud_frame:
            return
        mount = make_transform_stamped(
            rc.base_frame, rc.sim_cloud_frame, xyzrpy_to_matrix(rc.sim_cloud_mount), self._stamp()
        )
        self._pub_tf_static.publish(self._TFMessage(transforms=[mount]))

    def status(self) -> dict[str, Any]:
        with self._lock:
            last = self._cmd_wall
            cmd = self._cmd
            received = self._cmd_received
        true = getattr(self.robot, "ground_truth", lambda: None)()
        return {
            "sim_time_s": self.sim_time_s,
            "steps": self.steps,
            "cmd": list(cmd),
            "cmd_age_s": None if last is None else time.monotonic() - last,
            "commands_received": received,
            "stopped_by_timeout": self._timed_out,
            "cmd_timeouts": self._cmd_timeouts,
            "safety_stops": list(self._safety_stops),
            "published": dict(self._published),
            "true_pose": None if true is None else [true.x, true.y, true.theta],
            "collisions": int(getattr(self.robot, "collisions", 0)),
            "distance_travelled_m": float(getattr(self.robot, "distance_travelled_m", 0.0)),
        }

    def _publish_status(self) -> None:
        msg = self._String()
        msg.data = json.dumps(self.status())
        self._pub_status.publish(msg)

    # --- main loop -------------------------------------------------------------------------------
    def serve(
        self, duration_s: float | None = None, status_period_s: float = 0.5
    ) -> SimServeResult:
        """Run the physics in real time (x rtf) until `request_stop`, KeyboardInterrupt or
        ``duration_s`` simulated seconds; returns what happened."""
        dt = self.dt_s
        self._publish_static()
        self._publish()  # the first odometry/ground truth (also warms up the ray caster)
        wall0 = time.monotonic()
        next_status = 0.0
        try:
            while not self._stop_event.is_set():
                if duration_s is not None and self.sim_time_s >= duration_s - 1e-9:
                    break
                now = time.monotonic()
                target = self.rtf * (now - wall0)
                if target - self.sim_time_s > 1.0:
                    # Far behind real time (slow machine): drop the backlog instead of
                    # racing, so the world does not jump ahead of the commands.
                    log.warning(
                        "simulation %.2f s behind real time; skipping", target - self.sim_time_s
                    )
                    wall0 = now - self.sim_time_s / self.rtf
                    target = self.sim_time_s
                while self.sim_time_s + dt <= target + 1e-9 and not self._stop_event.is_set():
                    self._apply_command(time.monotonic())
                    self.robot.step(dt)
                    self.sim_time_s += dt
                    self.steps += 1
                    self._publish()
                if self.sim_time_s >= next_status:
                    self._publish_status()
                    next_status = self.sim_time_s + status_period_s
                wake = wall0 + (self.sim_time_s + dt) / self.rtf
                time.sleep(max(0.0, min(0.05, wake - time.monotonic())))
        except KeyboardInterrupt:
            log.info("interrupted")
        finally:
            self.robot.stop()
        self._publish_status()
        return SimServeResult(
            sim_time_s=self.sim_time_s,
            wall_time_s=time.monotonic() - wall0,
            steps=self.steps,
            published=dict(self._published),
            commands_received=self._cmd_received,
            cmd_timeouts=self._cmd_timeouts,
            safety_stops=list(self._safety_stops),
            collisions=int(getattr(self.robot, "collisions", 0)),
            domain_id=self.domain_id,
        )

    def close(self) -> None:
        self._session.close()


def serve_simulator(
    config: AriadneConfig,
    real_time_factor: float = 1.0,
    duration_s: float | None = None,
    robot: Any | None = None,
) -> SimServeResult:
    """Build the `SimRobot` from ``config.simulator`` and serve it until interrupted."""
    if robot is None:
        from mission.hardware.sim.robot import SimRobot

        robot = SimRobot(config)
    node = SimNode(robot, config, real_time_factor)
    try:
        return node.serve(duration_s=duration_s)
    finally:
        node.close()
        close = getattr(robot, "close", None)
        if close is not None:
            close()
