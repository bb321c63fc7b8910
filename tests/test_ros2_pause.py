"""A paused robot's ROS 2 body (ros2_edge/body.py, issue 29): its allowed part ends with
the occurrence it is in, it says so once (delayed), and it may go on when resumed. No
ROS 2 graph is started: the body's outputs are caught."""

from __future__ import annotations

import time
from typing import Any

import pytest

pytest.importorskip("nav_msgs.msg", reason="ROS 2 messages (nav_msgs) are not installed")

from execution.tracking import TrackingConfig  # noqa: E402
from fleet.clock import SharedClock  # noqa: E402
from fleet.keys import Keys  # noqa: E402
from fleet.messages import Event  # noqa: E402
from fleet.wire import from_json  # noqa: E402
from planner.terp import DELTA  # noqa: E402
from planner.trajectory import Trajectory  # noqa: E402
from ros2_edge.body import BodySettings, Ros2Body  # noqa: E402


class Caught:
    def __init__(self) -> None:
        self.items: list[Any] = []

    def publish(self, msg: Any) -> None:
        self.items.append(msg)

    def put(self, key: str, data: bytes) -> None:
        self.items.append(from_json(data, Event))


def test_a_paused_ros2_body_may_drive_to_the_end_of_its_piece_only() -> None:
    clock = SharedClock(time.time(), 1.0)
    bus, allowed = Caught(), Caught()
    settings = BodySettings("r1", 0.4, DELTA, TrackingConfig(horizon=30.0))
    body = Ros2Body(settings, bus, clock, Keys("t"))  # type: ignore[arg-type]
    body._allowed_pub = allowed
    now = clock.now()
    knots = [(now - 1.0, 0.0, 0.0), (now + 4.0, 5.0, 0.0), (now + 9.0, 5.0, 5.0),
             (now + 14.0, 10.0, 5.0)]  # fmt: skip
    body.tracker.commit("r1", Trajectory(knots))
    body.tracker.pose(now, 0.5, 0.0)
    body._refresh(now)
    free_end = allowed.items[-1].poses[-1].pose.position
    assert (free_end.x, free_end.y) == (10.0, 5.0)  # nobody in the way: all of it
    body.pause(True)
    held = allowed.items[-1].poses
    end = held[-1].pose.position
    assert len(held) < len(allowed.items[0].poses) and end.x <= 5.0 + 1e-9 and end.y == 0.0
    assert [(e.kind, e.reason) for e in bus.items] == [("delayed", "paused by its robot")]
    body.pause(False)
    end = allowed.items[-1].poses[-1].pose.position
    assert (end.x, end.y) == (10.0, 5.0) and bus.items[-1].kind == "resumed"
