"""Tasks that wait, cancel, task states and ``cobra task`` over a live fleet (real Zenoh,
5 agents at 4x speed): a task for another robot's destination is queued and runs once
that robot leaves; cancel before and after departure; a task's state survives its
robot's restart; a late ``cobra task watch`` gets every robot's recent events; bad input
gives one line."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys

import pytest
from fleetutil import ROOT, Events, Fleet, fleet_fixture, submit

from fleet.bus import open_bus, zenoh_config

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)


async def cobra(fleet: Fleet, *args: str, timeout: float = 60) -> tuple[int, str, str]:
    """``python -m cobra_cli task ...`` against the fleet: exit status, stdout, stderr."""
    cmd = [sys.executable, "-m", "cobra_cli", "task", *args, "--connect", fleet.connect,
           "--fleet", fleet.fleet]  # fmt: skip
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out, err = await asyncio.wait_for(proc.communicate(), timeout=timeout)
    return proc.returncode or 0, out.decode(), err.decode()


async def at(bus, fleet: Fleet, robot: str) -> str:
    (reply,) = await bus.get(fleet.keys.status(robot), None, timeout=5.0)
    return str(json.loads(reply)["at"])


async def test_queued_task_waits_for_its_goal_cancel_and_status(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        e1, e3 = await at(bus, fleet, "r1"), await at(bus, fleet, "r3")
        # r0 is sent where r1 stands: it waits
        await submit(bus, fleet, "r0", json.dumps({"goal": e1, "task_id": "q-1"}).encode())
        q = await ev.wait_for(lambda e: e.task_id == "q-1" and e.kind == "queued")
        assert q.reason == f"goal {e1} is the destination of robot r1"
        # r2 is sent where r3 stands, and cancelled while it waits (cobra task cancel)
        await submit(bus, fleet, "r2", json.dumps({"goal": e3, "task_id": "q-2"}).encode())
        await ev.wait_for(lambda e: e.task_id == "q-2" and e.kind == "queued")
        code, out, err = await cobra(fleet, "cancel", "q-2")
        assert (code, out.strip()) == (0, "r2 cancelled task q-2"), err
        await ev.wait_for(lambda e: e.task_id == "q-2" and e.kind == "cancelled")
        code, out, _ = await cobra(fleet, "status", "q-2")
        assert code == 0 and out.startswith(f"task q-2 of r2 to {e3}: cancelled"), out
        assert "times (fleet s): accepted " in out and ", queued " in out
        # r1 leaves (cobra task put --wait): r0's task goes as soon as its goal is free
        code, out, err = await cobra(fleet, "put", "r1", "E33", "--id", "m-1", "--wait")
        assert code == 0, err
        lines = out.splitlines()
        assert lines[0] == "r1 accepted task m-1 to E33"
        assert [ln.split()[3] for ln in lines[1:]] == ["planned", "departed", "arrived"], out
        arrived = await ev.wait_for(lambda e: e.task_id == "q-1" and e.kind == "arrived", 90)
        assert arrived.robot == "r0" and arrived.goal == e1
        # cancel after departure is refused with the reason
        code, _, err = await cobra(fleet, "cancel", "m-1")
        assert (
            code == 1 and err.strip() == "cobra: r1 did not cancel task m-1: task m-1 has arrived"
        )
        await submit(bus, fleet, "r4", b'{"goal": "E5", "task_id": "d-1"}')
        await ev.wait_for(lambda e: e.task_id == "d-1" and e.kind == "departed")
        code, _, err = await cobra(fleet, "cancel", "d-1")
        assert code == 1 and "task d-1 departed at" in err, err
        # the state of r0's task survives r0's restart (its journal)
        fleet.kids.procs["r0"].send_signal(signal.SIGKILL)
        fleet.kids.procs["r0"].wait()
        fleet.restart("r0")
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "joined" and e.t > arrived.t)
        code, out, _ = await cobra(fleet, "status", "q-1", "--json")
        rec = json.loads(out)
        assert rec["state"] == "arrived" and rec["robot"] == "r0"
        assert list(rec["times"]) == ["accepted", "queued", "planned", "departed", "arrived"]
    finally:
        bus.close()


async def test_a_late_watch_gets_every_robots_recent_events(fleet: Fleet) -> None:
    code, out, err = await cobra(fleet, "watch", "--for", "3", "--history", "2")
    assert code == 0, err
    robots = {ln.split()[2] for ln in out.splitlines() if ln.startswith("t=")}
    assert robots == {"r0", "r1", "r2", "r3", "r4"}, out


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["put", "r9", "E1"], 2, "cobra: error: no robot 'r9' answers in fleet"),
        (["put", "r1", "E999"], 1, "cobra: r1 rejected task x-1: goal 'E999' is not an endpoint"),
        (["put", "r1", ""], 2, "cobra: error: goal: String should have at least 1 character"),
        (["put", "r 1", "E1"], 2, "cobra: error: robot name 'r 1' must be"),
        (["status", "nope"], 2, "cobra: error: no robot of fleet"),
        (["cancel", "nope"], 2, "cobra: error: no robot of fleet"),
    ],
)
async def test_bad_input_is_one_line(
    fleet: Fleet, args: list[str], code: int, message: str
) -> None:
    if args[0] == "put":
        args = [*args, "--id", "x-1"]
    got, out, err = await cobra(fleet, *args)
    assert got == code and len(err.strip().splitlines()) == 1, (out, err)
    assert err.startswith(message), err


async def cli(fleet: Fleet, *args: str, timeout: float = 60) -> tuple[int, str, str]:
    """``python -m cobra_cli ARGS`` against the fleet: exit status, stdout, stderr."""
    cmd = [sys.executable, "-m", "cobra_cli", *args, "--connect", fleet.connect,
           "--fleet", fleet.fleet]  # fmt: skip
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out, err = await asyncio.wait_for(proc.communicate(), timeout=timeout)
    return proc.returncode or 0, out.decode(), err.decode()


async def test_console_lists_pauses_and_runs_a_task_of_two_stops(fleet: Fleet) -> None:
    """Issue 29 over real processes: ``cobra fleet list``, ``cobra robot pause`` (a task
    of two stops waits), the task list, resume (it runs: reached, arrived), and a fleet
    stop every robot answers; the CLI where its lines matter, else fleet/operator.py."""
    from fleet.operator import fleet_command, fleet_list, robot_command, task_list

    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.all_events, ev)
    try:
        code, out, err = await cli(fleet, "fleet", "list")
        assert code == 0, err
        assert [ln.split()[0] for ln in out.splitlines()] == ["r0", "r1", "r2", "r3", "r4"], out
        code, out, err = await cli(fleet, "robot", "pause", "r2")
        assert code == 0 and out.startswith("r2 paused (by robot)"), (out, err)
        code, _, err = await cli(fleet, "task", "put", "r2", "E41", "E43", "--dwell", "1",
                                 "--id", "s-1")  # fmt: skip
        assert code == 0, err
        (rec,) = await task_list(bus, fleet.keys, robot="r2", state="accepted")
        assert rec.task_id == "s-1" and rec.goals == ["E41", "E43"], rec
        (r2,) = [r for r in await fleet_list(bus, fleet.keys) if r.robot == "r2"]
        assert r2.paused and r2.queue == ["s-1"] and r2.state == "paused", r2
        ans = await robot_command(bus, fleet.keys, "r2", "resume", "operator")
        assert ans.ok and not ans.paused, ans
        reached = await ev.wait_for(lambda e: e.task_id == "s-1" and e.kind == "reached", 60)
        done = await ev.wait_for(lambda e: e.task_id == "s-1" and e.kind == "arrived", 60)
        assert (reached.stop, reached.goal, done.stop, done.goal) == (0, "E41", 1, "E43")
        code, out, err = await cli(fleet, "fleet", "stop")
        assert code == 0 and len([ln for ln in out.splitlines() if " ok " in ln]) == 5, out
        res = await fleet_command(bus, fleet.keys, "resume", "operator")
        assert [a.robot for a in res.answers if a.ok and not a.paused] == [
            "r0", "r1", "r2", "r3", "r4"]  # fmt: skip
    finally:
        bus.close()
