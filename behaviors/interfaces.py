"""What behaviours may call on the robot and the world model: the contracts of the
``robot`` and ``world`` blackboard keys.

A behaviour commands the robot and reads the world model through these protocols only, so
any backend (the simulator, ROS 2, a bag, `behaviors.testing`'s fakes) and any world model
(`perception.world_model.WorldModel`, a ground-truth mapper of a trial) that has these
members runs every leaf; mypy holds the leaves to them. What the robot *observes* reaches
the leaves as ``mission.observation`` (the executive reads the robot, not the tree).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, Protocol

from perception.geometry import FloatArray, Pose2, Pose3
from perception.grid import GridMap
from perception.observation import LaserScan


class Robot(Protocol):
    """The motion commands a leaf may give (base frame: x forward, z up)."""

    def command(self, linear_mps: float, angular_radps: float) -> None:
        """Drive at ``linear_mps`` (m/s, negative: backwards) and ``angular_radps`` (rad/s)."""
        ...

    def stop(self) -> None:
        """Zero velocity now."""
        ...


class Keyframe(Protocol):
    """A recorded keyframe as the rewind and the arrival check read it
    (`perception.keyframes.Keyframe`)."""

    @property
    def id(self) -> int: ...
    @property
    def stamp_s(self) -> float: ...
    @property
    def T_odom_base(self) -> Pose2: ...
    @property
    def T_map_base(self) -> Pose2: ...
    @property
    def scan(self) -> LaserScan | None: ...
    def load_cloud(self) -> FloatArray: ...


class Keyframes(Protocol):
    """The recorded keyframes, in trajectory order (a list, a `KeyframeStore`)."""

    def __len__(self) -> int: ...
    def __getitem__(self, i: int, /) -> Keyframe: ...
    def __iter__(self) -> Iterator[Keyframe]: ...


class WorldModel(Protocol):
    """The world model as leaves read it (map frame = start frame; poses of the base)."""

    @property
    def map_version(self) -> int:
        """Increases whenever the maps change (caches of costmaps key on it)."""
        ...

    @property
    def keyframes(self) -> Keyframes:
        """The keyframes recorded so far, in trajectory order."""
        ...

    def rewind_keyframes(self) -> Sequence[Any]:
        """The way back for the trajectory rewind, oldest first: the keyframes, or, after
        stretches localized in places the graph held, those along the parents at one
        continuous odometry frame (`perception.world_model.WorldModel.rewind_keyframes`)."""
        ...

    def pose(self) -> Pose2:
        """The current estimate of ``T_map_base``."""
        ...

    def pose3(self) -> Pose3:
        """The current estimate of ``T_map_base`` in 6D (z, roll, pitch zero when planar)."""
        ...

    def keyframe_poses(self) -> FloatArray:
        """(N, 3) ``x, y, theta`` of keyframes 0..N-1 at the current estimate, map frame."""
        ...

    def grid(self) -> GridMap:
        """The 2D occupancy grid (map frame)."""
        ...

    def obstacle_grid(self) -> GridMap:
        """:meth:`grid` with the 3D obstacles of the robot's height band marked occupied."""
        ...

    def scans_for_consistency(self) -> tuple[FloatArray, list[LaserScan], FloatArray, list[int]]:
        """``(poses_map (N, 3), scans, poses_odom (N, 3), ids)`` for the consistency test."""
        ...

    def keyframe_heights(self, ids: Sequence[int] | None = None) -> FloatArray | None:
        """(N,) heights of the keyframes (all, or ``ids``) in the map frame, m, on levels;
        ``None`` for a planar robot."""
        ...

    def keyframes_on_level(self, band_m: float) -> list[int] | None:
        """Ids of the keyframes on the level :meth:`grid` shows (within ``band_m`` of its
        floor), on levels; ``None`` for a planar robot (all keyframes)."""
        ...
