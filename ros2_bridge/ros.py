"""The bridge's ROS 2 side: the only module of the project that imports rclpy.

:class:`RosSide` owns an rclpy context (its own domain), one node ``cobra_bridge`` and an
executor spinning in a daemon thread. It publishes ``visualization_msgs/MarkerArray`` on
the markers topic and ``std_msgs/String`` task events, and hands what ROS 2 sends (JSON
tasks on the tasks topic, ``geometry_msgs/PoseStamped`` goals on ``/<robot>/goal_pose``)
to callbacks, which run on the executor's thread (the bridge posts them to its loop).

Markers are published reliable and transient-local (an RViz started late gets the last
array); each array starts with a ``DELETEALL``, so markers of robots that left go.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

import rclpy
from geometry_msgs.msg import Point, PoseStamped
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from ros2_bridge.scene import MarkerSpec

KINDS = {
    "line_list": Marker.LINE_LIST,
    "line_strip": Marker.LINE_STRIP,
    "cylinder": Marker.CYLINDER,
    "points": Marker.POINTS,
    "text": Marker.TEXT_VIEW_FACING,
}
LATCHED = QoSProfile(  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
SPIN_S = 0.05
"""The executor's longest wait (s)."""
EVENTS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)  # type: ignore[no-untyped-call]


def to_marker(spec: MarkerSpec, frame: str, stamp: object) -> Marker:
    """One ``visualization_msgs/Marker`` from a :class:`MarkerSpec`."""
    m = Marker()
    m.header.frame_id = frame
    m.header.stamp = stamp
    m.ns, m.id, m.type, m.action = spec.ns, spec.id, KINDS[spec.kind], Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.x, spec.y, spec.z
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = spec.scale
    m.color = ColorRGBA(r=spec.color[0], g=spec.color[1], b=spec.color[2], a=spec.color[3])
    m.points = [Point(x=x, y=y, z=0.0) for x, y in spec.points]
    m.text = spec.text
    return m


class RosSide:
    """The bridge's rclpy node, spinning in its own thread (see the module docstring)."""

    def __init__(
        self,
        frame: str,
        markers_topic: str,
        tasks_topic: str,
        events_topic: str,
        on_task: Callable[[str], None],
        on_goal: Callable[[str, str, float, float], None],
        domain_id: int | None = None,
    ) -> None:
        self.frame = frame
        self.on_goal = on_goal
        self.context = Context()
        if domain_id is None:
            domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("cobra_bridge", context=self.context)
        self._markers = self.node.create_publisher(MarkerArray, markers_topic, LATCHED)
        self._events = self.node.create_publisher(String, events_topic, EVENTS)

        def task(msg: String) -> None:
            on_task(msg.data)

        self.node.create_subscription(String, tasks_topic, task, EVENTS)
        self._goals: set[str] = set()
        self._stopping = False
        self._made: dict[int, tuple[MarkerSpec, Marker]] = {}  # the roadmap: built once
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="ros2-bridge", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # short waits: while the executor waits it holds the node, and creating a goal
        # subscription from the bridge's loop (watch_goals) would wait for a message
        try:
            while self.context.ok() and not self._stopping:
                self._executor.spin_once(timeout_sec=SPIN_S)
        except ExternalShutdownException:
            pass

    def watch_goals(self, robot: str) -> None:
        """Take ``geometry_msgs/PoseStamped`` goals on ``/<robot>/goal_pose`` (once)."""
        if robot in self._goals:
            return
        self._goals.add(robot)

        def cb(msg: PoseStamped) -> None:
            self.on_goal(robot, msg.header.frame_id, msg.pose.position.x, msg.pose.position.y)

        self.node.create_subscription(PoseStamped, f"/{robot}/goal_pose", cb, EVENTS)

    def publish_markers(self, specs: list[MarkerSpec]) -> int:
        """Publish one MarkerArray (a DELETEALL, then ``specs``); returns its marker count."""
        stamp = self.node.get_clock().now().to_msg()
        clear = Marker(action=Marker.DELETEALL)
        clear.header.frame_id = self.frame
        arr = MarkerArray(markers=[clear, *(self._marker(s, stamp) for s in specs)])
        self._markers.publish(arr)
        return len(arr.markers)

    def _marker(self, spec: MarkerSpec, stamp: object) -> Marker:
        """The marker of ``spec``; a static one (the roadmap: the scene hands out the same
        spec object every time) is converted once and only restamped."""
        if spec.ns != "roadmap":
            return to_marker(spec, self.frame, stamp)
        made = self._made.get(id(spec))
        if made is None or made[0] is not spec:
            made = self._made[id(spec)] = (spec, to_marker(spec, self.frame, stamp))
        made[1].header.stamp = stamp
        return made[1]

    def publish_event(self, text: str) -> None:
        """Publish one task event (JSON text)."""
        self._events.publish(String(data=text))

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down."""
        self._stopping = True
        self._thread.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()  # type: ignore[no-untyped-call]
        if self.context.ok():
            rclpy.shutdown(context=self.context)
