"""``cobra ros2 bridge`` against a live fleet (5 agents over Zenoh, a world) and an
independent rclpy node: markers arrive on ``/cobra/markers``; a JSON task on
``/cobra/tasks`` and a goal pose on ``/r1/goal_pose`` are done, their events come back
on ``/cobra/task_events``; bad input is refused with a reason. DDS stays on this host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a random domain. Skipped without rclpy.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("visualization_msgs.msg")

import rclpy  # noqa: E402
from fleetutil import ROOT, STARTS, Fleet, fleet_fixture  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from planner.envjson import load_environment  # noqa: E402

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


class Client:
    """A ROS 2 user of the bridge: records markers and events, sends tasks and goals."""

    def __init__(self, domain: int) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node("bridge_test_client", context=self.ctx)
        self.lock = threading.Lock()
        self.arrays: list[MarkerArray] = []
        self.events: list[dict[str, Any]] = []
        self.node.create_subscription(MarkerArray, "/cobra/markers", self._on_markers, LATCHED)
        self.node.create_subscription(String, "/cobra/task_events", self._on_event, RELIABLE)
        self.tasks = self.node.create_publisher(String, "/cobra/tasks", RELIABLE)
        self.goal = self.node.create_publisher(PoseStamped, "/r1/goal_pose", RELIABLE)
        self.stopping = False
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while not self.stopping and self.ctx.ok():
                self.ex.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass

    def _on_markers(self, msg: MarkerArray) -> None:
        with self.lock:
            self.arrays.append(msg)

    def _on_event(self, msg: String) -> None:
        with self.lock:
            self.events.append(json.loads(msg.data))

    def wait(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        end = time.time() + timeout
        while time.time() < end:
            with self.lock:
                got = pred()
            if got:
                return got
            time.sleep(0.1)
        with self.lock:
            seen = [(e.get("robot"), e.get("kind"), e.get("task_id")) for e in self.events]
            last = [(m.ns, m.type) for m in self.arrays[-1].markers] if self.arrays else None
        raise AssertionError(
            f"no {what} within {timeout:g} s; events seen: {seen}; {len(self.arrays)} marker "
            f"arrays, the last: {last}"
        )

    def event(self, pred: Callable[[dict[str, Any]], bool], timeout: float, what: str) -> Any:
        return self.wait(lambda: next((e for e in self.events if pred(e)), None), timeout, what)

    def close(self) -> None:
        self.stopping = True
        self.thread.join(timeout=5.0)
        self.ex.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture(scope="module")
def ros(fleet: Fleet, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    """The bridge (``python -m cobra_cli ros2 bridge``) and a ROS 2 client, one domain."""
    domain = random.randint(1, 200)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    log = tmp_path_factory.mktemp("bridge") / "bridge.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "cobra_cli", "ros2", "bridge", "--connect", fleet.connect,
             "--fleet", fleet.fleet, "--env", "warehouse", "--domain-id", str(domain),
             "--rate", "5"],
            cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
            env=os.environ | {"PYTHONPATH": str(ROOT)},
        )  # fmt: skip
    client = Client(domain)
    try:
        yield client
    finally:
        client.close()
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        text = log.read_text()
        assert code == 0, text[-2000:]
        assert "marker arrays" in text and "0 bad payloads" in text, text[-2000:]


def _cylinders(arr: MarkerArray, ns: str) -> dict[int, Marker]:
    return {m.id: m for m in arr.markers if m.ns == ns and m.type == Marker.CYLINDER}


def test_markers_show_roadmap_and_every_robot(ros: Client) -> None:
    env = load_environment("warehouse")
    arr = ros.wait(
        lambda: next((a for a in reversed(ros.arrays) if len(_cylinders(a, "robots")) == 5), None),
        60, "marker array with 5 robots",
    )  # fmt: skip
    assert arr.markers[0].action == Marker.DELETEALL
    roadmap = [m for m in arr.markers if m.ns == "roadmap"]
    lines = next(m for m in roadmap if m.type == Marker.LINE_LIST)
    assert len(lines.points) == 2 * env.roadmap.n_edges
    ends = next(m for m in roadmap if m.type == Marker.POINTS)
    assert len(ends.points) == len(env.endpoints)
    assert {m.header.frame_id for m in arr.markers} == {"map"}
    # every robot stands at its start (nobody has a task yet), as wide as its body
    at = sorted((round(m.pose.position.x, 2), round(m.pose.position.y, 2))
                for m in _cylinders(arr, "robots").values())  # fmt: skip
    starts = sorted((round(x, 2), round(y, 2))
                    for x, y in (env.endpoint_position(e) for e in STARTS.values()))  # fmt: skip
    assert at == starts
    assert {round(m.scale.x, 3) for m in _cylinders(arr, "robots").values()} == {
        round(2 * env.robot.radius, 3)
    }
    labels = sorted(m.text for m in arr.markers if m.ns == "labels")
    assert labels == sorted(STARTS)


def test_json_task_and_goal_pose_are_done(ros: Client) -> None:
    env = load_environment("warehouse")
    # the JSON task: r0 to E10; the goal pose: r1 to 0.3 m off E30 (snapped to E30)
    msg = String(data=json.dumps({"robot": "r0", "goal": "E10", "task_id": "ros-1"}))
    ros.wait(lambda: ros.tasks.get_subscription_count() > 0, 30, "bridge on /cobra/tasks")
    ros.tasks.publish(msg)
    x, y = env.endpoint_position("E30")
    pose = PoseStamped()
    pose.header.frame_id = "map"
    pose.pose.position.x, pose.pose.position.y = x + 0.3, y - 0.1
    pose.pose.orientation.w = 1.0
    ros.wait(lambda: ros.goal.get_subscription_count() > 0, 30, "bridge on /r1/goal_pose")
    ros.goal.publish(pose)
    acc = ros.event(lambda e: e["task_id"] == "ros-1" and e["kind"] == "accepted", 30, "accepted")
    assert acc["robot"] == "r0" and acc["goal"] == "E10"
    ros.event(lambda e: e["task_id"] == "ros-1" and e["kind"] == "planned", 60, "planned")
    ros.event(lambda e: e["task_id"] == "ros-1" and e["kind"] == "arrived", 120, "arrived")
    g = ros.event(lambda e: e["robot"] == "r1" and e["kind"] == "accepted", 30, "r1 accepted")
    assert g["goal"] == "E30" and g["task_id"].startswith("r1-ros-")
    ros.event(lambda e: e["task_id"] == g["task_id"] and e["kind"] == "arrived", 120, "r1 done")
    # while r1 drove, a goal marker and a path were drawn for it at some point
    # (the arrays are kept from the start)
    with ros.lock:
        goals = [m for a in ros.arrays for m in a.markers if m.ns == "goals"]
        paths = [m for a in ros.arrays for m in a.markers if m.ns == "paths"]
    assert any(abs(m.pose.position.x - x) < 1e-6 and abs(m.pose.position.y - y) < 1e-6
               for m in goals)  # fmt: skip
    assert paths and all(len(m.points) >= 2 for m in paths)


def test_bad_input_is_refused_with_a_reason(ros: Client) -> None:
    ros.wait(lambda: ros.tasks.get_subscription_count() > 0, 30, "bridge on /cobra/tasks")
    ros.tasks.publish(String(data="{not json"))
    e = ros.event(lambda e: e["kind"] == "rejected" and "malformed JSON" in e.get("reason", ""),
                  20, "rejection of bad JSON")  # fmt: skip
    assert e["robot"] == "-"
    ros.tasks.publish(String(data=json.dumps({"robot": "r2", "goal": "NOPE", "task_id": "ros-x"})))
    e = ros.event(lambda e: e.get("task_id") == "ros-x", 20, "the robot's answer")
    assert e["kind"] == "rejected" and e["robot"] == "r2" and "NOPE" in e["reason"], e
    ros.tasks.publish(String(data=json.dumps({"robot": "r99", "goal": "E5", "task_id": "ros-y"})))
    e = ros.event(lambda e: e.get("task_id") == "ros-y", 20, "no such robot")
    assert e["kind"] == "rejected" and "did not answer" in e["reason"], e
    far = PoseStamped()
    far.header.frame_id = "map"
    far.pose.position.x = far.pose.position.y = -1000.0
    ros.goal.publish(far)
    e = ros.event(lambda e: e["robot"] == "r1" and "from the nearest endpoint" in
                  e.get("reason", ""), 20, "far goal refused")  # fmt: skip
    odom = PoseStamped()
    odom.header.frame_id = "odom"
    ros.goal.publish(odom)
    ros.event(lambda e: e["robot"] == "r1" and "frame 'odom'" in e.get("reason", ""), 20,
              "goal in another frame refused")  # fmt: skip
