"""BagRobot: synthetic ROS 1 / ROS 2 bags written with rosbags, bad bags, the TurtleBot 4 bag."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from mission.cli import main
from mission.hardware.bag import BagRobot, parse_topics
from perception.errors import DataError
from perception.geometry import Pose2

TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
if "tf2_msgs/msg/TFMessage" not in TS1.types:  # not in rosbags' Noetic store
    from rosbags.typesys import get_types_from_msg

    TS1.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
ROOM_HALF_M = 3.0  # square room, walls at x, y = +-3 m
SPEED_MPS = 0.5


def _time(ts, t_s: float):
    sec = math.floor(t_s)
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t_s - sec) * 1e9))


def _header(ts, t_s: float, frame: str):
    H = ts.types["std_msgs/msg/Header"]
    if "seq" in H.__dataclass_fields__:
        return H(seq=0, stamp=_time(ts, t_s), frame_id=frame)
    return H(stamp=_time(ts, t_s), frame_id=frame)


def odom_msg(ts, t_s: float, pose: Pose2):
    T = ts.types
    q = T["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=math.sin(pose.theta / 2), w=math.cos(pose.theta / 2)
    )
    p = T["geometry_msgs/msg/Point"](x=pose.x, y=pose.y, z=0.0)
    v0 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, t_s, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q), covariance=np.zeros(36)
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=v0, angular=v0), covariance=np.zeros(36)
        ),
    )


def room_ranges(pose: Pose2, bearings_world: np.ndarray) -> np.ndarray:
    """Ranges from pose.xy to the square room's walls along world bearings."""
    c, s = np.cos(bearings_world), np.sin(bearings_world)
    with np.errstate(divide="ignore"):
        tx = np.where(
            c > 0, (ROOM_HALF_M - pose.x) / c, np.where(c < 0, (-ROOM_HALF_M - pose.x) / c, np.inf)
        )
        ty = np.where(
            s > 0, (ROOM_HALF_M - pose.y) / s, np.where(s < 0, (-ROOM_HALF_M - pose.y) / s, np.inf)
        )
    return np.minimum(tx, ty)


def scan_msg(
    ts, t_s: float, pose: Pose2, mount_yaw: float, frame: str = "laser", upside_down: bool = False
):
    n = 360
    angles = -math.pi + 2 * math.pi * np.arange(n) / n
    # upside down, the laser's bearing a points along the base's -a (then the mount's yaw)
    in_base = -angles if upside_down else angles
    ranges = room_ranges(pose, in_base + pose.theta + mount_yaw).astype(np.float32)
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=_header(ts, t_s, frame),
        angle_min=-math.pi,
        angle_max=float(angles[-1]),
        angle_increment=2 * math.pi / n,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=12.0,
        ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32),
    )


def tf_static_msg(ts, yaw: float, upside_down: bool = False):
    T = ts.types
    # q = qz(yaw) * qx(pi) when the lidar hangs upside down (its z axis pointing at the floor)
    c, s = math.cos(yaw / 2), math.sin(yaw / 2)
    q = dict(x=c, y=s, z=0.0, w=0.0) if upside_down else dict(x=0.0, y=0.0, z=s, w=c)
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, 0.0, "base_link"),
        child_frame_id="laser",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.2),
            rotation=T["geometry_msgs/msg/Quaternion"](**q),
        ),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def tf_odom_msg(ts, stamp: float, t: float):
    T = ts.types
    pose = true_pose(t)

    def tr(parent: str, child: str, x: float, y: float, yaw: float):
        return T["geometry_msgs/msg/TransformStamped"](
            header=_header(ts, stamp, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                ),
            ),
        )

    return T["tf2_msgs/msg/TFMessage"](
        transforms=[
            tr("base_link", "left_wheel", 0.0, 0.2, 3 * t),
            tr("odom", "base_link", pose.x, pose.y, pose.theta),
            tr("map", "odom", 5.0, -2.0, 1.0),
        ]
    )


def true_pose(t_s: float) -> Pose2:
    # to and fro along x, 4 s each way, so that long bags stay in the room
    u = t_s % 8.0
    return Pose2(-1.0 + SPEED_MPS * (u if u <= 4.0 else 8.0 - u), 0.5, 0.3)


