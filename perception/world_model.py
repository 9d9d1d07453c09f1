"""The world model the executive updates every tick: keyframes, SLAM and maps.

One tick (DESIGN.md "One tick"): ``world.update(obs)`` decides whether the observation makes
a new keyframe (every ``keyframe_distance_m`` / ``keyframe_angle_rad`` of odometry, homing
paper III-C / DESIGN "Keyframes"); only then does it do real work — virtual scan (homing
III-B), cloud to disk, pose-graph update (:mod:`perception.slam`), 2D occupancy and 3D
OctoMap insertion. Ticks without a keyframe cost a few comparisons.

Maps follow the SLAM estimate: :meth:`WorldModel.grid` re-renders the 2D occupancy grid
from all keyframe scans when the optimiser has moved any keyframe by more than
``grid_rebuild_threshold_m`` (e.g. after a loop closure), otherwise it is updated
incrementally. The OctoMap (a local obstacle map, depth-camera paper III-A) is re-built from
the most recent keyframe clouds after such a correction.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from perception.config import MapMatchingConfig, MappingConfig, RegistrationConfig, SlamConfig
from perception.errors import DataError
from perception.geometry import FloatArray, Pose2, Pose3, poses_from_array, poses_to_array
from perception.grid import GridMap, write_map_server
from perception.keyframes import (
    Keyframe,
    KeyframeStore,
    finite_points,
    stored_cloud_voxel_m,
    virtual_scan,
)
from perception.observation import LaserScan, Observation
from perception.occupancy import OccupancyGrid2D
from perception.scan_matching import scan_points
from perception.slam import PoseGraphSlam

if TYPE_CHECKING:
    from perception.levels import LevelMapper, LevelProjection

log = logging.getLogger(__name__)

#: keyframes whose clouds re-seed the OctoMap after a SLAM correction
OCTOMAP_REBUILD_KEYFRAMES = 10
#: keyframes that follow a node other than the previous one (`read_parents`)
PARENTS_NAME = "parents.jsonl"


def read_parents(keyframes_dir: Path | str) -> dict[int, tuple[int, Pose2]]:
    """``keyframes/parents.jsonl`` of a recording: keyframe -> (parent, motion from it);
    empty when absent (every keyframe follows the previous one).

    One line per keyframe made after a stretch localized in a held place,
    ``{"k": 12, "parent": 3, "T": [x m, y m, theta rad]}`` (`WorldModel` appends it when it
    makes the keyframe). A truncated last line (a mission killed while writing it) is
    ignored, as its keyframe is not in the index either.

    :raises DataError: any other line is malformed (file, line and problem).
    """
    path = Path(keyframes_dir) / PARENTS_NAME
    if not path.is_file():
        return {}
    lines = path.read_text().split("\n")
    out: dict[int, tuple[int, Pose2]] = {}
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            T = [float(v) for v in rec["T"]]
            out[int(rec["k"])] = (int(rec["parent"]), Pose2(T[0], T[1], T[2]))
        except (ValueError, TypeError, IndexError, KeyError) as exc:
            if n == len(lines):  # no newline after it: cut off mid-write
                break
            raise DataError(f"{path}:{n}: malformed parent record ({exc})") from None
    return out


@dataclass(slots=True)
class WorldStats:
    updates: int = 0
    keyframes: int = 0
    revisits: int = 0  # keyframes not made: localized in a place the graph held
    grid_rebuilds: int = 0
    octomap_rebuilds: int = 0
    keyframe_time_s: float = 0.0
    grid_time_s: float = 0.0
    dropped_points: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


class _DepthCamera(Protocol):
    @property
    def height_m(self) -> float: ...


class _Sensors(Protocol):
    @property
    def depth_cameras(self) -> Sequence[_DepthCamera]: ...


class WorldModelConfig(Protocol):
    """The configuration sections the world model reads (`mission.config.AriadneConfig`
    has them): mapping, SLAM, map matching, registration, and the depth cameras' height."""

    @property
    def mapping(self) -> MappingConfig: ...
    @property
    def slam(self) -> SlamConfig: ...
    @property
    def map_matching(self) -> MapMatchingConfig: ...
    @property
    def registration(self) -> RegistrationConfig: ...
    @property
    def sensors(self) -> _Sensors: ...


