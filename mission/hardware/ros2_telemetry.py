"""The mission on ROS 2: the executive's telemetry published for RViz, Foxglove and scripts.

An observer of `mission.telemetry` (it never reads the tree, the blackboard or the world
model): with ``--robot ros2`` the runner attaches it, in a worker thread, to the `Ros2Robot`
driving the mission. Topics and frames are ``ros2.*`` settings (defaults here):

- ``/map`` nav_msgs/OccupancyGrid in ``map``: the 2D occupancy grid (transient local: a late
  RViz gets the last one), whenever a newer one is out (at most every
  ``telemetry.map_period_s``);
- ``/tf`` TF ``map -> odom``: SLAM's correction of the odometry, every tick, stamped with the
  observation's time plus ``ros2.tf_post_date_s`` (the odometry driver publishes
  ``odom -> base_link``);
- ``/ariadne/plan`` nav_msgs/Path in ``map``: the current plan home (transient local);
- ``/ariadne/rewind_path`` nav_msgs/Path in ``odom``: the rewind's waypoints p_n..p_0
  (homing paper III-C; the rewind works in the odometry frame), then the ICP-corrected
  poses reached so far on ``/ariadne/rewind_path/corrected``;
- ``/ariadne/keyframes`` sensor_msgs/PointCloud2 in ``map``: each new keyframe's cloud,
  voxel-downsampled to ``telemetry.cloud_voxel_m`` (RViz: a decay time keeps them);
- ``/ariadne/consistency`` visualization_msgs/MarkerArray in ``map``: the last path-local
  check (homing paper III-B): the path tested (green consistent, red not), the flagged
  scans' endpoints and viewpoints in red, the verdict as text (transient local);
- ``ros2.status_topic`` std_msgs/String JSON: the robot's state (watchdog, data ages, e-stop)
  with the mission's fields under ``"mission"`` (phase, homing mode, distance home, checks);
- ``ros2.tree_topic`` std_msgs/String JSON: ``{"tip": name, "nodes": [{"uid", "name",
  "parent", "status", "feedback"}, ...]}`` when a status changes (at most ``status_rate_hz``
  for feedback-only changes).

``rviz/ariadne.rviz`` shows all of it.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from mission.hardware.ros2_convert import (
    make_transform_stamped,
    occupancy_grid_msg,
    path_msg,
    set_header,
    transform_points,
    xyz_to_pointcloud2,
)
from mission.hardware.ros2_session import qos_profiles
from mission.telemetry import (
    BaseObserver,
    ConsistencyChecked,
    KeyframeAdded,
    MapUpdated,
    MissionEnd,
    MissionStart,
    RewindStarted,
    RewindStepped,
    StatusChanged,
    TelemetryEvent,
    TickSnapshot,
    downsample_cloud,
)
from perception.geometry import Pose2

log = logging.getLogger(__name__)


def mission_status(s: TickSnapshot) -> dict[str, Any]:
    """The mission's fields of the status topic (JSON-serialisable)."""
    last = s.consistency
    d = s.distance_home_m
    return {
        "phase": s.phase,
        "homing_mode": s.homing_mode,
        "elapsed_s": round(s.t, 3),
        "exploration_complete": s.exploration_complete,
        "distance_home_m": round(d, 3) if math.isfinite(d) else None,
        "keyframes": s.keyframes,
        "consistency_checks": s.checks,
        "inconsistent_checks": s.inconsistent,
        "last_consistent": None if last is None else bool(last.consistent),
        "tip": s.tip,
    }


