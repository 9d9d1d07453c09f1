"""Joining the outbound trajectory after a failed map return (`RewindTrajectory._joins`):
near by odometry must also be near by the scans (tunnels seed 15 with the false loop
closure: odometry 0.1 m from an outbound keyframe after 85 s of map return, truly 2 m; the
rewind from there failed every alignment and was blocked 21 m from home)."""

from __future__ import annotations

from dataclasses import replace

from behaviors.rewind import RewindTrajectory
from behaviors.testing import FakeRobot, FakeWorld, box_walls, default_config, install_blackboard
from perception.geometry import Pose2


def gallery() -> list:
    """A 1.4 m gallery along x with crates and pillars every few metres (features for the
    scans), closed at both ends."""
    walls = [
        ((-1.0, 0.7), (12.0, 0.7)),
        ((-1.0, -0.7), (12.0, -0.7)),
        ((-1.0, -0.7), (-1.0, 0.7)),
        ((12.0, -0.7), (12.0, 0.7)),
    ]
    for x, y in ((1.5, 0.5), (3.8, -0.5), (6.1, 0.5), (8.4, -0.5), (10.7, 0.5)):
        walls += box_walls(x, y, 0.15)
    return walls


def test_a_join_near_by_odometry_is_confirmed_by_the_scan_or_refused() -> None:
    robot = FakeRobot(Pose2(), walls=gallery())
    world = FakeWorld(robot)
    for x in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0):  # the way out
        robot.pose = Pose2(x, 0.0, 0.0)
        robot._next_cloud = 0.0  # a cloud at each: a keyframe each
        world.update(robot.read())
    outbound = list(world.keyframes)
    assert len(outbound) == 6
    mission = install_blackboard(robot, world, default_config())
    events: list[dict] = []
    mission.events = lambda kind, fields: events.append({"event": kind, **fields})
    leaf = RewindTrajectory()

    # truly at the keyframe at x = 3 m, odometry 8 cm off: joined, measured by the scans
    robot.pose = Pose2(3.05, 0.06, 0.03)
    obs = robot.read()
    mission.observation = replace(obs, T_odom_base=Pose2(3.0, 0.0, 0.0))
    assert leaf._joins(outbound, 0.5)
    [ev] = [e for e in events if e["event"] == "rewind_join"]
    assert ev["joined"] and ev["keyframe"] == 3 and ev["measured_distance_m"] <= 0.12

    # odometry says "at the keyframe at x = 3 m", the robot is truly 2 m further: refused
    mission.rewind_progress.correction = None  # another mission's rewind: not seeded
    robot.pose = Pose2(5.0, 0.1, 0.0)
    mission.observation = replace(robot.read(), T_odom_base=Pose2(3.0, 0.0, 0.0))
    assert not leaf._joins(outbound, 0.5)
    ev = [e for e in events if e["event"] == "rewind_join"][-1]
    assert not ev["joined"] and ev["odometry_distance_m"] == 0.0

    # far by odometry: refused without an alignment
    mission.observation = replace(robot.read(), T_odom_base=Pose2(3.5, 0.9, 0.0))
    n = len(events)
    assert not leaf._joins(outbound, 0.5)
    assert len(events) == n


def test_a_join_seeds_the_rewind_with_the_measured_pose() -> None:
    """The join measures where the robot is against the keyframe: the rewind starts from
    that pose, not from odometry that drifted during the map return (0.8 m tunnels seed 10
    with the false closure: 0.48 m by odometry, 0.22 m measured; from the odometry's guess
    every alignment failed and the way on was blocked 7.3 m from home)."""
    robot = FakeRobot(Pose2(), walls=gallery())
    world = FakeWorld(robot)
    for x in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0):
        robot.pose = Pose2(x, 0.0, 0.0)
        robot._next_cloud = 0.0
        world.update(robot.read())
    outbound = list(world.keyframes)
    mission = install_blackboard(robot, world, default_config())
    mission.events = lambda kind, fields: None
    leaf = RewindTrajectory()
    truth = Pose2(3.05, 0.06, 0.03)  # the outbound odometry frame: keyframes are exact here
    robot.pose = truth
    odom = Pose2(3.2, -0.15, -0.02)  # drifted by the map return
    mission.observation = replace(robot.read(), T_odom_base=odom)
    assert leaf._joins(outbound, 0.5)
    c = mission.rewind_progress.correction
    assert c is not None
    est = Pose2(*c) @ odom  # where the rewind believes it starts
    assert est.distance_to(truth) < 0.03 and abs(est.theta - truth.theta) < 0.01
    assert odom.distance_to(truth) > 0.2  # what it believed before
