"""ROS 2 bodies end to end: agents with ``--body ros2``, one test robot each, no world.

An independent rclpy node (:class:`ros2_edge.recorder.Recorder`: a plain subscriber,
no code of the robots) records every ``/<robot>/pose``; the checks are on what it heard.
Skipped without ROS 2 (``pip install '.[ros2]'``).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import time
from pathlib import Path

import pytest

from ros2_edge.ros import missing

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(missing() is not None, reason=f"ROS 2 bodies: {missing()}"),
]

from fleet.bus import open_bus, zenoh_config  # noqa: E402
from fleet.keys import Keys  # noqa: E402
from fleet.messages import Progress  # noqa: E402
from fleet.wire import unpack  # noqa: E402
from planner.environment import RADIUS  # noqa: E402
from ros2_edge.recorder import Recorder  # noqa: E402
from tests.fleetutil import Events, leftovers, submit, unique  # noqa: E402

NOISE = 0.02
ALLOWANCE = 6 * NOISE
"""Reported poses carry localisation noise (σ 2 cm each): two bodies planned exactly 2r
apart are reported up to ~6σ closer. Without a planning margin (``--margin``) the check is
2r less this allowance."""


class RosFleet:
    """Router, monitor, agents with ``--body ros2`` and their test robots; no world."""

    def __init__(
        self, tmp: Path, starts: dict[str, str], skew: dict[str, float] | None = None,
        margin: float = 0.0,
    ) -> None:  # fmt: skip
        from deploy.local import Children, spawn_fleet

        self.fleet = unique("ros")
        self.keys = Keys(self.fleet)
        self.kids = Children(tmp)
        self.report = tmp / "report.json"
        self.starts = starts
        self.epoch = time.time()
        self.connect = spawn_fleet(
            self.kids, "warehouse", starts, "tcp/127.0.0.1:0", self.epoch, 1.0, self.fleet,
            self.report, state_dir=tmp / "state", bodies="ros2",
            testbot_extra=["--noise", repr(NOISE)], skew=skew, margin=margin,
        )  # fmt: skip
        os.environ.update(self.kids.env)  # the recorder joins the fleet's ROS domain
        self.recorder = Recorder(list(starts))

    def stop(self) -> dict:
        from tests.fleetutil import Fleet

        report = Fleet.monitor_report(self)  # type: ignore[arg-type]
        self.recorder.close()
        self.kids.stop_all(grace=8.0)
        assert not leftovers(self.fleet), leftovers(self.fleet)
        assert report is not None, "the monitor wrote no report"
        return report


async def wait_joined(bus, f: RosFleet, timeout: float = 60.0) -> None:
    end, joined = time.time() + timeout, set()
    while len(joined) < len(f.starts):
        assert time.time() < end, f"only {sorted(joined)} joined (logs: {f.kids.logdir})"
        for r in set(f.starts) - joined:
            replies = await bus.get(f.keys.status(r), None, timeout=1.0)
            if replies and json.loads(replies[0])["joined"]:
                joined.add(r)
        assert not f.kids.dead(), f"{f.kids.dead()} died: see {f.kids.logdir}"
        await asyncio.sleep(0.3)


async def test_five_ros2_bodies_finish_their_tasks_and_never_touch(tmp_path: Path) -> None:
    starts = {"r0": "E0", "r1": "E20", "r2": "E40", "r3": "E60", "r4": "E80"}
    # pairs that swap sides of one aisle (r0/r1, r2/r3) and one that crosses it (r4): their
    # paths meet, and no trip is longer than ~17 m (~40 s at the test robots' 0.5 m/s)
    goals = {"r0": "E22", "r1": "E2", "r2": "E62", "r3": "E42", "r4": "E70"}
    f = RosFleet(tmp_path, starts)
    progress: list[dict] = []
    try:
        bus = await open_bus(zenoh_config("client", connect=[f.connect]))
        events = Events()
        bus.subscribe(f.keys.all_events, events)
        bus.subscribe(
            f.keys.all_progress, lambda k, d: progress.append(unpack(d, Progress).model_dump())
        )
        await wait_joined(bus, f)
        for r, g in goals.items():
            await submit(bus, f, r, json.dumps({"goal": g, "task_id": f"t-{r}"}).encode())
        for r in goals:
            await events.wait_for(lambda e, r=r: e.robot == r and e.kind == "arrived", 150)
        bus.close()
    finally:
        report = f.stop()
        (tmp_path / "poses.json").write_text(json.dumps(f.recorder.poses))  # for a post-mortem
        (tmp_path / "progress.json").write_text(json.dumps(progress))
    d, a, b, t = f.recorder.closest()
    assert all(len(p) > 100 for p in f.recorder.poses.values())
    assert d >= 2 * RADIUS - ALLOWANCE, f"{a} and {b} reported {d:.3f} m apart at {t:.2f}"
    assert [x for x in report["alerts"] if x["kind"] == "collision"] == []  # plans
    for r, g in goals.items():  # where the recorder last heard each body: at its goal
        from planner.envjson import load_environment

        gx, gy = load_environment("warehouse").endpoint_position(g)
        assert math.dist(f.recorder.poses[r][-1][1:], (gx, gy)) < 0.15, r


async def test_a_body_that_stops_publishing_holds_its_successors(tmp_path: Path) -> None:
    """r1's test robot freezes (SIGSTOP) right after r1 departs; r0 is sent to r1's start,
    which r1's plan has left: r0 must wait for r1 (its progress says so), stay clear of it
    and arrive only after r1's body is back (SIGCONT)."""
    starts = {"r0": "E1", "r1": "E3"}
    f = RosFleet(tmp_path, starts)
    progress: list[Progress] = []
    try:
        bus = await open_bus(zenoh_config("client", connect=[f.connect]))
        events = Events()
        bus.subscribe(f.keys.all_events, events)
        bus.subscribe(f.keys.all_progress, lambda k, d: progress.append(unpack(d, Progress)))
        await wait_joined(bus, f)
        await submit(bus, f, "r1", b'{"goal": "E30", "task_id": "away"}')
        await events.wait_for(lambda e: e.robot == "r1" and e.kind == "departed", 30)
        bot = f.kids.procs["bot-r1"]
        bot.send_signal(signal.SIGSTOP)
        try:
            await events.wait_for(
                lambda e: e.robot == "r1" and e.kind == "delayed" and "silent" in (e.reason or ""),
                10,
            )
            await submit(bus, f, "r0", b'{"goal": "E3", "task_id": "in"}')
            planned = await events.wait_for(lambda e: e.robot == "r0" and e.kind == "planned", 20)
            assert planned.arrival is not None
            await asyncio.sleep(max(0.0, planned.arrival - (time.time() - f.epoch)) + 8)
            assert not [e for e in events.items if e.robot == "r0" and e.kind == "arrived"]
            mine = [p for p in progress if p.robot == "r0"]
            assert mine and mine[-1].waiting_for == ["r1"], mine[-1:]  # still held by r1
            frozen = [p.left for p in progress if p.robot == "r1"][-3:]
            assert len(set(frozen)) == 1, frozen  # r1's progress stands still
        finally:
            bot.send_signal(signal.SIGCONT)
        await events.wait_for(lambda e: e.robot == "r0" and e.kind == "arrived", 90)
        await events.wait_for(lambda e: e.robot == "r1" and e.kind == "arrived", 90)
        assert any(e.robot == "r1" and e.kind == "resumed" for e in events.items)
        bus.close()
    finally:
        f.stop()
    d, a, b, t = f.recorder.closest()
    assert d >= 2 * RADIUS - ALLOWANCE, f"{a} and {b} reported {d:.3f} m apart at {t:.2f}"
