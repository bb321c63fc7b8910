"""The robot agent process: a :class:`agents.robot.RobotNode` over Zenoh.

A thin adapter: it moves bytes between Zenoh and the node, arms the node's timer, runs the
planner in a worker thread, writes the journal and the acceptor's state and carries out the
node's other actions in order. Every decision is the node's, task states, cancels and
the operator's pause and resume included (:meth:`agents.robot.RobotNode.on_task_message`,
:meth:`~agents.robot.RobotNode.task_status`, every record at once on
``robots/<id>/tasks``; a :class:`~agents.robot.Hold` goes out on the robot's ``hold`` key,
which the world obeys); every token query goes one way
(:meth:`AgentProcess._query`). One
asyncio loop; Zenoh callbacks are handed to it (:mod:`fleet.bus`); an idle robot's
beacons and trajectories wait in :mod:`agents.inbox` until its next input or tick.

    python -m agents --id r3 --env warehouse --start E5 --fleet demo --epoch E [--genesis]
"""

from __future__ import annotations

import asyncio
import functools
import gc
import json
import os
import random
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from agents.agent_core import AgentConfig, Plan
from agents.clockwatch import CLOCK_BOUND, CLOCK_WINDOW, ping_interval
from agents.inbox import Inbox
from agents.journal import Journal, read_journal, write_journal
from agents.marker import Marker, boot_id, judge, read_marker, write_marker
from agents.robot import (
    Hold,
    Note,
    Persist,
    Publish,
    RobotAction,
    RobotConfig,
    RobotNode,
)
from agents.slots import SlotFile
from agents.view import VIEW_PLANNERS, plan_with_view
from fleet.bus import CACHE, ROUTER, Bus, client_config, open_bus_waiting
from fleet.clock import SharedClock
from fleet.departures import DepartureLog
from fleet.keys import ANY, Keys, check_name, robot_of, sender_of
from fleet.links import LEASE_MS
from fleet.messages import BodyHold, Progress, TrajectoryMsg
from fleet.wire import WireError, pack, to_json, unpack
from planner.environment import MARGIN
from planner.envjson import load_environment
from planner.planners import DEFAULT_PLANNER, PLANNERS, PLANNING_WINDOW, make_planner
from planner.terp import DELTA, TerpParams
from planner.wellformed import with_checked_margin
from token_protocol import node as tp
from token_protocol.token_messages import (
    Accept,
    Handover,
    Prepare,
    ProtocolError,
    RosterChange,
    TokenRequest,
    TokenSeen,
    decode,
    encode,
    peek_type,
    remember_knots,
)

DIRECT = (Accept, Prepare, Handover)


def claimed_by(msg: Any) -> str | None:
    """The robot a token message says sent it (None: a kind no robot sends). A receiver
    drops it unless that is the robot its key names (:func:`fleet.keys.sender_of`), which
    the access control lets only that robot's certificate write (:mod:`fleet.acl`)."""
    if isinstance(msg, TokenRequest):
        return msg.robot
    if isinstance(msg, TokenSeen):
        return msg.holder
    if isinstance(msg, Accept):
        return msg.token.ballot.robot
    if isinstance(msg, Prepare):
        return msg.ballot.robot
    if isinstance(msg, Handover):
        return msg.sender
    return None


TRACE = bool(os.environ.get("COBRA_TRACE"))
"""``COBRA_TRACE=1``: print every action of the robot to stderr (the agent's log)."""


