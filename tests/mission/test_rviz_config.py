"""rviz/ariadne.rviz shows what the mission publishes, with QoS that matches the publishers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from mission.config import AriadneConfig

RVIZ = Path(__file__).resolve().parents[2] / "rviz" / "ariadne.rviz"


def _displays(node: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for d in node:
        out.append(d)
        out.extend(_displays(d.get("Displays", [])))
    return out


def test_rviz_config_shows_every_output() -> None:
    config = yaml.safe_load(RVIZ.read_text())
    manager = config["Visualization Manager"]
    rc = AriadneConfig().ros2
    assert manager["Global Options"]["Fixed Frame"] == rc.map_frame
    displays = _displays(manager["Displays"])
    by_topic = {d["Topic"]["Value"]: d for d in displays if "Topic" in d}
    classes = {d["Class"] for d in displays}
    assert "rviz_default_plugins/TF" in classes
    expected = {
        rc.map_topic: ("rviz_default_plugins/Map", "Transient Local"),
        rc.plan_topic: ("rviz_default_plugins/Path", "Transient Local"),
        rc.rewind_path_topic: ("rviz_default_plugins/Path", "Transient Local"),
        rc.rewind_path_topic + "/corrected": ("rviz_default_plugins/Path", "Transient Local"),
        rc.keyframes_topic: ("rviz_default_plugins/PointCloud2", "Volatile"),
        rc.consistency_topic: ("rviz_default_plugins/MarkerArray", "Transient Local"),
        rc.scan_topic: ("rviz_default_plugins/LaserScan", "Volatile"),
        rc.cloud_topic: ("rviz_default_plugins/PointCloud2", "Volatile"),
        rc.odom_topic: ("rviz_default_plugins/Odometry", "Volatile"),
    }
    for topic, (cls, durability) in expected.items():
        assert topic in by_topic, f"{topic} not shown"
        d = by_topic[topic]
        assert d["Class"] == cls, (topic, d["Class"])
        # a transient-local subscriber gets the latched last message; it still matches a
        # volatile publisher, but a volatile one would miss what was sent before it joined
        assert d["Topic"]["Durability Policy"] == durability, topic
        # the mission's outputs are reliable; a best-effort display would drop big maps
        if topic not in (rc.scan_topic, rc.cloud_topic, rc.odom_topic):
            assert d["Topic"]["Reliability Policy"] == "Reliable", topic
    # the keyframe clouds accumulate (each message is one keyframe)
    assert by_topic[rc.keyframes_topic]["Decay Time"] >= 600
