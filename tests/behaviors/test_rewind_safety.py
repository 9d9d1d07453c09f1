"""The rewind's local safety layer and stall recovery, ticked through `RewindTrajectory`
(issue 15) on `FakeRobot`'s walls: a 1.0 m corridor, a 0.6 m robot, real Open3D ICP.

Failure reproduced from the issue: in a 1.0 m corridor a wrong sideways ICP correction
(here 0.25 m: the stored clouds of one stretch recorded as if 0.25 m to the side) sends the
robot into the wall, and the rewind ends "rewind stuck: no motion for 30 s".
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from py_trees.common import Status

from behaviors.context import MissionContext
from behaviors.rewind import RewindTrajectory
from behaviors.testing import (
    FakeRobot,
    FakeWorld,
    Segment,
    default_config,
    install_blackboard,
    tick_until,
)
from perception.geometry import Pose2
from planning.rewind import RewindFailureReason

WIDTH_M = 1.0
LENGTH_M = 8.0


def corridor(length_m: float = LENGTH_M + 2.0, width_m: float = WIDTH_M) -> list[Segment]:
    """A straight corridor along +x from x = -1, with 0.5 x 0.35 m niches every 2 m on
    alternating sides (features for ICP along the axis), closed at both ends."""
    h = width_m / 2
    walls: list[Segment] = []
    for side, first in ((1.0, 0.5), (-1.0, 1.5)):
        start = -1.0
        for nx in np.arange(first, length_m, 2.0):
            y0, y1 = side * h, side * (h + 0.35)
            walls += [
                ((start, y0), (nx, y0)),
                ((nx, y0), (nx, y1)),
                ((nx, y1), (nx + 0.5, y1)),
                ((nx + 0.5, y1), (nx + 0.5, y0)),
            ]
            start = nx + 0.5
        walls.append(((start, side * h), (length_m + 1.0, side * h)))
    walls += [((-1.0, -h), (-1.0, h)), ((length_m + 1.0, -h), (length_m + 1.0, h))]
    return walls


def drive_out(robot: FakeRobot, world: FakeWorld, to_x: float = LENGTH_M) -> None:
    """The way out: straight down the corridor's centre line, keyframes with clouds."""
    dt = 0.1
    while robot.pose.x < to_x:
        world.update(robot.read())
        robot.command(0.4, 0.0)
        robot.step(dt)
    robot.command(0.0, 0.0)
    for _ in range(10):
        world.update(robot.read())
        robot.step(dt)


def setup(
    safety: bool = True, **robot_kw: object
) -> tuple[FakeRobot, FakeWorld, MissionContext, list[tuple[str, dict]]]:
    robot = FakeRobot(Pose2(), walls=corridor(), **robot_kw)  # type: ignore[arg-type]
    world = FakeWorld(robot)
    drive_out(robot, world)
    cfg = default_config()
    cfg.rewind.safety.enabled = safety
    mission = install_blackboard(robot, world, cfg)
    events: list[tuple[str, dict]] = []
    mission.events = lambda e, f: events.append((e, f))
    return robot, world, mission, events


def shift_stored_clouds(world: FakeWorld, x0: float, x1: float, dy: float) -> set[int]:
    """The keyframes recorded between x0 and x1 get clouds as if taken ``dy`` to the side."""
    ids = set()
    for kf in world.keyframes:
        if x0 <= kf.T_odom_base.x <= x1 and kf.cloud is not None:
            c = kf.cloud.copy()
            c[:, 1] += dy
            kf.cloud = c
            ids.add(kf.id)
    return ids


def rewind(robot: FakeRobot, mission: MissionContext, max_ticks: int = 4000) -> RewindTrajectory:
    leaf = RewindTrajectory()
    leaf.setup()
    tick_until(leaf, robot, mission, max_ticks=max_ticks)
    return leaf


