"""One rclpy context + node + executor thread, shared by `Ros2Robot` and the sim node.

Each session owns its own ``rclpy`` `Context` (so two sessions with different domain ids can
live in one process, as the tests do) and spins its node in a daemon thread: subscriptions,
the watchdog timer and the status timer all run there, independent of the executive's tick.

The ROS wheels from PyPI need no sourced workspace: the ``ros_wheels_bootstrapper`` ``.pth``
file re-executes the venv's interpreter with ``LD_LIBRARY_PATH`` set, and the ament index
lives in the venv. What remains is chosen here before ``rclpy.init``: the RMW
implementation (``RMW_IMPLEMENTATION``, only if unset), the domain id and loopback-only
discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from typing import Any

from mission.config import Ros2Config
from mission.errors import RobotError

log = logging.getLogger(__name__)


def prepare_ros_environment(config: Ros2Config) -> None:
    """Set the environment rclpy reads at ``init`` (RMW choice, discovery range)."""
    os.environ.setdefault("RMW_IMPLEMENTATION", config.rmw_implementation)
    if config.localhost_only:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        # The pre-Jazzy spelling; rmw warns if both are set, so drop the old one.
        os.environ.pop("ROS_LOCALHOST_ONLY", None)


def resolve_domain_id(config: Ros2Config) -> int:
    """``config.domain_id``, else ``ROS_DOMAIN_ID`` from the environment, else 0."""
    if config.domain_id is not None:
        return config.domain_id
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    try:
        value = int(raw)
    except ValueError:
        raise RobotError(f"ROS_DOMAIN_ID={raw!r}: not an integer") from None
    if not 0 <= value <= 232:
        raise RobotError(f"ROS_DOMAIN_ID={value}: must be in 0..232")
    return value


@dataclass(frozen=True, slots=True)
class QosProfiles:
    """The three QoS profiles Ariadne's nodes use (rclpy ``QoSProfile`` objects).

    :param reliable: reliable, keep-last ``depth``: commands, e-stop, simulator status.
    :param latched: reliable, depth 1, transient-local: the last message reaches a late
        subscriber (tree and status topics).
    :param sensor: ``sensor_qos``: ROS's ``sensor_data`` (best effort: matches reliable and
        best-effort publishers alike) or ``reliable``.
    """

    reliable: Any
    latched: Any
    sensor: Any


def qos_profiles(
    config: Ros2Config, depth: int | None = None, latched_depth: int = 1
) -> QosProfiles:
    """The profiles for ``config`` (``depth`` default: ``qos_depth``; ``latched_depth`` for
    a subscriber that collects the latched messages of several publishers, e.g.
    /tf_static). Imports rclpy."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    reliable = QoSProfile(
        depth=config.qos_depth if depth is None else depth,
        reliability=ReliabilityPolicy.RELIABLE,
    )
    latched = QoSProfile(
        depth=latched_depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    sensor = qos_profile_sensor_data if config.sensor_qos == "sensor_data" else reliable
    return QosProfiles(reliable, latched, sensor)


def import_rclpy() -> Any:
    """Import rclpy or raise a one-line `RobotError` saying how to install it."""
    try:
        import rclpy
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise RobotError(
            f"the ROS 2 backend needs rclpy ({exc}); install the extra: pip install 'ariadne-homing[ros2]'"
        ) from None
    return rclpy


class Ros2Session:
    """A started rclpy context with one node spinning in a background thread.

    :param config: the ``ros2`` configuration section (domain, discovery, sim time).
    :param node_name: ROS node name.
    """

    def __init__(self, config: Ros2Config, node_name: str) -> None:
        prepare_ros_environment(config)
        rclpy = import_rclpy()
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        self.domain_id = resolve_domain_id(config)
        self.context = Context()
        try:
            # No rclpy signal handlers: Ctrl-C stays a KeyboardInterrupt the CLI handles,
            # and closing the session publishes the final zero velocity.
            rclpy.init(
                context=self.context,
                domain_id=self.domain_id,
                signal_handler_options=SignalHandlerOptions.NO,
            )
        except Exception as exc:  # rclpy raises RCLError and friends
            raise RobotError(f"rclpy.init failed (domain {self.domain_id}): {exc}") from None
        self.node = rclpy.create_node(
            node_name,
            namespace=config.namespace or None,
            context=self.context,
            parameter_overrides=[Parameter("use_sim_time", value=bool(config.use_sim_time))],
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._closed = False
        self._thread = threading.Thread(target=self._spin, name=f"{node_name}-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok() and not self._closed:
                self.executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass
        except Exception:  # pragma: no cover - keep a dying spin thread visible
            if not self._closed:
                log.exception("ROS 2 executor thread failed")

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and not self._closed

    def now_s(self) -> float:
        """ROS time of the node's clock (wall, or /clock with use_sim_time), seconds."""
        return float(self.node.get_clock().now().nanoseconds) * 1e-9

    def close(self) -> None:
        """Stop spinning, destroy the node and shut the context down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._thread.join(timeout=2.0)
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()