def write_bag(
    path: Path,
    ros1: bool = False,
    duration_s: float = 2.0,
    odom_topic: str = "/odom",
    odom_type: str = "nav_msgs/msg/Odometry",
    scan_topic: str | None = "/scan",
    mount_yaw: float = math.pi / 2,
    with_messages: bool = True,
    upside_down: bool = False,
    extra_odom_topic: str | None = None,
    odom_on_tf: bool = False,
    mcap_zstd: bool = False,
) -> Path:
    """A robot driving through a square room: odom at 50 Hz, scans at 10 Hz (laser yawed)."""
    ts = TS1 if ros1 else TS2
    writer: Any
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(path)
    else:
        from rosbags.rosbag2 import Writer as Writer2

        if mcap_zstd:
            from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin

            writer = Writer2(path, version=8, storage_plugin=StoragePlugin.MCAP)
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        else:
            writer = Writer2(path, version=8)

    def ser(msg: Any, msgtype: str) -> Any:
        return ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)

    with writer:
        c_tf = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        if odom_on_tf:  # odometry only as odom -> base_link on /tf, with wheel frames around it
            odom_topic, odom_type = "/tf", "tf2_msgs/msg/TFMessage"
        c_odom = writer.add_connection(odom_topic, odom_type, typestore=ts)
        c_extra = (
            writer.add_connection(extra_odom_topic, odom_type, typestore=ts)
            if extra_odom_topic
            else None
        )
        c_scan = (
            writer.add_connection(scan_topic, "sensor_msgs/msg/LaserScan", typestore=ts)
            if scan_topic
            else None
        )
        if not with_messages:
            return path
        t0 = 1_700_000_000.0
        writer.write(
            c_tf,
            int(t0 * 1e9),
            ser(tf_static_msg(ts, mount_yaw, upside_down), "tf2_msgs/msg/TFMessage"),
        )
        for k in range(int(duration_s * 50) + 1):
            t = k / 50
            stamp = t0 + t
            if odom_on_tf:
                writer.write(c_odom, int(stamp * 1e9), ser(tf_odom_msg(ts, stamp, t), odom_type))
            elif odom_type == "nav_msgs/msg/Odometry":
                writer.write(
                    c_odom, int(stamp * 1e9), ser(odom_msg(ts, stamp, true_pose(t)), odom_type)
                )
                if c_extra is not None:
                    writer.write(
                        c_extra, int(stamp * 1e9), ser(odom_msg(ts, stamp, true_pose(t)), odom_type)
                    )
            else:
                writer.write(
                    c_odom, int(stamp * 1e9), ser(scan_msg(ts, stamp, true_pose(t), 0.0), odom_type)
                )
            if c_scan is not None and k % 5 == 2:
                # Scans stamped between odometry messages: the pose must be interpolated.
                ts_scan = stamp + 0.007
                writer.write(
                    c_scan,
                    int(ts_scan * 1e9),
                    ser(
                        scan_msg(
                            ts, ts_scan, true_pose(t + 0.007), mount_yaw, upside_down=upside_down
                        ),
                        "sensor_msgs/msg/LaserScan",
                    ),
                )
    return path


def check_geometry(robot: BagRobot) -> int:
    n = 0
    for obs in robot.observations():
        n += 1
        t = obs.stamp_s
        assert obs.T_odom_base.is_close(true_pose(t), tol_m=1e-6, tol_rad=1e-6)
        scan = obs.scan
        assert scan is not None
        assert np.all(np.diff(scan.angles_rad) >= 0)
        # Base-frame bearing b sees the wall the room model predicts at world bearing b + theta.
        expected = room_ranges(obs.T_odom_base, scan.angles_rad + obs.T_odom_base.theta)
        np.testing.assert_allclose(scan.ranges_m, expected, rtol=1e-5, atol=1e-5)
    return n


def test_ros2_bag_scans_in_base_frame(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "room")
    with BagRobot(bag) as robot:
        assert robot.info.topics == {"odom": "/odom", "scan": "/scan"}
        assert robot.info.counts == {"odom": 101, "scan": 20}
        assert robot.info.base_frame == "base_link"
        x, y, z, _roll, _pitch, yaw = robot.info.sensor_frames["laser"]
        assert (x, y, z) == pytest.approx((0, 0, 0.2)) and yaw == pytest.approx(math.pi / 2)
        assert check_geometry(robot) == 20


def test_ros1_bag(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "room.bag", ros1=True, mount_yaw=-0.4)
    with BagRobot(bag) as robot:
        assert robot.info.counts == {"odom": 101, "scan": 20}
        assert check_geometry(robot) == 20