def test_correction_that_would_touch_a_wall_is_limited() -> None:
    robot, world, mission, events = setup()
    bad = shift_stored_clouds(world, 3.4, 4.6, 0.25)
    leaf = rewind(robot, mission)
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    rows = [r for r in leaf._rewinder.report if r.keyframe_id in bad]
    assert rows and all(r.accepted for r in rows)
    limited = [r for r in rows if r.limited]
    assert len(limited) == 1
    row = limited[0]
    # ICP asked for ~0.25 m sideways; the 1.0 m corridor leaves 0.5 - 0.3 - 0.05 = 0.15 m
    # (radius 0.3 m, correction margin 0.05 m) for the path: the applied share keeps it
    assert row.limit_fraction < 1.0
    assert abs(row.correction.y) <= 0.15 + 0.02
    assert abs(row.correction.y) >= 0.10  # limited, not thrown away
    assert row.clearance_m >= 0.35 - 0.01
    # the robot never touched: its centre stayed more than the radius from every wall
    assert robot.collisions == 0
    assert robot.min_clearance_m >= robot.radius_m + 0.02
    assert robot.pose.distance_to(Pose2()) <= 0.3
    events = [f for e, f in events if e == "rewind_step"]
    assert any(f["limited"] and f["limit_fraction"] < 1.0 for f in events)
    assert mission.rewind_summary is not None and mission.rewind_summary["limited"] == 1


def test_without_the_safety_layer_the_same_correction_hits_the_wall() -> None:
    """The failure the layer prevents (issue 15's 'rewind stuck: no motion for 30 s')."""
    robot, world, mission, _ = setup(safety=False)
    shift_stored_clouds(world, 3.4, 4.6, 0.25)
    leaf = rewind(robot, mission)
    assert robot.collisions >= 1
    assert robot.min_clearance_m < robot.radius_m + 0.01
    assert leaf.status == Status.FAILURE
    assert "no motion for 30 s" in leaf.feedback_message


def test_contact_backs_off_and_retries_then_fails_with_the_reason() -> None:
    robot, _, mission, events = setup()
    rock = ((5.0, -0.5), (5.0, 0.5))  # under the scan plane: felt, never seen
    robot.hidden_walls = [rock]
    xs: list[tuple[float, float]] = []  # (time, x)
    leaf = RewindTrajectory()
    leaf.setup()
    tick_until(
        leaf,
        robot,
        mission,
        until=lambda: xs.append((robot.clock.t, robot.pose.x)) or leaf.status == Status.FAILURE,
        max_ticks=4000,
    )
    rw = leaf._rewinder
    retries = default_config().rewind.safety.max_retries
    # one incident per contact: `retries` back-offs, then the one that ends the rewind
    assert [i.retry for i in rw.incidents] == [*range(1, retries + 1), 0]
    assert all(i.cause == RewindFailureReason.CONTACT for i in rw.incidents)
    assert rw.failed is not None
    assert rw.failed.reason == RewindFailureReason.CONTACT
    assert rw.failed.retries == retries
    assert "contact" in leaf.feedback_message
    # every back-off drove away from the rock along the way the robot had come
    tx = np.array(xs)
    for a, b in zip(rw.incidents[:-1], rw.incidents[1:], strict=True):
        between = tx[(tx[:, 0] > a.stamp_s) & (tx[:, 0] < b.stamp_s), 1]
        assert between.max() - (5.0 + robot.radius_m) >= 0.3
    failed = [f for e, f in events if e == "rewind_failed"]
    assert failed == [rw.failed.to_dict()] and failed[0]["reason"] == "contact"
    incidents = [f for e, f in events if e == "rewind_incident"]
    assert len(incidents) == retries + 1
    assert robot.pose.x >= 5.0 + robot.radius_m - 0.05  # never got past the rock


def test_stall_without_contact_report_fails_as_stalled() -> None:
    robot, _, mission, _ = setup(bumper=False)
    robot.hidden_walls = [((5.0, -0.5), (5.0, 0.5))]
    leaf = rewind(robot, mission)
    rw = leaf._rewinder
    assert leaf.status == Status.FAILURE
    assert rw.failed is not None and rw.failed.reason == RewindFailureReason.STALLED
    assert all(i.cause == RewindFailureReason.STALLED for i in rw.incidents)
    assert len(rw.incidents) == default_config().rewind.safety.max_retries + 1


