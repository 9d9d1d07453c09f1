"""The ROS 2 robot backend (`ariadne run --robot ros2`).

Subscribes ``nav_msgs/Odometry`` (``ros2.odom_topic``), ``sensor_msgs/PointCloud2``
(``cloud_topic``) and/or ``sensor_msgs/LaserScan`` (``scan_topic``), publishes
``geometry_msgs/Twist`` on ``cmd_vel_topic``. Everything is configured in `Ros2Config`.

Sensor frames: data in ``base_frame`` is used as it is; any other frame needs its mount,
from ``ros2.sensor_frames`` (which wins) or from ``/tf_static`` (chained up to
``base_frame``, read live as the robot publishes it). Data in a frame with neither is dropped
with one warning per frame (never used untransformed). The mission's own outputs (map, TF,
plans, ...) are published by `mission.hardware.ros2_telemetry` from the executive's
telemetry.

Safety (all in the node's own executor thread, so it works while the executive is busy or
hung):
- watchdog: at ``watchdog_rate_hz`` the last command is re-published, or zero velocity when
  the executive has not called ``read``/``command``/``step`` for ``watchdog_timeout_s``, when
  odometry or an enabled sensor is older than ``stale_data_timeout_s``, or after an e-stop;
- e-stop: ``std_msgs/Bool`` true on ``estop_topic`` latches a stop until `reset_estop` (a
  false message does not release it);
- `close` (also at interpreter exit) publishes zero velocity before shutting down.
A killed process cannot publish anything, so the base must also stop on a silent
``/cmd_vel`` (the sim node does; so do the usual robot base drivers).

Time: ``clock.now()`` and ``Observation.stamp_s`` are ROS time (wall or ``/clock`` with
``use_sim_time``) minus the ROS time when the backend started (``clock.origin_s``), so mission
time starts near 0 as in the simulator. Absolute stamps are in ``extras["ros_stamp_s"]``.
"""

from __future__ import annotations

import atexit
import bisect
import enum
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mission.config import AriadneConfig
from mission.errors import RobotError
from mission.hardware.ros2_convert import (
    StaticTransforms,
    laserscan_msg_to_scan,
    make_twist_msg,
    odometry_to_pose2,
    odometry_twist,
    pointcloud2_to_xyz,
    reexpress_scan,
    stamp_to_s,
    transform_points,
    xyzrpy_to_matrix,
)
from mission.hardware.ros2_session import Ros2Session, qos_profiles
from perception.geometry import FloatArray, Pose2
from perception.observation import LaserScan, Observation

log = logging.getLogger(__name__)

_ODOM_HISTORY = 400  # ~8 s at 50 Hz: enough to interpolate the pose at a cloud's stamp


class Ros2Clock:
    """Mission time: ROS time minus ``origin_s`` (the ROS time when the backend started)."""

    def __init__(self, session: Ros2Session) -> None:
        self._session = session
        self.origin_s = session.now_s()

    def now(self) -> float:
        return self._session.now_s() - self.origin_s


@dataclass(slots=True)
class _Sensor:
    recv_mono: float
    stamp_s: float  # absolute ROS stamp of the message
    frame_id: str
    value: Any  # (N,3) points in the base frame, or LaserScan in the base frame


class OdomHistory:
    """Recent odometry poses by absolute stamp, for interpolation at a sensor's stamp."""

    def __init__(self, maxlen: int = _ODOM_HISTORY) -> None:
        self._t: deque[float] = deque(maxlen=maxlen)
        self._p: deque[Pose2] = deque(maxlen=maxlen)

    def add(self, stamp_s: float, pose: Pose2) -> None:
        if self._t and stamp_s < self._t[-1]:
            self._t.clear()  # time jumped back (bag loop, sim restart): start over
            self._p.clear()
        self._t.append(stamp_s)
        self._p.append(pose)

    def __len__(self) -> int:
        return len(self._t)

    def at(self, stamp_s: float) -> Pose2 | None:
        """Pose at ``stamp_s``, linearly interpolated; clamped to the ends of the history."""
        if not self._t:
            return None
        ts = self._t
        if stamp_s <= ts[0]:
            return self._p[0]
        if stamp_s >= ts[-1]:
            return self._p[-1]
        i = bisect.bisect_right(ts, stamp_s)  # ts[i-1] <= t < ts[i]
        t0, t1 = ts[i - 1], ts[i]
        f = 0.0 if t1 <= t0 else (stamp_s - t0) / (t1 - t0)
        return self._p[i - 1].interpolate(self._p[i], f)