def test_configured_mount_overrides_tf_static(tmp_path: Path) -> None:
    from mission.config import load_config

    bag = write_bag(tmp_path / "room", mount_yaw=0.0)
    cfg = load_config(
        None, environ={}, overrides={"ros2": {"sensor_frames": {"laser": [0, 0, 0, 0, 0, 0.0]}}}
    )
    with BagRobot(bag, config=cfg) as robot:
        assert robot.info.sensor_frames["laser"] == [0, 0, 0, 0, 0, 0.0]
        assert check_geometry(robot) == 20


def test_robot_protocol_replays_in_time(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "room")
    with BagRobot(bag) as robot:
        first = robot.read()
        assert first.scan is not None and robot.clock.now() == 0.0
        assert robot.read().scan is None  # nothing new until time advances
        robot.step(0.5)
        obs = robot.read()
        assert obs.scan is not None and obs.stamp_s <= 0.5 + 1e-9
        assert obs.T_odom_base.is_close(true_pose(obs.stamp_s), 1e-6, 1e-6)
        robot.command(0.3, 0.0)
        robot.stop()
        assert robot.ignored_commands == 1


def one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ariadne: error: ") and "Traceback" not in err
    return err


def test_missing_odom_topic(tmp_path: Path, capsys) -> None:
    # no nav_msgs/Odometry topic at all (a LaserScan under /wheel_odom)
    bag = write_bag(tmp_path / "b", odom_topic="/wheel_odom", odom_type="sensor_msgs/msg/LaserScan")
    with pytest.raises(
        DataError, match=r"required odom topic /odom \(nav_msgs/msg/Odometry\) is not in the bag"
    ):
        BagRobot(bag)
    err = one_line_error(capsys, ["replay", str(bag), "--out", str(tmp_path / "out")])
    assert "/odom" in err and "/wheel_odom" in err  # names what is missing and what is there
    assert not (tmp_path / "out").exists()  # nothing written for a bad bag


def test_namespaced_topics_are_found_by_type(tmp_path: Path) -> None:
    # A namespaced robot's bag: the only Odometry and LaserScan topics are the ones meant.
    bag = write_bag(tmp_path / "b", odom_topic="/robot1/odom", scan_topic="/robot1/scan")
    with BagRobot(bag) as robot:
        assert robot.info.topics == {"odom": "/robot1/odom", "scan": "/robot1/scan"}
        assert check_geometry(robot) == 20
    with BagRobot(bag, topics=parse_topics("odom=/robot1/odom")) as robot:
        assert robot.info.topics["odom"] == "/robot1/odom"


def test_several_odometry_topics_need_a_choice(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "b", odom_topic="/wheel_odom", extra_odom_topic="/ekf_odom")
    err = one_line_error(capsys, ["replay", str(bag), "--out", str(tmp_path / "out")])
    assert "several nav_msgs/msg/Odometry topics (/ekf_odom, /wheel_odom)" in err
    assert "--topics odom=/ekf_odom" in err
    with BagRobot(bag, topics=parse_topics("odom=/wheel_odom")) as robot:
        assert robot.info.topics["odom"] == "/wheel_odom"


def test_odometry_from_tf_when_the_bag_has_no_odometry_topic(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "b", odom_on_tf=True)
    with BagRobot(bag) as robot:
        assert robot.info.topics == {"odom": "/tf", "scan": "/scan"}
        assert robot.info.counts == {"odom": 101, "scan": 20}  # odom -> base_link only
        assert robot.info.base_frame == "base_link"
        assert check_geometry(robot) == 20


