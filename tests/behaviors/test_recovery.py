"""BackUp, Spin, Wait, Stop on the fake robot (perfect unicycle)."""

from __future__ import annotations

import math

import pytest
from py_trees.common import Status

from behaviors.recovery import BackUp, Spin, Stop, Wait
from behaviors.testing import FakeRobot, FakeWorld, install_blackboard, tick_until
from perception.geometry import Pose2


@pytest.fixture
def setup():
    robot = FakeRobot(Pose2(1.0, 2.0, 0.5))
    mission = install_blackboard(robot, FakeWorld(robot))
    return robot, mission


def test_backup_reverses_the_distance(setup) -> None:
    robot, mission = setup
    leaf = BackUp(distance_m=0.5, speed_mps=0.2)
    tick_until(leaf, robot, mission)
    assert leaf.status == Status.SUCCESS
    moved = Pose2(1.0, 2.0, 0.5).distance_to(robot.pose)
    assert moved == pytest.approx(0.5, abs=0.2 * 0.1 + 1e-9)  # within one tick of motion
    assert robot.v == 0.0 and all(v <= 0 for v, _ in robot.commands)
    # heading unchanged, moved backwards along it
    assert robot.pose.x < 1.0 and robot.pose.theta == pytest.approx(0.5)


def test_backup_times_out_when_blocked(setup) -> None:
    robot, mission = setup
    robot.step = lambda dt: setattr(robot.clock, "t", robot.clock.t + dt)  # wheels spin, no motion
    leaf = BackUp(distance_m=0.5, timeout_s=2.0)
    tick_until(leaf, robot, mission, max_ticks=100)
    assert leaf.status == Status.FAILURE and "only" in leaf.feedback_message


def test_spin_turns_by_angle_through_pi(setup) -> None:
    robot, mission = setup
    robot.pose = Pose2(0, 0, 3.0)
    leaf = Spin(angle_rad=math.pi, speed_radps=1.0)
    tick_until(leaf, robot, mission, max_ticks=200)
    assert leaf.status == Status.SUCCESS
    turned = (robot.pose.theta - 3.0) % (2 * math.pi)
    assert turned == pytest.approx(math.pi, abs=0.11)


def test_spin_preempted_stops_the_robot(setup) -> None:
    robot, mission = setup
    leaf = Spin(angle_rad=3.0)
    tick_until(leaf, robot, mission, until=lambda: robot.w != 0.0)
    leaf.stop(Status.INVALID)
    assert robot.w == 0.0 and robot.v == 0.0


def test_wait_and_stop(setup) -> None:
    robot, mission = setup
    robot.command(0.2, 0.0)
    leaf = Wait(duration_s=1.0)
    n = tick_until(leaf, robot, mission)
    assert leaf.status == Status.SUCCESS and n == 11 and robot.v == 0.0
    robot.command(0.2, 0.1)
    stop = Stop()
    stop.tick_once()
    assert stop.status == Status.SUCCESS and robot.v == 0.0 and robot.w == 0.0
