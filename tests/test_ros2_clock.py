"""ROS 2 bodies on robot computers with wrong clocks (issue 26, item 4).

Two of three robots run on computers whose clocks are off: r1's by +1 s, r2's by −1 s
(their agents' ``--clock-offset`` and their test robots' too, as a robot's computer would
be: its pose stamps and its reading of the allowed path's stamps carry the offset). Each
of them must notice (a ``clock`` event against the router's stamps, bound 0.25 s) and
depart no more; its task waits (accepted, never departed), and the robot on a good clock
does its task, past one parked body to stand next to the other. An independent rclpy recorder checks
that no two reported poses ever came within 2r. Skipped without ROS 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ros2_edge.ros import missing

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(missing() is not None, reason=f"ROS 2 bodies: {missing()}"),
]

from fleet.bus import open_bus, zenoh_config  # noqa: E402
from planner.environment import RADIUS  # noqa: E402
from tests.fleetutil import Events, submit  # noqa: E402
from tests.test_ros2_fleet import RosFleet, wait_joined  # noqa: E402

SKEW = {"r1": 1.0, "r2": -1.0}


async def test_robots_with_clocks_one_second_off_stop_departing_and_nobody_touches(
    tmp_path: Path,
) -> None:
    starts = {"r0": "E1", "r1": "E3", "r2": "E7"}  # one row: x = 10.8, 14.7, 22.5 m
    goals = {"r0": "E5"}  # (18.6 m): past r1, to stand next to r2
    f = RosFleet(tmp_path, starts, skew=SKEW, margin=0.1)
    try:
        bus = await open_bus(zenoh_config("client", connect=[f.connect]))
        events = Events()
        bus.subscribe(f.keys.all_events, events)
        await wait_joined(bus, f)
        for r in SKEW:
            alert = await events.wait_for(lambda e, r=r: e.robot == r and e.kind == "clock", 40)
            off = float((alert.reason or "").split()[1])
            assert abs(off - SKEW[r]) < 0.4, alert.reason
        for r in SKEW:  # tasks for the skewed robots: accepted, never departed
            await submit(bus, f, r, json.dumps({"goal": "E99", "task_id": f"skewed-{r}"}).encode())
        for r, g in goals.items():
            await submit(bus, f, r, json.dumps({"goal": g, "task_id": f"t-{r}"}).encode())
        for r in goals:
            await events.wait_for(lambda e, r=r: e.robot == r and e.kind == "arrived", 120)
        bus.close()
    finally:
        report = f.stop()
    skewed = [e for e in events.items if e.task_id and e.task_id.startswith("skewed-")]
    assert {e.robot for e in skewed if e.kind == "accepted"} == set(SKEW), skewed
    assert not [e for e in skewed if e.kind in ("departed", "arrived")], skewed
    assert {e.robot for e in events.items if e.kind == "clock"} == set(SKEW)
    d, a, b, t = f.recorder.closest()
    assert all(len(p) > 50 for p in f.recorder.poses.values())
    assert d >= 2 * RADIUS, f"{a} and {b} reported {d:.3f} m apart at {t:.2f}"
    assert [x for x in report["alerts"] if "collision" in x["kind"]] == []
