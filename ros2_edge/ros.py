"""rclpy, once per process: the environment, a node spinning in its own thread, messages.

ROS 2 Jazzy from the registry's wheels (the ``[ros2]`` extra) needs no sourced setup
script: the wheels' bootstrapper sets the library path when Python starts. What a fleet on
one machine needs is set by :func:`local_ros_env` (its launcher and the tests use it): DDS
discovery on this machine only and a ROS domain of its own, so parallel fleets do not hear
each other.

Conventions (REP 103/105): SI units, poses in frame ``map``, a robot's topics under its
namespace ``/<robot>``; stamps are Unix time (fleet time is Unix time minus the fleet's
epoch: ROS bodies run at ``--speed 1``).
"""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Callable
from typing import Any

FRAME = "map"
"""The frame of every pose we publish or read (REP 105)."""

DOMAIN_IDS = (1, 101)
"""The ROS domain ids a local fleet draws from (inclusive; 0 is everybody's default)."""


def missing() -> str | None:
    """Why ROS 2 cannot be used here (None: rclpy and the messages import)."""
    try:
        import geometry_msgs.msg  # noqa: F401
        import nav_msgs.msg  # noqa: F401
        import rclpy  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the install
        return f"ROS 2 is not installed ({exc}); pip install '.[ros2]'"
    return None


def local_ros_env(domain: int | None = None) -> dict[str, str]:
    """Environment for the ROS 2 processes of one fleet on this machine: discovery on
    localhost only, and domain ``domain`` (None: a random one of :data:`DOMAIN_IDS`)."""
    d = random.randint(*DOMAIN_IDS) if domain is None else domain
    return {
        "ROS_DOMAIN_ID": str(d),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }


def stamp(t: float) -> Any:
    """A ``builtin_interfaces/Time`` for Unix time ``t``."""
    from builtin_interfaces.msg import Time

    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=min(999_999_999, int(round((t - sec) * 1e9))))


def seconds(s: Any) -> float:
    """Unix seconds of a ``builtin_interfaces/Time``."""
    return float(s.sec) + float(s.nanosec) * 1e-9


def yaw_of(q: Any) -> float:
    """Heading (rad) of a quaternion (rotation about z)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose_stamped(t: float, x: float, y: float, yaw: float) -> Any:
    """A ``geometry_msgs/PoseStamped`` in :data:`FRAME`."""
    from geometry_msgs.msg import PoseStamped

    m = PoseStamped()
    m.header.frame_id = FRAME
    m.header.stamp = stamp(t)
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return m


def path_msg(knots: list[tuple[float, float, float]], now: float) -> Any:
    """A ``nav_msgs/Path`` of stamped knots ``(t, x, y)`` (Unix s), header stamped ``now``;
    each pose faces along the path (a wait keeps the heading before it)."""
    from nav_msgs.msg import Path

    m = Path()
    m.header.frame_id = FRAME
    m.header.stamp = stamp(now)
    yaw = 0.0
    for i, (t, x, y) in enumerate(knots):
        for nx, ny in ((k[1], k[2]) for k in knots[i + 1 :]):
            if math.hypot(nx - x, ny - y) > 1e-9:
                yaw = math.atan2(ny - y, nx - x)
                break
        m.poses.append(pose_stamped(t, x, y, yaw))
    return m


def knots_of(path: Any) -> list[tuple[float, float, float]]:
    """The stamped knots ``(t, x, y)`` of a ``nav_msgs/Path``."""
    return [(seconds(p.header.stamp), p.pose.position.x, p.pose.position.y) for p in path.poses]


def latched() -> Any:
    """QoS of what a late subscriber must still get: the last message, reliably."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(  # type: ignore[no-untyped-call]
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def sensor() -> Any:
    """QoS for reading poses: best effort (matches reliable and best-effort publishers)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)  # type: ignore[no-untyped-call]


def lean_node_options() -> dict[str, Any]:
    """``rclpy.create_node`` options for a node that only publishes and subscribes: no
    parameter services (6 services), no ``/rosout`` publisher, no type-description
    service. None of them carries anything of ours; every other participant of the ROS
    domain would keep their endpoints in its discovery data."""
    from rclpy.parameter import Parameter

    return {
        "enable_rosout": False,
        "start_parameter_services": False,
        "parameter_overrides": [Parameter("start_type_description_service", value=False)],  # type: ignore[no-untyped-call]
    }


class Spinner:
    """One rclpy context and node in namespace ``/<namespace>``, spun in a daemon thread;
    callbacks run on that thread (hand work to an asyncio loop yourself). ``lean``: the
    node has none of rclpy's own services (:func:`lean_node_options`)."""

    def __init__(self, name: str, namespace: str = "", lean: bool = True) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        kw = lean_node_options() if lean else {}
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context, **kw)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"ros-{name}", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - the context was shut down under the spin
            pass

    def subscribe(self, kind: Any, topic: str, qos: Any, cb: Callable[[Any], None]) -> Any:
        """A subscription (``cb`` on the spin thread)."""
        return self.node.create_subscription(kind, topic, cb, qos)

    def publisher(self, kind: Any, topic: str, qos: Any) -> Any:
        """A publisher (its ``publish`` may be called from any thread)."""
        return self.node.create_publisher(kind, topic, qos)

    def close(self) -> None:
        """Stop spinning; destroy the node and the context."""
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()  # type: ignore[no-untyped-call]
        finally:
            if self.context.ok():
                self.context.try_shutdown()
        self._thread.join(timeout=2.0)


__all__ = [
    "DOMAIN_IDS",
    "FRAME",
    "Spinner",
    "knots_of",
    "latched",
    "lean_node_options",
    "local_ros_env",
    "missing",
    "path_msg",
    "pose_stamped",
    "seconds",
    "sensor",
    "stamp",
    "yaw_of",
]
