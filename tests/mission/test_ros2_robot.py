"""Ros2Robot and the sim node over real DDS on loopback (unique domain per test)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

pytest.importorskip("rclpy")

from mission.config import AriadneConfig, load_config
from mission.errors import RobotError
from mission.hardware.ros2 import Ros2Robot
from mission.hardware.ros2_convert import (
    make_odometry_msg,
    make_twist_msg,
    scan_to_laserscan_msg,
    xyz_to_pointcloud2,
)
from mission.hardware.ros2_session import Ros2Session, qos_profiles
from mission.hardware.sim_node import SimNode
from perception.geometry import Pose2
from perception.observation import LaserScan
from tests.mission.test_ros2_support import FakeSim, domain_lock

pytestmark = pytest.mark.ros2


@pytest.fixture
def ros_domain() -> Iterator[int]:
    yield from domain_lock()


def make_config(domain: int, **ros2: object) -> AriadneConfig:
    values: dict[str, object] = {
        "domain_id": domain,
        "localhost_only": True,
        "watchdog_timeout_s": 0.5,
        "stale_data_timeout_s": 0.5,
        "cmd_timeout_s": 0.5,
        "startup_timeout_s": 10.0,
    }
    values.update(ros2)
    return load_config(None, environ={}, overrides={"ros2": values})


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


class Probe:
    """A test-side node: records /cmd_vel and the status topic, publishes e-stops and twists."""

    def __init__(self, config: AriadneConfig) -> None:
        from geometry_msgs.msg import Twist
        from std_msgs.msg import Bool, String

        self.session = Ros2Session(config.ros2, "probe")
        node = self.session.node
        qos = qos_profiles(config.ros2, depth=10)
        rel, latched = qos.reliable, qos.latched
        self.twists: list[tuple[float, float, float]] = []
        self.status: list[dict] = []
        self.trees: list[object] = []
        node.create_subscription(Twist, config.ros2.cmd_vel_topic, self._on_twist, rel)
        node.create_subscription(
            String,
            config.ros2.status_topic,
            lambda m: self.status.append(json.loads(m.data)),
            latched,
        )
        node.create_subscription(
            String, config.ros2.tree_topic, lambda m: self.trees.append(json.loads(m.data)), latched
        )
        self.estop_pub = node.create_publisher(Bool, config.ros2.estop_topic, rel)
        self.twist_pub = node.create_publisher(Twist, config.ros2.cmd_vel_topic, rel)
        self.Bool = Bool

    def _on_twist(self, msg) -> None:
        self.twists.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def estop(self, value: bool) -> None:
        self.estop_pub.publish(self.Bool(data=value))

    def last_twist(self) -> tuple[float, float] | None:
        return None if not self.twists else self.twists[-1][1:]

    def close(self) -> None:
        self.session.close()


def start_sim(
    config: AriadneConfig, sim: FakeSim | None = None
) -> tuple[SimNode, threading.Thread]:
    node = SimNode(sim or FakeSim(), config)
    thread = threading.Thread(target=node.serve, daemon=True)
    thread.start()
    return node, thread


def drive(robot: Ros2Robot, v: float, w: float, seconds: float, dt: float = 0.05) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        robot.read()
        robot.command(v, w)
        robot.step(dt)


def moving(robot: Ros2Robot, window_s: float = 0.3) -> bool:
    a = robot.ground_truth()
    time.sleep(window_s)
    b = robot.ground_truth()
    assert a is not None and b is not None
    return a.distance_to(b) > 1e-3 or abs(a.theta - b.theta) > 1e-3


def test_robot_over_dds_watchdog_and_estop(ros_domain: int) -> None:
    cfg = make_config(ros_domain)
    sim, thread = start_sim(cfg)
    probe = Probe(cfg)
    robot = Ros2Robot(cfg)
    try:
        # Data flows both ways; frames and shapes as the Robot protocol promises.
        drive(robot, 0.4, 0.0, 1.0)
        obs = robot.read()
        gt = robot.ground_truth()
        assert gt is not None and gt.x > 0.2
        # Odometry arrives over DDS: within one publish period + latency of the truth.
        assert obs.T_odom_base.distance_to(gt) < 0.3
        assert robot.counts["scan"] > 3 and robot.counts["cloud"] >= 1 and robot.counts["odom"] > 10
        assert 0.0 <= obs.stamp_s <= robot.clock.now() + 0.2
        # Stand still, so that the fake's pose-independent ranges are exact.
        robot.stop()
        assert wait_until(lambda: not moving(robot, 0.2))
        robot.read()
        time.sleep(0.2)
        got_cloud = got_scan = None
        for _ in range(100):
            o = robot.read()
            got_cloud = got_cloud if o.cloud_base is None else o.cloud_base
            got_scan = got_scan if o.scan is None else o.scan
            if got_cloud is not None and got_scan is not None:
                break
            time.sleep(0.02)
        assert got_scan is not None and got_scan.ranges_m.shape == (360,)
        np.testing.assert_allclose(got_scan.ranges_m, 3.0, atol=1e-5)  # robot stands still
        assert got_cloud is not None and got_cloud.shape == (50, 3)
        np.testing.assert_allclose(got_cloud[:, 2], 0.4, atol=1e-6)
        np.testing.assert_allclose(np.hypot(got_cloud[:, 0], got_cloud[:, 1]), 3.0, atol=1e-4)

        # Monitoring: the status topic carries JSON with the robot state and mission fields.
        robot.set_mission_status({"phase": "explore"})
        robot.publish_tree({"root": "RUNNING"})
        assert wait_until(
            lambda: any(s.get("mission", {}).get("phase") == "explore" for s in probe.status)
        )
        assert wait_until(lambda: {"root": "RUNNING"} in probe.trees)

        # Watchdog: the executive stops ticking -> zero velocity, the robot stops.
        robot.command(0.4, 0.0)
        assert wait_until(lambda: (robot.status()["inhibit"] or "").startswith("executive silent"))
        assert wait_until(lambda: probe.last_twist() == (0.0, 0.0))
        assert wait_until(lambda: not moving(robot, 0.2))
        # Ticking again resumes motion.
        drive(robot, 0.4, 0.0, 0.5)
        assert robot.status()["inhibit"] is None
        assert wait_until(lambda: probe.last_twist() == pytest.approx((0.4, 0.0)))

        # E-stop latches: commands become zero, a 'false' does not release it.
        probe.estop(True)
        assert wait_until(lambda: robot.estopped)
        t_latch = time.monotonic()
        drive(robot, 0.4, 0.0, 0.4)
        assert wait_until(lambda: probe.last_twist() == (0.0, 0.0))
        assert robot.read().extras["estop"] is True
        probe.estop(False)
        time.sleep(0.2)
        drive(robot, 0.4, 0.0, 0.3)
        assert robot.estopped
        assert wait_until(lambda: probe.last_twist() == (0.0, 0.0))
        # Nothing but zero reached the base while latched (after a grace for in-flight data).
        assert all(v == 0.0 and w == 0.0 for t, v, w in probe.twists if t > t_latch + 0.3)
        assert wait_until(lambda: not moving(robot, 0.2))
        robot.reset_estop()
        drive(robot, 0.4, 0.0, 0.4)
        assert wait_until(lambda: probe.last_twist() == pytest.approx((0.4, 0.0)))

        # Stale data: the simulator dies -> zero velocity although the executive ticks.
        sim.request_stop()
        thread.join(timeout=5)
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            robot.command(0.4, 0.0)
            robot.step(0.05)
        assert (robot.status()["inhibit"] or "").startswith("stale data on /odom")
        assert wait_until(lambda: probe.last_twist() == (0.0, 0.0))
    finally:
        robot.close()
        probe.close()
        sim.request_stop()
        thread.join(timeout=5)
        sim.close()
    # close() published a final zero velocity.
    assert probe.twists[-1][1:] == (0.0, 0.0)


def test_sim_node_stops_robot_when_cmd_vel_goes_silent(ros_domain: int) -> None:
    cfg = make_config(ros_domain)
    sim, thread = start_sim(cfg)
    probe = Probe(cfg)
    try:
        # A commander that publishes 0.5 m/s and then dies without a final zero.
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            probe.twist_pub.publish(make_twist_msg(0.5, 0.0))
            time.sleep(0.05)
        assert sim.status()["commands_received"] > 5 and sim.robot.pose.x > 0.1  # it drove
        t_silent = time.monotonic()
        assert wait_until(lambda: sim.robot.v == 0.0, timeout_s=3.0)
        x_stop = sim.robot.pose.x
        time.sleep(0.3)
        assert sim.robot.pose.x == x_stop  # and stays stopped
        stops = sim.status()["safety_stops"]
        assert len(stops) >= 1  # (more only if this busy test process stalled > timeout)
        # The stop fires after the configured timeout; unloaded within one 0.05 s physics
        # step of it (measured), the bound allows a busy CI machine.
        assert cfg.ros2.cmd_timeout_s <= stops[-1]["cmd_silent_s"] <= cfg.ros2.cmd_timeout_s + 1.0
        # In simulated time the robot drove on the dead command for timeout + <= 1 step.
        assert stops[-1]["sim_silent_s"] <= cfg.ros2.cmd_timeout_s + cfg.simulator.dt_s + 1e-6
        assert stops[-1]["wall_mono_s"] - t_silent < cfg.ros2.cmd_timeout_s + 1.5
    finally:
        probe.close()
        sim.request_stop()
        thread.join(timeout=5)
        sim.close()


def test_missing_topics_are_named(ros_domain: int) -> None:
    cfg = make_config(ros_domain, startup_timeout_s=1.0)
    with pytest.raises(RobotError) as err:
        Ros2Robot(cfg)
    msg = str(err.value)
    assert "/odom (nav_msgs/Odometry)" in msg and "/points" in msg and "/scan" in msg
    assert "\n" not in msg


def test_sensor_frames_transform_and_unknown_frames(ros_domain: int) -> None:
    """A cloud/scan in a mounted sensor frame arrives in the base frame; unknown frames drop."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan as LaserScanMsg
    from sensor_msgs.msg import PointCloud2

    # Camera 0.2 m ahead, 0.5 m up, yawed +90 deg; lidar upside-down-free, yawed -90 deg.
    cfg = make_config(
        ros_domain,
        sensor_frames={
            "cam": [0.2, 0.0, 0.5, 0.0, 0.0, math.pi / 2],
            "laser": [0, 0, 0.3, 0, 0, -math.pi / 2],
        },
        stale_data_timeout_s=5.0,
        watchdog_timeout_s=5.0,
    )
    pub = Ros2Session(cfg.ros2, "fake_driver")
    node = pub.node
    p_odom = node.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
    p_cloud = node.create_publisher(PointCloud2, "/points", qos_profile_sensor_data)
    p_scan = node.create_publisher(LaserScanMsg, "/scan", qos_profile_sensor_data)
    stop = threading.Event()
    frame = {"cloud": "cam"}

    def publish_loop() -> None:
        angles = np.linspace(-math.pi / 2, math.pi / 2, 3)
        scan = LaserScan(angles, np.array([1.0, 2.0, np.inf]), 0.1, 8.0)
        while not stop.is_set():
            now = pub.now_s()
            p_odom.publish(make_odometry_msg(Pose2(1.0, 2.0, 0.0), 0, 0, "odom", "base_link", now))
            p_cloud.publish(xyz_to_pointcloud2(np.array([[1.0, 0.0, 0.0]]), frame["cloud"], now))
            p_scan.publish(scan_to_laserscan_msg(scan, "laser", now))
            time.sleep(0.05)

    th = threading.Thread(target=publish_loop, daemon=True)
    th.start()
    robot = Ros2Robot(cfg)
    try:
        cloud = scan = None
        for _ in range(200):
            o = robot.read()
            cloud = o.cloud_base if o.cloud_base is not None else cloud
            scan = o.scan if o.scan is not None else scan
            if cloud is not None and scan is not None:
                break
            time.sleep(0.01)
        assert o.T_odom_base.is_close(Pose2(1.0, 2.0, 0.0), 1e-6, 1e-6)
        assert cloud is not None and scan is not None
        # cam x axis = base y axis: (1, 0, 0)_cam -> (0.2, 1.0, 0.5)_base.
        np.testing.assert_allclose(cloud, np.array([[0.2, 1.0, 0.5]]), atol=1e-6)
        # laser bearing b -> base bearing b - 90 deg; ranges kept (sensor on the base origin).
        valid = scan.valid_mask()
        np.testing.assert_allclose(np.sort(scan.ranges_m[valid]), np.array([1.0, 2.0]), atol=1e-6)
        pts = scan.points()
        # laser beam at -90 deg, range 1 -> laser (0, -1) -> base (-1, 0).
        assert np.min(np.linalg.norm(pts - [-1.0, 0.0], axis=1)) < 1e-6
        # Clouds in an unknown frame are dropped (and reported), never used untransformed.
        frame["cloud"] = "mystery"
        time.sleep(0.3)
        robot.read()
        time.sleep(0.2)
        assert robot.read().cloud_base is None
        assert "mystery" in robot.status()["unknown_frames"]
    finally:
        stop.set()
        th.join(timeout=2)
        robot.close()
        pub.close()