class AgentProcessConfig(BaseModel):
    """Settings of one agent process; ``python -m agents --help`` is generated from it."""

    id: str = Field(description="robot name (letters, digits, '-', '_')")
    env: str = Field(default="warehouse", description="built-in site or site file")
    start: str = Field(description="endpoint where the robot stands at start")
    fleet: str = Field(default="demo", description="fleet name (key prefix cobra/<fleet>/)")
    connect: list[str] = Field(default_factory=lambda: [ROUTER], description="Zenoh router")
    epoch: float | None = Field(default=None, description="shared clock epoch (Unix s; now)")
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    window: float = Field(default=PLANNING_WINDOW, gt=0, description="planning window w (fleet s)")
    adaptive: bool = Field(default=False, description="adaptive planning window")
    use_progress: bool = Field(
        default=False,
        description="read the bodies' progress: plan with late robots, arrive by the body",
    )
    delta: float = Field(default=DELTA, gt=0, description="TERP time step δ (s)")
    margin: float = Field(
        default=MARGIN,
        ge=0,
        allow_inf_nan=False,
        description="safety margin (m) added to the robot radius in planning and in the "
        "radius its trajectories are judged with",
    )
    planner: str = Field(
        default=DEFAULT_PLANNER, description=f"best-response planner: {', '.join(PLANNERS)}"
    )
    genesis: bool = Field(default=False, description="create the token (one robot per fleet)")
    roster: list[str] = Field(
        default_factory=list,
        description="with --genesis (needed): the fleet's members, as ID=ENDPOINT (where "
        "it stands, reserved in Φ until it joins) or ID; later changes: cobra fleet add/remove",
    )
    acceptors: list[str] = Field(
        default_factory=list,
        description="acceptor set at genesis (default: the first 5 members by name); "
        "place them on different hosts",
    )
    lease_ms: int = Field(default=LEASE_MS, ge=500, description="Zenoh lease: liveliness timeout")
    ack_timeout: float = Field(
        default=0.5, gt=0, description="resend an unanswered token query after (wall s)"
    )
    regen_delay: float = Field(
        default=0.3, gt=0, description="election back-off unit per rank (wall s)"
    )
    widen: float = Field(
        default=tp.TokenConfig.widen,
        ge=0,
        description="a commit asks just a quorum of the acceptors first, the others after "
        "this long without one (wall s; 0: all at once)",
    )
    heartbeat: float = Field(default=0.5, gt=0, description="holder's beacon period (wall s)")
    watchdog: float = Field(
        default=2.0, gt=0, description="a holder not heard of this long is suspected (wall s)"
    )
    beacon_delay: float = Field(
        default=0.1,
        ge=0,
        le=0.5,
        description="a new holder's beacon (and any broadcast after it) goes out this much "
        "later (wall s), or with its commit if that comes first: the beacon wakes every "
        "robot, which would otherwise compete with the ack, the plan and the commit for "
        "the CPU",
    )
    think: float = Field(
        default=0.0,
        ge=0,
        description="fault injection: hold each grant this long (fleet s) before planning",
    )
    speculative: bool = Field(
        default=RobotConfig.speculative,
        description="plan the next task while waiting for the token; the grant commits it "
        "at once if the exact judge finds it still valid (--no-speculative: plan on grant)",
    )
    state_dir: str | None = Field(default=None, description="folder for the task journal")
    departures_log: str | None = Field(
        default=None,
        description="append every trajectory the robot departs on here (JSON lines, "
        "fleet/departures.py) for the after-run judge",
    )
    clock_bound: float = Field(
        default=CLOCK_BOUND,
        ge=0,
        allow_inf_nan=False,
        description="beyond this offset (wall s) from the routers' time stamps the robot's "
        "clock is wrong: it stops departing and says so (a 'clock' event)",
    )
    clock_offset: float = Field(
        default=0.0,
        allow_inf_nan=False,
        description="fault injection: this robot's wall clock runs this much ahead (s; "
        "negative: behind)",
    )
    body: str = Field(
        default="world",
        pattern="^(world|ros2)$",
        description="who moves the body: the world process (world), or a ROS 2 body this "
        "agent drives and reads (ros2: pip install '.[ros2]', --speed 1; docs/ROS2.md)",
    )
    ros_pose: str = Field(
        default="pose",
        pattern="^(pose|odom)$",
        description="--body ros2: read geometry_msgs/PoseStamped on /<id>/pose, or "
        "nav_msgs/Odometry on /<id>/odom",
    )
    body_tolerance: float = Field(
        default=0.3, gt=0, description="--body ros2: a body farther from its path is held (m)"
    )
    body_silence: float = Field(
        default=2.0, gt=0, description="--body ros2: a body without a pose this long is held (s)"
    )
    body_switching: str = Field(
        default="off",
        pattern="^(off|yield)$",
        description="--body ros2: 'yield' lets a late robot give a meeting to one it would hold "
        "(switchable order on per-robot graphs, docs/PROTOCOL.md)",
    )
    cache: int = Field(
        default=CACHE,
        ge=1,
        le=10_000,
        description="events and trajectories kept for subscribers that start late or were "
        "cut off (each)",
    )

    def robot_config(self, radius: float) -> RobotConfig:
        """The node's settings in fleet time (Zenoh timeouts are wall time)."""
        s = self.speed
        token = tp.TokenConfig(
            ack_timeout=self.ack_timeout * s,
            request_repeat=1.0 * s,
            regen_delay=self.regen_delay * s,
            widen=self.widen * s,
            heartbeat=self.heartbeat * s,
            watchdog=self.watchdog * s,
            sticky=0.75 * self.watchdog * s,
            roster_ttl=10.0 * s,  # wall s, as `cobra fleet`'s default --timeout
            keep=self.clock_bound * s,  # a clock up to the bound fast parks nothing moving
        )
        ros2 = self.body == "ros2"  # its own body's progress says when a task is done
        agent = AgentConfig(
            self.window, self.adaptive, self.delta, keep_records=200,
            use_progress=self.use_progress or ros2,
            **({"arrive_within": self.body_tolerance} if ros2 else {}),
        )  # fmt: skip
        return RobotConfig(
            agent=agent, token=token, radius=radius, think=self.think,
            clock_bound=self.clock_bound * s, clock_window=CLOCK_WINDOW * s,
            speculative=self.speculative,
        )  # fmt: skip