def test_a_bag_cut_short_replays_what_was_written(tmp_path: Path, caplog) -> None:
    # A recording that never closed (power lost): an MCAP file without its summary and
    # footer, the last chunk half written, no metadata.yaml. rosbags refuses such a file.
    whole = write_bag(tmp_path / "whole", duration_s=40.0, mcap_zstd=True)
    (mcap,) = whole.glob("*.mcap")
    data = mcap.read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "rec_0.mcap").write_bytes(data[: int(0.8 * len(data))])
    with caplog.at_level("WARNING", logger="mission.hardware.bag"), BagRobot(cut) as robot:
        n_scans = robot.info.counts["scan"]
        t_odom = robot.odometry[0][-1] - robot.info.start_stamp_s
        seen = 0
        for obs in robot.observations():
            seen += 1
            if obs.stamp_s <= t_odom:  # a scan after the last odometry keeps that pose
                assert obs.T_odom_base.is_close(true_pose(obs.stamp_s), 1e-6, 1e-6)
        assert seen == n_scans
    # zstd chunks of ~1 MiB: the whole first chunks survive, the cut one is dropped
    assert 0.3 * 400 <= n_scans < 400
    assert "no metadata.yaml" in caplog.text and "without its MCAP footer" in caplog.text
    with BagRobot(whole) as robot:  # the closed bag: every message
        assert robot.info.counts == {"odom": 2001, "scan": 400}
    # read front to back, the closed file gives rosbags' messages, byte for byte
    from rosbags.highlevel import AnyReader

    from mission.hardware.bag_salvage import SalvagedMcap

    front = SalvagedMcap(mcap, TS2)
    assert not front.cut_short
    assert {c.topic: c.msgcount for c in front.connections} == {
        "/tf_static": 1, "/odom": 2001, "/scan": 400
    }  # fmt: skip
    with AnyReader([whole], default_typestore=TS2) as ref:
        theirs = [(c.topic, t, bytes(raw)) for c, t, raw in ref.messages()]
    ours = [(c.topic, t, bytes(raw)) for c, t, raw in front.messages()]
    assert sorted(ours) == sorted(theirs)
    # a file cut inside its first chunk holds no whole message: a one-line error
    (cut / "rec_0.mcap").write_bytes(data[:2000])
    with pytest.raises(DataError, match="cannot open bag"):
        BagRobot(cut)


def test_upside_down_lidar_is_not_mirrored(tmp_path: Path) -> None:
    # roll pi in /tf_static: bearings reverse; a yaw-only re-expression would mirror the room
    bag = write_bag(tmp_path / "b", upside_down=True, mount_yaw=0.4)
    with BagRobot(bag) as robot:
        _x, _y, _z, roll, _pitch, _yaw = robot.info.sensor_frames["laser"]
        assert abs(roll) == pytest.approx(math.pi)
        assert check_geometry(robot) == 20


def test_wrong_type(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "b", odom_type="sensor_msgs/msg/LaserScan")
    err = one_line_error(capsys, ["replay", str(bag), "--out", str(tmp_path / "out")])
    assert "topic /odom has type sensor_msgs/msg/LaserScan, expected nav_msgs/msg/Odometry" in err


def test_explicit_sensor_topic_missing(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "b")
    err = one_line_error(
        capsys, ["replay", str(bag), "--topics", "scan=/front_scan", "--out", str(tmp_path / "o")]
    )
    assert "scan topic /front_scan" in err


def test_no_sensor_topic(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "b", scan_topic=None)
    with pytest.raises(DataError, match="no sensor topic"):
        BagRobot(bag)


def test_empty_bag(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "b", with_messages=False)
    err = one_line_error(capsys, ["replay", str(bag), "--out", str(tmp_path / "o")])
    assert "empty" in err and str(bag) in err


def test_not_a_bag(tmp_path: Path, capsys) -> None:
    f = tmp_path / "x.bag"
    f.write_bytes(b"not a bag at all")
    one_line_error(capsys, ["replay", str(f)])
    one_line_error(capsys, ["replay", str(tmp_path / "missing")])


def test_parse_topics() -> None:
    assert parse_topics("odom=/odom, scan=front/scan") == {"odom": "/odom", "scan": "/front/scan"}
    assert parse_topics(None) == {}
    with pytest.raises(DataError, match="unknown role 'imu'"):
        parse_topics("imu=/imu")
    with pytest.raises(DataError, match="expected ROLE=/topic"):
        parse_topics("odom")


@pytest.mark.data
def test_turtlebot_bag(data_dir: Path) -> None:
    with BagRobot(data_dir / "ros2" / "macfirst_floor_take_2") as robot:
        info = robot.info
        assert info.counts == {"odom": 920, "scan": 357}
        assert info.base_frame == "base_link"
        # RPLidar mounted 0.14 m up, yawed +90 deg (the bag's /tf_static).
        _x, _y, z, _, _, yaw = info.sensor_frames["rplidar_link"]
        assert z == pytest.approx(0.1395, abs=1e-3) and yaw == pytest.approx(math.pi / 2, abs=1e-6)
        assert info.duration_s == pytest.approx(46.2, abs=0.1)
        obs = list(robot.observations())
        assert len(obs) == 357 and not info.skipped
        assert all(o.scan is not None for o in obs)
        valid = np.array([o.scan.valid_mask().sum() for o in obs if o.scan is not None])
        assert valid.min() > 300  # 720 beams, most with returns indoors
        _stamps, poses = robot.odometry
        travelled = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).sum()
        assert travelled == pytest.approx(8.35, abs=0.05)
