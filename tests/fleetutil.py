"""Helpers for the integration tests: a fleet of real processes on loopback."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest
import zenoh

from fleet.bus import open_bus, zenoh_config
from fleet.keys import Keys
from fleet.messages import Event
from fleet.wire import from_json

ROOT = Path(__file__).resolve().parents[1]
SPEED = 4.0
STARTS = {"r0": "E0", "r1": "E20", "r2": "E40", "r3": "E60", "r4": "E80"}


def unique(prefix: str) -> str:
    """A fleet name no other run uses (processes are found by it, see :func:`leftovers`)."""
    return f"{prefix}{os.getpid()}x{next(_COUNT)}"


_COUNT = itertools.count()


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

        self.fleet = unique("t")
        self.keys = Keys(self.fleet)
        self.kids = Children(tmp)
        self.report = tmp / "report.json"
        self.epoch = time.time()
        self.state = tmp / "state"
        # the router takes a free port itself and says which: no race for a port
        self.connect = spawn_fleet(
            self.kids,
            "warehouse",
            STARTS,
            "tcp/127.0.0.1:0",
            self.epoch,
            SPEED,
            self.fleet,
            self.report,
            state_dir=self.state,
        )

    def restart(self, robot: str, *extra: str) -> None:
        """Start agent ``robot`` again, as the launcher first did (same id and start),
        with ``extra`` arguments."""
        from deploy.local import agent_args

        args = agent_args(
            robot, STARTS[robot], "warehouse", self.connect, self.epoch, SPEED, self.fleet,
            self.state, extra,
        )  # fmt: skip
        self.kids.start(robot, args)

    def monitor_report(self) -> dict | None:
        """Ask the monitor to stop and return its report (None if it wrote none)."""
        if not self.report.exists():
            session = zenoh.open(zenoh_config("client", connect=[self.connect]))
            try:
                session.put(self.keys.control, b'{"cmd": "stop"}')
                end = time.time() + 20
                while not self.report.exists() and time.time() < end:
                    time.sleep(0.2)
            finally:
                session.close()
        return json.loads(self.report.read_text()) if self.report.exists() else None

    def restart_router(self) -> None:
        """Start the router again on the same endpoint."""
        from deploy.local import start_router_on

        start_router_on(self.kids, self.connect)

    def stop(self) -> dict[str, int | None]:
        self.kids.stop_all(grace=8.0)
        return {n: p.returncode for n, p in self.kids.procs.items()}


def fleet_fixture(tmp_path_factory: pytest.TempPathFactory):
    f = Fleet(tmp_path_factory.mktemp("fleet"))
    try:
        asyncio.run(_wait_joined(f))
        yield f
    finally:
        report = f.monitor_report()
        codes = f.stop()
        logs = {p.name: p.read_text()[-2000:] for p in f.kids.logdir.glob("*.log")}
        bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGTERM)}
        assert not bad, (bad, logs)
        assert not leftovers(f.fleet), leftovers(f.fleet)
        assert report is not None, "the monitor wrote no report"
        assert report["collisions"] == 0, [a for a in report["alerts"] if "collision" in a["kind"]]
        assert report["token_overlaps"] == 0 and report["window_violations"] == 0, [
            a for a in report["alerts"] if a["kind"] != "rejected-task"
        ]


async def _wait_joined(
    f: Fleet, timeout: float = 90.0, robots: dict[str, str] | None = None
) -> None:
    starts = STARTS if robots is None else robots
    bus = await open_bus(zenoh_config("client", connect=[f.connect]))
    joined: set[str] = set()
    try:
        end = time.time() + timeout
        while time.time() < end and len(joined) < len(starts):
            for r in starts:
                if r in joined:
                    continue
                replies = await bus.get(f.keys.status(r), None, timeout=1.0)
                if replies and json.loads(replies[0])["joined"]:
                    joined.add(r)
            dead = f.kids.dead()
            assert not dead, f"{dead} died: see {f.kids.logdir}"
            await asyncio.sleep(0.3)
        assert len(joined) == len(starts), f"only {sorted(joined)} joined"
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


async def submit(bus, fleet: Fleet, robot: str, task: bytes) -> str:
    """Send ``task`` to ``robot`` as a query; assert it is accepted; return its task id."""
    (reply,) = await bus.get(fleet.keys.task(robot), task, timeout=5.0)
    answer = json.loads(reply)
    assert answer["accepted"] is True, answer
    return str(answer["task_id"])