def test_a_retry_after_the_back_off_gets_past_once_the_way_is_clear() -> None:
    robot, _, mission, _ = setup()
    robot.hidden_walls = [((5.0, -0.5), (5.0, 0.5))]
    leaf = RewindTrajectory()
    leaf.setup()

    def until() -> bool:
        if getattr(leaf, "_rewinder", None) is not None and leaf._rewinder.incidents:
            robot.hidden_walls = []  # whatever stood there has gone
        return leaf.status not in (Status.RUNNING, Status.INVALID)

    tick_until(leaf, robot, mission, until=until, max_ticks=4000)
    rw = leaf._rewinder
    assert leaf.status == Status.SUCCESS, leaf.feedback_message
    assert [i.retry for i in rw.incidents] == [1]
    assert robot.pose.distance_to(Pose2()) <= 0.3
    assert any(r.kind == "realign" for r in rw.report)  # aligned again after backing off


def test_a_visible_blockage_is_never_driven_into() -> None:
    """A wall across the corridor that the scan sees (a closed door, a rockfall): the
    safety layer stops short, the retries back off, the rewind fails as blocked."""
    robot, _, mission, _ = setup()
    robot.set_walls([*corridor(), ((5.0, -0.5), (5.0, 0.5))])
    leaf = rewind(robot, mission)
    rw = leaf._rewinder
    assert leaf.status == Status.FAILURE
    assert rw.failed is not None and rw.failed.reason == RewindFailureReason.BLOCKED
    assert robot.collisions == 0
    assert robot.pose.x >= 5.0 + robot.radius_m + 0.02
    assert rw.summary()["guard_ticks"]["blocked"] > 0


@pytest.mark.parametrize("dy", [0.05])
def test_small_corrections_pass_untouched(dy: float) -> None:
    """A correction that keeps the path well inside the corridor is applied in full."""
    robot, world, mission, _ = setup()
    bad = shift_stored_clouds(world, 3.4, 4.6, dy)
    leaf = rewind(robot, mission)
    assert leaf.status == Status.SUCCESS
    rows = [r for r in leaf._rewinder.report if r.keyframe_id in bad]
    assert rows and not any(r.limited for r in rows)
    assert any(abs(r.correction.y - dy) <= 0.02 for r in rows)
    assert math.isfinite(rows[0].clearance_m)


def test_alignments_as_jobs_leave_the_tick_to_command_and_apply_when_due() -> None:
    """On a robot the rewind's registrations run as jobs off the tick thread (50-300 ms of
    ICP a waypoint; 51 ms p99 tree ticks in a simulated office rewind against 17 ms with
    them on a worker). In lock-step with a 3-tick delay the result comes 3 ticks after the
    cloud, the robot driving on meanwhile: each correction still holds at the cloud's
    odometry pose, so the rewind comes home as with the result inside the tick."""
    from behaviors.jobs import JobRunner
    from behaviors.testing import tick_once

    runs = {}
    for delay in (0, 3):
        robot, _, mission, _ = setup()
        mission.jobs = JobRunner("lockstep", delay_ticks=delay)
        leaf = RewindTrajectory()
        leaf.setup()
        in_flight = 0
        for _ in range(4000):
            mission.jobs.advance()
            tick_once(leaf, robot, mission)
            rw = getattr(leaf, "_rewinder", None)
            in_flight += rw is not None and rw._inflight is not None
            if leaf.status not in (Status.RUNNING, Status.INVALID):
                break
        assert leaf.status == Status.SUCCESS, leaf.feedback_message
        runs[delay] = (robot, leaf._rewinder, in_flight, mission.jobs.submitted)
    robot0, rw0, flight0, jobs0 = runs[0]
    robot3, rw3, flight3, jobs3 = runs[3]
    assert flight0 == 0 and jobs0 >= len(rw0.report)  # every registration a job, due at once
    accepted = [r for r in rw3.report if r.accepted]
    # each alignment waited its 3 ticks (one job a waypoint here, no shortcut candidates)
    assert flight3 >= 3 * len(accepted) and jobs3 >= len(accepted)
    assert len(accepted) >= 0.8 * len(rw3.report)
    assert robot3.pose.distance_to(Pose2()) <= 0.3
    assert abs(robot3.pose.distance_to(Pose2()) - robot0.pose.distance_to(Pose2())) <= 0.1
    assert robot3.collisions == 0 and robot3.min_clearance_m >= robot3.radius_m + 0.02
