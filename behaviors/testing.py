"""Test harness: fake robot and world, blackboard set-up, stub leaves, tick helpers.

Lets each behaviour be ticked alone (STYLE.md, py_trees tests) without the simulator,
SLAM or planners::

    robot = FakeRobot(); world = FakeWorld(robot)
    mission = install_blackboard(robot, world)   # also clears the blackboard
    leaf = Spin(angle_rad=1.0)
    tick_until(leaf, robot, mission, lambda: leaf.status != Status.RUNNING)

Structural tests build a shipped tree with `stub_factory` so every leaf returns a
scripted status sequence.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors.context import MissionContext
from perception.geometry import Pose2
from perception.grid import GridMap
from perception.observation import LaserScan, Observation


class FakeClock:
    """A settable mission clock, s."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def now(self) -> float:
        return self.t


class FakeRobot:
    """Perfect unicycle: ``step`` integrates the last command exactly.

    ``commands`` logs every ``(v, w)``; ``stops`` counts ``stop()`` calls.
    """

    def __init__(self, pose: Pose2 | None = None, battery_fraction: float | None = 1.0) -> None:
        self.clock = FakeClock()
        self.pose = pose or Pose2()
        self.v = 0.0
        self.w = 0.0
        self.battery_fraction = battery_fraction
        self.commands: list[tuple[float, float]] = []
        self.stops = 0
        self.closed = False
        self.collisions = 0
        self.distance_travelled_m = 0.0

    def read(self) -> Observation:
        extras: dict[str, Any] = {}
        if self.battery_fraction is not None:
            extras["battery_fraction"] = self.battery_fraction
        return Observation(stamp_s=self.clock.now(), T_odom_base=self.pose, extras=extras)

    def command(self, linear_mps: float, angular_radps: float) -> None:
        self.v, self.w = float(linear_mps), float(angular_radps)
        self.commands.append((self.v, self.w))

    def stop(self) -> None:
        self.v = self.w = 0.0
        self.stops += 1

    def step(self, dt_s: float) -> None:
        p = self.pose
        theta = p.theta + self.w * dt_s
        mid = p.theta + 0.5 * self.w * dt_s
        self.pose = Pose2(
            p.x + self.v * dt_s * math.cos(mid), p.y + self.v * dt_s * math.sin(mid), theta
        )
        self.distance_travelled_m += abs(self.v) * dt_s
        self.clock.t += dt_s

    def close(self) -> None:
        self.closed = True

    def ground_truth(self) -> Pose2:
        return self.pose