def _locked(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The method, run holding the agent's mutex (see :meth:`AgentProcess._on_query_now`)."""

    @functools.wraps(fn)
    def run(self: AgentProcess, *args: Any, **kw: Any) -> Any:
        with self.mutex:
            return fn(self, *args, **kw)

    return run


class AgentProcess:
    """Glue between a :class:`RobotNode` and Zenoh (see the module docstring)."""

    def __init__(self, cfg: AgentProcessConfig, bus: Bus, clock: SharedClock) -> None:
        self.cfg, self.bus, self.clock = cfg, bus, clock
        self.keys = Keys(cfg.fleet)
        self.robot = check_name("robot", cfg.id)
        env = with_checked_margin(load_environment(cfg.env), cfg.margin)
        self.env = env
        params = TerpParams(cfg.delta, env.robot.radius, env.robot.vmax)
        self.planner = make_planner(cfg.planner, env.roadmap, params, clock=time.monotonic)
        self.journal_path = (
            Path(cfg.state_dir) / f"{cfg.fleet}-{self.robot}.json" if cfg.state_dir else None
        )
        self.journal_file = SlotFile(self.journal_path) if self.journal_path else None
        journal = read_journal(self.journal_file) if self.journal_file else None
        restarted = journal is not None
        if self.journal_path is not None and journal is None:
            journal = Journal()
        # the acceptor's state: two slots overwritten in place (agents/slots.py)
        self.store = (
            SlotFile(self.journal_path.with_suffix(".acceptor")) if self.journal_path else None
        )
        stored = self.store.read() if self.store is not None else None
        # issue 25: how far the stored state holds (agents/marker.py), then the new marker
        self.marker = SlotFile(self.journal_path.with_suffix(".run")) if self.journal_path else None
        self.trust = None
        if self.marker is not None and self.journal_file is not None and self.store is not None:
            self.boot = boot_id()
            self.trust = judge(read_marker(self.marker), self.journal_file, self.store, self.boot)
            write_marker(self.marker, Marker(self.boot, clean=False, durable=True))
            if self.trust.why != "trusted":
                print(f"agent {self.robot}: stored state: {self.trust.why}", file=sys.stderr)
        endpoints = {n: env.endpoint_position(n) for n in env.endpoint_names}
        self.node = RobotNode(
            self.robot,
            endpoints,
            cfg.start,
            cfg.robot_config(env.robot.radius),
            clock.now(),
            genesis=cfg.genesis,
            journal=journal,
            restarted=restarted,
            roster=tuple(r.partition("=")[0] for r in cfg.roster),
            acceptors=tuple(cfg.acceptors) or None,
            stored=stored,
            parked=self._parked(cfg.roster, env, clock.now()),
            amnesiac=self.trust is not None and self.trust.amnesiac,
            blank=(self.trust is None or self.trust.blank) and not cfg.genesis,  # no folder: blank
        )
        self.mutex = threading.RLock()
        """Held by whatever runs the node: the loop, or Zenoh's thread for an acceptor's
        answer (:meth:`_on_query_now`); so a node step and its stores are one unit."""
        self.wake = asyncio.Event()
        self.stop = asyncio.Event()
        self.inbox = Inbox()
        self._put_event: Callable[[bytes], None] = self._no_publisher
        self._put_trajectory: Callable[[bytes], None] = self._no_publisher
        self._put_hold: Callable[[bytes], None] = self._no_publisher
        self.hold_body: Callable[[bool], None] | None = None
        """The own body's hold (a ROS 2 body, :meth:`ros2_edge.body.Ros2Body.pause`); the
        world's bodies read the hold key instead."""
        self.own_commit: Callable[[TrajectoryMsg], None] | None = None
        """The own body's copy of each own committed trajectory, handed over in this
        process before it is published (a ROS 2 body,
        :meth:`ros2_edge.body.Ros2Body.own_commit`): its graph never waits for the router
        (docs/PROTOCOL.md, "Real bodies")."""
        self._last_sent: tuple[Any, bytes] | None = None
        self._held_back: list[bytes] | None = None  # broadcasts waiting for the beacon delay
        self.forged = 0
        self.duplicate = False
        """Set when this process gave way to another process of its id."""
        """Messages dropped because their payload names another robot than their key."""
        self.departures = DepartureLog(cfg.departures_log) if cfg.departures_log else None
        if self.departures is not None:
            x, y = endpoints[cfg.start]
            self.departures.start(self.robot, x, y, clock.now(), env.robot.radius)

    @staticmethod
    def _parked(roster: list[str], env: Any, now: float) -> dict[str, list[list[float]]]:
        """Where the roster's robots stand (``ID=ENDPOINT`` entries)."""
        out = {}
        for entry in roster:
            robot, _, endpoint = entry.partition("=")
            if endpoint:
                x, y = env.endpoint_position(endpoint)
                out[robot] = [[now, x, y]]
        return out

    # ------------------------------------------------------------ wiring
    @_locked
    def start(self) -> None:
        """Declare subscriptions, queryables and liveliness; ask to join."""
        k, r = self.keys, self.robot
        self._put_event = self.bus.publisher(k.events(r), self.cfg.cache)
        self._put_trajectory = self.bus.publisher(k.trajectory(r), self.cfg.cache)
        self._put_hold = self.bus.publisher(k.hold(r), 4)  # a late world reads the last one
        self.bus.queryable(k.all_task_status, self._task_status)
        self.bus.subscribe(k.task(r), lambda key, data: self._submit(data, key))
        self.bus.queryable(k.task(r), lambda key, data, reply: reply(self._submit(data, key)))
        self.bus.queryable(k.status(r), lambda key, data, reply: reply(self._status()))
        self.bus.queryable(k.task_list(r), lambda key, data, reply: reply(self._task_list()))
        self.bus.subscribe_raw(k.token_request, lambda key, d: self._received("broadcast", key, d))
        self.bus.subscribe(k.roster, self._on_roster)
        self.bus.subscribe_stamped(k.token_request, self._clock_sample)
        self.bus.subscribe_stamped(k.clock, self._clock_sample)
        self.bus.subscribe_raw(
            k.all_trajectories, lambda key, d: self._received("trajectory", key, d)
        )
        self.bus.queryable(k.token_query(r), self._on_query, now=self._on_query_now)
        if self.cfg.use_progress or self.cfg.body == "ros2":  # late robots; own body
            self.bus.subscribe(k.all_progress, self._on_progress)
        else:  # issue 25: the own body's pose, for the interlock
            self.bus.subscribe(k.progress(r), self._on_progress)
        self.bus.alive(k.alive(r))
        self.bus.watch_alive(k.all_alive, self._on_alive)
        self._do(self.node.start(self.clock.now()))

    async def timers(self) -> None:
        """Fire the node's timer (at least every 0.25 s, to drain the inbox)."""
        next_ping = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_ping:  # the others' clock check (agents/clockwatch)
                gap = ping_interval(len(self.node.token.live), random.random())
                next_ping = time.monotonic() + gap
                self.bus.put(self.keys.clock_of(self.robot), b"")
            with self.mutex:
                self._drain()
                self._do(self.node.handle_timer(self.clock.now()))
                t = self.node.next_timer()
            delay = min(0.25, self.clock.wall_delay(t)) if t is not None else 0.25
            self.wake.clear()
            try:
                await asyncio.wait_for(self.wake.wait(), timeout=max(0.0, delay))
            except TimeoutError:
                pass

    # ------------------------------------------------------------ inputs
    @_locked
    def _submit(self, data: bytes, key: str) -> bytes:
        """A task or a cancel on the task key: the node's answer (logged with the operator
        the key names, which the access control makes true)."""
        self._drain()
        answer, actions = self.node.on_task_message(data, self.clock.now())
        print(f"{self.robot}: from operator {sender_of(key)}: {answer}"[:300], file=sys.stderr)
        self._do(actions)
        return json.dumps(answer).encode()

    @_locked
    def _task_status(self, key: str, data: bytes, reply: Any) -> None:
        """Answer for a task of this robot (other robots' tasks: no answer)."""
        state = self.node.task_status(key.rsplit("/", 1)[-1])
        if state is not None:
            reply(json.dumps(state.model_dump()).encode())

    @staticmethod
    def _no_publisher(data: bytes) -> None:
        raise RuntimeError("the agent publishes only once started")

    @_locked
    def _task_list(self) -> bytes:
        """Every task record of this robot, one JSON list (``cobra task list``)."""
        return json.dumps([s.model_dump() for s in self.node.task_states()]).encode()

    @_locked
    def _status(self) -> bytes:
        self._drain()
        return json.dumps(self.node.status(self.clock.now())).encode()

    def _clock_sample(self, key: str, stamp: float, source: str) -> None:
        """On Zenoh's thread: a router's time stamp, read against our clock at once."""
        now = self.clock.now()
        ref = self.clock.of_wall(stamp)
        self.bus.post(self._on_clock, source, ref, now)

    @_locked
    def _on_clock(self, source: str, ref: float, now: float) -> None:
        self._do(self.node.on_clock(source, ref, now))

    def _received(self, kind: str, key: str, data: bytes) -> None:
        """On Zenoh's thread: queue a broadcast or trajectory; wake the loop if the robot
        must handle it now (:mod:`agents.inbox`)."""
        if self.inbox.push(kind, key, data, self.clock.now()):
            self.bus.post(self._drain)

    @_locked
    def _drain(self) -> None:
        """Handle every queued message in arrival order, each at its arrival time."""
        for it in self.inbox.drain():
            if it.kind == "broadcast":
                try:
                    msg = decode(it.data)
                except ProtocolError:
                    continue
                if claimed_by(msg) != sender_of(it.key):
                    self._forged(it.key, msg)
                    continue
                self._trace(lambda m=msg: f"got {m!r}"[:300])
                self._do(self.node.on_broadcast(msg, it.now))  # type: ignore[arg-type]
                continue
            try:
                traj = unpack(it.data, TrajectoryMsg)
            except WireError:
                continue
            if traj.robot != robot_of(it.key):
                self._forged(it.key, traj)
                continue
            if traj.robot == self.robot:
                continue
            remember_knots([list(k) for k in traj.knots])  # the next token decodes from it
            self._do(self.node.on_trajectory(traj, it.now))

    @_locked
    def _on_progress(self, key: str, data: bytes) -> None:
        try:
            msg = unpack(data, Progress)
        except WireError:
            return
        if msg.robot == robot_of(key):
            self._do(self.node.on_progress(msg, self.clock.now()))
        else:
            self._forged(key, msg)

    def on_incarnation(self, me: str) -> Callable[[str, bool], None]:
        """The handler of this robot's incarnation tokens: when two processes of one id
        started together (each saw none of the other at its start), the one with the
        larger session id stops, so at most one goes on once each has seen the other."""

        def seen(key: str, alive: bool) -> None:
            other = sender_of(key)
            if not alive or other == me:
                return
            if me > other:
                print(f"agent {self.robot}: {DUPLICATE} ({other}); stopping", file=sys.stderr)
                self.duplicate = True
                self.stop.set()
            else:
                print(f"agent {self.robot}: {DUPLICATE} ({other}); it stops", file=sys.stderr)

        return seen

    def _forged(self, key: str, msg: Any) -> None:
        """Count and log a message whose payload names another sender than its key."""
        self.forged += 1
        if self.forged <= 10 or self.forged % 100 == 0:
            print(
                f"{self.robot}: dropped a {type(msg).__name__} on {key} that names another "
                f"robot ({self.forged} so far)",
                file=sys.stderr,
            )

    def _decode(self, data: bytes, kinds: Any, what: str) -> Any:
        """A message of one of ``kinds`` (None, with a log line, for anything else)."""
        try:
            msg = decode(data)
            if not isinstance(msg, kinds):
                raise ProtocolError(f"expected a {what}, got {type(msg).__name__}")
        except ProtocolError as exc:
            print(f"{self.robot}: bad {what}: {exc}"[:200], file=sys.stderr)
            return None
        return msg

    def _on_query_now(self, key: str, data: bytes, reply: Any) -> bool:
        """On Zenoh's thread: answer an accept or a prepare at once (False: anything
        else, which :meth:`_on_query` handles on the loop).

        The acceptor's answer depends only on its own state, so it need not wait for the
        loop (one thread hop less on every commit) nor for the deferred messages in the
        inbox (handling them later is a longer delivery delay, :mod:`agents.inbox`). The
        mutex makes the node step, its stores and the answer one unit, so stores are
        written in the order the node made them. The rest of the step goes to the loop
        (an accept or a prepare leaves none: the acceptor only stores and answers, so no
        journal write can be posted behind a newer one)."""
        if peek_type(data) not in ("Accept", "Prepare"):
            return False
        with self.mutex:
            rest = self._query(key, data, reply)
        self.bus.post(self._locked_do, rest)  # empty or not: the loop re-arms the timer
        return True

    @_locked
    def _locked_do(self, actions: list[RobotAction]) -> None:
        self._do(actions)

    @_locked
    def _on_query(self, key: str, data: bytes, reply: Any) -> None:
        """A handover for this robot (or a query :meth:`_on_query_now` did not take)."""
        self._drain()
        self._do(self._query(key, data, reply))

    def _query(self, key: str, data: bytes, reply: Any) -> list[RobotAction]:
        """The one way a token query goes: the node's answer (its stores written before
        the answer leaves, then the answer) carried out here, at once; what follows
        (:meth:`RobotNode.after_query`) returned for the loop. A query that cannot be
        read gets no answer (the sender treats it as lost)."""
        msg = self._decode(data, DIRECT, "token query")
        if msg is None:
            return []
        if claimed_by(msg) != sender_of(key):
            self._forged(key, msg)
            return []
        now = self.clock.now()
        for a in self.node.on_query(msg, now):  # stores, then the answer
            self._trace(lambda a=a: repr(a)[:200])
            if isinstance(a, tp.Store):
                self._store(a)
            elif isinstance(a, tp.Reply):
                reply(encode(a.msg))
        return self.node.after_query(now)

    @_locked
    def _on_roster(self, key: str, data: bytes) -> None:
        msg = self._decode(data, RosterChange, "roster change")
        if msg is None:
            return
        print(
            f"{self.robot}: roster change {msg.change_id} ({msg.op} {msg.robot}) from "
            f"operator {sender_of(key)}",
            file=sys.stderr,
        )
        self._drain()
        self._do(self.node.on_broadcast(msg, self.clock.now()))

    @_locked
    def _on_alive(self, key: str, alive: bool) -> None:
        self._drain()
        robot = robot_of(key)
        if robot is not None:
            self._do(self.node.on_peer(robot, alive, self.clock.now()))

    def _send(self, recipient: str, msg: Any) -> None:
        """Send one token query now; its answer (or its absence) goes to the node."""
        t0 = time.perf_counter()
        window = self.node.config.token.query_timeout / self.cfg.speed  # late, not lost
        replies = self.bus.query(
            self.keys.token_query(recipient, self.robot), self._encoded(msg), window, True
        )
        asyncio.ensure_future(self._answered(recipient, msg, replies, t0))

    async def _answered(
        self, recipient: str, msg: Any, pending: asyncio.Future[list[bytes]], t0: float
    ) -> None:
        replies = await pending
        with self.mutex:
            self._answer(recipient, msg, replies, t0)

    def _answer(self, recipient: str, msg: Any, replies: list[bytes], t0: float) -> None:
        self._drain()
        answer = None
        for data in replies:
            try:
                answer = decode(data)
                break
            except ProtocolError:
                continue
        ms = (time.perf_counter() - t0) * 1000  # send -> answer read, before we act on it
        self._do(self.node.on_reply(recipient, msg, answer, self.clock.now(), ms))  # type: ignore[arg-type]

    def _encoded(self, msg: Any) -> bytes:
        """``encode(msg)``, once for all copies of one message (an accept goes to every
        acceptor)."""
        last = self._last_sent
        if last is not None and last[0] is msg:
            return last[1]
        data = encode(msg)
        self._last_sent = (msg, data)
        return data

    async def _plan(self, p: Plan) -> None:
        s, g = self.env.endpoint_vertex(p.start), self.env.endpoint_vertex(p.goal)
        deadline = time.monotonic() + max(0.01, self.clock.wall_delay(p.t_depart) - 0.05)
        traj = await asyncio.to_thread(plan_with_view, self.planner, s, g, p, deadline)
        with self.mutex:
            self._do(self.node.on_plan(traj, p.n, self.clock.now()))

    # ------------------------------------------------------------ actions
    def _do(self, actions: list[RobotAction]) -> None:
        """Carry out the node's actions in order (publications last, see below)."""
        later: list[Publish] = []
        for a in actions:
            self._trace(lambda a=a: repr(a)[:200])
            if isinstance(a, Publish):  # publications go after the queries (below)
                if isinstance(a.msg, TrajectoryMsg):  # own log and own body first: no network
                    if self.departures is not None:
                        self.departures.append(a.msg)
                    if self.own_commit is not None:
                        self.own_commit(a.msg)
                later.append(a)
            elif isinstance(a, Persist):
                assert self.journal_file is not None
                write_journal(self.journal_file, a.data)
            elif isinstance(a, tp.Store):
                self._store(a)
            elif isinstance(a, Note):
                print(f"{self.robot} {self.clock.now():.3f}: {a.text}", file=sys.stderr)
            elif isinstance(a, tp.Broadcast):
                self._broadcast(a.msg)
            elif isinstance(a, tp.Send):
                self._send(a.recipient, a.msg)
            elif isinstance(a, Plan):
                asyncio.ensure_future(self._plan(a))
            elif isinstance(a, Hold):  # the world holds the body, or the ROS 2 body itself
                msg = BodyHold(robot=self.robot, hold=a.hold, t=self.clock.now(), seq=a.seq)
                self._put_hold(to_json(msg))
                if self.hold_body is not None:
                    self.hold_body(a.hold)
        # Publications wake many processes (a trajectory: every robot, the world and the
        # monitor), so they leave after this step's queries, and a held-back beacon goes
        # with the trajectory: the fleet is woken once per commit, not twice.
        for a in later:
            if a.topic == "events":
                self._put_event(to_json(a.msg))
            elif a.topic == "trajectory":
                self._put_trajectory(pack(a.msg))
                self._flush_broadcasts()
            else:
                self.bus.put(self.keys.token_log_of(self.robot), pack(a.msg))
        self.inbox.urgent = self.node.urgent
        self.wake.set()

    def _store(self, a: tp.Store) -> None:
        """Write the acceptor's state (synced: on the disk before the answer leaves)."""
        if self.store is not None:
            self.store.write(a.data)

    def clean_stop(self) -> None:
        """After the last write of a stop on a signal: mark the state as cleanly left."""
        if self.marker is not None and self.trust is not None:
            write_marker(self.marker, Marker(self.boot, clean=True, durable=True))

    def _broadcast(self, msg: Any) -> None:
        """Put a broadcast; a beacon (and whatever follows it) waits ``beacon_delay``, or
        less: until this robot publishes a trajectory (its commit)."""
        data = encode(msg)
        if self._held_back is not None:  # keep the order of broadcasts
            self._held_back.append(data)
        elif isinstance(msg, TokenSeen) and self.cfg.beacon_delay > 0:
            self._held_back = [data]
            asyncio.get_running_loop().call_later(self.cfg.beacon_delay, self._flush_broadcasts)
        else:
            self.bus.put(self.keys.token_broadcast(self.robot), data)

    def _flush_broadcasts(self) -> None:
        held, self._held_back = self._held_back or [], None
        for data in held:
            self.bus.put(self.keys.token_broadcast(self.robot), data)

    def _trace(self, text: Any) -> None:
        """Trace line (``COBRA_TRACE=1``); ``text()`` is only formatted when tracing."""
        if TRACE:
            print(f"{self.robot} {self.clock.now():.3f}: {text()}", file=sys.stderr)


def ready_line(robot: str) -> str:
    """What agent ``robot`` prints (stderr) once it listens and has asked to join."""
    return f"agent {robot}: ready"


DUPLICATE = "another process of this robot is alive"
"""The start of the error line of an agent refused because its id is taken."""


async def sole(bus: Bus, keys: Keys, robot: str, lease_ms: int) -> bool:
    """True once no other process of ``robot`` holds an incarnation token
    (:meth:`fleet.keys.Keys.incarnation`); False if one still does after two leases and a
    second (a killed process's token outlives it by up to a lease, so a restart waits)."""
    end = time.monotonic() + 2 * lease_ms / 1000 + 1.0
    while True:
        others = await bus.alive_now(keys.incarnation(robot, ANY), timeout=1.0)
        if not others:
            return True
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.2)