class Ros2Robot:
    """`Robot` over ROS 2 topics (see the module docstring for topics and safety).

    :param config: the whole configuration; uses ``config.ros2`` and ``config.robot`` limits.
    :param wait_for_data: block in the constructor until odometry and every enabled sensor
        have delivered a message (up to ``ros2.startup_timeout_s``).
    :raises RobotError: rclpy cannot start, or a required topic stays silent (names it).
    """

    def __init__(self, config: AriadneConfig, wait_for_data: bool = True) -> None:
        self.config = config
        rc = config.ros2
        self._rc = rc
        self._lock = threading.Lock()
        self._sensor_T: dict[str, FloatArray] = {}
        for frame, values in rc.sensor_frames.items():
            try:
                self._sensor_T[frame] = xyzrpy_to_matrix(values)
            except ValueError as exc:
                raise RobotError(f"ros2.sensor_frames.{frame}: {exc}") from None
        self._session = Ros2Session(rc, rc.node_name)
        node = self._session.node
        self.clock = Ros2Clock(self._session)

        self._odom_hist = OdomHistory()
        self._odom: _Sensor | None = None  # value: (Pose2, (v, w))
        self._cloud: _Sensor | None = None  # newest, not yet read
        self._scan: _Sensor | None = None
        self._last_cloud_mono: float | None = None
        self._last_scan_mono: float | None = None
        self._ground_truth: Pose2 | None = None
        self._battery: float | None = None
        self._sim_status: dict[str, Any] | None = None
        self._estop = False
        self._estop_reason = ""
        self._desired = (0.0, 0.0)
        self._last_sent = (0.0, 0.0)
        self._last_tick_mono = time.monotonic()
        self._inhibit: Inhibit | None = None
        self._watchdog_trips = 0
        self._unknown_frames: set[str] = set()
        self._static = StaticTransforms()  # from /tf_static
        self._static_T: dict[str, FloatArray | None] = {}  # frame -> T_base_frame (cache)
        self.tf_static_frames: set[str] = set()
        self._bad_messages = 0
        self._mission_status: dict[str, Any] = {}
        self._last_tree = ""
        self._next_tick_mono: float | None = None
        self._started = False  # set by the first tick of the executive (read/command/step)
        self._closed = False
        self.counts: dict[str, int] = {
            "odom": 0,
            "cloud": 0,
            "scan": 0,
            "estop": 0,
            "ground_truth": 0,
        }

        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import BatteryState, PointCloud2
        from sensor_msgs.msg import LaserScan as LaserScanMsg
        from std_msgs.msg import Bool, String

        qos = qos_profiles(rc)
        sensor_qos, reliable, latched = qos.sensor, qos.reliable, qos.latched
        # Best-effort subscriptions match reliable and best-effort publishers alike.
        node.create_subscription(Odometry, rc.odom_topic, self._on_odom, sensor_qos)
        if rc.use_cloud:
            node.create_subscription(PointCloud2, rc.cloud_topic, self._on_cloud, sensor_qos)
        if rc.use_scan:
            node.create_subscription(LaserScanMsg, rc.scan_topic, self._on_scan, sensor_qos)
        node.create_subscription(Odometry, rc.ground_truth_topic, self._on_ground_truth, sensor_qos)
        node.create_subscription(Bool, rc.estop_topic, self._on_estop, reliable)
        node.create_subscription(BatteryState, rc.battery_topic, self._on_battery, sensor_qos)
        node.create_subscription(String, rc.sim_status_topic, self._on_sim_status, reliable)
        if rc.read_tf_static:
            self._subscribe_tf_static(node)
        self._cmd_pub = node.create_publisher(Twist, rc.cmd_vel_topic, reliable)
        self._status_pub = node.create_publisher(String, rc.status_topic, latched)
        self._tree_pub = node.create_publisher(String, rc.tree_topic, latched)
        self._String = String
        node.create_timer(1.0 / rc.watchdog_rate_hz, self._on_watchdog)
        node.create_timer(1.0 / rc.status_rate_hz, self._on_status_timer)
        atexit.register(self.close)
        if wait_for_data:
            try:
                self.wait_for_data(rc.startup_timeout_s)
            except BaseException:
                self.close()
                raise

    # --- subscriptions (executor thread) ---------------------------------------------------
    def _on_odom(self, msg: Any) -> None:
        try:
            pose = odometry_to_pose2(msg)
            twist = odometry_twist(msg)
        except (ValueError, AttributeError):
            self._bad_messages += 1
            return
        stamp = stamp_to_s(msg.header.stamp)
        with self._lock:
            self._odom_hist.add(stamp, pose)
            self._odom = _Sensor(time.monotonic(), stamp, msg.header.frame_id, (pose, twist))
            self.counts["odom"] += 1

    def _subscribe_tf_static(self, node: Any) -> None:
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            log.warning(
                "tf2_msgs is not installed (scripts/setup.sh builds it): sensor mounts only "
                "from ros2.sensor_frames, not from /tf_static"
            )
            return
        # /tf_static is latched (tf2's static listener: transient local, reliable, depth
        # 100: every publisher's last message)
        qos = qos_profiles(self._rc, latched_depth=100).latched
        node.create_subscription(TFMessage, "/tf_static", self._on_tf_static, qos)

    def _on_tf_static(self, msg: Any) -> None:
        try:
            with self._lock:
                children = self._static.add_message(msg)
                self.tf_static_frames.update(children)
                self._static_T.clear()
                resolved = [f for f in self._unknown_frames if self._mount(f) is not None]
                self._unknown_frames.difference_update(resolved)
        except (ValueError, AttributeError) as exc:
            self._bad_messages += 1
            log.warning("/tf_static: bad transform: %s", exc)
            return
        for frame in resolved:
            log.info("frame %r: mount now known from /tf_static", frame)

    def _mount(self, frame_id: str) -> FloatArray | None:
        """``T_base_frame``: configuration first, else /tf_static (call with the lock held)."""
        T = self._sensor_T.get(frame_id)
        if T is not None:
            return T
        if frame_id not in self._static_T:
            try:
                self._static_T[frame_id] = self._static.to_base(frame_id, self._rc.base_frame)
            except LookupError:
                self._static_T[frame_id] = None
        return self._static_T[frame_id]

    def _sensor_to_base(self, frame_id: str) -> FloatArray | None:
        """The mount of a sensor frame; ``None`` for the base frame (and unknown frames)."""
        if frame_id in ("", self._rc.base_frame):
            return None
        with self._lock:
            T = self._mount(frame_id)
            first = T is None and frame_id not in self._unknown_frames
            if first:
                self._unknown_frames.add(frame_id)
        if first:
            log.warning(
                "dropping data in frame %r: not ros2.base_frame (%r), not in ros2.sensor_frames,"
                " and no /tf_static chain to %r (yet)",
                frame_id,
                self._rc.base_frame,
                self._rc.base_frame,
            )
        return T

    def _known_frame(self, frame_id: str) -> bool:
        if frame_id in ("", self._rc.base_frame):
            return True
        with self._lock:
            return self._mount(frame_id) is not None

    def _on_cloud(self, msg: Any) -> None:
        frame = msg.header.frame_id
        if not self._known_frame(frame):
            self._sensor_to_base(frame)
            return
        try:
            pts = pointcloud2_to_xyz(msg)
        except ValueError as exc:
            self._bad_messages += 1
            log.warning("%s: bad PointCloud2: %s", self._rc.cloud_topic, exc)
            return
        T = self._sensor_to_base(frame)
        if T is not None:
            pts = transform_points(T, pts)
        now = time.monotonic()
        with self._lock:
            self._cloud = _Sensor(now, stamp_to_s(msg.header.stamp), frame, pts)
            self._last_cloud_mono = now
            self.counts["cloud"] += 1

    def _on_scan(self, msg: Any) -> None:
        frame = msg.header.frame_id
        if not self._known_frame(frame):
            self._sensor_to_base(frame)
            return
        scan = laserscan_msg_to_scan(msg)
        T = self._sensor_to_base(frame)
        if T is not None:
            scan = reexpress_scan(scan, T)
        now = time.monotonic()
        with self._lock:
            self._scan = _Sensor(now, stamp_to_s(msg.header.stamp), frame, scan)
            self._last_scan_mono = now
            self.counts["scan"] += 1

    def _on_ground_truth(self, msg: Any) -> None:
        try:
            pose = odometry_to_pose2(msg)
        except (ValueError, AttributeError):
            return
        with self._lock:
            self._ground_truth = pose
            self.counts["ground_truth"] += 1

    def _on_sim_status(self, msg: Any) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(status, dict):
            with self._lock:
                self._sim_status = status

    def _on_battery(self, msg: Any) -> None:
        p = float(msg.percentage)  # 0..1; NaN = unknown (sensor_msgs/BatteryState)
        with self._lock:
            self._battery = p if math.isfinite(p) else None

    def _on_estop(self, msg: Any) -> None:
        with self._lock:
            self.counts["estop"] += 1
            if not msg.data or self._estop:
                return
            self._estop = True
            self._estop_reason = f"e-stop received on {self._rc.estop_topic}"
            self._desired = (0.0, 0.0)
        log.warning("%s: emergency stop latched", self._rc.estop_topic)
        self._send(0.0, 0.0)

    # --- watchdog (executor thread) ---------------------------------------------------------
    def _inhibit_reason(self, now_mono: float) -> Inhibit | None:
        """Why motion is not allowed right now, or None (call with the lock held)."""
        rc = self._rc
        if self._estop:
            return Inhibit(InhibitKind.ESTOP, self._estop_reason)
        silent = now_mono - self._last_tick_mono
        if silent > rc.watchdog_timeout_s:
            return Inhibit(InhibitKind.EXECUTIVE_SILENT, f"executive silent for {silent:.2f} s")
        stale = []
        if self._odom is None or now_mono - self._odom.recv_mono > rc.stale_data_timeout_s:
            stale.append(rc.odom_topic)
        if rc.use_cloud and (
            self._last_cloud_mono is None
            or now_mono - self._last_cloud_mono > rc.stale_data_timeout_s
        ):
            stale.append(rc.cloud_topic)
        if rc.use_scan and (
            self._last_scan_mono is None
            or now_mono - self._last_scan_mono > rc.stale_data_timeout_s
        ):
            stale.append(rc.scan_topic)
        if stale:
            return Inhibit(
                InhibitKind.STALE_DATA, "stale data on " + ", ".join(stale), tuple(stale)
            )
        return None

    def _on_watchdog(self) -> None:
        with self._lock:
            reason = self._inhibit_reason(time.monotonic())
            # Compare the kind of reason (and which topics) so a growing "silent for X s"
            # is one trip, not one per timer period.
            changed = (None if reason is None else reason.key) != (
                None if self._inhibit is None else self._inhibit.key
            )
            self._inhibit = reason
            if changed and reason is not None:
                self._watchdog_trips += 1
            v, w = (0.0, 0.0) if reason is not None else self._desired
        if changed:
            # Before start-up completed (no data yet, executive not ticking) a zero
            # velocity is expected, not worth a warning.
            level = logging.WARNING if self._started else logging.DEBUG
            if reason is None:
                log.log(
                    logging.INFO if self._started else logging.DEBUG,
                    "watchdog: motion allowed again",
                )
            else:
                log.log(level, "watchdog: zero velocity (%s)", reason.message)
        self._send(v, w)

    def _send(self, v: float, w: float) -> None:
        if self._closed:
            return
        try:
            self._cmd_pub.publish(make_twist_msg(v, w))
        except Exception:  # context shutting down
            return
        self._last_sent = (v, w)

    # --- status -------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Robot-side status (what the status topic carries), JSON-serialisable."""
        now = time.monotonic()
        with self._lock:
            ages = {
                "odom": None if self._odom is None else now - self._odom.recv_mono,
                "cloud": None if self._last_cloud_mono is None else now - self._last_cloud_mono,
                "scan": None if self._last_scan_mono is None else now - self._last_scan_mono,
            }
            return {
                "stamp_s": self.clock.now(),
                "estop": self._estop,
                "inhibit": None if self._inhibit is None else self._inhibit.message,
                "inhibit_kind": None if self._inhibit is None else self._inhibit.kind.value,
                "watchdog_trips": self._watchdog_trips,
                "command": list(self._desired),
                "sent": list(self._last_sent),
                "data_age_s": ages,
                "counts": dict(self.counts),
                "unknown_frames": sorted(self._unknown_frames),
                "mission": dict(self._mission_status),
            }

    def _on_status_timer(self) -> None:
        self._publish_json(self._status_pub, self.status())

    def _publish_json(self, pub: Any, obj: Any) -> None:
        if self._closed:
            return
        msg = self._String()
        msg.data = json.dumps(obj, default=_json_default)
        try:
            pub.publish(msg)
        except Exception:
            return

    def set_mission_status(self, status: Mapping[str, Any]) -> None:
        """Merge mission fields (phase, homing mode, distance home, ...) into the status topic.

        Called by the mission's telemetry (`mission.hardware.ros2_telemetry`), which is the
        only source of mission fields: this backend never looks at the tree or blackboard.
        """
        with self._lock:
            self._mission_status.update(status)

    def publish_tree(self, snapshot: Any) -> None:
        """Publish a tree snapshot (JSON-serialisable) on ``tree_topic`` if it changed."""
        text = json.dumps(snapshot, default=_json_default, sort_keys=True)
        with self._lock:
            if text == self._last_tree:
                return
            self._last_tree = text
        self._publish_json(self._tree_pub, snapshot)

    def telemetry_observers(self) -> list[Any]:
        """The observers that publish a mission driving this robot (`ros2_telemetry`), each
        in a worker thread (message building and DDS writes stay off the tick)."""
        from mission.hardware.ros2_telemetry import Ros2Telemetry
        from mission.telemetry import ThreadedObserver

        return [ThreadedObserver(Ros2Telemetry(self))]

    @property
    def node(self) -> Any:
        """The rclpy node (publishers of the mission's outputs are made on it)."""
        return self._session.node

    # --- Robot protocol -------------------------------------------------------------------
    def wait_for_data(self, timeout_s: float) -> None:
        """Block until odometry and every enabled sensor delivered a message.

        :raises RobotError: naming each topic that stayed silent for ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            missing = self._missing_topics()
            if not missing:
                return
            if time.monotonic() > deadline or not self._session.alive:
                raise RobotError(
                    f"no messages within {timeout_s:.1f} s on "
                    + ", ".join(missing)
                    + f" (ROS domain {self._session.domain_id})"
                )
            time.sleep(0.02)

    def _missing_topics(self) -> list[str]:
        rc = self._rc
        with self._lock:
            missing = []
            if self._odom is None:
                missing.append(f"{rc.odom_topic} (nav_msgs/Odometry)")
            if rc.use_cloud and self._last_cloud_mono is None:
                missing.append(f"{rc.cloud_topic} (sensor_msgs/PointCloud2)")
            if rc.use_scan and self._last_scan_mono is None:
                missing.append(f"{rc.scan_topic} (sensor_msgs/LaserScan)")
        return missing

    def read(self) -> Observation:
        """The newest observation.

        ``T_odom_base`` is the latest odometry pose; a cloud or scan is included only once
        (the first read after it arrived), re-expressed in the base frame at that pose
        using odometry interpolated at the sensor's stamp.
        :raises RobotError: no odometry has arrived yet.
        """
        with self._lock:
            self._last_tick_mono = time.monotonic()
            self._started = True
            odom = self._odom
            if odom is None:
                raise RobotError(f"no odometry received on {self._rc.odom_topic}")
            cloud, self._cloud = self._cloud, None
            scan, self._scan = self._scan, None
            pose_now, twist = odom.value
            T_now_inv = pose_now.inverse()
            cloud_base = None
            if cloud is not None:
                cloud_base = cloud.value
                p = self._odom_hist.at(cloud.stamp_s)
                if p is not None and len(cloud_base):
                    cloud_base = _move_points(T_now_inv @ p, cloud_base)
            scan_base: LaserScan | None = None
            if scan is not None:
                scan_base = scan.value
                p = self._odom_hist.at(scan.stamp_s)
                if p is not None:
                    delta = T_now_inv @ p
                    if abs(delta.x) + abs(delta.y) > 1e-4 or abs(delta.theta) > 1e-4:
                        scan_base = reexpress_scan(scan_base, delta.as_matrix())
            extras: dict[str, Any] = {
                "ros_stamp_s": odom.stamp_s,
                "twist": twist,
                "estop": self._estop,
                "inhibit": None if self._inhibit is None else self._inhibit.message,
            }
            if self._battery is not None:
                extras["battery_fraction"] = self._battery
            if cloud is not None:
                extras["cloud_stamp_s"] = cloud.stamp_s - self.clock.origin_s
            if scan is not None:
                extras["scan_stamp_s"] = scan.stamp_s - self.clock.origin_s
        return Observation(
            stamp_s=odom.stamp_s - self.clock.origin_s,
            T_odom_base=pose_now,
            cloud_base=cloud_base,
            scan=scan_base,
            sonar=None,
            extras=extras,
        )

    def command(self, linear_mps: float, angular_radps: float) -> None:
        """Set the body velocity (clamped to ``robot`` limits); zero while inhibited."""
        lim = self.config.robot
        v = _clamp(linear_mps, lim.max_linear_mps)
        w = _clamp(angular_radps, lim.max_angular_radps)
        with self._lock:
            self._last_tick_mono = time.monotonic()
            if self._estop:
                v, w = 0.0, 0.0
            self._desired = (v, w)
            reason = self._inhibit_reason(self._last_tick_mono)
        self._send(*((0.0, 0.0) if reason else (v, w)))

    def stop(self) -> None:
        with self._lock:
            self._desired = (0.0, 0.0)
            self._last_tick_mono = time.monotonic()
        self._send(0.0, 0.0)

    def step(self, dt_s: float) -> None:
        """Sleep until the next tick (period ``dt_s``, wall or ROS time), never drifting."""
        with self._lock:
            self._last_tick_mono = time.monotonic()
        if self._rc.use_sim_time:
            target = self.clock.now() + dt_s
            while self.clock.now() < target and self._session.alive:
                time.sleep(0.002)
            return
        now = time.monotonic()
        nxt = (self._next_tick_mono or now) + dt_s
        if nxt < now:  # fell behind (slow tick): do not try to catch up with a burst
            nxt = now
        self._next_tick_mono = nxt
        time.sleep(max(0.0, nxt - now))
        with self._lock:
            self._last_tick_mono = time.monotonic()

    def close(self) -> None:
        """Publish zero velocity and shut the node down (idempotent)."""
        if self._closed:
            return
        for _ in range(3):
            self._send(0.0, 0.0)
        try:
            self._on_status_timer()  # the final mission status and tree for monitors
        except Exception:
            log.debug("final status failed", exc_info=True)
        self._closed = True
        atexit.unregister(self.close)
        self._session.close()

    # --- extras -----------------------------------------------------------------------------
    def ground_truth(self) -> Pose2 | None:
        """True pose in the start frame when the sim node publishes it, else None."""
        with self._lock:
            return self._ground_truth

    @property
    def collisions(self) -> int | None:
        """Collisions counted by the sim node (its status topic), None on a real robot."""
        with self._lock:
            st = self._sim_status
        return None if st is None or st.get("collisions") is None else int(st["collisions"])

    @property
    def distance_travelled_m(self) -> float | None:
        """True distance travelled from the sim node's status, None on a real robot."""
        with self._lock:
            st = self._sim_status
        d = None if st is None else st.get("distance_travelled_m")
        return None if d is None else float(d)

    @property
    def estopped(self) -> bool:
        return self._estop

    def reset_estop(self) -> None:
        """Release a latched e-stop (an operator decision; the topic cannot release it)."""
        with self._lock:
            self._estop = False
            self._estop_reason = ""
        log.warning("e-stop released")

    @property
    def domain_id(self) -> int:
        return self._session.domain_id

    def __enter__(self) -> Ros2Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InhibitKind(enum.Enum):
    """Why the watchdog holds the robot still."""

    ESTOP = "estop"
    EXECUTIVE_SILENT = "executive_silent"
    STALE_DATA = "stale_data"


@dataclass(frozen=True, slots=True)
class Inhibit:
    """A reason for zero velocity: its kind, the line a person reads, the stale topics."""

    kind: InhibitKind
    message: str
    topics: tuple[str, ...] = ()

    @property
    def key(self) -> tuple[InhibitKind, tuple[str, ...]]:
        """What makes two reasons one watchdog trip (not the numbers in the message)."""
        return self.kind, self.topics


def _clamp(value: float, limit: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        return 0.0
    return max(-limit, min(limit, value))


def _move_points(T_new_old: Pose2, points: FloatArray) -> FloatArray:
    """Apply a planar transform to (N, 3) points (z unchanged)."""
    if abs(T_new_old.x) + abs(T_new_old.y) < 1e-6 and abs(T_new_old.theta) < 1e-6:
        return points
    out = points.copy()
    out[:, :2] = T_new_old.transform_points(points[:, :2])
    return out


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    if isinstance(value, Pose2):
        return [value.x, value.y, value.theta]
    return str(value)