def room_grid(size_m: float = 6.0, resolution_m: float = 0.05) -> GridMap:
    """A square free room with one-cell walls, origin so that (0, 0) is its centre."""
    n = round(size_m / resolution_m)
    data = np.zeros((n, n), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    return GridMap(data, resolution_m, (-size_m / 2, -size_m / 2))


@dataclass
class FakeKeyframe:
    id: int
    stamp_s: float
    T_odom_base: Pose2
    T_map_base: Pose2
    scan: LaserScan | None = None
    virtual_scan: LaserScan | None = None
    cloud_path: Any = None

    def load_cloud(self) -> np.ndarray:
        return np.zeros((0, 3))


@dataclass
class FakeWorld:
    """World model with perfect SLAM (pose = the robot's pose) on a fixed grid."""

    robot: FakeRobot
    map: GridMap = field(default_factory=room_grid)
    map_version: int = 0
    keyframes: list[FakeKeyframe] = field(default_factory=list)
    updates: int = 0
    false_loop_closures: list[float] = field(default_factory=list)

    def update(self, obs: Observation) -> FakeKeyframe | None:
        self.updates += 1
        last = self.keyframes[-1].T_odom_base if self.keyframes else None
        if last is None or last.distance_to(obs.T_odom_base) >= 0.25:
            kf = FakeKeyframe(len(self.keyframes), obs.stamp_s, obs.T_odom_base, obs.T_odom_base)
            self.keyframes.append(kf)
            self.map_version += 1
            return kf
        return None

    def pose(self) -> Pose2:
        return self.robot.pose

    @property
    def T_map_odom(self) -> Pose2:
        return Pose2()

    def grid(self) -> GridMap:
        return self.map

    def obstacle_grid(self) -> GridMap:
        return self.map

    def inject_false_loop_closure(self, offset_m: float) -> None:
        self.false_loop_closures.append(offset_m)
        self.map_version += 1

    def scans_for_consistency(self) -> tuple[np.ndarray, list[LaserScan], np.ndarray, list[int]]:
        poses = np.array(
            [[k.T_map_base.x, k.T_map_base.y, k.T_map_base.theta] for k in self.keyframes]
        ).reshape(-1, 3)
        return (
            poses,
            [k.scan for k in self.keyframes if k.scan is not None],
            poses.copy(),
            [k.id for k in self.keyframes],
        )

    def export_g2o(self, path: Any) -> None:
        pass


def default_config() -> Any:
    """`AriadneConfig` defaults (imported lazily: `mission` sits above `behaviors`)."""
    import importlib

    return importlib.import_module("mission.config").AriadneConfig()


def install_blackboard(
    robot: Any,
    world: Any,
    config: Any | None = None,
    mission: MissionContext | None = None,
    clear: bool = True,
) -> MissionContext:
    """Put robot, world, config and mission context on the blackboard (cleared first)."""
    if clear:
        py_trees.blackboard.Blackboard.clear()
    if mission is None:
        mission = MissionContext(clock=robot.clock, start_time_s=robot.clock.now())
    if mission.observation is None:
        mission.observation = robot.read()
    client = py_trees.blackboard.Client(name="test-harness")
    for key, value in (
        ("robot", robot),
        ("world", world),
        ("config", config if config is not None else default_config()),
        ("mission", mission),
    ):
        client.register_key(key, access=Access.WRITE)
        client.set(key, value)
    return mission


def tick_once(
    root: py_trees.behaviour.Behaviour,
    robot: Any | None = None,
    mission: MissionContext | None = None,
    world: Any | None = None,
) -> Status:
    """One executive cycle: read, (world update), tick, step the robot by ``mission.dt_s``."""
    if robot is not None and mission is not None:
        obs = robot.read()
        if world is not None:
            world.update(obs)
        mission.observation = obs
    root.tick_once()
    if robot is not None:
        robot.step(mission.dt_s if mission is not None else 0.1)
    return root.status


def tick_until(
    root: py_trees.behaviour.Behaviour,
    robot: Any | None = None,
    mission: MissionContext | None = None,
    until: Callable[[], bool] | None = None,
    max_ticks: int = 1000,
    world: Any | None = None,
) -> int:
    """Tick until ``until()`` (default: the root is no longer RUNNING); returns ticks used.

    :raises AssertionError: not reached within ``max_ticks``.
    """
    done = until or (lambda: root.status not in (Status.RUNNING, Status.INVALID))
    for i in range(1, max_ticks + 1):
        tick_once(root, robot, mission, world)
        if done():
            return i
    raise AssertionError(f"condition not reached in {max_ticks} ticks (status {root.status})")


class StubLeaf(py_trees.behaviour.Behaviour):
    """Returns a scripted sequence of statuses (the last one repeats).

    ``initialised`` / ``terminated`` count lifecycle calls (``terminated`` keeps the
    statuses it was stopped with).
    """

    def __init__(self, name: str, statuses: Sequence[Status] = (Status.SUCCESS,)) -> None:
        super().__init__(name=name)
        self.script = list(statuses) or [Status.SUCCESS]
        self.ticks = 0
        self.initialised = 0
        self.terminated: list[Status] = []

    def initialise(self) -> None:
        self.initialised += 1

    def update(self) -> Status:
        status = self.script[min(self.ticks, len(self.script) - 1)]
        self.ticks += 1
        self.feedback_message = f"scripted {status.value} #{self.ticks}"
        return status

    def terminate(self, new_status: Status) -> None:
        self.terminated.append(new_status)


def stub_factory(
    script: Mapping[str, Iterable[Status]], default: Status = Status.FAILURE
) -> tuple[Callable[[Any], StubLeaf], dict[str, StubLeaf]]:
    """A `behaviors.loader.build` leaf factory building `StubLeaf`s by node name.

    :returns: the factory and the dict name -> stub it fills as it builds.
    """
    built: dict[str, StubLeaf] = {}

    def factory(spec: Any) -> StubLeaf:
        leaf = StubLeaf(spec.name, list(script.get(spec.name, [default])))
        built[spec.name] = leaf
        return leaf

    return factory, built


def statuses(root: py_trees.behaviour.Behaviour) -> dict[str, Status]:
    """Status of every node by name (names assumed unique in the tree)."""
    return {node.name: node.status for node in root.iterate()}
