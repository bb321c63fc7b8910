"""The ROS 2 bridge without ROS 2 or Zenoh: the scene's markers from fleet payloads, JSON
tasks, goal snapping, and the bridge's task path with a fake bus and a fake ROS side."""

from __future__ import annotations

import asyncio
import json

import pytest

from fleet.messages import Event, Poses, TrajectoryMsg
from fleet.wire import pack, to_json
from planner.envjson import load_environment
from ros2_bridge.bridge import Bridge
from ros2_bridge.config import BridgeConfig
from ros2_bridge.scene import FleetScene, MarkerSpec, parse_task, rgba


def _traj(robot: str, knots: list[tuple[float, float, float]], t: float = 0.0) -> bytes:
    return pack(TrajectoryMsg(robot=robot, t_commit=t, departure=knots[0][0], radius=0.4,
                              knots=knots))  # fmt: skip


def _ns(specs: list[MarkerSpec], ns: str) -> list[MarkerSpec]:
    return [s for s in specs if s.ns == ns]


def test_parse_task() -> None:
    robot, task = parse_task('{"robot": "r3", "goal": "E17", "deadline_s": 30}')
    assert (robot, task.goal, task.deadline_s, task.if_busy) == ("r3", "E17", 30.0, "wait")
    for text, why in [
        ("{oops", "malformed JSON"),
        ("[1]", "JSON object"),
        ('{"goal": "E1"}', '"robot"'),
        ('{"robot": "a/b", "goal": "E1"}', "robot name"),
        ('{"robot": "r1", "goal": "E1", "speed": 3}', "speed"),
        ('{"robot": "r1", "goal": ""}', "goal"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_task(text)


def test_markers_follow_poses_trajectories_and_goals() -> None:
    env = load_environment("warehouse")
    s = FleetScene(env)
    rm = _ns(s.markers(), "roadmap")
    assert [m.kind for m in rm] == ["line_list", "points"]
    assert len(rm[0].points) == 2 * env.roadmap.n_edges and len(rm[1].points) == len(env.endpoints)
    e3 = env.endpoint_position("E3")
    s.on_event("k", to_json(Event(robot="r2", kind="joined", t=1.0, goal="E3")))
    (cyl,) = _ns(s.markers(), "robots")
    assert (cyl.x, cyl.y, cyl.scale[0]) == (e3[0], e3[1], 2 * env.robot.radius)
    s.on_event("k", to_json(Event(robot="r2", kind="accepted", t=2.0, goal="E4", task_id="a")))
    e4 = env.endpoint_position("E4")
    (goal,) = _ns(s.markers(), "goals")
    assert (goal.x, goal.y) == e4
    # a trajectory from E3 to E4 over [10, 20]; the scene's time is the newest seen
    s.on_trajectory("k", _traj("r2", [(10.0, *e3), (20.0, *e4)], t=5.0))
    s.on_poses("k", pack(Poses(t=15.0, poses={"r2": (1.0, 2.0)})))
    m = s.markers()
    (cyl,) = _ns(m, "robots")
    assert (cyl.x, cyl.y, cyl.scale[0]) == (1.0, 2.0, 0.8)  # the pose, the message's radius
    (path,) = _ns(m, "paths")
    assert path.points == ((1.0, 2.0), e4)
    assert _ns(m, "labels")[0].text == "r2" and cyl.color == rgba("#1f77b4")
    s.on_event("k", to_json(Event(robot="r2", kind="arrived", t=21.0, goal="E4", task_id="a")))
    s.on_poses("k", pack(Poses(t=21.0, poses={"r2": e4})))
    m = s.markers()
    assert _ns(m, "goals") == [] and _ns(m, "paths") == []
    s.on_poses("k", b"\x00junk")
    s.on_trajectory("k", b"{}")
    s.on_event("k", b"[]")
    assert s.bad == 3


def test_without_poses_a_robot_is_where_its_trajectory_says() -> None:
    s = FleetScene(None)
    s.on_trajectory("k", _traj("r1", [(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)], t=0.0))
    s.on_progress("k", pack(_progress("r1", 5.0)))
    (cyl,) = _ns(s.markers(), "robots")
    assert (cyl.x, cyl.y) == (5.0, 0.0)
    assert _ns(s.markers(), "roadmap") == []
    with pytest.raises(ValueError, match="no environment"):
        s.snap(0.0, 0.0)


def _progress(robot: str, t: float):
    from fleet.messages import Progress

    return Progress(robot=robot, t=t, left=0)


def test_snap_picks_the_nearest_endpoint() -> None:
    env = load_environment("warehouse")
    s = FleetScene(env)
    x, y = env.endpoint_position("E12")
    assert s.snap(x + 0.2, y - 0.1)[0] == "E12"
    assert s.snap(x + 0.2, y - 0.1)[1] == pytest.approx((0.2**2 + 0.1**2) ** 0.5)


class FakeBus:
    """Answers task queries like a robot would, or not at all (robot r9)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, dict]] = []

    async def get(self, key: str, payload: bytes, timeout: float, first: bool) -> list[bytes]:
        self.sent.append((key, json.loads(payload)))
        return [] if "/r9/" in key else [b'{"accepted": true}']


class FakeRos:
    def __init__(self) -> None:
        self.events: list[dict] = []
        self.watched: list[str] = []
        self.arrays: list[list[MarkerSpec]] = []

    def publish_markers(self, specs: list[MarkerSpec]) -> int:
        self.arrays.append(specs)
        return len(specs)

    def publish_event(self, text: str) -> None:
        self.events.append(json.loads(text))

    def watch_goals(self, robot: str) -> None:
        self.watched.append(robot)


async def test_bridge_sends_tasks_and_forwards_only_their_events() -> None:
    env = load_environment("warehouse")
    bus, ros = FakeBus(), FakeRos()
    b = Bridge(BridgeConfig(fleet="f1", snap=1.0), bus, env)
    b.ros = ros
    b.on_ros_task('{"robot": "r1", "goal": "E5", "task_id": "t1"}')
    x, y = env.endpoint_position("E7")
    b.on_ros_goal("r2", "map", x + 0.5, y)
    b.on_ros_goal("r2", "odom", x, y)
    b.on_ros_goal("r2", "map", x + 50.0, y + 50.0)
    b.on_ros_task('{"robot": "r9", "goal": "E5", "task_id": "t9"}')
    b.on_ros_task("nope")
    await asyncio.sleep(0.05)
    assert [k for k, _ in bus.sent] == [f"cobra/f1/robots/{r}/task/operator"
                                        for r in ("r1", "r2", "r9")]  # fmt: skip
    assert bus.sent[0][1] == {"goal": "E5", "task_id": "t1", "if_busy": "wait"}
    goal_task = bus.sent[1][1]
    assert goal_task["goal"] == "E7" and goal_task["task_id"].startswith("r2-ros-")
    reasons = [e["reason"] for e in ros.events]
    assert all(e["kind"] == "rejected" for e in ros.events)
    assert any("frame 'odom'" in r for r in reasons)
    assert any("from the nearest endpoint" in r for r in reasons)
    assert any("r9 did not answer" in r for r in reasons)
    assert any("malformed JSON" in r for r in reasons)
    ros.events.clear()
    # the robots' events: only those of tasks sent through the bridge go out
    b.on_event("k", to_json(Event(robot="r1", kind="accepted", t=1.0, task_id="t1", goal="E5")))
    b.on_event("k", to_json(Event(robot="r3", kind="accepted", t=1.0, task_id="other")))
    b.on_event("k", to_json(Event(robot="r1", kind="arrived", t=9.0, task_id="t1", goal="E5")))
    b.on_event("k", to_json(Event(robot="r1", kind="arrived", t=9.5, task_id="t1", goal="E5")))
    assert [(e["task_id"], e["kind"]) for e in ros.events] == [
        ("t1", "accepted"),
        ("t1", "arrived"),
    ]
    assert b.tick() == len(ros.arrays[0]) and "r1" in ros.watched and "r3" in ros.watched
