"""World process: moves every robot's body through its committed trajectories.

It is the only source of positions: it publishes ``Poses`` (msgpack) on
``cobra/<fleet>/world/poses`` at ``rate_hz`` (10 Hz by default).

Bodies are moved by :class:`execution.executor.Executor` (``--execution precedence``, the
default): never ahead of their plans nor faster than planned, late when a delay holds them
(``--delay-stops``, ``--delay-slow``, ``--delay-stop ROBOT@T+D``, or a JSON
``{"robot": "r3", "duration_s": 15}`` on ``cobra/<fleet>/world/control``; no duration:
frozen for good), waiting at an occurrence boundary for every robot planned to pass there
before them. ``--execution timed`` runs late bodies by their plans' clock (they may meet);
``plan`` moves bodies exactly as committed (no delays, the behaviour before late robots).
Each body's executed motion, its last occurrence left and whom it waits for go out as
``Progress`` (msgpack) on ``cobra/<fleet>/robots/<id>/progress`` at ``progress_hz``, on
advanced publishers (a router restart loses none; each message starts where the previous
one ended, so a hole is seen as one);
``delayed``/``resumed`` events on the robot's events key.

A paused robot (``cobra robot pause``, issue 29) tells its body to hold
(:class:`fleet.messages.BodyHold` on ``cobra/<fleet>/robots/<id>/hold``, only that robot's
certificate may write there): the world stops the body where it is, or at its next
departure if it stands, in stops of :attr:`World.hold_chunk` fleet s renewed while the
hold lasts (shown as one ``delayed`` event, "held", with no end, and one ``resumed``), and
lets it go on within one chunk of the order to go on. Execution by precedence keeps every
other body off it meanwhile (docs/PROTOCOL.md, "Pause").

    python -m simulator.world --fleet demo --connect tcp/127.0.0.1:7447 --epoch E --speed 2 \
        --delay-stops 1:2-10
"""

from __future__ import annotations

import asyncio
import math
import signal
import sys
from collections.abc import Callable

from pydantic import BaseModel, Field, ValidationError

from execution.delays import DelayConfig, Delays
from execution.executor import Executor
from fleet.acl import WORLD
from fleet.bus import ROUTER, client_config, open_bus_waiting
from fleet.cli import config_or_exit
from fleet.clock import SharedClock
from fleet.keys import Keys, robot_of, sender_of
from fleet.messages import BodyHold, DelayCommand, Event, Poses, Progress, TrajectoryMsg
from fleet.wire import WireError, from_json, pack, to_json, unpack
from planner.environment import RADIUS
from planner.terp import DELTA
from planner.trajectory import Trajectory


class WorldConfig(BaseModel):
    """World process settings."""

    fleet: str = Field(default="demo", description="fleet name")
    connect: list[str] = Field(default_factory=lambda: [ROUTER], description="Zenoh router")
    epoch: float = Field(description="shared clock epoch (Unix s)")
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    rate_hz: float = Field(default=10.0, gt=0, description="pose publications per second")
    execution: str = Field(
        default="precedence",
        pattern="^(precedence|switch|timed|plan)$",
        description="how bodies follow their plans: precedence, switch (precedence with "
        "switchable order), timed or plan",
    )
    delay_stops: str | None = Field(default=None, description="RATE_PER_MIN:MIN_S-MAX_S")
    delay_slow: float | None = Field(default=None, description="share of pieces at half speed")
    delay_stop: list[str] = Field(default_factory=list, description="ROBOT@T+D (D: s or inf)")
    delay_seed: int = Field(default=1, description="seed of the random delays")
    delta: float = Field(default=DELTA, gt=0, description="the fleet's time step δ (s)")
    radius: float = Field(default=RADIUS, gt=0, description="body radius (m) for precedence")
    progress_hz: float = Field(default=2.0, gt=0, description="progress messages per second")