class Ros2Telemetry(BaseObserver):
    """Publishes the mission on the robot's ROS 2 node (topics in the module docstring).

    :param robot: the `mission.hardware.ros2.Ros2Robot` (its node, clock, topics, frames).
    """

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        rc = robot.config.ros2
        self.rc = rc
        self._period_s = 1.0 / float(rc.status_rate_hz)
        self._voxel_m = float(robot.config.telemetry.cloud_voxel_m)
        self._tree: tuple[Any, ...] = ()
        self._tree_dirty = True
        self._next_status = -math.inf
        self._next_tree = -math.inf
        self._stamp = 0.0  # ROS time of the newest observation, s
        self._plan: Any = None
        self._corrected: list[Pose2] = []
        self.published: dict[str, int] = {}
        self._make_publishers()

    def _make_publishers(self) -> None:
        from nav_msgs.msg import OccupancyGrid
        from nav_msgs.msg import Path as PathMsg
        from sensor_msgs.msg import PointCloud2

        rc, node = self.rc, self.robot.node
        qos = qos_profiles(rc, depth=10)
        latched, reliable = qos.latched, qos.reliable
        self._pub: dict[str, Any] = {
            "map": node.create_publisher(OccupancyGrid, rc.map_topic, latched),
            "plan": node.create_publisher(PathMsg, rc.plan_topic, latched),
            "rewind_path": node.create_publisher(PathMsg, rc.rewind_path_topic, latched),
            "rewind_corrected": node.create_publisher(
                PathMsg, rc.rewind_path_topic.rstrip("/") + "/corrected", latched
            ),
            "keyframes": node.create_publisher(PointCloud2, rc.keyframes_topic, reliable),
        }
        try:
            from visualization_msgs.msg import MarkerArray

            self._pub["consistency"] = node.create_publisher(
                MarkerArray, rc.consistency_topic, latched
            )
        except ImportError:
            log.warning("visualization_msgs is not installed: no %s", rc.consistency_topic)
        if rc.publish_tf:
            try:
                from tf2_msgs.msg import TFMessage

                # tf2's QoS for /tf: reliable, volatile, depth 100
                self._pub["tf"] = node.create_publisher(
                    TFMessage, "/tf", qos_profiles(rc, depth=100).reliable
                )
                self._TFMessage = TFMessage
            except ImportError:
                log.warning("tf2_msgs is not installed (scripts/setup.sh builds it): no TF")

    def _publish(self, key: str, msg: Any) -> None:
        pub = self._pub.get(key)
        if pub is None:
            return
        try:
            pub.publish(msg)
        except Exception as exc:  # the context is shutting down
            log.debug("publishing %s failed: %s", key, exc)
            return
        self.published[key] = self.published.get(key, 0) + 1

    def _ros_time(self, mission_clock_s: float) -> float:
        return float(mission_clock_s) + float(self.robot.clock.origin_s)

    # --- observer -----------------------------------------------------------------------
    def on_start(self, start: MissionStart) -> None:
        self._tree = start.tree

    def on_event(self, event: TelemetryEvent) -> None:
        if isinstance(event, StatusChanged):
            self._tree_dirty = True
        elif isinstance(event, MapUpdated):
            self._publish("map", occupancy_grid_msg(event.grid, self.rc.map_frame, self._stamp))
        elif isinstance(event, KeyframeAdded):
            self._keyframe(event)
        elif isinstance(event, ConsistencyChecked):
            self._consistency(event)
        elif isinstance(event, RewindStarted):
            self._corrected = []
            self._publish(
                "rewind_path", path_msg(list(event.waypoints), self.rc.odom_frame, self._stamp)
            )
        elif isinstance(event, RewindStepped) and event.corrected is not None:
            self._corrected.append(event.corrected)
            self._publish(
                "rewind_corrected", path_msg(self._corrected, self.rc.odom_frame, self._stamp)
            )

    def on_tick(self, s: TickSnapshot) -> None:
        self._stamp = self._ros_time(s.stamp_s)
        if "tf" in self._pub:
            tf = make_transform_stamped(
                self.rc.map_frame,
                self.rc.odom_frame,
                s.T_map_odom,
                self._stamp + float(self.rc.tf_post_date_s),
            )
            self._publish("tf", self._TFMessage(transforms=[tf]))
        if s.plan is not self._plan:
            self._plan = s.plan
            if s.plan is not None:
                self._publish("plan", path_msg(s.plan.path_xy, self.rc.map_frame, self._stamp))
        if s.t >= self._next_status:
            self._next_status = s.t + self._period_s
            self.robot.set_mission_status(mission_status(s))
        if self._tree_dirty or s.t >= self._next_tree:
            self._tree_dirty = False
            self._next_tree = s.t + self._period_s
            self.robot.publish_tree(self.tree_message(s))

    def on_end(self, end: MissionEnd) -> None:
        self.robot.set_mission_status({"outcome": end.outcome, "reason": end.reason})

    # --- messages -----------------------------------------------------------------------
    def tree_message(self, s: TickSnapshot) -> dict[str, Any]:
        tree = self._tree
        tip = None if s.tip is None else tree[s.tip].name
        return {
            "tip": tip,
            "nodes": [
                {
                    "uid": n.uid,
                    "name": tree[n.uid].name,
                    "parent": tree[n.uid].parent,
                    "status": n.status,
                    "feedback": n.feedback,
                }
                for n in s.nodes
            ],
        }

    def _keyframe(self, e: KeyframeAdded) -> None:
        if e.cloud_base is None or not len(e.cloud_base):
            return
        pts = downsample_cloud(e.cloud_base, self._voxel_m, e.cloud_voxel_m)
        pts_map = transform_points(e.T_map_base.as_matrix3d(), pts)
        self._publish(
            "keyframes",
            xyz_to_pointcloud2(pts_map, self.rc.map_frame, self._ros_time(e.stamp_s)),
        )

    def _consistency(self, e: ConsistencyChecked) -> None:
        if "consistency" not in self._pub:
            return
        self._publish("consistency", consistency_markers(e, self.rc.map_frame, self._stamp))