def test_mounts_from_tf_static_and_configuration_wins(ros_domain: int) -> None:
    """A sensor frame known only from /tf_static (a chain of two transforms, published after
    the first clouds) is used once it arrives; ``sensor_frames`` overrides /tf_static."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2
    from tf2_msgs.msg import TFMessage

    from mission.hardware.ros2_convert import make_transform_stamped, xyzrpy_to_matrix

    cfg = make_config(
        ros_domain,
        sensor_frames={"cam_cfg": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]},
        stale_data_timeout_s=5.0,
        watchdog_timeout_s=5.0,
        use_scan=False,
    )
    pub = Ros2Session(cfg.ros2, "fake_driver")
    node = pub.node
    p_odom = node.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
    p_cloud = node.create_publisher(PointCloud2, "/points", qos_profile_sensor_data)
    latched = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    p_static = node.create_publisher(TFMessage, "/tf_static", latched)
    stop = threading.Event()
    frame = {"cloud": "cam_tf"}

    def publish_loop() -> None:
        while not stop.is_set():
            now = pub.now_s()
            p_odom.publish(make_odometry_msg(Pose2(), 0, 0, "odom", "base_link", now))
            p_cloud.publish(xyz_to_pointcloud2(np.array([[1.0, 0.0, 0.0]]), frame["cloud"], now))
            time.sleep(0.05)

    def static(stamp: float) -> TFMessage:
        # base_link -> mast (0.3 m up) -> cam_tf (0.1 m ahead, yawed +90 deg); and a mount
        # for cam_cfg that the configuration overrides
        return TFMessage(
            transforms=[
                make_transform_stamped(
                    "base_link", "mast", xyzrpy_to_matrix([0, 0, 0.3, 0, 0, 0]), stamp
                ),
                make_transform_stamped(
                    "mast", "cam_tf", xyzrpy_to_matrix([0.1, 0, 0, 0, 0, math.pi / 2]), stamp
                ),
                make_transform_stamped(
                    "base_link", "cam_cfg", xyzrpy_to_matrix([5, 5, 5, 0, 0, 0]), stamp
                ),
            ]
        )

    th = threading.Thread(target=publish_loop, daemon=True)
    th.start()
    robot = None
    try:
        time.sleep(0.5)  # clouds before any /tf_static: not usable yet
        p_static.publish(static(pub.now_s()))
        robot = Ros2Robot(cfg)  # waits for a usable cloud: the /tf_static chain makes it one

        def next_cloud() -> np.ndarray:
            for _ in range(300):
                o = robot.read()
                if o.cloud_base is not None:
                    return o.cloud_base
                time.sleep(0.01)
            raise AssertionError("no cloud")

        # (1, 0, 0) in cam_tf -> mast (0.1, 1, 0) -> base (0.1, 1.0, 0.3)
        np.testing.assert_allclose(next_cloud(), [[0.1, 1.0, 0.3]], atol=1e-6)
        assert {"mast", "cam_tf", "cam_cfg"} <= robot.tf_static_frames
        assert robot.status()["unknown_frames"] == []
        # configuration wins over /tf_static: cam_cfg is 1 m up, not (5, 5, 5)
        frame["cloud"] = "cam_cfg"
        time.sleep(0.3)
        robot.read()
        np.testing.assert_allclose(next_cloud(), [[1.0, 0.0, 1.0]], atol=1e-6)
        # a frame without any mount is still dropped and reported
        frame["cloud"] = "nowhere"
        time.sleep(0.3)
        robot.read()
        time.sleep(0.2)
        assert robot.read().cloud_base is None
        assert "nowhere" in robot.status()["unknown_frames"]
    finally:
        stop.set()
        th.join(timeout=2)
        if robot is not None:
            robot.close()
        pub.close()