class World:
    """Bodies: the latest trajectory per robot (``executor`` None) or executed by it."""

    def __init__(self, executor: Executor | None = None, hold_chunk: float = 1.0) -> None:
        self.trajectories: dict[str, Trajectory] = {}
        self.executor = executor
        self._sent: dict[str, tuple[float, float, float]] = {}  # last knot sent per body
        self.hold_chunk = hold_chunk
        """How long (fleet s) each stop of a held body lasts (renewed while it is held)."""
        self.held: set[str] = set()
        """Bodies whose robot said hold (paused)."""
        self._hold_seq: dict[str, int] = {}
        self._pending: set[str] = set()  # a hold stop ordered, not yet begun
        self._renewed: dict[str, float] = {}  # the stop end a renewal was ordered for
        self._noted: set[str] = set()  # its "held" delayed event went out

    def hold(self, msg: BodyHold, now: float) -> bool:
        """A robot's order to its body (a stale one, by ``seq``, is ignored); True if
        it changed anything."""
        ex = self.executor
        if ex is None or msg.robot not in ex.bodies or msg.seq <= self._hold_seq.get(msg.robot, -1):
            return False
        self._hold_seq[msg.robot] = msg.seq
        if msg.hold and msg.robot not in self.held:
            self.held.add(msg.robot)
            self.tick_holds(now)
            return True
        if not msg.hold and msg.robot in self.held:
            self.held.discard(msg.robot)
            self._pending.discard(msg.robot)
            return True
        return False

    def tick_holds(self, now: float) -> None:
        """Keep every held body stopped: a new stop when none is on or ordered, a renewal
        when the one on ends within half a chunk."""
        ex = self.executor
        if ex is None:
            return
        ex.run_until(now)
        for r in sorted(self.held):
            if ex.stopped(r, now):
                self._pending.discard(r)
                end = ex.resume_at(r, now)
                if end is not None and end - now < self.hold_chunk / 2:
                    if self._renewed.get(r, -math.inf) < end:
                        self._renewed[r] = end
                        ex.stop(r, self.hold_chunk, now)
            elif r not in self._pending:
                self._pending.add(r)
                ex.stop(r, self.hold_chunk, now)

    def commit(self, robot: str, traj: Trajectory, now: float | None = None) -> None:
        """A robot committed a new trajectory (from its start time on it replaces the old)."""
        self.trajectories[robot] = traj
        if self.executor is not None:
            self.executor.commit(robot, traj, traj.start_time if now is None else now)

    def poses(self, t: float) -> Poses:
        """Every robot's position at fleet time ``t``."""
        ex = self.executor
        if ex is None:
            pos = {r: tr.position(t) for r, tr in sorted(self.trajectories.items())}
            return Poses(t=t, poses=pos)
        ex.run_until(t)
        return Poses(t=t, poses={r: ex.position(r, t) for r in sorted(ex.bodies)})

    def progress(self, t: float) -> list[Progress]:
        """Each body's progress since the last call: its executed knots from the last
        one sent (so a message that does not start where the previous ended tells of lost
        messages: :mod:`simulator.monitor_bodies`) up to ``t``."""
        ex = self.executor
        if ex is None:
            return []
        ex.run_until(t)
        ex.progress.clear()
        out = []
        for r in sorted(ex.bodies):
            knots = ex.executed_since(r, t)
            last = self._sent.get(r)
            if last is not None and knots and knots[0][0] > last[0]:
                knots.insert(0, last)
            if knots:
                self._sent[r] = knots[-1]
            resume = None if r in self.held else ex.resume_at(r, t)  # held: no end known
            out.append(Progress(
                robot=r, t=t, left=ex.graph.cur[r] - 1, waiting_for=ex.waiting(r),
                late_s=ex.late(r, t), stopped=ex.stopped(r, t), resume_at=resume,
                knots=knots,
            ))  # fmt: skip
        return out

    def events(self) -> list[Event]:
        """``delayed``/``resumed`` events since the last call."""
        ex = self.executor
        if ex is None:
            return []
        out = []
        for n in ex.notes:
            reason, delay = n.reason, n.delay_s
            if n.robot in self.held:  # one "delayed" for the whole hold, no "resumed"
                if n.kind == "resumed" or n.robot in self._noted:
                    continue
                self._noted.add(n.robot)
                reason, delay = "held: its robot is paused", None
            elif n.kind == "resumed" and n.robot in self._noted:
                self._noted.discard(n.robot)
                reason = "its robot resumed"
            out.append(Event(robot=n.robot, kind=n.kind, t=n.t, reason=reason,  # type: ignore[arg-type]
                             delay_s=delay if delay is None or math.isfinite(delay) else None,
                             late_s=n.late_s))  # fmt: skip
        ex.notes.clear()
        return out


