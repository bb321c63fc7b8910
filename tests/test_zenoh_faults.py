"""Faults over real Zenoh: the token holder killed while planning, the holder frozen, the
recipient killed during a handover. Each time the fleet must regenerate the token, lose
no accepted task and never collide (the fixture checks the monitor's report at the end).

``--think`` (fault injection) makes a robot hold its grant for a while before planning,
so that a test can hit it while it holds the token.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time

import pytest
from fleetutil import SPEED, Events, Fleet, fleet_fixture, submit

from fleet.bus import Bus, open_bus, zenoh_config
from fleet.messages import TokenLog
from fleet.wire import unpack

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)
HOLDING = ("using", "idle-holder", "handing-over")


class TokenWatch:
    """The token log: grants and regenerations, with the wall time they were seen."""

    def __init__(self) -> None:
        self.logs: list[tuple[float, TokenLog]] = []

    def __call__(self, key: str, data: bytes) -> None:
        self.logs.append((time.time(), unpack(data, TokenLog)))

    def regenerations_after(self, t: float) -> list[tuple[float, TokenLog]]:
        return [(w, log) for w, log in self.logs if w >= t and log.kind == "regenerated"]


async def status(bus: Bus, fleet: Fleet, robot: str) -> dict | None:
    replies = await bus.get(fleet.keys.status(robot), None, timeout=1.0)
    return json.loads(replies[0]) if replies else None


async def wait_status(bus: Bus, fleet: Fleet, robot: str, pred, timeout: float) -> dict:
    end = time.time() + timeout
    seen: list[str] = []
    st = None
    while time.time() < end:
        st = await status(bus, fleet, robot)
        if st is not None and (not seen or seen[-1] != st["token"]):
            seen.append(st["token"])
        if st is not None and pred(st):
            return st
        await asyncio.sleep(0.05)
    raise AssertionError(f"{robot}: status never matched; token states {seen}, last {st}")


async def holder(bus: Bus, fleet: Fleet) -> str | None:
    for r in sorted(fleet_robots(fleet)):
        st = await status(bus, fleet, r)
        if st is not None and st["token"] in HOLDING:
            return r
    return None


def fleet_robots(fleet: Fleet) -> list[str]:
    return [n for n in fleet.kids.procs if n.startswith("r") and n != "router"]


async def restart_joined(bus: Bus, fleet: Fleet, robot: str, *extra: str) -> None:
    fleet.restart(robot, *extra)
    await wait_status(bus, fleet, robot, lambda s: s["joined"], 60)


async def open_watch(fleet: Fleet) -> tuple[Bus, Events, TokenWatch]:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev, tw = Events(), TokenWatch()
    bus.subscribe(fleet.keys.all_events, ev)
    bus.subscribe(fleet.keys.token_log, tw)
    await asyncio.sleep(0.3)
    return bus, ev, tw


def done(ev: Events, tid: str):
    return lambda e: e.task_id == tid and e.kind == "arrived"


async def test_killed_holder_during_planning_is_replaced(fleet: Fleet) -> None:
    bus, ev, tw = await open_watch(fleet)
    try:
        fleet.kids.procs["r1"].send_signal(signal.SIGTERM)
        fleet.kids.procs["r1"].wait(timeout=20)
        await restart_joined(bus, fleet, "r1", "--think", str(8.0))  # holds grants 2 s wall
        await submit(bus, fleet, "r1", b'{"goal": "E30", "task_id": "k-holder"}')
        await wait_status(bus, fleet, "r1", lambda s: s["token"] == "using", 30)
        t_kill = time.time()
        fleet.kids.procs["r1"].send_signal(signal.SIGKILL)
        fleet.kids.procs["r1"].wait(timeout=10)
        # the others regenerate the token and keep working
        await submit(bus, fleet, "r2", b'{"goal": "E44", "task_id": "k-after"}')
        await ev.wait_for(done(ev, "k-after"), 90)
        regen = tw.regenerations_after(t_kill)
        assert regen, "no regeneration after the holder was killed"
        took = (regen[0][0] - t_kill) * SPEED
        print(f"killed holder: regenerated {took:.2f} fleet s after the kill")
        # the killed robot comes back and finishes the task it had accepted
        await restart_joined(bus, fleet, "r1")
        await ev.wait_for(done(ev, "k-holder"), 120)
    finally:
        bus.close()


async def test_frozen_holder_is_replaced_and_rejoins(fleet: Fleet) -> None:
    bus, ev, tw = await open_watch(fleet)
    try:
        await submit(bus, fleet, "r3", b'{"goal": "E62", "task_id": "f-warm"}')
        await ev.wait_for(done(ev, "f-warm"), 90)
        victim = await holder(bus, fleet)
        assert victim is not None, "nobody holds the token"
        other = next(r for r in ("r0", "r2", "r4") if r != victim)
        proc = fleet.kids.procs[victim]
        t_freeze = time.time()
        proc.send_signal(signal.SIGSTOP)
        try:
            await submit(bus, fleet, other, b'{"goal": "E8", "task_id": "f-during"}')
            await ev.wait_for(lambda e: e.task_id == "f-during" and e.kind == "planned", 60)
            regen = tw.regenerations_after(t_freeze)
            assert regen, "the frozen holder's token was not regenerated"
            print(f"frozen holder {victim}: regenerated {regen[0][0] - t_freeze:.2f} wall s later")
        finally:
            proc.send_signal(signal.SIGCONT)
        # thawed, it learns the new epoch and takes tasks again
        newest = max(log.epoch for _, log in tw.logs)
        await wait_status(bus, fleet, victim, lambda s: s["epoch"] >= newest, 30)
        goal = {"r0": "E2", "r1": "E22", "r2": "E42", "r3": "E64", "r4": "E82"}[victim]
        body = json.dumps({"goal": goal, "task_id": "f-after"}).encode()
        await submit(bus, fleet, victim, body)
        await ev.wait_for(done(ev, "f-after"), 120)
        await ev.wait_for(done(ev, "f-during"), 120)
    finally:
        bus.close()


async def test_recipient_killed_during_handover(fleet: Fleet) -> None:
    bus, ev, tw = await open_watch(fleet)
    try:
        # r4 gets a long lease, so that while it is stopped liveliness still reports it
        # and r0 offers it the token; r0 holds its grant for 2 s wall, r4 asks meanwhile
        for robot, extra in (("r4", ("--lease-ms", "15000")), ("r0", ("--think", "8.0"))):
            fleet.kids.procs[robot].send_signal(signal.SIGTERM)
            fleet.kids.procs[robot].wait(timeout=20)
            await restart_joined(bus, fleet, robot, *extra)
        await submit(bus, fleet, "r0", b'{"goal": "E4", "task_id": "h-sender"}')
        await wait_status(bus, fleet, "r0", lambda s: s["token"] == "using", 30)
        await submit(bus, fleet, "r4", b'{"goal": "E84", "task_id": "h-recipient"}')
        await asyncio.sleep(0.3)  # its request is out
        r4 = fleet.kids.procs["r4"]
        r4.send_signal(signal.SIGSTOP)
        await wait_status(bus, fleet, "r0", lambda s: s["token"] == "handing-over", 30)
        t_kill = time.time()
        r4.send_signal(signal.SIGKILL)  # dies while the handover to it is in flight
        r4.wait(timeout=10)
        # the token is not lost: the offer had no verdict, so the sender never takes it
        # back by its own timer; an election settles it, and another robot gets it
        await submit(bus, fleet, "r2", b'{"goal": "E46", "task_id": "h-other"}')
        await ev.wait_for(done(ev, "h-other"), 90)
        await ev.wait_for(done(ev, "h-sender"), 120)
        assert tw.regenerations_after(t_kill), "the unanswered offer was not settled by a vote"
        await restart_joined(bus, fleet, "r4")
        await ev.wait_for(done(ev, "h-recipient"), 120)
        # r0 without thinking again, for the fixture's clean shutdown
        fleet.kids.procs["r0"].send_signal(signal.SIGTERM)
        fleet.kids.procs["r0"].wait(timeout=20)
        await restart_joined(bus, fleet, "r0")
    finally:
        bus.close()


async def test_a_robot_joins_through_the_roster_and_leaves_it(fleet: Fleet) -> None:
    """Issue 13: a robot not on the roster is not served; `cobra fleet add` puts it on
    (as a commit of the token), and it joins; `cobra fleet remove` takes it off."""
    import subprocess
    import sys

    from deploy.local import agent_args

    bus, ev, tw = await open_watch(fleet)
    try:
        args = agent_args("r9", "E10", "warehouse", fleet.connect, fleet.epoch, SPEED,
                          fleet.fleet, fleet.state)  # fmt: skip
        fleet.kids.start("r9", args)
        await asyncio.sleep(3.0)
        st = await wait_status(bus, fleet, "r9", lambda s: s is not None, 30)
        assert not st["joined"]  # it asks, but nobody serves a stranger

        def cobra(*a: str) -> subprocess.CompletedProcess[str]:
            cmd = [sys.executable, "-m", "cobra_cli", "fleet", *a, "--fleet", fleet.fleet,
                   "--connect", fleet.connect, "--timeout", "30"]  # fmt: skip
            return subprocess.run(cmd, capture_output=True, text=True, timeout=60)

        out = cobra("add", "r9", "--at", "E10", "--env", "warehouse")
        assert out.returncode == 0, out.stdout + out.stderr
        assert "add r9: members 6" in out.stdout
        await wait_status(bus, fleet, "r9", lambda s: s["joined"], 60)
        await submit(bus, fleet, "r9", b'{"goal": "E12", "task_id": "roster-1"}')
        await ev.wait_for(done(ev, "roster-1"), 120)
        out = cobra("remove", "r9")
        assert out.returncode == 0 and "remove r9: members 5" in out.stdout, out.stderr
        bad = cobra("add", "no/such")
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1
        fleet.kids.procs["r9"].send_signal(signal.SIGTERM)
        fleet.kids.procs["r9"].wait(timeout=20)
        del fleet.kids.procs["r9"]
    finally:
        bus.close()


async def test_roster_commands_that_cannot_be_right_are_refused_at_once(fleet: Fleet) -> None:
    """Adding a member, removing a stranger, adding at an endpoint another robot stands on
    or ends at: one line at once (they used to wait out --timeout and blame the fleet)."""
    import subprocess
    import sys

    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    try:
        st = await wait_status(bus, fleet, "r2", lambda s: s["joined"], 60)
    finally:
        bus.close()

    def cobra(*a: str) -> tuple[subprocess.CompletedProcess[str], float]:
        cmd = [sys.executable, "-m", "cobra_cli", "fleet", *a, "--fleet", fleet.fleet,
               "--connect", fleet.connect, "--timeout", "30"]  # fmt: skip
        t = time.monotonic()
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        return out, time.monotonic() - t

    for args, what in ((("add", "r1"), "already a member"), (("remove", "r77"), "not a member"),
                       (("add", "r8", "--at", st["at"], "--env", "warehouse"), "r2")):  # fmt: skip
        out, took = cobra(*args)
        assert out.returncode == 2 and what in out.stderr, (args, out.stdout + out.stderr)
        assert out.stderr.count("\n") == 1 and "nothing sent" in out.stderr
        assert took < 15, took  # not the 30 s timeout


def test_an_agent_started_before_its_router_waits_for_it(tmp_path) -> None:
    """An agent (re)started while its router is down retries the connection, saying so
    once, and joins when the router is back (it used to exit on "Unable to connect",
    and a journaled task was lost with it)."""
    import socket

    from fleetutil import unique

    from agents.process import ready_line
    from deploy.local import Children, agent_args, start_router_on

    with socket.socket() as s:  # a free port: nobody listens there yet
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    kids = Children(tmp_path)
    fleet = unique("conn")
    args = agent_args("r0", "E0", "warehouse", ep, time.time(), 1.0, fleet, tmp_path / "state",
                      ["--genesis", "--roster=r0=E0"])  # fmt: skip
    try:
        kids.start("r0", args)
        log = tmp_path / "r0.log"
        end = time.monotonic() + 30
        while "retrying" not in log.read_text() and time.monotonic() < end:
            assert kids.procs["r0"].poll() is None, log.read_text()[-2000:]
            time.sleep(0.2)
        time.sleep(2.0)  # long enough for several retries
        assert kids.procs["r0"].poll() is None, log.read_text()[-2000:]
        text = log.read_text()
        assert text.count("retrying") == 1 and "Traceback" not in text, text[-2000:]
        start_router_on(kids, ep)
        kids.wait_ready("r0", ready_line("r0"), timeout=60)
    finally:
        kids.stop_all()


def test_world_and_monitor_started_before_their_router_wait_for_it(tmp_path) -> None:
    """The world and the monitor (re)started while the router is down retry the
    connection, saying so once, and come up when it is back (they used to exit with
    "Unable to connect", leaving a fleet without bodies or judge)."""
    import socket

    from fleetutil import unique

    from deploy.local import PY, Children, component_args, start_router_on
    from simulator.monitor import READY as MONITOR_READY
    from simulator.world import READY as WORLD_READY

    with socket.socket() as s:  # a free port: nobody listens there yet
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    kids = Children(tmp_path)
    common = component_args(unique("obs"), ep, time.time(), 1.0)
    try:
        kids.start("world", [PY, "-m", "simulator.world", *common])
        kids.start("monitor", [PY, "-m", "simulator.monitor", *common, "--env", "warehouse",
                               "--robots", "1", "--report", str(tmp_path / "m.json")])  # fmt: skip
        end = time.monotonic() + 30
        for name in ("world", "monitor"):
            log = tmp_path / f"{name}.log"
            while "retrying" not in log.read_text() and time.monotonic() < end:
                assert kids.procs[name].poll() is None, log.read_text()[-2000:]
                time.sleep(0.2)
        time.sleep(1.5)  # several retries
        for name in ("world", "monitor"):
            text = (tmp_path / f"{name}.log").read_text()
            assert kids.procs[name].poll() is None, text[-2000:]
            assert text.count("retrying") == 1 and "Traceback" not in text, text[-2000:]
        start_router_on(kids, ep)
        kids.wait_ready("world", WORLD_READY, timeout=60)
        kids.wait_ready("monitor", MONITOR_READY, timeout=60)
    finally:
        kids.stop_all()
