"""Integration tests over real Zenoh on loopback: router, world, monitor, 5 agents.

The fleet runs 4x faster than real time. Tasks come from the dispatcher
(``deploy/local.py``), from the ``zenoh`` command-line client, and from a test session.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.keys import Keys
from agents.messages import Event
from agents.wire import from_json
from agents.zbus import open_bus, zenoh_config

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SPEED = 4.0
STARTS = {"r0": "E0", "r1": "E20", "r2": "E40", "r3": "E60", "r4": "E80"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def leftovers(tag: str) -> list[str]:
    """Processes whose command line mentions ``tag`` (our unique fleet name/port)."""
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if tag in cmd and "pytest" not in cmd:
            out.append(f"{pid}: {cmd[:120]}")
    return out


class Fleet:
    """A running fleet without dispatcher (tasks are injected by the tests)."""

    def __init__(self, tmp: Path) -> None:
        sys.path.insert(0, str(ROOT))
        from deploy.local import Children, spawn_fleet

        self.port = free_port()
        self.fleet = f"t{self.port}"
        self.connect = f"tcp/127.0.0.1:{self.port}"
        self.keys = Keys(self.fleet)
        self.kids = Children(tmp)
        self.report = tmp / "report.json"
        self.epoch = time.time()
        spawn_fleet(
            self.kids, "warehouse", STARTS, self.connect, self.epoch, SPEED, self.fleet, self.report
        )

    def stop(self) -> dict[str, int | None]:
        self.kids.stop_all(grace=8.0)
        return {n: p.returncode for n, p in self.kids.procs.items()}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory):
    f = Fleet(tmp_path_factory.mktemp("fleet"))
    try:
        asyncio.run(_wait_joined(f))
        yield f
    finally:
        codes = f.stop()
        logs = {p.name: p.read_text()[-2000:] for p in f.kids.logdir.glob("*.log")}
        bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGTERM)}
        assert not bad, (bad, logs)
        assert not leftovers(f.fleet), leftovers(f.fleet)


async def _wait_joined(f: Fleet, timeout: float = 90.0) -> None:
    bus = await open_bus(zenoh_config("client", connect=[f.connect]))
    joined: set[str] = set()
    try:
        end = time.time() + timeout
        while time.time() < end and len(joined) < len(STARTS):
            for r in STARTS:
                if r in joined:
                    continue
                replies = await bus.get(f.keys.status(r), None, timeout=1.0)
                if replies and json.loads(replies[0])["joined"]:
                    joined.add(r)
            dead = f.kids.dead()
            assert not dead, f"{dead} died: see {f.kids.logdir}"
            await asyncio.sleep(0.3)
        assert len(joined) == len(STARTS), f"only {sorted(joined)} joined"
    finally:
        bus.close()


class Events:
    """Collects every robot's events in a test."""

    def __init__(self) -> None:
        self.items: list[Event] = []
        self.new = asyncio.Event()

    def __call__(self, key: str, data: bytes) -> None:
        self.items.append(from_json(data, Event))
        self.new.set()

    async def wait_for(self, pred, timeout: float = 60.0) -> Event:
        end = time.time() + timeout
        while True:
            for e in self.items:
                if pred(e):
                    return e
            left = end - time.time()
            if left <= 0:
                raise AssertionError(
                    f"no such event; saw {[(e.robot, e.kind) for e in self.items]}"
                )
            self.new.clear()
            try:
                await asyncio.wait_for(self.new.wait(), timeout=left)
            except TimeoutError:
                pass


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


async def test_callbacks_run_on_the_loop_and_get_off_it(fleet: Fleet) -> None:
    import threading

    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    loop_thread = threading.get_ident()
    seen: list[int] = []
    got = asyncio.Event()

    def handler(key: str, data: bytes) -> None:
        seen.append(threading.get_ident())
        got.set()

    get_threads: list[int] = []
    real_get = bus.session.get

    def spy(*a, **k):
        get_threads.append(threading.get_ident())
        return real_get(*a, **k)

    bus.session = type(
        "S", (), {"get": staticmethod(spy), "put": bus.session.put, "close": bus.session.close}
    )()
    try:
        real = await open_bus(zenoh_config("client", connect=[fleet.connect]))
        real.subscribe(fleet.keys.root + "/test/ping", handler)
        await asyncio.sleep(0.3)
        bus.put(fleet.keys.root + "/test/ping", b"x")
        await asyncio.wait_for(got.wait(), timeout=10)
        assert seen and all(t == loop_thread for t in seen)
        await bus.get(fleet.keys.status("r3"), None, timeout=2.0)
        assert get_threads and all(t != loop_thread for t in get_threads)
        real.close()
    finally:
        bus.close()


def test_local_launcher_runs_the_dispatched_stream(tmp_path: Path) -> None:
    port = free_port()
    report = tmp_path / "run.json"
    cmd = [
        sys.executable,
        str(ROOT / "deploy" / "local.py"),
        "--env",
        "warehouse",
        "--robots",
        "5",
        "--tasks",
        "2",
        "--speed",
        str(SPEED),
        "--seed",
        "3",
        "--first-delay",
        "4",
        "--port",
        str(port),
        "--fleet",
        f"l{port}",
        "--report",
        str(report),
        "--logdir",
        str(tmp_path / "logs"),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rep = json.loads(report.read_text())
    assert rep["tasks_total"] == rep["tasks_completed"] == 10
    assert rep["collisions"] == 0 and rep["missed_deadlines"] == 0
    assert rep["window_violations"] == 0 and rep["token_overlaps"] == 0
    assert rep["handovers"] >= 10
    assert "tasks        : 10/10 completed" in proc.stdout
    assert not leftovers(f"l{port}") and not leftovers(f":{port}")
