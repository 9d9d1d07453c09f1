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

from behaviors.config import BehaviourSettings
from behaviors.context import MissionContext
from perception.geometry import Pose2, Pose3, project_on_segments
from perception.grid import GridMap
from perception.observation import LaserScan, Observation


class FakeClock:
    """A settable mission clock, s."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def now(self) -> float:
        return self.t


Segment = tuple[tuple[float, float], tuple[float, float]]


def segment_distance(xy: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from each point (K, 2) to the nearest of the segments (S, 2, 2), m."""
    return project_on_segments(xy, segments[:, 0, :], segments[:, 1, :]).distance_m


def box_walls(cx: float, cy: float, half_x: float, half_y: float | None = None) -> list[Segment]:
    """The four sides of an axis-aligned box (a pillar, a crate) as wall segments."""
    hy = half_x if half_y is None else half_y
    c = [
        (cx - half_x, cy - hy),
        (cx + half_x, cy - hy),
        (cx + half_x, cy + hy),
        (cx - half_x, cy + hy),
    ]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]


class FakeRobot:
    """Perfect unicycle: ``step`` integrates the last command exactly.

    ``commands`` logs every ``(v, w)``; ``stops`` counts ``stop()`` calls.

    With ``walls`` (segments in the odometry frame, which is the true frame of this robot)
    it also senses and bumps like the simulator, deterministically and in milliseconds: a
    360-beam scan at every read (ray cast against the walls), a depth cloud every
    ``cloud_period_s`` (points on the walls, ``wall_height_m`` high, within the two forward
    cameras' [-45, 45] deg and 0.5-4.5 m, occluded by nearer walls), and a disc footprint of
    ``radius_m``: a step that would overlap a wall is refused (no motion, a new contact
    counts as a collision, ``extras["bumper"]``). ``hidden_walls`` block motion the same way
    but are not sensed (a low rock under the scan plane); ``bumper=False`` makes the robot
    report no contact (only the stall shows).
    """

    def __init__(
        self,
        pose: Pose2 | None = None,
        battery_fraction: float | None = 1.0,
        walls: Sequence[Segment] | None = None,
        hidden_walls: Sequence[Segment] | None = None,
        radius_m: float = 0.3,
        cloud_period_s: float = 0.5,
        wall_height_m: float = 1.5,
        bumper: bool = True,
    ) -> None:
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
        self.walls = np.asarray(walls if walls is not None else [], dtype=float).reshape(-1, 2, 2)
        self.hidden_walls = list(hidden_walls or [])
        self.radius_m = float(radius_m)
        self.cloud_period_s = float(cloud_period_s)
        self.wall_height_m = float(wall_height_m)
        self.report_bumper = bumper
        self.in_contact = False
        self.min_clearance_m = math.inf  # closest approach of the footprint's centre to a wall
        self._next_cloud = 0.0
        self._wall_points = self._sample_walls() if len(self.walls) else np.zeros((0, 3))

    def set_walls(self, walls: Sequence[Segment]) -> None:
        """Replace the (sensed) walls, e.g. to close a door the robot came through."""
        self.walls = np.asarray(walls, dtype=float).reshape(-1, 2, 2)
        self._wall_points = self._sample_walls() if len(self.walls) else np.zeros((0, 3))

    def _sample_walls(self) -> np.ndarray:
        pts = []
        for (x0, y0), (x1, y1) in self.walls:
            n = max(int(math.hypot(x1 - x0, y1 - y0) / 0.05), 1)
            t = np.linspace(0.0, 1.0, n + 1)
            xy = np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
            for z in np.arange(0.05, self.wall_height_m, 0.1):
                pts.append(np.column_stack([xy, np.full(len(xy), z)]))
        return np.vstack(pts)

    def _ranges(self, pose: Pose2, angles: np.ndarray) -> np.ndarray:
        """Ranges of rays from ``pose`` at body bearings ``angles`` to the walls (inf: none)."""
        d = np.stack([np.cos(angles + pose.theta), np.sin(angles + pose.theta)], axis=1)
        a, b = self.walls[:, 0, :], self.walls[:, 1, :]
        e = b - a
        o = np.array([pose.x, pose.y])
        # o + r d = a + u e  ->  solve for (r, u) per ray and segment
        den = d[:, None, 0] * (-e[None, :, 1]) - d[:, None, 1] * (-e[None, :, 0])
        rel = a[None, :, :] - o
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (rel[..., 0] * (-e[None, :, 1]) - rel[..., 1] * (-e[None, :, 0])) / den
            u = (d[:, None, 0] * rel[..., 1] - d[:, None, 1] * rel[..., 0]) / den
        hit = (np.abs(den) > 1e-12) & (r > 0) & (u >= 0) & (u <= 1)
        return np.asarray(np.where(hit, r, np.inf).min(axis=1))

    def read(self) -> Observation:
        extras: dict[str, Any] = {}
        if self.battery_fraction is not None:
            extras["battery_fraction"] = self.battery_fraction
        scan = cloud = None
        if len(self.walls):
            angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
            ranges = self._ranges(self.pose, angles)
            scan = LaserScan(angles, np.where(ranges < 8.0, ranges, np.inf), 0.1, 8.0)
            if self.clock.now() >= self._next_cloud - 1e-9:
                self._next_cloud = self.clock.now() + self.cloud_period_s
                cloud = self._cloud()
            if self.report_bumper:
                extras["bumper"] = self.in_contact
        return Observation(
            stamp_s=self.clock.now(),
            T_odom_base=self.pose,
            cloud_base=cloud,
            scan=scan,
            extras=extras,
        )

    def _cloud(self) -> np.ndarray:
        p = self.pose.inverse().transform_points(self._wall_points)
        r = np.hypot(p[:, 0], p[:, 1])
        bearing = np.arctan2(p[:, 1], p[:, 0])
        m = (r > 0.5) & (r < 4.5) & (np.abs(bearing) < math.pi / 4)
        p, r, bearing = p[m], r[m], bearing[m]
        free = self._ranges(self.pose, bearing)  # occlusion by nearer walls
        return np.asarray(p[r <= free + 0.03])

    def clearance(self, pose: Pose2) -> float:
        """Distance from ``pose`` to the nearest wall, hidden ones included, m."""
        segs = [
            *self.walls.reshape(-1, 2, 2),
            *np.asarray(self.hidden_walls, float).reshape(-1, 2, 2),
        ]
        if not segs:
            return math.inf
        return float(segment_distance(np.array([[pose.x, pose.y]]), np.asarray(segs))[0])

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
        new = Pose2(p.x + self.v * dt_s * math.cos(mid), p.y + self.v * dt_s * math.sin(mid), theta)
        if len(self.walls) or self.hidden_walls:
            c_old, c_new = self.clearance(p), self.clearance(new)
            if c_new < self.radius_m and c_new <= c_old:
                # like the simulator: a step into a wall is refused (moving away is allowed)
                if not self.in_contact:
                    self.collisions += 1
                self.in_contact = True
                self.v = self.w = 0.0
                self.clock.t += dt_s
                return
            if c_new >= self.radius_m + 0.05:
                self.in_contact = False
            self.min_clearance_m = min(self.min_clearance_m, c_new)
        self.pose = new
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
    cloud: np.ndarray | None = None  # (N, 3) base frame, kept in memory

    def load_cloud(self) -> np.ndarray:
        return np.zeros((0, 3)) if self.cloud is None else self.cloud


