"""Over real Zenoh: a robot stopped in a corridor, one behind it and one crossing after it.

Router, world (execution by precedence), monitor and three agents on loopback, the fleet
4x faster than real time, on the corridor of ``tests/test_precedence.py``. The stop is a
control message to the world; the monitor judges the executed motion exactly.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from pathlib import Path

import pytest
from fleetutil import Events, _wait_joined, leftovers, submit, unique
from test_precedence import corridor

from fleet.bus import Bus, open_bus, zenoh_config
from fleet.keys import Keys
from planner.envfile import save_env_json

pytestmark = pytest.mark.integration

SPEED = 4.0
STARTS = {"r0": "W", "r1": "D1", "r2": "S"}


class CorridorFleet:
    """The corridor fleet (mirrors ``fleetutil.Fleet``, on another site)."""

    def __init__(self, tmp: Path) -> None:
        from deploy.local import Children, spawn_fleet

        env = tmp / "corridor.json"
        save_env_json(corridor(), env)
        self.fleet = unique("d")
        self.keys = Keys(self.fleet)
        self.kids = Children(tmp)
        self.report = tmp / "report.json"
        self.connect = spawn_fleet(
            self.kids, str(env), STARTS, "tcp/127.0.0.1:0", time.time(), SPEED, self.fleet,
            self.report, delta=0.5, state_dir=tmp / "state",
        )  # fmt: skip


async def scenario(f: CorridorFleet) -> tuple[Events, dict]:
    bus = await open_bus(zenoh_config("client", connect=[f.connect]))
    ev = Events()
    bus.subscribe(f.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        # r0 plans first, then r1 behind it, then r2 across its path
        for robot, goal in (("r0", "E"), ("r1", "D2"), ("r2", "N")):
            tid = await submit(bus, f, robot, json.dumps({"goal": goal}).encode())
            await ev.wait_for(lambda e, t=tid: e.task_id == t and e.kind == "planned")
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "departed")
        await asyncio.sleep(1.5 / SPEED)  # r0 is in the corridor now
        bus.put(f.keys.world_control, json.dumps({"robot": "r0", "duration_s": 20.0}).encode())
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "delayed")
        await ev.wait_for(lambda e: e.robot == "r1" and e.kind == "delayed", timeout=30)
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "resumed", timeout=30)
        await ev.wait_for(lambda e: e.robot == "r2" and e.kind == "resumed", timeout=30)
        await asyncio.sleep(14.0 / SPEED)  # the bodies reach their goals
        await stop_run(bus, f)
    finally:
        bus.close()
    return ev, json.loads(f.report.read_text())


async def stop_run(bus: Bus, f: CorridorFleet) -> None:
    """Tell the fleet to stop and wait (up to 20 s) for the monitor's report."""
    bus.put(f.keys.control, b'{"cmd": "stop"}')
    end = time.time() + 20
    while not f.report.exists() and time.time() < end:
        await asyncio.sleep(0.2)


def test_late_robot_in_a_corridor_over_zenoh(tmp_path: Path) -> None:
    f = CorridorFleet(tmp_path)
    try:
        asyncio.run(_wait_joined(f, robots=STARTS))  # type: ignore[arg-type]
        ev, rep = asyncio.run(scenario(f))
    finally:
        f.kids.stop_all(grace=8.0)
    codes = {n: p.returncode for n, p in f.kids.procs.items()}
    assert all(c in (0, -signal.SIGTERM) for c in codes.values()), codes
    assert not leftovers(f.fleet)
    assert rep["body_collisions"] == 0 and rep["collisions"] == 0, rep["alerts"]
    assert rep["body_judged_until"] > 0
    r1 = next(e for e in ev.items if e.robot == "r1" and e.kind == "delayed")
    assert r1.reason is not None and "r0" in r1.reason  # it waited for the late robot
    r2 = next(e for e in ev.items if e.robot == "r2" and e.kind == "delayed")
    assert r2.reason is not None and r2.reason.startswith("waiting for")
    stop = next(e for e in ev.items if e.robot == "r0" and e.kind == "delayed")
    assert stop.delay_s == pytest.approx(20.0)


async def late_then_plan(f: CorridorFleet) -> tuple[Events, dict]:
    """r0 is stopped in the corridor for 20 s; only then r1 (behind it) and r2 (across its
    path) get their tasks, so they plan with r0 late (agents with ``--use-progress``)."""
    bus = await open_bus(zenoh_config("client", connect=[f.connect]))
    ev = Events()
    bus.subscribe(f.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        await submit(bus, f, "r0", json.dumps({"goal": "E"}).encode())
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "departed")
        await asyncio.sleep(1.5 / SPEED)
        bus.put(f.keys.world_control, json.dumps({"robot": "r0", "duration_s": 20.0}).encode())
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "delayed")
        await asyncio.sleep(4.0 / SPEED)  # r0 is 4 s late by now, and stands
        for robot, goal in (("r1", "D2"), ("r2", "N")):
            await submit(bus, f, robot, json.dumps({"goal": goal}).encode())
        for r in ("r0", "r1", "r2"):
            await ev.wait_for(lambda e, r=r: e.robot == r and e.kind == "arrived", timeout=60)
        await stop_run(bus, f)
    finally:
        bus.close()
    return ev, json.loads(f.report.read_text())


def test_agents_with_progress_plan_around_a_late_robot_over_zenoh(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import deploy.local as local

    args = local.agent_args
    extra = ["--use-progress", "--planner", "terp"]  # the view takes TERP's obstacles
    monkeypatch.setattr(local, "agent_args", lambda *a: [*args(*a), *extra])
    f = CorridorFleet(tmp_path)
    try:
        asyncio.run(_wait_joined(f, robots=STARTS))  # type: ignore[arg-type]
        ev, rep = asyncio.run(late_then_plan(f))
    finally:
        f.kids.stop_all(grace=8.0)
    assert not leftovers(f.fleet)
    assert rep["body_collisions"] == 0 and rep["collisions"] == 0, rep["alerts"]
    arrived = {e.robot: e for e in ev.items if e.kind == "arrived"}
    assert set(arrived) == {"r0", "r1", "r2"}  # nothing lost, no deadlock
    # r0's task completed when its body arrived (20 s late), not at its planned arrival
    plan0 = next(e for e in ev.items if e.robot == "r0" and e.kind == "planned")
    assert arrived["r0"].t > plan0.arrival + 15.0  # type: ignore[operator]
    # r1 planned knowing r0 stands until its stop ends (its progress says when): its plan
    # follows r0 as r0 will drive (against Φ alone it would arrive ~11 s after r0's plan),
    # and its body kept to that plan
    p1 = next(e for e in ev.items if e.robot == "r1" and e.kind == "planned")
    assert p1.arrival > plan0.arrival + 15.0  # type: ignore[operator]
    # slack for a shared machine's lag (it missed 2 s by 0.08 s once); a robot that had not
    # planned around r0's stop would come 15 s or more after its plan
    assert arrived["r1"].t < p1.arrival + 5.0  # type: ignore[operator]
