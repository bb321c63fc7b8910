"""rclpy helpers: stamps, paths, the local environment (ros2_edge/ros.py)."""

from __future__ import annotations

import math

import pytest

from ros2_edge import ros


def test_a_fleet_on_one_machine_keeps_ros_to_itself() -> None:
    env = ros.local_ros_env()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    lo, hi = ros.DOMAIN_IDS
    assert lo <= int(env["ROS_DOMAIN_ID"]) <= hi
    assert ros.local_ros_env(7)["ROS_DOMAIN_ID"] == "7"


@pytest.mark.skipif(ros.missing() is not None, reason=f"ROS 2: {ros.missing()}")
def test_a_path_keeps_its_stamps_positions_and_headings() -> None:
    knots = [(1_700_000_000.25, 0.0, 0.0), (1_700_000_001.5, 1.0, 0.0), (1_700_000_003.0, 1.0, 0.0),
             (1_700_000_004.0, 1.0, 1.0)]  # fmt: skip
    m = ros.path_msg(knots, 1_700_000_000.0)
    assert m.header.frame_id == ros.FRAME and len(m.poses) == 4
    back = ros.knots_of(m)
    for (t, x, y), (t2, x2, y2) in zip(knots, back, strict=True):
        assert abs(t - t2) < 1e-6 and (x, y) == (x2, y2)
    yaws = [ros.yaw_of(p.pose.orientation) for p in m.poses]
    assert yaws[0] == pytest.approx(0.0) and yaws[2] == pytest.approx(math.pi / 2)
    assert yaws[3] == pytest.approx(math.pi / 2)  # the last keeps the heading before it
