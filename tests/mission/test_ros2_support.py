"""Shared helpers for the ROS 2 tests (no tests here).

`ros_domain` hands out a ROS_DOMAIN_ID nobody else on this machine uses right now: an
exclusive ``flock`` on ``/tmp/ariadne-ros-domain-<id>.lock`` per id, so parallel xdist
workers *and* concurrent pytest sessions of other people never share a domain. Discovery is
loopback-only in every test.
"""

from __future__ import annotations

import fcntl
import itertools
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from perception.geometry import Pose2
from perception.observation import LaserScan, Observation

DOMAIN_RANGE = range(11, 100)  # below 101 keeps DDS ports out of the ephemeral range


def acquire_domain() -> tuple[int, int]:
    """(domain id, open lock fd); raises RuntimeError when all are taken."""
    lock_dir = Path(tempfile.gettempdir())
    start = os.getpid() % len(DOMAIN_RANGE)
    ids = list(DOMAIN_RANGE)
    for k in range(len(ids)):
        d = ids[(start + k) % len(ids)]
        fd = os.open(lock_dir / f"ariadne-ros-domain-{d}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return d, fd
    raise RuntimeError("no free ROS domain id")


def release_domain(fd: int) -> None:
    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)


def domain_lock() -> Iterator[int]:
    """Generator for a fixture: ``yield from domain_lock()`` (see the module docstring)."""
    pytest.importorskip("rclpy")
    d, fd = acquire_domain()
    try:
        yield d
    finally:
        release_domain(fd)


class FakeSim:
    """A tiny lock-step unicycle with a ring of walls (radius 3 m) for node tests."""

    def __init__(self, scan_every: int = 2, cloud_every: int = 10) -> None:
        self.t = 0.0
        self.pose = Pose2()
        self.v = self.w = 0.0
        self.k = 0
        self.collisions = 0
        self.scan_every, self.cloud_every = scan_every, cloud_every

    def command(self, v: float, w: float) -> None:
        self.v, self.w = v, w

    def stop(self) -> None:
        self.v = self.w = 0.0

    def step(self, dt: float) -> None:
        self.pose = self.pose @ Pose2(self.v * dt, 0.0, self.w * dt)
        self.t += dt
        self.k += 1

    def ground_truth(self) -> Pose2:
        return self.pose

    def read(self) -> Observation:
        a = np.linspace(-math.pi, math.pi, 360, endpoint=False)
        scan = LaserScan(a, np.full(360, 3.0), 0.1, 8.0) if self.k % self.scan_every == 0 else None
        cloud = None
        if self.k % self.cloud_every == 0:
            b = np.linspace(-0.7, 0.7, 50)
            cloud = np.column_stack([3 * np.cos(b), 3 * np.sin(b), np.full(50, 0.4)])
        return Observation(self.t, self.pose, cloud, scan)

    def close(self) -> None:
        pass


class TopicMonitor:
    """Counts messages (receive times) on topics; best-effort subscriptions match any publisher.

    :param topics: topic -> message class.
    """

    def __init__(self, ros2_config: object, topics: dict[str, type], name: str = "monitor") -> None:
        import threading
        import time

        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from mission.hardware.ros2_session import Ros2Session

        self._time = time.monotonic
        self._lock = threading.Lock()
        self.session = Ros2Session(ros2_config, name)  # type: ignore[arg-type]
        self.times: dict[str, list[float]] = {t: [] for t in topics}
        self.last: dict[str, object] = {}
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic, cls in topics.items():
            self.session.node.create_subscription(cls, topic, self._callback(topic), qos)

    def _callback(self, topic: str):
        def on_msg(msg: object) -> None:
            with self._lock:
                self.times[topic].append(self._time())
                self.last[topic] = msg

        return on_msg

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {t: len(v) for t, v in self.times.items()}

    def max_gap_s(self, topic: str, t0: float, t1: float) -> float:
        """Longest interval without a message on ``topic`` within [t0, t1] (monotonic s)."""
        with self._lock:
            ts = [t for t in self.times[topic] if t0 <= t <= t1]
        if not ts:
            return t1 - t0
        edges = [t0, *ts, t1]
        return max(b - a for a, b in itertools.pairwise(edges))

    def close(self) -> None:
        self.session.close()