async def run(cfg: AgentProcessConfig) -> int:
    """Run one agent until SIGTERM/SIGINT; 3 if another process of its id is alive."""
    epoch = cfg.epoch if cfg.epoch is not None else time.time()
    clock = SharedClock(epoch, cfg.speed, cfg.clock_offset)
    bus = await open_bus_waiting(
        lambda: client_config(cfg.id, cfg.connect, lease_ms=cfg.lease_ms),
        lambda text: print(f"agent {cfg.id}: {text}", file=sys.stderr, flush=True),
    )
    keys = Keys(cfg.fleet)
    if not await sole(bus, keys, cfg.id, cfg.lease_ms):
        print(f"agent {cfg.id}: error: {DUPLICATE} in fleet {cfg.fleet}", file=sys.stderr)
        bus.close()
        return 3
    agent = AgentProcess(cfg, bus, clock)
    body = _body(cfg, agent, bus, clock)
    if body is not None:
        agent.hold_body = body.pause
        agent.own_commit = body.own_commit
    # modules, site and planner tables live as long as the process: out of the cyclic
    # collector's reach, so a full collection scans only what came later
    gc.collect()
    gc.freeze()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, agent.stop.set)
    try:
        if body is not None:
            body.start()  # before the robot: its own first trajectory must not be missed
        agent.start()
        me = str(bus.session.info.zid())
        bus.alive(keys.incarnation(cfg.id, me))
        bus.watch_alive(keys.incarnation(cfg.id, ANY), agent.on_incarnation(me))
        print(ready_line(cfg.id), file=sys.stderr, flush=True)  # for launchers
        timers = asyncio.ensure_future(agent.timers())
        await agent.stop.wait()
        timers.cancel()
    finally:
        if body is not None:
            body.close()
        bus.close()
    if agent.duplicate:
        return 3  # another process of this id ran on: its state is not ours to call clean
    with agent.mutex:  # a signal, not a crash: no write comes after this
        agent.clean_stop()
    return 0


