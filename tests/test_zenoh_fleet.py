"""Integration tests over real Zenoh on loopback: router, world, monitor, 5 agents.

The fleet runs 4x faster than real time. Tasks come from the dispatcher
(``deploy/local.py``), from the ``zenoh`` command-line client, and from a test session.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from fleetutil import ROOT, SPEED, Events, Fleet, fleet_fixture, leftovers, submit, unique

from fleet.bus import open_bus, zenoh_config

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)


async def test_task_from_zenoh_cli_is_executed(fleet: Fleet) -> None:
    exe = shutil.which("zenoh")
    if exe is None:
        pytest.skip("the zenoh command (PyPI zenoh-cli) is not installed")
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        cmd = [
            exe,
            "--connect",
            fleet.connect,
            "put",
            "-k",
            fleet.keys.task("r1"),
            "-v",
            '{"goal":"E17","task_id":"cli-1"}',
        ]
        proc = await asyncio.create_subprocess_exec(
            *cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        out, err = await asyncio.wait_for(proc.communicate(), timeout=30)
        assert proc.returncode == 0, err.decode()
        acc = await ev.wait_for(lambda e: e.task_id == "cli-1" and e.kind == "accepted")
        assert acc.robot == "r1" and acc.goal == "E17"
        planned = await ev.wait_for(lambda e: e.task_id == "cli-1" and e.kind == "planned")
        assert planned.departure is not None and planned.departure >= planned.t
        await ev.wait_for(lambda e: e.task_id == "cli-1" and e.kind == "arrived", timeout=90)
    finally:
        bus.close()


async def test_bad_tasks_are_rejected_and_the_agent_keeps_working(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.events("r2"), ev)
    try:
        await asyncio.sleep(0.3)
        bus.put(fleet.keys.task("r2"), b'{"goal": "E5",')  # malformed
        bad = await ev.wait_for(lambda e: e.kind == "rejected")
        assert bad.reason is not None and "malformed JSON" in bad.reason
        (reply,) = await bus.get(fleet.keys.task("r2"), b'{"goal": "E999"}', timeout=5.0)
        answer = json.loads(reply)
        assert answer["accepted"] is False and "not an endpoint" in answer["reason"]
        (reply,) = await bus.get(fleet.keys.task("r2"), b'{"goal": "E5", "speed": 3}', 5.0)
        assert "speed" in json.loads(reply)["reason"]  # unknown fields are refused
        (reply,) = await bus.get(
            fleet.keys.task("r2"), b'{"goal": "E33", "task_id": "ok-2"}', timeout=5.0
        )
        assert json.loads(reply) == {"accepted": True, "task_id": "ok-2"}
        await ev.wait_for(lambda e: e.task_id == "ok-2" and e.kind == "arrived", timeout=90)
    finally:
        bus.close()


async def test_callbacks_run_on_the_loop_and_get_never_blocks_it(fleet: Fleet) -> None:
    import threading

    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    real = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    loop_thread = threading.get_ident()
    seen: list[int] = []
    raw: list[int] = []
    got = asyncio.Event()

    def handler(key: str, data: bytes) -> None:
        seen.append(threading.get_ident())
        got.set()

    held: list = []  # queries kept open by the loop (raw Zenoh: Bus.queryable would finish them)
    try:
        real.subscribe(fleet.keys.root + "/test/ping", handler)
        real.subscribe_raw(
            fleet.keys.root + "/test/ping", lambda k, d: raw.append(threading.get_ident())
        )
        decl = real.session.declare_queryable(
            fleet.keys.root + "/test/held", lambda q: real.post(held.append, q)
        )
        await asyncio.sleep(0.3)
        bus.put(fleet.keys.root + "/test/ping", b"x")
        await asyncio.wait_for(got.wait(), timeout=10)
        for _ in range(200):
            if raw:
                break
            await asyncio.sleep(0.02)
        assert seen and all(t == loop_thread for t in seen)  # handlers: on the loop
        assert raw and all(t != loop_thread for t in raw)  # raw sinks: on Zenoh's thread
        # if ``get`` blocked the loop, the held query could never reach this loop, nor be
        # answered from it: the get would come back empty at its timeout
        asking = asyncio.ensure_future(bus.get(fleet.keys.root + "/test/held", None, timeout=8.0))
        for _ in range(400):
            if held:
                break
            await asyncio.sleep(0.02)
        assert held, "the query never reached the loop"
        q = held[0]
        q.reply(q.key_expr, b"answer")
        q.drop()
        assert await asyncio.wait_for(asking, timeout=10) == [b"answer"]
        decl.undeclare()
    finally:
        real.close()
        bus.close()


def test_local_launcher_runs_the_dispatched_stream_secured(tmp_path: Path) -> None:
    """The launcher with --secure: every child connects over mutual TLS with its own
    certificate to a router with access control by certificate (the plain path is what
    every other fleet test runs): the whole stream runs under the generated rules."""
    name = unique("l")
    report = tmp_path / "run.json"
    cmd = [
        sys.executable,
        str(ROOT / "deploy" / "local.py"),
        "--env",
        "warehouse",
        "--robots",
        "5",
        "--tasks",
        "1",
        "--speed",
        str(SPEED),
        "--seed",
        "3",
        "--first-delay",
        "4",
        "--port",
        "0",
        "--fleet",
        name,
        "--report",
        str(report),
        "--logdir",
        str(tmp_path / "logs"),
        "--secure",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rep = json.loads(report.read_text())
    assert rep["tasks_total"] == rep["tasks_completed"] == 5
    assert rep["collisions"] == 0 and rep["missed_deadlines"] == 0
    assert rep["window_violations"] == 0 and rep["token_overlaps"] == 0
    assert rep["handovers"] >= 5
    assert "tasks        : 5/5 completed" in proc.stdout
    certs = tmp_path / "logs" / "certs"
    assert "(secure)" in proc.stdout and "router on tls/127.0.0.1:" in proc.stdout
    assert {p.stat().st_mode & 0o777 for p in certs.iterdir()} == {0o600}
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "logs").glob("*.log"))
    assert "names another robot" not in logs and "ALERT forged" not in logs
    assert not leftovers(name)


async def test_killed_agent_restarts_and_works_again(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.events("r4"), ev)
    try:
        await asyncio.sleep(0.3)
        await submit(bus, fleet, "r4", b'{"goal": "E99", "task_id": "before-kill"}')
        await ev.wait_for(lambda e: e.task_id == "before-kill" and e.kind == "arrived", 90)
        # move the token away from r4 first (losing a holder is the regeneration case)
        bus.subscribe(fleet.keys.events("r2"), ev)
        await submit(bus, fleet, "r2", b'{"goal": "E70", "task_id": "token-away"}')
        await ev.wait_for(lambda e: e.task_id == "token-away" and e.kind == "planned", 60)
        old = fleet.kids.procs["r4"]
        old.send_signal(signal.SIGKILL)
        old.wait(timeout=10)
        fleet.restart("r4")  # with its original --start, which is no longer where it is
        joined = await ev.wait_for(lambda e: e.kind == "joined", timeout=60)
        assert joined.goal == "E99"  # it learned from Φ where it stands
        await submit(bus, fleet, "r4", b'{"goal": "E95", "task_id": "after-restart"}')
        planned = await ev.wait_for(lambda e: e.task_id == "after-restart" and e.kind == "planned")
        assert planned.start == "E99"
        await ev.wait_for(lambda e: e.task_id == "after-restart" and e.kind == "arrived", 90)
    finally:
        bus.close()


async def test_router_restart_loses_no_task(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.events("r3"), ev)
    try:
        await asyncio.sleep(0.3)
        await submit(bus, fleet, "r3", b'{"goal": "E66", "task_id": "across-restart"}')
        await ev.wait_for(lambda e: e.task_id == "across-restart" and e.kind == "planned", 60)
        router = fleet.kids.procs["router"]
        router.send_signal(signal.SIGKILL)
        router.wait(timeout=10)
        await asyncio.sleep(2.0)  # the fleet is cut off: robots keep to committed plans
        fleet.restart_router()
        # the accepted task still completes, and new tasks are taken after reconnection
        await ev.wait_for(lambda e: e.task_id == "across-restart" and e.kind == "arrived", 90)
        deadline = asyncio.get_running_loop().time() + 60
        answer = None
        while answer is None and asyncio.get_running_loop().time() < deadline:
            replies = await bus.get(
                fleet.keys.task("r3"), b'{"goal": "E64", "task_id": "after-router"}', timeout=2.0
            )
            answer = json.loads(replies[0]) if replies else None
            if answer is None:
                await asyncio.sleep(1.0)
        assert answer is not None and answer["accepted"] is True, answer
        await ev.wait_for(lambda e: e.task_id == "after-router" and e.kind == "arrived", 90)
    finally:
        bus.close()


async def test_killed_agent_keeps_its_accepted_tasks(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.events("r0"), ev)
    try:
        await asyncio.sleep(0.3)
        for goal, tid in (("E10", "j1"), ("E12", "j2"), ("E14", "j3")):
            body = json.dumps({"goal": goal, "task_id": tid}).encode()
            (reply,) = await bus.get(fleet.keys.task("r0"), body, timeout=5.0)
            assert json.loads(reply)["accepted"] is True
        await ev.wait_for(lambda e: e.task_id == "j1" and e.kind == "departed", 60)
        # move the token away from r0 before killing it (holder loss is another case)
        bus.subscribe(fleet.keys.events("r2"), ev)
        await submit(bus, fleet, "r2", b'{"goal": "E72", "task_id": "token-away-2"}')
        await ev.wait_for(lambda e: e.task_id == "token-away-2" and e.kind == "planned", 60)
        old = fleet.kids.procs["r0"]
        old.send_signal(signal.SIGKILL)
        old.wait(timeout=10)
        fleet.restart("r0")
        await ev.wait_for(lambda e: e.robot == "r0" and e.kind == "joined", timeout=60)
        for tid in ("j1", "j2", "j3"):  # none lost: j1 may have finished while it was down
            await ev.wait_for(lambda e, t=tid: e.task_id == t and e.kind == "arrived", 120)
    finally:
        bus.close()