def consistency_markers(e: ConsistencyChecked, frame_id: str, stamp_s: float) -> Any:
    """``visualization_msgs/MarkerArray`` of a check: DELETEALL, then the path tested (LINE_STRIP,
    green consistent / red not), the flagged scans' endpoints (POINTS, red) and viewpoints
    (SPHERE_LIST, red), and the verdict (TEXT_VIEW_FACING above the path's start)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    r = e.record
    ok = bool(r.consistent)
    rgb = (0.15, 0.75, 0.25) if ok else (0.9, 0.1, 0.1)

    def marker(ns: str, kind: int, scale: float) -> Any:
        m = Marker()
        set_header(m.header, frame_id, stamp_s)
        m.ns, m.id, m.type, m.action = ns, 0, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = scale
        m.color.r, m.color.g, m.color.b, m.color.a = (*rgb, 1.0)
        return m

    def points(xy: np.ndarray, z: float) -> list[Any]:
        return [Point(x=float(x), y=float(y), z=z) for x, y in np.asarray(xy).reshape(-1, 2)]

    clear = Marker()
    set_header(clear.header, frame_id, stamp_s)
    clear.action = Marker.DELETEALL
    out = [clear]
    if e.path_xy is not None and len(e.path_xy) >= 2:
        path = marker("path_tested", Marker.LINE_STRIP, 0.06)
        path.points = points(e.path_xy, 0.05)
        out.append(path)
    if e.flagged:
        hits = marker("flagged_scans", Marker.POINTS, 0.05)
        hits.points = points(np.vstack([f.points_map for f in e.flagged]), 0.1)
        views = marker("flagged_viewpoints", Marker.SPHERE_LIST, 0.25)
        views.points = points(np.array([[f.T_map_base.x, f.T_map_base.y] for f in e.flagged]), 0.1)
        out += [hits, views]
    text = marker("verdict", Marker.TEXT_VIEW_FACING, 0.4)
    where = e.path_xy[0] if e.path_xy is not None and len(e.path_xy) else (0.0, 0.0)
    text.pose.position.x, text.pose.position.y, text.pose.position.z = (
        float(where[0]),
        float(where[1]),
        1.0,
    )
    text.text = (
        f"{'consistent' if ok else 'INCONSISTENT'}: {r.scans} scans, "
        f"{r.pairs_failed}/{r.pairs_tested} pairs failed, {len(r.inconsistent_scans)} flagged"
    )
    out.append(text)
    msg = MarkerArray()
    msg.markers = out
    return msg
