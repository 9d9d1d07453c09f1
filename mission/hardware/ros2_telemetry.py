"""The mission on ROS 2: the executive's telemetry published for RViz, Foxglove and scripts.

An observer of `mission.telemetry` (it never reads the tree or the blackboard): with
``--robot ros2`` the runner attaches it to the `Ros2Robot` driving the mission.

- ``ros2.status_topic`` std_msgs/String JSON: the robot's state (watchdog, data ages, e-stop)
  with the mission's fields under ``"mission"`` (phase, homing mode, distance home, checks);
- ``ros2.tree_topic`` std_msgs/String JSON: ``{"tip": name, "nodes": [{"uid", "name",
  "parent", "status", "feedback"}, ...]}`` when a status changes (at most ``status_rate_hz``
  for feedback-only changes).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from mission.telemetry import (
    BaseObserver,
    MissionStart,
    StatusChanged,
    TelemetryEvent,
    TickSnapshot,
)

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

    :param robot: the `mission.hardware.ros2.Ros2Robot` (its node, topics and frames).
    """

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        rc = robot.config.ros2
        self._period_s = 1.0 / float(rc.status_rate_hz)
        self._tree: tuple[Any, ...] = ()
        self._tree_dirty = True
        self._next_status = -math.inf
        self._next_tree = -math.inf

    def on_start(self, start: MissionStart) -> None:
        self._tree = start.tree

    def on_event(self, event: TelemetryEvent) -> None:
        if isinstance(event, StatusChanged):
            self._tree_dirty = True

    def on_tick(self, s: TickSnapshot) -> None:
        if s.t >= self._next_status:
            self._next_status = s.t + self._period_s
            self.robot.set_mission_status(mission_status(s))
        if self._tree_dirty or s.t >= self._next_tree:
            self._tree_dirty = False
            self._next_tree = s.t + self._period_s
            self.robot.publish_tree(self.tree_message(s))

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

    def on_end(self, end: Any) -> None:
        self.robot.set_mission_status({"outcome": end.outcome, "reason": end.reason})