class WorldModel:
    """Keyframes + pose-graph SLAM + 2D occupancy + 3D OctoMap for the executive.

    :param config: the configuration (`WorldModelConfig`, e.g. the mission's
        `mission.config.AriadneConfig`); or pass the sections as keywords (defaults for
        those not given).
    :param storage_dir: recording directory; keyframes go to ``storage_dir/keyframes``.
        ``None``: a private temporary directory (clouds still on disk).
    :param rng: reserved for randomised components (none yet); kept for the agreed API.
    :param sensor_height_m: height of the depth cameras' optical centres (beam origin in
        the OctoMap); from ``config.sensors`` when available, else 0.4 m.
    """

    def __init__(
        self,
        config: WorldModelConfig | None = None,
        *,
        mapping: MappingConfig | None = None,
        slam: SlamConfig | None = None,
        registration: RegistrationConfig | None = None,
        storage_dir: Path | str | None = None,
        rng: np.random.Generator | None = None,
        sensor_height_m: float | None = None,
        map_matching: MapMatchingConfig | None = None,
    ) -> None:
        c = config
        self.mapping = mapping or (c.mapping if c is not None else MappingConfig())
        self.slam_config = slam or (c.slam if c is not None else SlamConfig())
        self.map_matching_config = map_matching or (
            c.map_matching if c is not None else MapMatchingConfig()
        )
        self.registration = registration or (
            c.registration if c is not None else RegistrationConfig()
        )
        if sensor_height_m is None:
            cams = c.sensors.depth_cameras if c is not None else ()
            sensor_height_m = float(cams[0].height_m) if cams else 0.4
        self.sensor_height_m = sensor_height_m
        self.rng = rng
        self.storage_dir = Path(storage_dir) if storage_dir is not None else None
        self._store = KeyframeStore(
            self.storage_dir / "keyframes" if self.storage_dir is not None else None,
            cloud_voxel_m=stored_cloud_voxel_m(self.mapping, self.registration),
            keep_full=OCTOMAP_REBUILD_KEYFRAMES,  # a live rebuild re-inserts them in full
        )
        self.slam = PoseGraphSlam(self.slam_config)
        # sonar mapping paper 3.2 as the front-end: the matcher re-calibrates the odometry
        # pose whenever the robot re-enters mapped space; the pose graph (no scan matching,
        # no loop closures with this front-end) then chains the corrected poses
        self.matcher: Any = None
        if self.slam_config.frontend == "map_matching":
            from perception.map_matching import MapMatcher

            self.matcher = MapMatcher(self.map_matching_config)
        self.occupancy = OccupancyGrid2D.from_config(self.mapping)
        self.octomap = None
        if self.mapping.use_octomap:
            from perception.octomap3d import OctoMap3D

            self.octomap = OctoMap3D.from_config(self.mapping)
        self.stats = WorldStats()
        self.map_version = 0
        self._odom: Pose2 | None = None
        self._stamp = 0.0
        self._seen_cloud = False
        self._due_since: float | None = None
        self._grid_poses = np.zeros((0, 3))  # poses the occupancy grid was rendered with
        self._grid_cache: tuple[int, GridMap] | None = None
        self._obstacle_cache: tuple[int, GridMap] | None = None
        self._synced_version = -1
        # the last localization in a place the graph already holds, newer than the last
        # keyframe: (node j, T_j_base, T_odom_base then) (`PoseGraphSlam.localize`)
        self._anchor: tuple[int, Pose2, Pose2] | None = None
        self._followed_held = 0  # keyframes made after a stretch localized in a held place
        self._last_obs: Observation | None = None  # the newest with a scan or a cloud
        self._path_m = 0.0  # odometry path length driven, m (sum of the steps between updates)
        self._kf_path_m: list[float] = []  # `_path_m` at each keyframe
        # multi-level mapping (perception.levels), decided at the first observation
        self.levels: LevelMapper | None = None
        self._levels_decided = False
        self._level_cache: tuple[int, LevelProjection] | None = None
        robot = getattr(config, "robot", None)
        self._robot_radius_m = float(getattr(robot, "radius_m", 0.3))
        lidar = getattr(getattr(config, "sensors", None), "lidar", None)
        self._lidar_height_m = float(getattr(lidar, "height_m", 0.3))

    # --- accessors ----------------------------------------------------------------------
    @property
    def keyframes(self) -> KeyframeStore:
        """The keyframes, with ``T_map_base`` at the current SLAM estimate."""
        self._sync_keyframe_poses()
        return self._store

    @property
    def T_map_odom(self) -> Pose2:
        """Correction from the odometry frame to the map frame (identity before SLAM acts):
        from the last keyframe, or from the last localization in a held place when newer."""
        if self._anchor is not None:
            j, T_j_base, odom = self._anchor
            return self.slam.pose(j) @ T_j_base @ odom.inverse()
        last = self._store.last
        if last is None:
            return Pose2.identity()
        return self.slam.pose(last.id) @ last.T_odom_base.inverse()

    @property
    def held(self) -> tuple[int, Pose2, Pose2] | None:
        """The last localization in a place the graph already holds, when newer than the
        last keyframe: ``(node j, T_j_base then, T_odom_base then)``, else ``None``
        (`PoseGraphSlam.localize`; the pose follows node j until the next keyframe)."""
        return self._anchor

    @property
    def slam_version(self) -> int:
        """Changes whenever the pose graph's estimate changes (keyframe poses may have moved)."""
        return int(self.slam.version)

    def keyframe_poses(self) -> FloatArray:
        """(N, 3) ``x, y, theta`` of keyframes 0..N-1 at the current SLAM estimate, map frame."""
        return self.keyframes.map_poses().reshape(-1, 3)

    def current_grid(self) -> GridMap | None:
        """:meth:`grid` if it is already rendered at the current :attr:`map_version`, else
        ``None``; never renders (an observer asking must not move a map rebuild)."""
        if self._grid_cache is None or self._grid_cache[0] != self.map_version:
            return None
        return self._grid_cache[1]

    def pose(self) -> Pose2:
        """``T_map_base`` now: the last odometry reading corrected by SLAM."""
        if self._odom is None:
            return Pose2.identity()
        return self.T_map_odom @ self._odom

    def pose3(self) -> Pose3:
        """``T_map_base`` now in 6D: :meth:`pose` with the height (odometry locked to the
        mapped floor) and the IMU's roll and pitch on levels; at z = 0, level otherwise."""
        p = self.pose()
        if self.levels is None:
            return Pose3.from_pose2(p)
        roll, pitch = self.levels.attitude_now()
        return Pose3.from_pose2(p, self.levels.height_now(), roll, pitch)

    def keyframe_heights(self, ids: Sequence[int] | None = None) -> FloatArray | None:
        """(N,) the keyframes' heights in the map frame (all of them, or ``ids``), m, on
        levels; ``None`` for a planar robot (one level)."""
        if self.levels is None:
            return None
        kfs = self._store
        sel = range(len(kfs)) if ids is None else ids
        return np.array([kfs[i].z_m for i in sel], dtype=np.float64)

    def keyframes_on_level(self, band_m: float) -> list[int] | None:
        """Ids of the keyframes standing on the level :meth:`grid` shows: on levels, those
        whose height lies within ``band_m`` of that level's floor in their column (the
        projection's `~perception.levels.LevelProjection.floor_m`); a keyframe under a
        gallery is not on the gallery's level, whose walls are above it. ``None`` for a
        planar robot (all keyframes)."""
        from perception.levels import on_level

        proj = self.level_projection()
        if proj is None:
            return None
        z = self.keyframe_heights()
        assert z is not None and self.levels is not None
        # a keyframe beside a place where the projection passes to another level's floor
        # stood by the edge the 2D map draws there (`on_level`): not judged on it
        on = on_level(
            proj, self.keyframe_poses()[:, :2], z, band_m, radius_m=self.levels.robot_radius_m
        )
        return [int(i) for i in np.flatnonzero(on)]

    # --- the tick -----------------------------------------------------------------------
    def _scan_for(self, obs: Observation, vscan: LaserScan | None) -> LaserScan | None:
        src = self.slam_config.scan_source
        if src == "lidar":
            return obs.scan
        if src == "virtual":
            return vscan
        return obs.scan if obs.scan is not None else vscan

    def _keyframe_due(self, odom: Pose2) -> bool:
        last = self._store.last
        if last is None:
            return True
        # after a localization in a held place, spacing counts from there
        ref = self._anchor[2] if self._anchor is not None else last.T_odom_base
        d = ref.between(odom)
        return (
            math.hypot(d.x, d.y) >= self.mapping.keyframe_distance_m
            or abs(d.theta) >= self.mapping.keyframe_angle_rad
        )

    def _take(self, obs: Observation) -> None:
        """Bookkeeping of every observation: odometry, path length, the map matcher."""
        self.stats.updates += 1
        if self._odom is not None:
            self._path_m += self._odom.distance_to(obs.T_odom_base)
        self._odom = obs.T_odom_base
        self._stamp = obs.stamp_s
        if not self._levels_decided:
            self._decide_levels(obs)
        if self.levels is not None:
            self.levels.observe(obs)
        if self.matcher is not None:
            self.matcher.update(obs.T_odom_base, obs.scan if obs.scan is not None else obs.sonar)
        if obs.cloud_base is not None:
            self._seen_cloud = True
        if obs.scan is not None or obs.cloud_base is not None:
            self._last_obs = obs

    def update(self, obs: Observation) -> Keyframe | None:
        """Integrate one observation; returns the new keyframe, or ``None`` (most ticks)."""
        self._take(obs)
        if not self._keyframe_due(obs.T_odom_base):
            self._due_since = None
            return None
        if self._due_since is None:
            self._due_since = obs.stamp_s
        if (
            obs.cloud_base is None
            and self._seen_cloud
            and obs.stamp_s - self._due_since < self.mapping.keyframe_cloud_wait_s
        ):
            return None  # a depth frame is coming: make the keyframe with it
        if obs.scan is None and obs.cloud_base is None:
            return None
        return self._make_keyframe(obs)

    def _decide_levels(self, obs: Observation) -> None:
        """``mapping.levels``: ``on``, ``off``, or ``auto`` = on when the odometry is 3D."""
        self._levels_decided = True
        mode = self.mapping.levels
        if mode == "on" or (mode == "auto" and obs.odom_z_m is not None):
            from perception.levels import LevelMapper, warmup

            warmup()
            self.levels = LevelMapper(
                self.mapping,
                np.array([0.0, 0.0, self.sensor_height_m]),
                self._robot_radius_m,
                self._lidar_height_m,
            )

    def _make_keyframe(self, obs: Observation, localize: bool = True) -> Keyframe | None:
        """A keyframe of ``obs`` -- or, with ``localize``, none where the graph already
        holds the place (`PoseGraphSlam.localize`): the pose is then corrected there and
        the next keyframe follows the node localized against."""
        t0 = time.perf_counter()
        m = self.mapping
        cloud = None
        vscan = None
        prepared = None
        # a recorded keyframe fed again (resume): its stored (compact) cloud and the
        # virtual scan made from the full cloud at the time
        recorded_voxel = float(obs.extras.get("recorded_cloud_voxel_m", 0.0))
        if obs.cloud_base is not None:
            raw = np.asarray(obs.cloud_base, dtype=np.float64)
            cloud = finite_points(raw)
            self.stats.dropped_points += int(raw.shape[0] - cloud.shape[0])
            vscan = obs.extras.get("recorded_virtual_scan")
            if self.levels is not None and cloud.shape[0]:
                # on levels the floor is told by its normals: a ramp in front of the robot
                # is no wall in the virtual scan, nor in the OctoMap's obstacles
                prepared, floor = self.levels.prepare(obs, cloud)
                if vscan is None:
                    vscan = virtual_scan(
                        cloud[~floor],
                        m.scan_height_m,
                        m.scan_band_m,
                        m.virtual_scan_bins,
                        m.virtual_scan_max_range_m,
                        m.virtual_scan_fov_rad,
                    )
            if vscan is None:
                vscan = virtual_scan(
                    cloud,
                    m.scan_height_m,
                    m.scan_band_m,
                    m.virtual_scan_bins,
                    m.virtual_scan_max_range_m,
                    m.virtual_scan_fov_rad,
                )
        scan = self._scan_for(obs, vscan)
        if scan is None:
            return None
        self._due_since = None
        odom_in = obs.T_odom_base
        if self.matcher is not None:
            if obs.scan is None and obs.sonar is None:
                self.matcher.update(obs.T_odom_base, scan)  # depth-only: the virtual scan
            odom_in = self.matcher.pose(obs.T_odom_base)
        points = scan_points(scan)
        T3 = None
        if self.levels is not None:
            # the 6D pose: predicted planar pose, height locked to the mapped floor, IMU
            T3 = self.levels.keyframe_pose(obs, self.T_map_odom @ odom_in)
            if obs.scan is not None and scan is obs.scan:  # the virtual scan is floor-free
                scan = self.levels.filter_scan(obs.scan, T3)
                points = scan_points(scan)
        z_m = 0.0 if T3 is None else T3.z
        if localize and self.matcher is None and len(self._store):
            # the trail driven in the last revisit_min_path_m is not a revisit
            recent = bisect.bisect_left(
                self._kf_path_m, self._path_m - self.slam_config.revisit_min_path_m
            )
            held = self.slam.localize(points, self.pose(), upto=recent, z_m=z_m)
            if held is not None:
                self._anchor = (held[0], held[1], obs.T_odom_base)
                self.stats.revisits += 1
                self.stats.keyframe_time_s += time.perf_counter() - t0
                return None
        parent = None
        if self._anchor is not None:
            j, T_j_base, odom = self._anchor
            parent = (j, T_j_base @ odom.between(obs.T_odom_base))
        kid = self.slam.add_keyframe(odom_in, points, parent=parent, z_m=z_m)
        self._anchor = None
        kf = self._store.add(
            obs.stamp_s, obs.T_odom_base, self.slam.pose(kid), scan, cloud, vscan, recorded_voxel,
            None if T3 is None else (T3.z, T3.roll, T3.pitch),
        )  # fmt: skip
        assert kf.id == kid
        self._kf_path_m.append(self._path_m)
        if parent is not None:
            self._record_parent(kid, *self.slam.parent(kid))
            self._followed_held += 1
        if self.levels is not None:
            self.levels.insert(kid, kf.T_map_base3, prepared, first=kid == 0)
        # incremental map update at the fresh estimate
        self.occupancy.insert_scan(kf.T_map_base, scan)
        self._grid_poses = np.vstack([self._grid_poses, kf.T_map_base.as_array()[None]])
        if (
            self.levels is None
            and self.octomap is not None
            and cloud is not None
            and cloud.shape[0]
        ):
            self.octomap.insert_cloud(kf.T_map_base, cloud, self.sensor_height_m)
        self.map_version += 1
        self.stats.keyframes += 1
        self.stats.keyframe_time_s += time.perf_counter() - t0
        return kf

    # --- maps ---------------------------------------------------------------------------
    def _sync_keyframe_poses(self) -> None:
        if self._synced_version == self.slam.version or not len(self._store):
            return
        old = self._store.map_poses()
        # a node without its keyframe yet (an update that raised half-way) has nothing to sync
        P = self.slam.poses()[: old.shape[0]]
        # iSAM2 nudges every pose a little each update: only real moves are copied (O(moved))
        moved = np.flatnonzero((np.abs(P - old) > 1e-5).any(axis=1))
        self._store.set_map_poses(
            dict(zip(moved.tolist(), poses_from_array(P[moved]), strict=True))
        )
        self._synced_version = self.slam.version

    def _needs_rebuild(self) -> bool:
        n = self._grid_poses.shape[0]
        if n == 0:
            return False
        P = self.slam.poses()[:n]
        d = np.hypot(P[:, 0] - self._grid_poses[:, 0], P[:, 1] - self._grid_poses[:, 1])
        # a heading change moves far beam endpoints: count it at 4 m lever arm
        dth = np.abs(np.remainder(P[:, 2] - self._grid_poses[:, 2] + np.pi, 2 * np.pi) - np.pi)
        return bool(np.max(d + 4.0 * dth) > self.mapping.grid_rebuild_threshold_m)

    def rebuild_maps(self) -> None:
        """Re-render the occupancy grid (and re-seed the OctoMap) at the current estimate."""
        t0 = time.perf_counter()
        self._sync_keyframe_poses()
        kfs = list(self._store)
        self.occupancy.clear()
        self.occupancy.insert_scans([k.T_map_base for k in kfs], [k.scan for k in kfs])
        self._grid_poses = self._store.map_poses().reshape(-1, 3)
        self.stats.grid_rebuilds += 1
        if self.levels is not None:
            poses3 = {k.id: k.T_map_base3 for k in kfs}
            if self.levels.needs_rebuild(poses3, self.levels.map.resolution_m):
                self.levels.rebuild(poses3)
                self.stats.octomap_rebuilds += 1
        elif self.octomap is not None and self.octomap.clouds_inserted:
            from perception.octomap3d import OctoMap3D

            self.octomap = OctoMap3D.from_config(self.mapping)
            recent = [k for k in kfs if k.cloud_path is not None][-OCTOMAP_REBUILD_KEYFRAMES:]
            for k in recent:
                cloud = self._store.full_cloud(k.id)
                self.octomap.insert_cloud(k.T_map_base, cloud, self.sensor_height_m)
            self.stats.octomap_rebuilds += 1
        self.map_version += 1
        self.stats.grid_time_s += time.perf_counter() - t0

    def level_projection(self) -> LevelProjection | None:
        """On levels: the 3D map projected at the robot's level now
        (`perception.levels.LevelProjection`, cached per :attr:`map_version`); else None."""
        if self.levels is None:
            return None
        if self._needs_rebuild():
            self.rebuild_maps()
        if self._level_cache is None or self._level_cache[0] != self.map_version:
            t0 = time.perf_counter()
            self._level_cache = (self.map_version, self.levels.project(self.pose3()))
            self.stats.grid_time_s += time.perf_counter() - t0
        return self._level_cache[1]

    def grid(self) -> GridMap:
        """2D occupancy at the current SLAM poses (cached per :attr:`map_version`); on
        levels the projection of the 3D map at the robot's level (depth-camera paper
        III-D: recomputed as the robot's height changes)."""
        if self.levels is not None:
            proj = self.level_projection()
            assert proj is not None
            grid = proj.grid
            self._grid_cache = (self.map_version, grid)
            return grid
        if self._needs_rebuild():
            self.rebuild_maps()
        if self._grid_cache is None or self._grid_cache[0] != self.map_version:
            t0 = time.perf_counter()
            self._grid_cache = (self.map_version, self.occupancy.to_gridmap())
            self.stats.grid_time_s += time.perf_counter() - t0
        return self._grid_cache[1]

    def obstacle_grid(self) -> GridMap:
        """:meth:`grid` with the 3D obstacles of the robot's height band marked occupied (on
        levels the projection holds them already)."""
        g = self.grid()
        if self.levels is not None:
            return g
        if self.octomap is None or not self.octomap.clouds_inserted:
            return g
        if self._obstacle_cache is None or self._obstacle_cache[0] != self.map_version:
            self._obstacle_cache = (self.map_version, self.octomap.overlay(g))
        return self._obstacle_cache[1]

    def rewind_keyframes(self) -> list[Keyframe]:
        """The recorded way back for the trajectory rewind (homing paper III-C), oldest first.

        Without skipped keyframes this is every keyframe at its raw odometry pose, exactly
        as :attr:`keyframes`. Where the robot drove through places the graph already held
        (`PoseGraphSlam.localize`: no keyframes there), the keyframe after such a stretch
        follows the node it was localized against, not the previous keyframe: the way back
        goes from each keyframe to its parent, which is continuous in space (the stretch
        itself was a detour back to a place already passed). The poses are those of one
        consistent odometry frame along that path: the parent-to-child motions (raw
        odometry; across a stretch, the localization plus the odometry since), chained
        backwards from the newest keyframe's raw odometry pose.
        """
        kfs = self.keyframes  # at the current estimate, like the property
        if not len(kfs):
            return []
        if not self._followed_held:  # none follows a held place: the keyframes themselves
            return list(kfs)
        path = [len(kfs) - 1]
        while path[-1] > 0:
            path.append(self.slam.parent(path[-1])[0])
        path.reverse()
        poses = [kfs[path[-1]].T_odom_base]
        for a, b in zip(path[-2::-1], path[:0:-1], strict=True):
            j, d = self.slam.parent(b)
            assert j == a
            poses.append(poses[-1] @ d.inverse())
        poses.reverse()
        # copies with the way back's odometry pose; scans, cloud and the rest are the
        # keyframe's own (T_map_base as it is now: the rewind does not read it)
        return [replace(kfs[i], T_odom_base=T) for i, T in zip(path, poses, strict=True)]

    # --- SLAM passthroughs ----------------------------------------------------------------
    def inject_false_loop_closure(self, offset_m: float) -> None:
        """Add a wrong loop closure on purpose (homing paper IV); the maps follow it.

        The constraint is attached to the newest node: where the robot is localized in a
        place already held (no keyframe for a while), a keyframe is made here first, so the
        fault bends the map where the robot is, as it would without the revisit rule."""
        if self._anchor is not None and self._last_obs is not None:
            self._make_keyframe(self._last_obs, localize=False)
        self.slam.inject_false_loop_closure(offset_m)
        self.map_version += 1

    def inject_solver_failure(self) -> None:
        """Make the next SLAM update fail numerically on purpose (issue 22's fault); SLAM
        contains it (`PoseGraphSlam.inject_solver_failure`)."""
        self.slam.inject_solver_failure()

    def pop_events(self) -> list[dict[str, Any]]:
        """Events of the world model since the last call (contained SLAM solver failures:
        ``{"event": "slam_solver_failure", "keyframe", "error", "factors", "recovered"}``)."""
        events = self.slam.pop_events()
        if events:
            self.map_version += 1  # the estimate was rolled back: maps follow it
        return events

    def export_g2o(self, path: str | Path) -> Path:
        return self.slam.export_g2o(path)

    def _record_parent(self, k: int, j: int, T_j_k: Pose2) -> None:
        """Append keyframe ``k``'s parent to ``keyframes/parents.jsonl`` (`read_parents`):
        what resuming needs to rebuild the same graph from the recording."""
        rec = {"k": int(k), "parent": int(j), "T": [T_j_k.x, T_j_k.y, T_j_k.theta]}
        with (self._store.directory / PARENTS_NAME).open("a") as fh:
            fh.write(json.dumps(rec) + "\n")

    def add_recorded_keyframe(
        self, obs: Observation, parent: tuple[int, Pose2] | None = None
    ) -> Keyframe | None:
        """Make a keyframe of a recorded keyframe's observation, unconditionally (no keyframe
        spacing, no localization in a held place): rebuilding a recording's graph (resume).

        :param parent: ``(node, T_node_base)`` from `read_parents` when the keyframe did not
            follow the previous one; default the previous keyframe and the odometry.
        """
        self._take(obs)
        if parent is not None:
            self._anchor = (int(parent[0]), parent[1], obs.T_odom_base)
        return self._make_keyframe(obs, localize=False)

    def scans_for_consistency(
        self, source: Literal["auto", "virtual", "scan"] = "auto"
    ) -> tuple[FloatArray, list[LaserScan], FloatArray, list[int]]:
        """Inputs of the consistency test (homing paper III-B).

        :param source: ``virtual`` = the depth clouds' virtual scans (the paper's choice;
            keyframes without one are left out), ``scan`` = the scan SLAM used, ``auto`` =
            virtual when at least 90 % of the keyframes have one.
        :returns: ``(poses_map (N, 3), scans, poses_odom (N, 3), ids)``.
        """
        kfs = list(self.keyframes)
        n_virtual = sum(k.virtual_scan is not None for k in kfs)
        use_virtual = source == "virtual" or (
            source == "auto" and kfs and n_virtual >= 0.9 * len(kfs)
        )
        sel = [k for k in kfs if k.virtual_scan is not None] if use_virtual else kfs
        scans = [k.virtual_scan if use_virtual else k.scan for k in sel]
        return (
            poses_to_array([k.T_map_base for k in sel]).reshape(-1, 3),
            [s for s in scans if s is not None],
            poses_to_array([k.T_odom_base for k in sel]).reshape(-1, 3),
            [k.id for k in sel],
        )

    def flush(self, directory: Path | str | None = None) -> Path:
        """Write ``keyframes/index.jsonl`` (current poses), ``graph.g2o``, ``map.pgm/yaml``.

        :param directory: defaults to ``storage_dir``.
        """
        d = Path(directory) if directory is not None else self.storage_dir
        if d is None:
            raise DataError("flush needs a directory: the world model has no storage_dir")
        d.mkdir(parents=True, exist_ok=True)
        self._sync_keyframe_poses()
        self._store.flush()
        self.export_g2o(d / "graph.g2o")
        write_map_server(self.grid(), d / "map.yaml")
        return d
