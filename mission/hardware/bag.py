"""Bag replay: a recorded ROS 1 / ROS 2 bag as a read-only robot (``rosbags``).

Roles and their message types: ``odom`` nav_msgs/Odometry (required; without one, the
``odom -> base_link`` (or ``base_footprint``) transforms on ``/tf``), ``scan``
sensor_msgs/LaserScan and/or ``cloud`` sensor_msgs/PointCloud2 (at least one). ROS 2 bags
without embedded message definitions (e.g. the TurtleBot 4 bag) are decoded with the ROS 2
Humble typestore; ROS 1 bags carry their definitions. A role's topic is the one given
(``--topics``), else the configured default (``ros2.odom_topic`` ...), else the bag's only
topic of the role's type (a namespaced robot's ``/robot1/odom``); several of that type and
none named is an error that lists them.

Sensor data is re-expressed in the base frame (the odometry message's ``child_frame_id``)
through ``/tf_static`` of the bag, or ``ros2.sensor_frames`` from the configuration, which
wins; the full 3D mount is applied (a lidar hung upside down mirrors its bearings). Each scan (or cloud, when there is no scan) becomes one `Observation` whose
``T_odom_base`` is the odometry interpolated at the sensor's stamp.

Errors are one line naming the bag and topic (`DataError`, CLI exit 2): a missing required
topic, a topic of the wrong type, an empty bag or a required topic without messages.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.hardware.ros2_convert import (
    StaticTransforms,
    laserscan_msg_to_scan,
    matrix_to_xyzrpy,
    odometry_to_pose2,
    pointcloud2_to_xyz,
    quaternion_to_yaw,
    reexpress_scan,
    s_to_sec_nanosec,
    scan_plane_tilt_rad,
    stamp_to_s,
    transform_points,
    xyzrpy_to_matrix,
    yaw_to_quaternion,
)
from perception.errors import DataError
from perception.geometry import FloatArray, Pose2, poses_to_array
from perception.observation import LaserScan, Observation

log = logging.getLogger(__name__)

ROLE_TYPES: dict[str, str] = {
    "odom": "nav_msgs/msg/Odometry",
    "scan": "sensor_msgs/msg/LaserScan",
    "cloud": "sensor_msgs/msg/PointCloud2",
}
TF_TYPE = "tf2_msgs/msg/TFMessage"
_MAX_ODOM_GAP_S = 0.5  # a sensor stamp farther than this from any odometry is skipped
_TILT_WARN_DEG = 5.0  # a planar lidar mounted farther than this out of level is reported


def parse_topics(spec: str | None) -> dict[str, str]:
    """``"odom=/odom,scan=/scan"`` -> ``{"odom": "/odom", "scan": "/scan"}``.

    :raises DataError: unknown role or malformed item.
    """
    out: dict[str, str] = {}
    if not spec:
        return out
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        role, sep, topic = item.partition("=")
        role, topic = role.strip(), topic.strip()
        if not sep or not topic:
            raise DataError(f"--topics: {item!r}: expected ROLE=/topic")
        if role not in ROLE_TYPES:
            raise DataError(f"--topics: unknown role {role!r} (roles: {', '.join(ROLE_TYPES)})")
        out[role] = topic if topic.startswith("/") else "/" + topic
    return out


@dataclass
class BagInfo:
    """What was found in the bag."""

    path: Path
    topics: dict[str, str]  # role -> topic used
    counts: dict[str, int]  # role -> messages
    base_frame: str
    sensor_frames: dict[str, list[float]]  # frame -> [x, y, z, roll, pitch, yaw] used
    duration_s: float
    start_stamp_s: float
    skipped: dict[str, int] = field(default_factory=dict)


def _open_reader(path: Path) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    target = path
    if path.is_dir() and not (path / "metadata.yaml").exists():
        # a recording that never closed writes no metadata.yaml: read its storage files
        files = sorted([*path.glob("*.db3"), *path.glob("*.mcap")])
        if len(files) == 1:
            log.warning("%s: no metadata.yaml (a recording cut short?); reading %s", path, files[0])
            target = files[0]
        elif files:
            raise DataError(
                f"{path}: no metadata.yaml and {len(files)} storage files; replay one of them "
                f"({files[0].name}, ...) or restore metadata.yaml with `ros2 bag reindex`"
            )
    try:
        reader = AnyReader([target], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own ReaderError/AnyReaderError
        salvaged = _salvage(target)
        if salvaged is None:
            raise DataError(f"{path}: cannot open bag: {exc}") from None
        return salvaged
    return reader


def _salvage(path: Path) -> Any | None:
    """An MCAP file that rosbags refuses, read front to back (`bag_salvage`); None when it
    is not one or holds no whole message."""
    from rosbags.typesys import Stores, get_typestore

    from mission.hardware.bag_salvage import SalvagedMcap, is_mcap

    if not (path.is_file() and is_mcap(path)):
        return None
    try:
        reader = SalvagedMcap(path, get_typestore(Stores.ROS2_HUMBLE))
    except (ValueError, OSError):
        return None
    if reader.cut_short:
        log.warning(
            "%s: the bag ends without its MCAP footer (a recording cut short); replaying the "
            "%d messages written before the cut (%d bytes of a partial record dropped)",
            path,
            sum(c.msgcount for c in reader.connections),
            reader.bytes_lost,
        )
    return reader


class BagRobot:
    """A read-only `Robot` that replays a bag.

    :param path: bag directory / ``.db3`` / ``.mcap`` (ROS 2) or ``.bag`` file (ROS 1).
    :param topics: role -> topic overrides (see `parse_topics`); defaults come from
        ``ros2`` in ``config`` when given (``/odom``, ``/scan``, ``/points``).
    :param config: optional `AriadneConfig` (``ros2`` topics, base frame, sensor_frames).
    :raises DataError: see the module docstring.

    As a `Robot`: ``clock.now()`` is bag time since the first message; ``step(dt)``
    advances it; ``read()`` returns the newest odometry with the newest scan/cloud that
    arrived since the previous read; ``command``/``stop`` are ignored (counted in
    ``ignored_commands``). For offline processing iterate `observations()` instead.
    """

    def __init__(
        self,
        path: str | Path,
        topics: Mapping[str, str] | None = None,
        config: Any | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise DataError(f"{self.path}: no such bag")
        rc = getattr(config, "ros2", None)
        explicit = dict(topics or {})
        self._reader = _open_reader(self.path)
        self._tf_odom: tuple[str, str, str, int] | None = None
        try:
            self.info = self._inspect(explicit, rc)
            self._odom_t, self._odom_p = self._load_odometry()
        except BaseException:
            self._reader.close()
            raise
        self._T_base_sensor: dict[str, FloatArray] = {
            f: xyzrpy_to_matrix(v) for f, v in self.info.sensor_frames.items()
        }
        self.clock = _BagClock(self)
        self._t_rel = 0.0
        self._iter: Iterator[Observation] | None = None
        self._pending: Observation | None = None
        self._latest: Observation | None = None
        self.ignored_commands = 0

    # --- inspection -------------------------------------------------------------------------
    def _inspect(self, explicit: dict[str, str], rc: Any) -> BagInfo:
        reader = self._reader
        by_topic: dict[str, list[Any]] = {}
        for c in reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        name = self.path
        total = sum(c.msgcount for c in reader.connections)
        if not reader.connections or total == 0:
            raise DataError(f"{name}: the bag is empty (no messages)")
        defaults = {
            "odom": getattr(rc, "odom_topic", "/odom"),
            "scan": getattr(rc, "scan_topic", "/scan"),
            "cloud": getattr(rc, "cloud_topic", "/points"),
        }
        chosen: dict[str, str] = {}
        available = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(by_topic.items()))
        for role in ("odom", "scan", "cloud"):
            topic = explicit.get(role)
            if topic is None:
                topic = defaults[role]
                if topic not in by_topic:
                    # Namespaced robots (/robot1/odom) record under other names: the one topic
                    # of the role's type is meant; several are a choice only the user can make.
                    same_type = sorted(
                        t
                        for t, cs in by_topic.items()
                        if cs[0].msgtype == ROLE_TYPES[role] and sum(c.msgcount for c in cs) > 0
                    )
                    if len(same_type) > 1:
                        raise DataError(
                            f"{name}: no {role} topic {topic} and several {ROLE_TYPES[role]} "
                            f"topics ({', '.join(same_type)}); choose with --topics "
                            f"{role}={same_type[0]}"
                        )
                    if not same_type:
                        if role == "odom":
                            tf_odom = self._tf_odometry_frames(by_topic, rc)
                            if tf_odom is not None:
                                self._tf_odom = tf_odom
                                chosen["odom"] = tf_odom[0]
                                log.info(
                                    "%s: odometry from %s (%s -> %s): no nav_msgs/Odometry topic",
                                    name,
                                    *tf_odom,
                                )
                                continue
                            raise DataError(
                                f"{name}: required odom topic {topic} ({ROLE_TYPES[role]}) is not "
                                f"in the bag, nor odom -> base transforms on /tf (topics: "
                                f"{available})"
                            )
                        continue  # an optional sensor that is not there
                    log.info(
                        "%s: %s from %s (the bag's only %s topic; %s is not there)",
                        name,
                        role,
                        same_type[0],
                        ROLE_TYPES[role],
                        topic,
                    )
                    topic = same_type[0]
            elif topic not in by_topic:
                raise DataError(
                    f"{name}: required {role} topic {topic} ({ROLE_TYPES[role]}) is not in the bag "
                    f"(topics: {available})"
                )
            msgtype = by_topic[topic][0].msgtype
            if msgtype != ROLE_TYPES[role]:
                raise DataError(
                    f"{name}: topic {topic} has type {msgtype}, expected {ROLE_TYPES[role]} for {role}"
                )
            count = sum(c.msgcount for c in by_topic[topic])
            if count == 0:
                raise DataError(f"{name}: topic {topic} ({msgtype}) has no messages")
            chosen[role] = topic
        if "scan" not in chosen and "cloud" not in chosen:
            raise DataError(
                f"{name}: no sensor topic: expected {defaults['scan']} ({ROLE_TYPES['scan']}) or "
                f"{defaults['cloud']} ({ROLE_TYPES['cloud']}); choose with --topics scan=/topic"
            )
        counts = {r: sum(c.msgcount for c in by_topic[t]) for r, t in chosen.items()}
        start = reader.start_time * 1e-9
        duration = (reader.end_time - reader.start_time) * 1e-9
        if self._tf_odom is not None:
            counts["odom"] = self._tf_odom[3]
            base_frame = self._tf_odom[2]
        else:
            base_frame = self._base_frame(chosen["odom"], rc)
        frames = self._sensor_frames(by_topic, base_frame, chosen, rc)
        return BagInfo(
            path=self.path,
            topics=chosen,
            counts=counts,
            base_frame=base_frame,
            sensor_frames=frames,
            duration_s=duration,
            start_stamp_s=start,
        )

    def _connections(self, topic: str) -> list[Any]:
        return [c for c in self._reader.connections if c.topic == topic]

    def _messages(self, topics: Sequence[str]) -> Iterator[tuple[str, int, Any]]:
        conns = [c for c in self._reader.connections if c.topic in topics]
        for conn, t_ns, raw in self._reader.messages(connections=conns):
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise DataError(
                    f"{self.path}: cannot decode a {conn.msgtype} message on {conn.topic}: {exc}"
                ) from None
            yield conn.topic, t_ns, msg

    def _tf_odometry_frames(
        self, by_topic: dict[str, list[Any]], rc: Any
    ) -> tuple[str, str, str, int] | None:
        """Odometry as transforms on ``/tf`` when the bag has no ``nav_msgs/Odometry`` (many
        drivers only broadcast ``odom -> base_link``): ``(topic, odom frame, base frame,
        count)`` of the most frequent transform from the odometry frame (``ros2.odom_frame``,
        else ``odom``) to the configured base frame or ``base_footprint``; None when absent."""
        tf_topics = [
            t
            for t, cs in by_topic.items()
            if cs[0].msgtype == TF_TYPE and not t.endswith("tf_static")
        ]
        if not tf_topics:
            return None
        odom_frame = str(getattr(rc, "odom_frame", "odom") or "odom").lstrip("/")
        base = str(getattr(rc, "base_frame", "base_link") or "base_link").lstrip("/")
        bases = {base, "base_footprint"}
        pairs: dict[tuple[str, str, str], int] = {}
        for topic, _, msg in self._messages(tf_topics):
            for tr in msg.transforms:
                parent = str(tr.header.frame_id).lstrip("/")
                child = str(tr.child_frame_id).lstrip("/")
                if parent == odom_frame and child in bases:
                    key = (topic, parent, child)
                    pairs[key] = pairs.get(key, 0) + 1
        if not pairs:
            return None
        # the configured base frame wins a tie (TurtleBots broadcast both at the same rate)
        (topic, parent, child), count = max(
            pairs.items(), key=lambda kv: (kv[1], kv[0][2] == base, kv[0])
        )
        return topic, parent, child, count

    def _base_frame(self, odom_topic: str, rc: Any) -> str:
        for _, _, msg in self._messages([odom_topic]):
            if msg.child_frame_id:
                return str(msg.child_frame_id).lstrip("/")
            break
        return str(getattr(rc, "base_frame", "base_link"))

    def _sensor_frames(
        self, by_topic: dict[str, list[Any]], base: str, chosen: dict[str, str], rc: Any
    ) -> dict[str, list[float]]:
        """Mount transforms (base <- sensor) of the sensor frames, from /tf_static."""
        configured: dict[str, list[float]] = dict(getattr(rc, "sensor_frames", {}) or {})
        sensor_frames: set[str] = set()
        scan_frames: set[str] = set()
        for role in ("scan", "cloud"):
            if role in chosen:
                for _, _, msg in self._messages([chosen[role]]):
                    sensor_frames.add(str(msg.header.frame_id).lstrip("/"))
                    if role == "scan":
                        scan_frames.add(str(msg.header.frame_id).lstrip("/"))
                    break
        static = StaticTransforms()
        tf_topics = [
            t for t, cs in by_topic.items() if cs[0].msgtype == TF_TYPE and t.endswith("tf_static")
        ]
        if tf_topics:
            for _, _, msg in self._messages(tf_topics):
                static.add_message(msg)
        out: dict[str, list[float]] = {}
        for frame in sensor_frames:
            if frame in ("", base):
                continue
            if frame in configured:
                out[frame] = list(configured[frame])
                continue
            try:
                out[frame] = matrix_to_xyzrpy(static.to_base(frame, base))
            except LookupError:
                raise DataError(
                    f"{self.path}: no static transform from sensor frame {frame!r} to base frame "
                    f"{base!r} in /tf_static; set ros2.sensor_frames.{frame}"
                ) from None
        for frame in scan_frames & set(out):
            tilt = scan_plane_tilt_rad(xyzrpy_to_matrix(out[frame]))
            if tilt > math.radians(_TILT_WARN_DEG):
                log.warning(
                    "%s: the scan plane of %r is %.1f deg out of level; its beams are projected "
                    "onto the floor plane (ranges shortened by up to %.0f %%)",
                    self.path,
                    frame,
                    math.degrees(tilt),
                    100.0 * (1.0 - math.cos(tilt)),
                )
        return out

    def _load_odometry(self) -> tuple[np.ndarray, list[Pose2]]:
        if self._tf_odom is not None:
            return self._load_tf_odometry(*self._tf_odom[:3])
        stamps: list[float] = []
        poses: list[Pose2] = []
        bad = 0
        for _, t_ns, msg in self._messages([self.info.topics["odom"]]):
            try:
                pose = odometry_to_pose2(msg)
            except ValueError:
                bad += 1
                continue
            stamps.append(_header_stamp(msg, t_ns))
            poses.append(pose)
        return self._track(stamps, poses, bad, f"topic {self.info.topics['odom']}", "odometry")

    def _load_tf_odometry(
        self, topic: str, parent: str, child: str
    ) -> tuple[np.ndarray, list[Pose2]]:
        stamps: list[float] = []
        poses: list[Pose2] = []
        bad = 0
        for _, t_ns, msg in self._messages([topic]):
            for tr in msg.transforms:
                if (
                    str(tr.header.frame_id).lstrip("/") != parent
                    or str(tr.child_frame_id).lstrip("/") != child
                ):
                    continue
                t, q = tr.transform.translation, tr.transform.rotation
                vals = (t.x, t.y, q.x, q.y, q.z, q.w)
                if not all(math.isfinite(float(v)) for v in vals) or not any(
                    float(v) for v in vals[2:]
                ):
                    bad += 1
                    continue
                stamps.append(_header_stamp(tr, t_ns))
                poses.append(Pose2(float(t.x), float(t.y), quaternion_to_yaw(q.x, q.y, q.z, q.w)))
        return self._track(stamps, poses, bad, topic, f"{parent} -> {child} transform")

    def _track(
        self, stamps: list[float], poses: list[Pose2], bad: int, source: str, what: str
    ) -> tuple[np.ndarray, list[Pose2]]:
        """The odometry track in stamp order; ``bad`` unusable messages counted as skipped."""
        if not poses:
            raise DataError(f"{self.path}: {source} has no usable {what}")
        if bad:
            self.info.skipped["bad odometry"] = bad
        order = np.argsort(np.asarray(stamps), kind="stable")
        return np.asarray(stamps)[order], [poses[i] for i in order]

    # --- data -------------------------------------------------------------------------------
    @property
    def odometry(self) -> tuple[np.ndarray, FloatArray]:
        """All odometry: absolute stamps (N,) s and poses (N, 3) [x, y, theta] in the odom frame."""
        return self._odom_t.copy(), poses_to_array(self._odom_p)

    def pose_at(self, stamp_s: float) -> Pose2 | None:
        """Odometry interpolated at an absolute stamp; None farther than 0.5 s from any."""
        t = self._odom_t
        if stamp_s < t[0] - _MAX_ODOM_GAP_S or stamp_s > t[-1] + _MAX_ODOM_GAP_S:
            return None
        i = int(np.searchsorted(t, stamp_s, side="right"))
        if i <= 0:
            return self._odom_p[0]
        if i >= t.size:
            return self._odom_p[-1]
        t0, t1 = t[i - 1], t[i]
        if min(stamp_s - t0, t1 - stamp_s) > _MAX_ODOM_GAP_S:
            return None
        f = 0.0 if t1 <= t0 else (stamp_s - t0) / (t1 - t0)
        return self._odom_p[i - 1].interpolate(self._odom_p[i], f)

    def _to_base(self, frame: str) -> FloatArray | None:
        frame = frame.lstrip("/")
        if frame in ("", self.info.base_frame):
            return None
        T = self._T_base_sensor.get(frame)
        if T is None:
            raise DataError(f"{self.path}: no transform from {frame!r} to {self.info.base_frame!r}")
        return T

    def observations(self) -> Iterator[Observation]:
        """One `Observation` per primary sensor message (scan if present, else cloud), in
        stamp order; ``stamp_s`` is bag time since the first message. The other sensor, if
        any, is attached when it arrived since the previous observation."""
        topics = self.info.topics
        primary = "scan" if "scan" in topics else "cloud"
        wanted = [topics[r] for r in ("scan", "cloud") if r in topics]
        t0 = self.info.start_stamp_s
        pending_cloud: tuple[float, FloatArray] | None = None
        pending_scan: tuple[float, LaserScan] | None = None
        skipped = self.info.skipped
        for topic, t_ns, msg in self._messages(wanted):
            stamp = _header_stamp(msg, t_ns)
            if topic == topics.get("cloud"):
                try:
                    pts = pointcloud2_to_xyz(msg)
                except ValueError as exc:
                    skipped[f"bad cloud: {exc}"] = skipped.get(f"bad cloud: {exc}", 0) + 1
                    continue
                T = self._to_base(msg.header.frame_id)
                if T is not None:
                    pts = transform_points(T, pts)
                pending_cloud = (stamp, pts)
            else:
                scan = laserscan_msg_to_scan(msg)
                T = self._to_base(msg.header.frame_id)
                if T is not None:
                    scan = reexpress_scan(scan, T)
                pending_scan = (stamp, scan)
            is_primary = topic == topics[primary]
            if not is_primary:
                continue
            pose = self.pose_at(stamp)
            if pose is None:
                skipped["no odometry at sensor stamp"] = (
                    skipped.get("no odometry at sensor stamp", 0) + 1
                )
                pending_cloud = pending_scan = None
                continue
            T_now_inv = pose.inverse()
            cloud_base = None
            if pending_cloud is not None:
                pc = self.pose_at(pending_cloud[0])
                cloud_base = pending_cloud[1]
                if pc is not None and len(cloud_base):
                    d = T_now_inv @ pc
                    cloud_base = cloud_base.copy()
                    cloud_base[:, :2] = d.transform_points(cloud_base[:, :2])
            scan_base = None
            if pending_scan is not None:
                ps = self.pose_at(pending_scan[0])
                scan_base = pending_scan[1]
                if ps is not None and pending_scan[0] != stamp:
                    scan_base = reexpress_scan(scan_base, (T_now_inv @ ps).as_matrix())
            pending_cloud = pending_scan = None
            yield Observation(
                stamp_s=stamp - t0,
                T_odom_base=pose,
                cloud_base=cloud_base,
                scan=scan_base,
                sonar=None,
                extras={"ros_stamp_s": stamp, "source": "bag"},
            )

    # --- Robot protocol ---------------------------------------------------------------------
    def read(self) -> Observation:
        """The newest observation at the current bag time (see the class docstring)."""
        if self._iter is None:
            self._iter = self.observations()
        newest: Observation | None = None
        while True:
            if self._pending is None:
                self._pending = next(self._iter, None)
                if self._pending is None:
                    break
            if self._pending.stamp_s > self._t_rel + 1e-9 and (
                newest is not None or self._latest is not None
            ):
                break
            newest, self._pending = self._pending, None
        if newest is not None:
            self._latest = newest
            return newest
        if self._latest is None:
            raise DataError(f"{self.path}: no observations in the bag")
        # Nothing new: the odometry pose at the current time, without sensor data.
        abs_t = self.info.start_stamp_s + self._t_rel
        pose = self.pose_at(abs_t) or self._latest.T_odom_base
        return Observation(self._t_rel, pose, None, None, None, {"source": "bag"})

    def step(self, dt_s: float) -> None:
        self._t_rel += float(dt_s)

    def command(self, linear_mps: float, angular_radps: float) -> None:
        if linear_mps or angular_radps:
            self.ignored_commands += 1

    def stop(self) -> None:
        return None

    @property
    def finished(self) -> bool:
        return self._t_rel >= self.info.duration_s

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> BagRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _BagClock:
    def __init__(self, robot: BagRobot) -> None:
        self._robot = robot

    def now(self) -> float:
        return self._robot._t_rel


def _header_stamp(msg: Any, t_ns: int) -> float:
    """The header stamp, or the bag's receive time when the header is zero."""
    header = getattr(msg, "header", None)
    if header is not None:
        s = stamp_to_s(header.stamp)
        if s > 0:
            return s
    return t_ns * 1e-9