@dataclass
class FakeWorld:
    """World model with perfect SLAM (pose = the robot's pose) on a fixed grid.

    ``T_map_odom`` set to anything but the identity makes a wrong map (a false loop closure
    that moved the map under the robot): ``pose()`` is then off the truth by it. A
    keyframe is taken every 0.25 m when a cloud or scan arrives (or always, for a robot
    without sensors) and keeps the observation's cloud and scan.
    """

    robot: FakeRobot
    map: GridMap = field(default_factory=room_grid)
    map_version: int = 0
    keyframes: list[FakeKeyframe] = field(default_factory=list)
    updates: int = 0
    false_loop_closures: list[float] = field(default_factory=list)
    T_map_odom: Pose2 = field(default_factory=Pose2)

    def update(self, obs: Observation) -> FakeKeyframe | None:
        self.updates += 1
        last = self.keyframes[-1].T_odom_base if self.keyframes else None
        sensed = obs.cloud_base is not None or (obs.scan is None and obs.cloud_base is None)
        if (last is None or last.distance_to(obs.T_odom_base) >= 0.25) and sensed:
            pose = self.T_map_odom @ obs.T_odom_base
            kf = FakeKeyframe(
                len(self.keyframes), obs.stamp_s, obs.T_odom_base, pose, obs.scan, None
            )
            kf.cloud = obs.cloud_base
            self.keyframes.append(kf)
            self.map_version += 1
            return kf
        return None

    def pose(self) -> Pose2:
        return self.T_map_odom @ self.robot.pose

    def pose3(self) -> Pose3:
        return Pose3.from_pose2(self.pose())

    def rewind_keyframes(self) -> list[FakeKeyframe]:
        return list(self.keyframes)  # a keyframe everywhere: the way back is all of them

    def grid(self) -> GridMap:
        return self.map

    def current_grid(self) -> GridMap | None:
        return self.map

    @property
    def slam_version(self) -> int:
        return len(self.keyframes)

    def keyframe_poses(self) -> np.ndarray:
        return np.array([k.T_map_base.as_array() for k in self.keyframes]).reshape(-1, 3)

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

    def keyframe_heights(self, ids: Any = None) -> np.ndarray | None:
        return None  # a planar robot

    def keyframes_on_level(self, band_m: float) -> list[int] | None:
        return None

    def export_g2o(self, path: Any) -> None:
        pass


def default_config() -> BehaviourSettings:
    """The configuration a behaviour run alone sees: every section it may read, defaults."""
    return BehaviourSettings()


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