def _body(cfg: AgentProcessConfig, agent: AgentProcess, bus: Bus, clock: SharedClock) -> Any:
    """The agent's own body driver: None for the world's bodies, else a ROS 2 body
    (:mod:`ros2_edge.body`, imported only then: ROS 2 is an optional extra)."""
    if cfg.body != "ros2":
        return None
    from execution.tracking import TrackingConfig
    from ros2_edge.body import BodySettings, Ros2Body

    tracking = TrackingConfig(
        tolerance=cfg.body_tolerance, silence=cfg.body_silence, horizon=0.5 * cfg.window,
        switching=cfg.body_switching,
    )  # fmt: skip
    env = agent.env
    settings = BodySettings(agent.robot, env.robot.radius, cfg.delta, tracking, cfg.ros_pose)
    return Ros2Body(settings, bus, clock, agent.keys)


def main(argv: list[str] | None = None) -> int:
    """``python -m agents``: one robot of a fleet."""
    import argparse

    from fleet.cli import add_model_args, model_from_args

    p = argparse.ArgumentParser(
        prog="python -m agents", description="One COBRA robot agent over Zenoh."
    )
    add_model_args(p, AgentProcessConfig)
    a = p.parse_args(argv)
    try:
        cfg = model_from_args(AgentProcessConfig, a, epoch=a.epoch or time.time())
        env = load_environment(cfg.env)
        if cfg.planner not in PLANNERS:
            raise ValueError(f"--planner {cfg.planner!r}: choose from {', '.join(PLANNERS)}")
        if cfg.use_progress and cfg.planner not in VIEW_PLANNERS:
            raise ValueError(
                f"--use-progress plans around late robots with {', '.join(VIEW_PLANNERS)} "
                f"only: add --planner terp (not {cfg.planner})"
            )
        if cfg.start not in env.endpoints:
            raise ValueError(f"--start {cfg.start!r} is not an endpoint of {env.name}")
        if cfg.genesis and not cfg.roster:  # else it silently made a fleet of one
            raise ValueError(
                f"--genesis needs --roster: every member as ID=ENDPOINT (a fleet of one: "
                f"--roster {cfg.id}={cfg.start})"
            )
        for entry in cfg.roster:
            robot, _, endpoint = entry.partition("=")
            check_name("robot", robot)
            if endpoint and endpoint not in env.endpoints:
                raise ValueError(
                    f"--roster {entry!r}: {endpoint!r} is not an endpoint of {env.name}"
                )
        check_name("robot", cfg.id)
        if cfg.body == "ros2":
            if cfg.speed != 1.0:
                raise ValueError("--body ros2 runs in real time: --speed 1")
            from ros2_edge.ros import missing

            if (why := missing()) is not None:
                raise ValueError(f"--body ros2: {why}")
    except Exception as exc:  # noqa: BLE001 - one-line user error
        print(f"agent: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    return asyncio.run(run(cfg))