# --- writing: a laser log as a bag -------------------------------------------------------


@dataclass
class LogBagSummary:
    """What `write_bag_from_log` wrote."""

    log: str
    bag: str
    ros1: bool
    scans: int
    odometry: int
    #: header stamps: ``ipc`` (the log's IPC stamps, what ``.relations`` refer to) or
    #: ``reader`` (`perception.logs` stamps); bag receive times are the logger stamps
    stamps: str


def write_bag_from_log(
    log_path: str | Path,
    bag_path: str | Path,
    ros1: bool | None = None,
    odom_topic: str = "/odom",
    scan_topic: str = "/scan",
    frame: str = "laser",
) -> LogBagSummary:
    """Write a CARMEN log (`perception.logs.read_carmen`) as a ROS 1 ``.bag`` or a ROS 2 bag
    directory (rosbags), for ``ariadne replay``.

    Per laser record, at its logger time: ``nav_msgs/Odometry`` on ``odom_topic`` (frame
    ``odom``, ``child_frame_id`` ``frame``) with the laser pose the log states (raw odometry
    composed with the laser offset: the pose map build uses), then ``sensor_msgs/LaserScan``
    on ``scan_topic`` in ``frame`` (REP 117: no-return beams ``inf``; ``range_min`` /
    ``range_max`` from the reader, so the same beams are valid). Header stamps are the log's
    IPC stamps when every laser line has one (`perception.offline_slam.log_stamps`), so both
    ``map build`` and ``replay`` TUM files carry them. Ranges and angles are float32 as in
    the messages (sub-micrometre differences from the log's values).

    :param ros1: ROS 1 bag; default: when ``bag_path`` ends in ``.bag``.
    :raises DataError: unreadable log (as `read_carmen`), or ``bag_path`` already exists.
    """
    from rosbags.typesys import Stores, get_typestore

    from perception.logs import read_carmen
    from perception.offline_slam import log_stamps

    src, dst = Path(log_path), Path(bag_path)
    ros1 = dst.suffix == ".bag" if ros1 is None else bool(ros1)
    if dst.exists():
        raise DataError(f"{dst}: already exists (a bag is never overwritten)")
    carmen = read_carmen(src)
    recs = carmen.scans
    stamps, stamp_kind = log_stamps(src, recs)
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    writer: Any
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(dst)
    else:
        from rosbags.rosbag2 import Writer as Writer2

        writer = Writer2(dst, version=8)

    has_seq = "seq" in getattr(T["std_msgs/msg/Header"], "__dataclass_fields__", {})

    def header(t_s: float, frame_id: str) -> Any:
        sec, nsec = s_to_sec_nanosec(t_s)
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if has_seq:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def ser(msg: Any, msgtype: str) -> Any:
        return ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)

    zero3 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=zero3, angular=zero3), covariance=np.zeros(36)
    )
    last_ns = 0
    with writer:
        c_odom = writer.add_connection(odom_topic, ROLE_TYPES["odom"], typestore=ts)
        c_scan = writer.add_connection(scan_topic, ROLE_TYPES["scan"], typestore=ts)
        for r, t_head in zip(recs, stamps, strict=True):
            # receive time: the logger's clock, never before the previous message
            t_ns = max(round(float(r.stamp_s) * 1e9), last_ns, 1)
            last_ns = t_ns
            p = r.pose
            qx, qy, qz, qw = yaw_to_quaternion(p.theta)
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=p.x, y=p.y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            )
            odom = T["nav_msgs/msg/Odometry"](
                header=header(float(t_head), "odom"),
                child_frame_id=frame,
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=twist,
            )
            writer.write(c_odom, t_ns, ser(odom, ROLE_TYPES["odom"]))
            scan = r.scan
            a = np.asarray(scan.angles_rad, dtype=np.float64)
            inc = float((a[-1] - a[0]) / (a.size - 1)) if a.size > 1 else 0.0
            ranges = np.asarray(scan.ranges_m, dtype=np.float32).copy()
            ranges[~scan.valid_mask()] = np.inf
            msg = T["sensor_msgs/msg/LaserScan"](
                header=header(float(t_head), frame),
                angle_min=float(a[0]) if a.size else 0.0,
                angle_max=float(a[-1]) if a.size else 0.0,
                angle_increment=inc,
                time_increment=0.0,
                scan_time=0.0,
                range_min=float(scan.range_min_m),
                range_max=float(scan.range_max_m),
                ranges=ranges,
                intensities=np.zeros(0, dtype=np.float32),
            )
            writer.write(c_scan, t_ns, ser(msg, ROLE_TYPES["scan"]))
    return LogBagSummary(str(src), str(dst), ros1, len(recs), len(recs), stamp_kind)
