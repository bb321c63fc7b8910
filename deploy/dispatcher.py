"""Dispatcher: issues the thesis task stream to a live fleet over Zenoh.

Every robot gets ``tasks`` relocation tasks in turn, each to a random endpoint that is
nobody's current destination; the first after a random delay in [0, ``first_delay``] s of
fleet time once every robot has joined, the next when the robot reports ``arrived``.

Events are read with an advanced subscriber (:mod:`fleet.bus`): those sent while the
router was away come once it is back; a loss beyond the robots' caches is reported to
``on_miss`` (by default a line on stderr).

A robot that restarts keeps its accepted tasks (its journal), so it gets a new task on
rejoining only if it has none; a task sent while it was down was never accepted and is
sent again (same id). A task put while the network was cut reaches nobody: every task the
robot has not answered (accepted or rejected) is sent again every ``resend_after`` wall
seconds, with the same id; a robot that had it after all rejects the copy as a duplicate,
which counts as accepted.

As a process (one per host of a fleet over several hosts, each serving its own robots
with its own goals)::

    python -m deploy.dispatcher --fleet demo --connect tcp/127.0.0.1:7447 --epoch E \
        --robot r0=E1 --robot r3=E7 --goal E2 --goal E9 --tasks 3 --report d.json
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

from fleet.acl import operator_name
from fleet.bus import ROUTER, Bus
from fleet.clock import SharedClock
from fleet.keys import Keys, robot_of
from fleet.messages import Event
from fleet.wire import WireError, from_json

RESEND = 2.0
"""A task not answered within this many wall seconds is put again (same id)."""


@dataclass
class Dispatcher:
    """Thesis task stream for ``starts`` (robot → start endpoint)."""

    bus: Bus
    keys: Keys
    clock: SharedClock
    endpoints: list[str]
    starts: dict[str, str]
    tasks: int = 4
    seed: int = 1
    first_delay: float = 30.0
    dispatch: bool = True
    on_event: Callable[[Event], None] | None = None
    on_miss: Callable[[str, int], None] | None = None
    resend_after: float = RESEND
    wall: Callable[[], float] = time.monotonic
    joined: set[str] = field(default_factory=set)
    arrived: int = 0
    rejected: int = 0
    issued: int = 0
    missed: int = 0
    resent: int = 0

    def __post_init__(self) -> None:
        self.sent: dict[str, dict[str, dict[str, str]]] = {r: {} for r in self.starts}
        self.sent_at: dict[str, float] = {}  # task id -> when last put (``wall``)
        self.open: dict[str, set[str]] = {r: set() for r in self.starts}
        self.previous: dict[str, str] = {}
        self.serial = {r: 0 for r in self.starts}
        self.rng = np.random.default_rng(self.seed)
        self.destination = dict(self.starts)
        self.remaining = {r: self.tasks for r in self.starts}
        self.all_joined = asyncio.Event()
        self.done = asyncio.Event()
        self.total = self.tasks * len(self.starts)

    def start(self) -> None:
        """Listen to every robot's events."""
        self.bus.subscribe_reliable(self.keys.all_events, self._on_event, on_miss=self._missed)

    def _missed(self, source: str, n: int) -> None:
        self.missed += n
        if self.on_miss is not None:
            self.on_miss(source, n)
        else:
            print(f"dispatcher: {n} event(s) on {source} are lost", file=sys.stderr, flush=True)

    def _on_event(self, key: str, data: bytes) -> None:
        try:
            ev = from_json(data, Event)
        except WireError:
            return
        if ev.robot != robot_of(key):  # only that robot (or the world) may write its key
            print(f"dispatcher: dropped an event on {key} naming {ev.robot}", file=sys.stderr)
            return
        if self.on_event:
            self.on_event(ev)
        if ev.robot not in self.starts:
            return
        tid = ev.task_id or ""
        if ev.kind == "joined":
            if ev.robot in self.joined and self.dispatch and self.all_joined.is_set():
                self._rejoined(ev.robot)
            self._joined(ev.robot, ev.goal)
        elif ev.kind == "departed":
            self.previous.pop(ev.robot, None)  # it has left where it stood
        elif ev.kind == "accepted":
            self._answered(ev.robot, tid)
        elif ev.kind == "arrived":
            self._answered(ev.robot, tid)  # its "accepted" may be lost (beyond the caches)
            if tid not in self.open[ev.robot]:
                return  # a repeated report
            self.open[ev.robot].discard(tid)
            self.arrived += 1
            if self.dispatch:
                self.issue(ev.robot)
            if self.arrived >= self.total:
                self.done.set()
        elif ev.kind == "rejected":
            if (ev.reason or "").startswith("duplicate task id"):
                self._answered(ev.robot, tid)  # a task we sent again had been accepted
                return
            self.rejected += 1
            ours = self.sent[ev.robot].pop(tid, None) is not None or tid in self.open[ev.robot]
            self.open[ev.robot].discard(tid)  # (a queued task may be rejected at its grant)
            if ours and self.dispatch:
                # the robot stays where it was going; it gets another task instead
                self.destination[ev.robot] = self.previous.get(ev.robot, self.starts[ev.robot])
                self.remaining[ev.robot] += 1
                self.issue(ev.robot)

    def _answered(self, robot: str, tid: str) -> None:
        """``robot`` has task ``tid`` (accepted): no more copies of it."""
        if self.sent[robot].pop(tid, None) is not None:
            self.sent_at.pop(tid, None)
            self.open[robot].add(tid)

    def _put(self, robot: str, task: dict[str, str]) -> None:
        self.sent_at[task["task_id"]] = self.wall()
        self.bus.put(self.keys.task(robot, operator_name()), json.dumps(task).encode())

    def resend(self) -> int:
        """Put again every task unanswered for ``resend_after`` s; how many."""
        now, n = self.wall(), 0
        for robot, tasks in self.sent.items():
            for tid, task in tasks.items():
                if now - self.sent_at.get(tid, now) >= self.resend_after:
                    self._put(robot, task)
                    n += 1
        self.resent += n
        return n

    async def resend_loop(self) -> None:
        """Run :meth:`resend` forever (cancel it to stop)."""
        while True:
            await asyncio.sleep(self.resend_after / 2)
            self.resend()

    def _rejoined(self, robot: str) -> None:
        """A restarted robot: resend what it never accepted; a new task if it has none."""
        for task in list(self.sent[robot].values()):
            self._put(robot, task)
        if not self.sent[robot] and not self.open[robot]:
            self.issue(robot)

    def issue(self, robot: str) -> None:
        """Send ``robot`` its next task, if it has one left."""
        if self.remaining[robot] <= 0:
            return
        # nobody's destination, nor where a robot stands until it departs for its new one
        taken = set(self.destination.values()) | set(self.previous.values())
        free = [e for e in self.endpoints if e not in taken]
        goal = free[int(self.rng.integers(len(free)))]
        self.previous[robot] = self.destination[robot]
        self.destination[robot] = goal
        self.serial[robot] += 1
        k = self.serial[robot]
        self.remaining[robot] -= 1
        self.issued += 1
        # a refused task is replaced by another (below), so it must not wait for its goal
        task = {"goal": goal, "task_id": f"{robot}-t{k}", "if_busy": "reject"}
        self.sent[robot][task["task_id"]] = task
        self._put(robot, task)

    def _joined(self, robot: str, at: str | None) -> None:
        self.joined.add(robot)
        if at:
            self.destination[robot] = at
        if self.joined >= set(self.starts):
            self.all_joined.set()

    async def poll_joins(self, period: float = 1.0) -> None:
        """Until every robot has joined, ask the others' status: a robot that joined
        before this dispatcher listened (its ``joined`` event is gone) counts too."""
        while not self.all_joined.is_set():
            for robot in sorted(set(self.starts) - self.joined):
                try:
                    replies = await self.bus.get(self.keys.status(robot), None, timeout=period)
                    status = json.loads(replies[0]) if replies else {}
                except (ValueError, IndexError, RuntimeError):
                    continue
                if isinstance(status, dict) and status.get("joined") is True:
                    at = status.get("at")
                    self._joined(robot, at if isinstance(at, str) else None)
            await asyncio.sleep(period)

    async def run(self) -> None:
        """Wait for every robot, then issue first tasks after their random delays."""
        polling = asyncio.ensure_future(self.poll_joins())
        try:
            await self.all_joined.wait()
        finally:
            polling.cancel()
        if not self.dispatch:
            return
        resending = asyncio.ensure_future(self.resend_loop())
        try:
            t0 = self.clock.now()
            first = sorted((float(self.rng.uniform(0, self.first_delay)), r) for r in self.starts)
            for delay, robot in first:
                wait = self.clock.wall_delay(t0 + delay)
                if wait > 0:
                    await asyncio.sleep(wait)
                self.issue(robot)
            await asyncio.Event().wait()  # resend until cancelled
        finally:
            resending.cancel()