def make_world(cfg: WorldConfig) -> World:
    """The world a config describes; ValueError (one line) on bad delay options."""
    if cfg.execution == "plan":
        if cfg.delay_stops or cfg.delay_slow or cfg.delay_stop:
            raise ValueError("--execution plan moves bodies exactly as planned: no delays")
        return World()
    dc = DelayConfig.parse(cfg.delay_stops, cfg.delay_slow, cfg.delay_stop, cfg.delay_seed)
    by_order = cfg.execution in ("precedence", "switch")
    ex = Executor(cfg.radius, cfg.delta, Delays(dc), by_order, switching=cfg.execution == "switch")
    # a held body's stops outlast a few of the loop's periods (fleet s)
    return World(ex, hold_chunk=max(1.0, 4.0 * cfg.speed / cfg.rate_hz))


READY = "world: ready"
"""Printed (stderr) once subscribed: from then on no trajectory is missed."""


async def run(cfg: WorldConfig) -> None:
    """Run the world until SIGTERM/SIGINT."""
    keys = Keys(cfg.fleet)
    clock = SharedClock(cfg.epoch, cfg.speed)
    world = make_world(cfg)
    bus = await open_bus_waiting(
        lambda: client_config(WORLD, cfg.connect),
        lambda text: print(f"world: {text}", file=sys.stderr, flush=True),
    )

    def on_traj(key: str, data: bytes) -> None:
        try:
            msg = unpack(data, TrajectoryMsg)
            if msg.robot != robot_of(key):  # only rX's certificate may write rX's key
                raise ValueError(f"it names robot {msg.robot!r}")
            world.commit(msg.robot, Trajectory(msg.knots), clock.now())
        except (WireError, ValueError) as exc:
            print(f"world: ignored trajectory on {key}: {exc}".splitlines()[0], file=sys.stderr)

    def on_control(key: str, data: bytes) -> None:
        try:
            cmd = from_json(data, DelayCommand)
            if world.executor is None or cmd.robot not in world.executor.bodies:
                raise ValueError(f"no body {cmd.robot!r} to stop")
            d = math.inf if cmd.duration_s is None else cmd.duration_s
            print(f"world: stop {cmd.robot} from operator {sender_of(key)}", file=sys.stderr)
            world.executor.stop(cmd.robot, d, clock.now())
        except (WireError, ValidationError, ValueError) as exc:
            print(f"world: ignored control on {key}: {exc}".splitlines()[0], file=sys.stderr)

    def on_hold(key: str, data: bytes) -> None:
        try:
            msg = from_json(data, BodyHold)
            if msg.robot != robot_of(key):  # only rX's certificate may write rX's key
                raise ValueError(f"it names robot {msg.robot!r}")
            if world.hold(msg, clock.now()):
                what = "hold" if msg.hold else "go on"
                print(f"world: {msg.robot} says {what}", file=sys.stderr)
        except (WireError, ValueError) as exc:
            print(f"world: ignored hold on {key}: {exc}".splitlines()[0], file=sys.stderr)

    bus.subscribe_reliable(keys.all_trajectories, on_traj)  # recovered after an outage
    bus.subscribe_reliable(keys.all_holds, on_hold, history=1)  # the last order of each
    bus.subscribe(keys.world_control, on_control)
    print(READY, file=sys.stderr, flush=True)  # the launcher starts the robots after this
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    period = 1.0 / cfg.rate_hz
    next_progress = 0.0
    # progress on advanced publishers, one per body: what is published while the router
    # is away reaches the monitor from their caches (plain puts were lost: a hole)
    progress_pubs: dict[str, Callable[[bytes], None]] = {}
    try:
        while not stop.is_set():
            now = clock.now()
            world.tick_holds(now)
            bus.put(keys.poses, pack(world.poses(now)))
            for ev in world.events():
                bus.put(keys.events(ev.robot), to_json(ev))
            if now >= next_progress:
                next_progress = now + cfg.speed / cfg.progress_hz
                for pr in world.progress(now):
                    put = progress_pubs.get(pr.robot)
                    if put is None:
                        put = progress_pubs[pr.robot] = bus.publisher(keys.progress(pr.robot))
                    put(pack(pr))
            try:
                await asyncio.wait_for(stop.wait(), timeout=period)
            except TimeoutError:
                pass
    finally:
        bus.close()


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    cfg = config_or_exit(WorldConfig, "simulator.world", __doc__, argv)
    if cfg is None:
        return 2
    try:
        make_world(cfg)
    except ValueError as exc:
        print(f"simulator.world: {exc}", file=sys.stderr)
        return 2
    asyncio.run(run(cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