class DispatcherConfig(BaseModel):
    """Settings of a dispatcher process (a fleet's operator on one host, say)."""

    fleet: str = Field(default="demo", description="fleet name")
    connect: list[str] = Field(default_factory=lambda: [ROUTER], description="Zenoh router")
    epoch: float = Field(description="shared clock epoch (Unix s)")
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    robot: list[str] = Field(min_length=1, description="NAME=START: a robot it serves")
    goal: list[str] = Field(min_length=1, description="an endpoint its tasks may go to")
    tasks: int = Field(default=4, ge=0, description="tasks per robot")
    seed: int = Field(default=1, description="random goals and first delays")
    first_delay: float = Field(default=30.0, ge=0, description="first tasks within (fleet s)")
    timeout: float = Field(default=600.0, gt=0, description="give up after (wall s)")
    duration: float | None = Field(
        default=None,
        gt=0,
        description="issue tasks for this long (wall s after all joined), then only let "
        "the accepted ones finish (--tasks is then a cap)",
    )
    report: str | None = Field(default=None, description="write its counts (JSON) here")


JOINED = "dispatcher: all joined"
"""What a dispatcher process prints once every robot it serves has joined."""


async def serve(cfg: DispatcherConfig) -> dict[str, object]:
    """Issue the task stream to ``cfg``'s robots until they finished it or the timeout."""
    import sys
    import time

    from fleet.bus import client_config, open_bus

    starts = dict(r.split("=", 1) for r in cfg.robot)
    goals = sorted(set(cfg.goal) | set(starts.values()))
    bus = await open_bus(client_config(operator_name(), cfg.connect))
    disp = Dispatcher(bus, Keys(cfg.fleet), SharedClock(cfg.epoch, cfg.speed), goals, starts,
                      tasks=cfg.tasks, seed=cfg.seed, first_delay=cfg.first_delay)  # fmt: skip
    disp.start()
    runner = asyncio.ensure_future(disp.run())
    end = time.monotonic() + cfg.timeout
    stop_issuing = None
    status = "timeout"
    try:
        while time.monotonic() < end:
            if disp.all_joined.is_set() and status == "timeout":
                status = "joined"
                print(JOINED, flush=True)
                stop_issuing = time.monotonic() + cfg.duration if cfg.duration else None
            if stop_issuing is not None and time.monotonic() >= stop_issuing:
                disp.dispatch = False  # drain: the accepted tasks finish, no new ones
            open_ = sum(map(len, disp.open.values())) + sum(map(len, disp.sent.values()))
            if disp.arrived >= disp.total or (not disp.dispatch and open_ == 0):
                status = "done"
                break
            await asyncio.sleep(0.2)
    finally:
        runner.cancel()
        bus.close()
    lost = sorted(t for r in starts for t in [*disp.open[r], *disp.sent[r]])
    out: dict[str, object] = {"status": status, "robots": sorted(starts),
                              "total": disp.issued if cfg.duration else disp.total,
                              "arrived": disp.arrived, "issued": disp.issued,
                              "rejected": disp.rejected, "resent": disp.resent,
                              "unfinished": lost,
                              "joined": sorted(disp.joined)}  # fmt: skip
    print(f"dispatcher: {json.dumps(out)}", file=sys.stderr, flush=True)
    if cfg.report:
        Path(cfg.report).write_text(json.dumps(out))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m deploy.dispatcher``: the task stream of some robots; exit 0 when done."""
    import sys

    from fleet.cli import config_or_exit

    cfg = config_or_exit(DispatcherConfig, "deploy.dispatcher", __doc__, argv)
    if cfg is None:
        return 2
    if any("=" not in r for r in cfg.robot):
        print("dispatcher: error: --robot takes NAME=START", file=sys.stderr)
        return 2
    return 0 if asyncio.run(serve(cfg))["status"] == "done" else 1


if __name__ == "__main__":
    raise SystemExit(main())
