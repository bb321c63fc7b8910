"""The fleet as it is deployed, in one process: :class:`agents.robot.RobotNode` s over the
in-memory network (:mod:`memnet.vnet`), on a virtual clock, with faults.

Every robot is the same core the Zenoh agent drives: its token protocol, commit rule,
regeneration and journal all run; only the transport is simulated. The thesis task
stream (:mod:`simulator.taskstream`) hands each robot its tasks; TERP plans in-process (with
``planning_cost="measured"`` its wall time is charged to the virtual clock). Bodies follow
the trajectories their robots published (a killed robot's body finishes its last one);
at the end every executed motion is checked pairwise with the exact judge
(:func:`planner.collision.check_all`). Collisions are reported, not raised: under faults
they are findings (see ``docs/PROTOCOL.md``).

Faults (:class:`Faults`, from ``--faults``, rates per robot and simulated minute, drawn
with the run's seed): ``kill:R[/D]`` kills a robot and restarts it with its journal ``D``
s later (default 5 s); ``freeze:R[/D]`` pauses it for ``D`` s (default 3 s); ``blip:D[@R]``
cuts one robot off the network for ``D`` s (default rate 0.05) without it losing its
liveliness unless ``D`` exceeds the lease; ``split:D[@R]`` cuts the fleet into two random
halves for ``D`` s (R per minute for the whole fleet, default 0.2); ``loss:P``,
``dup:P``, ``reorder:P`` and ``delay:A-Bms`` shape every message; ``cancel:P[/S]`` has the
operator cancel each task with probability P, up to S s (default 3 s) after it was issued
(a cancelled task is replaced, as a refused one is). The liveliness lease is ``lease``
(2 s).

Storage faults (issue 25): ``powercut:R[/D]`` cuts one robot's power (its body halts where
it is, its agent restarts ``D`` s later, default 5 s); ``lostdisk:R[/D]`` the same, and it
restarts with no stored state at all (a replaced disk); ``sitecut:R[/D]`` cuts every robot
at once (R per minute for the whole fleet); ``torn:R[/D]`` a power cut in the middle of
the acceptor's write of an answer it had already given (a disk that lied about its
flush): that record is lost, and the slot it spoiled says so. Each restart is told how
its state was left, as the Zenoh agent judges it (:mod:`agents.marker`), and is given its
body's pose. ``nosync`` runs the storage as it was before issue 25: a power cut loses the
last write of the journal and of the acceptor, nothing is detected, and no pose is given.

The operator's side (:class:`Fleet`): :meth:`Fleet.cancel` sends a cancel to a robot's
task key (its answer lands in :attr:`Fleet.answers`), :meth:`Fleet.status` asks every
robot that answers what it knows of a task (``cobra task status``), :meth:`Fleet.inject`
places a fault and :meth:`Fleet.roster` changes the roster.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from agents.agent_core import AgentConfig, Plan, TaskRecord
from agents.journal import Journal
from agents.robot import (
    Note,
    Persist,
    Publish,
    RobotAction,
    RobotConfig,
    RobotNode,
    TrajectoryCache,
    departure_of,
)
from agents.speculation import Speculated, still_valid
from execution.motion import executed_motion, jump
from fleet.messages import Event, Progress, TaskState, TokenLog, TrajectoryMsg
from fleet.wire import pack, unpack
from memnet.vnet import NetConfig, Query, VirtualNet
from planner.collision import check_all
from planner.environment import Environment
from planner.terp import TerpParams, TerpPlanner
from planner.trajectory import Trajectory
from simulator.metrics import RunResult, executed_trajectories, task_rows
from simulator.runs import SimConfig, cobra_result
from simulator.taskstream import ThesisTasks
from token_protocol import node as tp
from token_protocol.token_messages import HandoverAck, decode, encode

PATIENCE = 30.0
"""A member whose latest task waits longer than this (s) at the end of a run is stalled."""


class FaultError(ValueError):
    """A ``--faults`` specification that cannot be read (one line)."""


@dataclass(frozen=True)
class Faults:
    """What goes wrong, per robot and simulated minute (see the module docstring)."""

    kill: float = 0.0
    restart_after: float = 5.0
    freeze: float = 0.0
    freeze_for: float = 3.0
    blip: float = 0.0
    blip_for: float = 1.5
    split: float = 0.0
    split_for: float = 5.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: tuple[float, float] = (0.001, 0.01)
    cancel: float = 0.0
    """Probability that the operator cancels a task (not a rate)."""
    cancel_within: float = 3.0
    powercut: float = 0.0
    lostdisk: float = 0.0
    sitecut: float = 0.0
    torn: float = 0.0
    power_after: float = 5.0
    """How long a cut robot stays off (s) (``powercut``, ``lostdisk``, ``sitecut``, ``torn``)."""
    nosync: bool = False

    @classmethod
    def parse(cls, spec: str) -> Faults:
        """``kill:0.05,blip:1.5s`` and the like; :class:`FaultError` on anything else."""
        kw: dict[str, Any] = {}
        for part in (p.strip() for p in spec.split(",") if p.strip()):
            name, _, value = part.partition(":")
            try:
                if name == "nosync":
                    kw["nosync"] = True
                elif name in ("powercut", "lostdisk", "sitecut", "torn"):
                    rate, _, dur = value.partition("/")
                    kw[name] = _rate(rate)
                    if dur:
                        kw["power_after"] = _seconds(dur)
                elif name in ("kill", "freeze"):
                    rate, _, dur = value.partition("/")
                    kw[name] = _rate(rate)
                    if dur:
                        kw["restart_after" if name == "kill" else "freeze_for"] = _seconds(dur)
                elif name in ("blip", "split"):
                    dur, _, rate = value.partition("@")
                    kw[f"{name}_for"] = _seconds(dur)
                    kw[name] = _rate(rate) if rate else (0.05 if name == "blip" else 0.2)
                elif name == "cancel":
                    prob, _, within = value.partition("/")
                    kw["cancel"] = float(prob)
                    if not 0.0 <= kw["cancel"] <= 1.0:
                        raise ValueError
                    if within:
                        kw["cancel_within"] = _seconds(within)
                elif name in ("loss", "dup", "reorder"):
                    p = float(value)
                    if not 0.0 <= p <= 1.0:
                        raise ValueError
                    kw["duplicate" if name == "dup" else name] = p
                elif name == "delay":
                    lo, _, hi = value.removesuffix("ms").partition("-")
                    a, b = float(lo) / 1000.0, float(hi or lo) / 1000.0
                    if not 0.0 <= a <= b:
                        raise ValueError
                    kw["delay"] = (a, b)
                else:
                    raise FaultError(
                        f"unknown fault {name!r} "
                        "(kill, freeze, blip, split, loss, dup, reorder, delay, cancel, "
                        "powercut, lostdisk, sitecut, torn, nosync)"
                    )
            except (ValueError, TypeError) as exc:
                if isinstance(exc, FaultError):
                    raise
                raise FaultError(f"bad fault {part!r}: see the examples in --help") from None
        return cls(**kw)


def _rate(text: str) -> float:
    r = float(text)
    if not 0.0 <= r <= 60.0 or not math.isfinite(r):
        raise ValueError
    return r


def _seconds(text: str) -> float:
    s = float(text.removesuffix("s"))
    if not 0.0 < s <= 3600.0:
        raise ValueError
    return s


@dataclass
class NetSimConfig(SimConfig):
    """A simulated fleet over the in-memory network (the task stream, COBRA's settings,
    then the network's)."""

    faults: Faults = field(default_factory=Faults)
    lease: float = 2.0
    """Liveliness timeout (s): how long a silent robot stays alive to the others."""
    wire: bool = True
    """Encode every message as on Zenoh (msgpack), as a check of the codecs."""
    token: tp.TokenConfig = field(default_factory=lambda: tp.TokenConfig(regen_delay=0.3))
    clock_bound: float | None = None
    """Robots check their clocks against the network's time (stamped on every broadcast,
    as a router stamps samples) and stop departing beyond this offset (None: no check)."""
    speculative: bool = RobotConfig.speculative
    """Robots plan while they wait for the token (``RobotConfig.speculative``, issue 27);
    each robot's plans run on its own modelled computer, one at a time."""

    @classmethod
    def from_sim(cls, cfg: SimConfig, faults: Faults) -> NetSimConfig:
        """The same run as ``cfg`` (task stream, COBRA settings) over the network."""
        from dataclasses import fields

        return cls(**{f.name: getattr(cfg, f.name) for f in fields(cfg)}, faults=faults)


@dataclass
class NetSimReport:
    """What the faults did (besides the :class:`RunResult`)."""

    kills: int = 0
    freezes: int = 0
    blips: int = 0
    splits: int = 0
    regenerations: int = 0
    handovers: int = 0
    rejected: int = 0
    collisions: list[tuple[str, str, float, float]] = field(default_factory=list)
    messages: int = 0
    jumps: list[tuple[str, float, float]] = field(default_factory=list)
    """(robot, t, m): a committed trajectory did not start where the body was (a robot
    restarted with a wrong idea of where it stands); the body is taken to jump."""
    stale: list[tuple[str, str, float]] = field(default_factory=list)
    """(robot, other, t): ``robot`` departed on a plan made against a Φ that did not hold
    the trajectory ``other`` was following (the protocol's safety invariant broken)."""
    elections: int = 0
    overlaps: list[tuple[str, str, tuple[int, str], float]] = field(default_factory=list)
    """(a, b, lineage, t): two robots used the token of one lineage at the same time."""
    roster_changes: int = 0
    cancels: int = 0
    """Cancels the operator sent."""
    cancelled: int = 0
    """Tasks the robots cancelled (the others had their trajectory committed, or ended)."""
    removed_grants: list[tuple[str, float]] = field(default_factory=list)
    """(robot, t): a robot was granted the token after its removal was in force."""
    removed_departures: list[tuple[str, float]] = field(default_factory=list)
    """(robot, t): a robot departed on a plan after its removal was in force."""
    stalled: list[str] = field(default_factory=list)
    """Members (neither removed nor dead for good) whose tasks were not all done by the end."""
    powercuts: int = 0
    """Robots whose power was cut (each of a site-wide cut counts)."""
    interlocks: int = 0
    """``interlock`` events: a robot refused to move a body that was not where it thought."""
    halt_contacts: list[tuple[str, str, float, float]] = field(default_factory=list)
    """Contacts with a body halted by a power cut, of a robot on a plan committed before
    the fleet could know (left out of :attr:`collisions`; see :func:`_excuse_halts`): before
    the halted robot joined again, nobody could know where it stands."""


@dataclass(frozen=True)
class TaskAnswer:
    """A robot's answer to the operator on its task key (``answer``: the JSON object)."""

    t: float
    robot: str
    answer: dict[str, Any]


class Fleet:
    """The simulation's state and its event handlers (one run; see the module docstring
    for the operator's side)."""

    def __init__(self, env: Environment, cfg: NetSimConfig, planner: TerpPlanner) -> None:
        self.env, self.cfg, self.planner = env, cfg, planner
        self.tasks = ThesisTasks.from_config(env, cfg)
        self.robots = list(self.tasks.robots)
        f = cfg.faults
        net = NetConfig(
            seed=cfg.seed,
            drop=f.loss,
            duplicate=f.duplicate,
            reorder=f.reorder,
            delay=f.delay,
            wire=cfg.wire,
        )
        self.net = VirtualNet(self.robots, net, cfg.token.query_timeout)
        self.net.liveliness = self._liveliness
        self.endpoints = {n: env.endpoint_position(n) for n in env.endpoint_names}
        acfg = AgentConfig(cfg.window, cfg.adaptive, cfg.delta, keep_records=None)
        self.rcfg = RobotConfig(
            agent=acfg,
            token=cfg.token,
            radius=env.robot.radius,
            clock_bound=cfg.clock_bound,
            interlock=1e-3,
            speculative=cfg.speculative,
        )  # fmt: skip  (bodies here are exact)
        self.nodes: dict[str, RobotNode] = {}
        self.shared = TrajectoryCache()  # one process: the planner's caches hit across robots
        self.incarnation = dict.fromkeys(self.robots, 0)
        self.journals: dict[str, dict[str, Any]] = {}
        self.stores: dict[str, bytes] = {}  # each robot's acceptor state ("disk")
        self.unsynced: dict[str, tuple[Any, Any]] = {}  # nosync: (journal, store) before the last
        self.halts: dict[str, Trajectory] = {}  # a body that halted at a power cut, until it moves
        self.commit_times: dict[str, list[float]] = {r: [] for r in self.robots}
        """When each of :attr:`committed` was published (a halt: when the power went)."""
        self.halt_spans: dict[str, list[list[Any]]] = {r: [] for r in self.robots}
        """[cut, known, moved, halt]: a body halted at ``cut`` (``halt``: its stationary
        motion from then); from ``known`` on, Φ holds what
        its restarted robot says of itself (its join, published or, if Φ held that
        already, joined); it moved on at ``moved`` (inf: never)."""
        self.plans: dict[str, list[str]] = {}  # robot -> others its current plan did not see
        self.using: dict[str, tuple[int, str]] = {}  # robot -> lineage of its grant
        self._last_fire: dict[str, tuple[float | None, int]] = {}
        self.committed: dict[str, list[Trajectory]] = {r: [] for r in self.robots}
        self.records: dict[str, dict[str, TaskRecord]] = {r: {} for r in self.robots}
        self.waiting: dict[str, list[Any]] = {r: [] for r in self.robots}  # tasks for the dead
        self.events: list[Event] = []
        self.answers: list[TaskAnswer] = []
        """Every answer a robot gave the operator on its task key, in order."""
        self.on_commit: Callable[[str, float, Trajectory], None] | None = None
        """Told of every published trajectory (robot, virtual time, trajectory), if set."""
        self.report = NetSimReport()
        self.out: set[str] = set()
        """Robots dead for good: the fleet need not wait for them (nor for removed ones)."""
        self.removed: dict[str, float] = {}
        """Robots whose removal is in force (a roster event said so), and since when."""
        self.last_task: dict[str, str | None] = dict.fromkeys(self.robots)
        self.arrived: set[str] = set()
        self.cpu_free: dict[str, float] = {}
        """When each robot's computer is done with the plans it was given (virtual s):
        a robot plans one thing at a time, every robot on its own computer."""
        self.plan_log: list[tuple[float, str, int, float]] = []
        """(virtual t, robot, plan number, wall ms) of every plan (negative numbers:
        speculative; a grant's check of a speculative plan counts in its request's)."""
        self.spec_checks: list[tuple[float, str, bool]] = []
        """(virtual t, robot, valid) of every speculative plan checked at a grant (False:
        stale, planned afresh while holding the token)."""
        self.plan_clock: Callable[[], float] | None = None
        """If set, the clock a plan's cost (and its deadline) is measured on, instead of
        wall time: ``time.process_time`` charges the CPU a plan took, not its wait for a
        CPU on a loaded machine (the planner must then read the same clock)."""
        self.on_speculated: Callable[[str, Speculated, Trajectory], None] | None = None
        """Told of every speculative candidate found valid at a grant (robot, request,
        the candidate), if set (the throughput benchmark compares it with a fresh plan)."""
        self.query_filter: Callable[[str, str, Any], str | None] | None = None
        """Called as ``query_filter(sender, recipient, msg)`` before each token query (the
        message decoded); it may answer ``"drop"`` or do anything else and answer None."""
        for i, r in enumerate(self.robots):
            self.nodes[r] = RobotNode(
                r,
                self.endpoints,
                self.tasks.start_of(r),
                self.rcfg,
                0.0,
                genesis=i == 0,
                journal=Journal(),
                peers=tuple(self.robots),
                trajectories=self.shared,
                roster=tuple(self.robots),
                parked=self._parked() if i == 0 else None,
            )
            if cfg.record is not None:
                knots = self.nodes[r].core.trajectory.to_wire()
                cfg.record.commit(r, 0.0, knots, env.robot.radius)

    def _parked(self) -> dict[str, list[list[float]]]:
        """Where every member stands at genesis (the roster knows its robots)."""
        out = {}
        for r in self.robots:
            x, y = self.endpoints[self.tasks.start_of(r)]
            out[r] = [[0.0, x, y]]
        return out

    # -- plumbing -----------------------------------------------------------------------
    def _pack(self, msg: Any) -> Any:
        if not self.cfg.wire:
            return msg
        return pack(msg) if isinstance(msg, TrajectoryMsg) else encode(msg)

    @staticmethod
    def _unpack(data: Any, trajectory: bool = False) -> Any:
        if not isinstance(data, bytes):
            return data
        return unpack(data, TrajectoryMsg) if trajectory else decode(data)

    def _now(self, robot: str) -> float:
        return self.net.clock(robot)

    def step(self, robot: str, actions: list[RobotAction]) -> None:
        """Carry out ``robot``'s actions, then arm its timer."""
        node = self.nodes[robot]
        now = self._now(robot)
        for a in actions:
            if isinstance(a, Publish):
                self._publish(robot, a.msg, now)
            elif isinstance(a, Persist):
                self._unsynced(robot, journal=self.journals.get(robot))
                self.journals[robot] = a.data
            elif isinstance(a, tp.Broadcast):
                self.net.broadcast(robot, self._pack(a.msg), self._on_broadcast)
            elif isinstance(a, tp.Store):
                self._unsynced(robot, store=self.stores.get(robot))
                self.stores[robot] = a.data
            elif isinstance(a, tp.Send):
                self._query(robot, a)
            elif isinstance(a, Plan):
                self._plan(robot, a, now)
            elif isinstance(a, Note):
                pass
        t = node.next_timer()
        if t is not None:
            inc = self.incarnation[robot]
            self.net.wake(robot, t, partial(self._timer, robot, inc))

    _KEEP = object()

    def _unsynced(self, robot: str, journal: Any = _KEEP, store: Any = _KEEP) -> None:
        """Remember what the disk held before this write (a power cut may lose it)."""
        j, st = self.unsynced.get(robot, (None, None))
        self.unsynced[robot] = (j if journal is Fleet._KEEP else journal,
                                st if store is Fleet._KEEP else store)  # fmt: skip

    def _timer(self, robot: str, inc: int, now: float) -> None:
        if self.incarnation[robot] != inc:
            return
        if now == self._last_fire.get(robot, (None, 0))[0]:
            n = self._last_fire[robot][1] + 1
            if n > 1000:  # a timer that never advances would hang the run
                raise RuntimeError(
                    f"{robot}: timer livelock at t={now} ({self.nodes[robot].token!r})"
                )
            self._last_fire[robot] = (now, n)
        else:
            self._last_fire[robot] = (now, 0)
        self.step(robot, self.nodes[robot].handle_timer(now))

    def _publish(self, robot: str, msg: Any, now: float) -> None:
        if isinstance(msg, Event):
            self._event(robot, msg, now)
        elif isinstance(msg, TrajectoryMsg):
            traj = Trajectory(msg.knots)
            past = self.committed[robot]
            self._check_plan(robot, msg, now)
            if past:
                j = jump(past[-1], traj)
                if j.distance > 1e-6:
                    self.report.jumps.append((robot, j.t, j.distance))
            past.append(traj)  # the body follows it from now on
            self.commit_times[robot].append(now)
            self.halts.pop(robot, None)
            for span in self.halt_spans[robot]:
                span[1] = min(span[1], now)
                if span[2] == math.inf and len({(k[1], k[2]) for k in msg.knots}) > 1:
                    span[2] = departure_of(traj)
            if self.on_commit is not None:
                self.on_commit(robot, self.net.now, traj)
            if self.cfg.record is not None:
                self.cfg.record.add(msg)
            self.net.broadcast(robot, self._pack(msg), self._on_trajectory)
        elif isinstance(msg, TokenLog):
            if self.cfg.record is not None:
                self.cfg.record.add(msg)
            if msg.kind in ("grant", "release"):
                self._check_use(robot, msg, now)
            elif msg.kind == "regenerated":
                self.report.regenerations += 1

    def _check_use(self, robot: str, log: TokenLog, now: float) -> None:
        """The invariant: at most one robot uses the token of a lineage at a time."""
        if log.kind == "release":
            self.using.pop(robot, None)
            return
        if robot in self.removed:
            self.report.removed_grants.append((robot, now))
        lineage = (log.epoch, log.origin)
        for other, lin in self.using.items():
            if other != robot and lin == lineage and not self.net.hosts[other].crashed:
                self.report.overlaps.append((robot, other, lineage, now))
        self.using[robot] = lineage

    def _unseen(self, robot: str, reserved: tuple[Trajectory, ...], now: float) -> list[str]:
        """The robots whose followed trajectory (the last they departed on) is not in
        ``reserved`` (as it is, or parked at its end once it ended)."""
        seen = {tuple(tuple(k) for k in tr.to_wire()) for tr in reserved}
        out = []
        halts = {id(sp[3]) for spans in self.halt_spans.values() for sp in spans}
        for other, past in self.committed.items():
            if other == robot or not past or self.halts.get(other) is past[-1]:
                continue  # a halted body follows no trajectory: it is a fault, not a plan
            knots = tuple(tuple(k) for k in past[-1].to_wire())
            if knots in seen or (knots[-1][0] < now and (knots[-1],) in seen):
                continue
            if id(past[-1]) in halts and any(_parks_at(tr, past[-1]) for tr in reserved):
                continue  # it joined where Φ had it parked already, and its body halted there
            out.append(other)
        return out

    def _check_plan(self, robot: str, msg: TrajectoryMsg, now: float) -> None:
        """The invariant: every trajectory departed on before a plan was made is in the Φ
        that plan was made against, if the plan is departed on (a verdict that comes late
        may let a robot depart after a later plan of another robot was made; that plan saw
        this one, since its ballot's state holds everything chosen before)."""
        unseen = self.plans.pop(robot, None)
        if unseen is None or msg.task_id is None:
            return  # a join: no plan
        if robot in self.removed:
            self.report.removed_departures.append((robot, now))
        for other in unseen:
            self.report.stale.append((robot, other, now))

    def _event(self, robot: str, ev: Event, now: float) -> None:
        self.events.append(ev)
        if ev.kind == "interlock":
            self.report.interlocks += 1
        elif ev.kind == "joined" and not self.nodes[robot].joining:
            self.halts.pop(robot, None)  # Φ holds what it says of itself already
            for span in self.halt_spans[robot]:
                span[1] = min(span[1], now)
        if self.cfg.record is not None:
            self.cfg.record.add(ev)
        if ev.kind == "roster" and ev.reason and ev.task_id is not None and not ev.refused:
            op, _, who = ev.reason.partition(":")[0].partition(" ")
            if op == "remove":
                self.removed.setdefault(who, now)
            elif op == "add":
                self.removed.pop(who, None)
        if ev.kind == "arrived":
            if ev.task_id is not None:
                self.arrived.add(ev.task_id)
            if self.tasks.on_arrival(robot, now):
                self.net.at(self.net.now, None, partial(self._issue, robot), prio=2)
        elif ev.kind in ("rejected", "cancelled") and ev.task_id is not None:
            if ev.kind == "rejected":
                self.report.rejected += 1
            else:
                self.report.cancelled += 1
            self.tasks.reissue(robot)  # as the dispatcher does: a new task for the robot
            self.net.at(self.net.now + 1.0, None, partial(self._issue, robot), prio=2)

    def _on_broadcast(self, dst: str, data: Any) -> None:
        if self.cfg.clock_bound is not None:  # the "router" stamps it with the network's time
            self.step(dst, self.nodes[dst].on_clock("net", self.net.now, self._now(dst)))
        self.step(dst, self.nodes[dst].on_broadcast(self._unpack(data), self._now(dst)))

    def _on_trajectory(self, dst: str, data: Any) -> None:
        msg = self._unpack(data, trajectory=True)
        self.step(dst, self.nodes[dst].on_trajectory(msg, self._now(dst)))

    def _query(self, sender: str, a: tp.Send) -> None:
        inc = self.incarnation[sender]
        answered = [False]
        if self.query_filter is not None and self.query_filter(sender, a.recipient, a.msg):
            self.net.sent += 1  # a step all the same
            return

        def deliver(q: Query) -> None:
            node, now = self.nodes[q.recipient], self._now(q.recipient)
            for act in node.on_query(self._unpack(q.payload), now):  # stores, then the answer
                if isinstance(act, tp.Store):
                    self._unsynced(q.recipient, store=self.stores.get(q.recipient))
                    self.stores[q.recipient] = act.data  # on "disk" before the answer
                elif isinstance(act, tp.Reply):
                    answer = act.msg
                    if isinstance(answer, HandoverAck) and answer.accepted and not answer.reason:
                        self.report.handovers += 1
                    self.net.reply(q, self._pack(answer))
            self.step(q.recipient, node.after_query(now))

        def on_reply(q: Query, data: Any) -> None:
            if answered[0] or self.incarnation[sender] != inc:
                return
            answered[0] = True  # the first reply finishes the query, as in the adapter
            node = self.nodes[sender]
            self.step(
                sender, node.on_reply(q.recipient, a.msg, self._unpack(data), self._now(sender))
            )

        def closed(q: Query) -> None:
            if answered[0] or self.incarnation[sender] != inc:
                return
            node = self.nodes[sender]
            self.step(sender, node.on_reply(q.recipient, a.msg, None, self._now(sender)))

        self.net.query(sender, a.recipient, self._pack(a.msg), deliver, on_reply, closed)

    def _plan(self, robot: str, p: Plan, now: float) -> None:
        if p.n >= 0:  # a plan that may be departed on (a speculative one only via a grant)
            self.plans[robot] = self._unseen(robot, p.reserved, now)
        s, g = self.env.endpoint_vertex(p.start), self.env.endpoint_vertex(p.goal)
        budget = max(0.05, p.t_depart - now)
        clock = self.plan_clock or time.perf_counter
        t0 = clock()
        deadline = (self.plan_clock or time.monotonic)() + budget
        traj: Trajectory | None = None
        if isinstance(p, Speculated) and p.candidate is not None:
            valid = still_valid(p, self.planner.params.radius)
            self.spec_checks.append((self.net.now, robot, valid))
            traj = p.candidate if valid else None
        if traj is None:
            traj = self.planner.plan(s, g, p.t_min, p.t_depart, p.reserved, deadline=deadline)
        wall = clock() - t0
        cost = wall if self.cfg.planning_cost == "measured" else 0.0
        self.plan_log.append((self.net.now, robot, p.n, wall * 1000.0))
        if isinstance(p, Speculated) and traj is not None and traj is p.candidate:
            if self.on_speculated is not None:
                self.on_speculated(robot, p, traj)
        inc = self.incarnation[robot]

        def done() -> None:
            if self.incarnation[robot] == inc:
                self.step(robot, self.nodes[robot].on_plan(traj, p.n, self._now(robot)))

        begin = max(self.net.now, self.cpu_free.get(robot, 0.0))  # its computer is free
        self.cpu_free[robot] = begin + cost
        self.net.at(begin + cost, robot, done, prio=2)

    def _issue(self, robot: str) -> None:
        task = self.tasks.issue(robot, self.net.now)
        if task is None:
            return
        self.last_task[robot] = task.task_id
        if self.net.hosts[robot].crashed:
            self.waiting[robot].append(task)  # the dispatcher retries once it is back
            return
        _, actions = self.nodes[robot].submit(task, self._now(robot))
        self.step(robot, actions)
        f = self.cfg.faults
        if f.cancel > 0 and task.task_id is not None and self.net.rng.random() < f.cancel:
            after = self.net.rng.uniform(0.0, f.cancel_within)
            self.net.at(self.net.now + after, None, partial(self.cancel, robot, task.task_id))

    # -- the operator -------------------------------------------------------------------
    def cancel(self, robot: str, task_id: str) -> None:
        """The operator cancels ``task_id`` on ``robot``'s task key (``{"cancel": id}``,
        after the network's delay): the robot's answer goes to :attr:`answers`; a killed
        robot gives none, a frozen one answers once it thaws."""
        self.report.cancels += 1
        data = json.dumps({"cancel": task_id}).encode()
        delay = self.net.rng.uniform(*self.cfg.faults.delay)
        self.net.at(self.net.now + delay, robot, partial(self._task_message, robot, data), prio=0)

    def _task_message(self, robot: str, data: bytes) -> None:
        now = self._now(robot)
        answer, actions = self.nodes[robot].on_task_message(data, now)
        self.answers.append(TaskAnswer(now, robot, answer))
        self.step(robot, actions)

    def status(self, task_id: str) -> dict[str, TaskState]:
        """What every robot that answers (not killed) knows of ``task_id``: the query on
        ``cobra/<fleet>/tasks/<task_id>``, answered now."""
        out = {}
        for r, node in self.nodes.items():
            st = node.task_status(task_id) if not self.net.hosts[r].crashed else None
            if st is not None:
                out[r] = st
        return out

    def _liveliness(self, observer: str, robot: str, alive: bool) -> None:
        node = self.nodes[observer]
        self.step(observer, node.on_peer(robot, alive, self._now(observer)))

    # -- faults -------------------------------------------------------------------------
    def schedule_faults(self) -> None:
        f, rng, horizon = self.cfg.faults, self.net.rng, self.cfg.max_time
        per_robot = (("kill", f.kill), ("freeze", f.freeze), ("blip", f.blip),
                     ("powercut", f.powercut), ("lostdisk", f.lostdisk),
                     ("torn", f.torn))  # fmt: skip
        for kind, rate in per_robot:
            if rate <= 0:
                continue
            for r in self.robots:
                t = rng.expovariate(rate / 60.0)
                while t < horizon:
                    self.net.at(t, None, partial(self._fault, kind, r))
                    t += rng.expovariate(rate / 60.0)
        for kind, rate in (("split", f.split), ("sitecut", f.sitecut)):
            t = rng.expovariate(rate / 60.0) if rate > 0 else horizon
            while t < horizon:  # a rate for the whole fleet
                self.net.at(t, None, partial(self._fault, kind, self.robots[0]))
                t += rng.expovariate(rate / 60.0)

    def _fault(self, kind: str, robot: str) -> None:
        f = self.cfg.faults
        if self.tasks.all_done():
            return
        if kind == "split":
            half = self.net.rng.sample(self.robots, len(self.robots) // 2)
            self.inject("split", robot, f.split_for, side=half)
            return
        durations = {"kill": f.restart_after, "freeze": f.freeze_for, "blip": f.blip_for}
        self.inject(kind, robot, durations.get(kind, f.power_after))

    def inject(self, kind: str, robot: str, duration: float, side: list[str] | None = None) -> None:
        """A fault now: ``kill`` (restart ``duration`` s later with its journal and acceptor
        state), ``die`` (for good), ``freeze``, ``blip`` (cut off), ``split`` (``side``, by
        default ``robot`` and the robots before it by name, against the rest), each for
        ``duration`` s."""
        host, now = self.net.hosts[robot], self.net.now
        if kind == "split":
            self.report.splits += 1
            group = side if side is not None else [r for r in self.robots if r <= robot]
            self.net.partition([group], now, now + duration, gone_after=self.cfg.lease)
            return
        if kind == "sitecut":
            for r in self.robots:
                self._cut(r, duration, "powercut")
            return
        if kind in ("powercut", "lostdisk", "torn"):
            self._cut(robot, duration, kind)
            return
        if host.crashed or host.frozen:
            return
        if kind == "die":  # for good: no restart
            self.report.kills += 1
            self._retire(robot)
            self.net.crash(robot, now, gone_after=0.05)
            self.out.add(robot)
        elif kind == "kill":
            self.report.kills += 1
            self._retire(robot)
            self.net.crash(robot, now, gone_after=0.05)  # a killed process's token vanishes
            self.net.at(now + duration, None, partial(self._restart, robot))
        elif kind == "freeze":
            self.report.freezes += 1
            self.net.freeze(robot, now, now + duration, gone_after=self.cfg.lease)
        elif kind == "blip":
            self.report.blips += 1
            self.net.partition([[robot]], now, now + duration, gone_after=self.cfg.lease)
        else:
            raise ValueError(f"unknown fault {kind!r}")

    def roster(self, op: str, robot: str, at: list[float] | None = None) -> None:
        """The operator adds or removes ``robot`` (a broadcast every robot receives);
        ``at``: where it stands (an added robot), or where its body stopped (a removed one)."""
        from token_protocol.token_messages import RosterChange

        self.report.roster_changes += 1
        msg = RosterChange(op=op, robot=robot, change_id=f"op{self.report.roster_changes}",  # type: ignore[arg-type]
                           t=self.net.now, at=at)  # fmt: skip
        data = self._pack(msg)
        for r in self.robots:
            delay = self.net.rng.uniform(*self.cfg.faults.delay)
            self.net.at(self.net.now + delay, r, partial(self._on_broadcast, r, data), prio=0)

    def _cut(self, robot: str, duration: float, how: str) -> None:
        """Cut ``robot``'s power now (``how``: powercut, lostdisk, torn): the body halts
        where it is; with ``nosync`` the last write of each store is lost, with ``torn``
        the acceptor's last one (detected)."""
        host, now = self.net.hosts[robot], self.net.now
        if host.crashed:
            return
        self.report.powercuts += 1
        self._retire(robot)
        self.net.crash(robot, now, gone_after=0.05)
        starts = self.tasks.start_positions()
        x, y = executed_motion(self.committed[robot], starts.get(robot)).position(now)
        halt = Trajectory.stationary(x, y, now)
        self.committed[robot].append(halt)
        self.commit_times[robot].append(now)
        self.halts[robot] = halt
        self.halt_spans[robot].append([now, math.inf, math.inf, halt])
        j, st = self.unsynced.pop(robot, (None, None))
        for lost, data, keep in (
            (self.cfg.faults.nosync, self.journals, j),
            (self.cfg.faults.nosync or how == "torn", self.stores, st),
        ):
            if lost:
                if keep is None:
                    data.pop(robot, None)
                else:
                    data[robot] = keep
        self.net.at(now + duration, None, partial(self._restart, robot, how))

    def _retire(self, robot: str) -> None:
        """Keep the task records of the incarnation that dies (its plan dies with it)."""
        self.plans.pop(robot, None)
        for rec in self.nodes[robot].core.records:
            old = self.records[robot].get(rec.task_id)
            if old is None or rec.departure is not None or old.departure is None:
                self.records[robot][rec.task_id] = rec
        self.incarnation[robot] += 1

    def _restart(self, robot: str, how: str = "kill") -> None:
        """Start ``robot`` again with what its disk holds (``how`` it went down: kill,
        powercut, lostdisk or torn; see the module docstring)."""
        self.net.revive(robot)
        now = self._now(robot)
        alive = tuple(r for r in self.robots if not self.net.hosts[r].crashed)
        nosync = self.cfg.faults.nosync
        if how == "lostdisk":
            self.journals.pop(robot, None)
            self.stores.pop(robot, None)
        pose = None
        if how != "kill" and not nosync:
            starts = self.tasks.start_positions()
            pose = executed_motion(self.committed[robot], starts.get(robot)).position(now)
        node = RobotNode(
            robot,
            self.endpoints,
            self.tasks.start_of(robot),
            self.rcfg,
            now,
            journal=Journal(self.journals.get(robot)),
            restarted=how != "lostdisk",  # the agent sees no journal on a new disk
            peers=alive,
            trajectories=self.shared,
            roster=tuple(self.robots),
            stored=self.stores.get(robot),
            amnesiac=how == "torn" and not nosync,
            blank=how == "lostdisk" and not nosync,
            await_pose=pose is not None,
        )
        self.nodes[robot] = node
        if pose is not None:  # the body's pose, as the world publishes it
            msg = Progress(robot=robot, t=now, left=-1, stopped=True,
                           knots=[(now, pose[0], pose[1])])  # fmt: skip
            self.step(robot, node.on_progress(msg, now))
        for other in alive:
            if other != robot:
                self.net.at(
                    self.net.now + 0.01, other, partial(self._liveliness, other, robot, True)
                )
        self.step(robot, node.start(now))
        for task in self.waiting[robot]:
            self.step(robot, node.submit(task, now)[1])
        self.waiting[robot] = []

    def body_at(self, robot: str) -> list[float]:
        """Where ``robot``'s body ends up (the end of the last trajectory it published)."""
        past = self.committed[robot]
        if past:
            k = past[-1].to_wire()[-1]
            return [k[1], k[2]]
        x, y = self.endpoints[self.tasks.start_of(robot)]
        return [x, y]

    def done_for(self, robot: str) -> bool:
        """``robot`` had all of its tasks, and its last one arrived."""
        last = self.last_task[robot]
        return self.tasks.remaining[robot] <= 0 and (last is None or last in self.arrived)

    def _on_way(self, robot: str) -> bool:
        """``robot`` is done or making progress: its latest task departed (it arrives by
        its committed trajectory, perhaps after the end of the run), or was issued less
        than :data:`PATIENCE` s before the end."""
        if self.done_for(robot):
            return True
        last = self.last_task[robot]
        rec = next((r for r in self.nodes[robot].core.records if r.task_id == last), None)
        if rec is None:
            return last is None and self.tasks.remaining[robot] > 0  # never issued yet
        return rec.departure is not None or self.net.now - rec.issued < PATIENCE

    def members_done(self) -> bool:
        """Every robot the fleet must serve (not :attr:`out`) is done."""
        out = self.out | set(self.removed)
        if self.tasks.all_done() or not out:
            return self.tasks.all_done()
        return all(self.done_for(r) for r in self.robots if r not in out)

    # -- the run ------------------------------------------------------------------------
    def run(self) -> None:
        for r in self.robots:
            self.step(r, self.nodes[r].start(0.0))
        for t, r in self.tasks.first_issues():
            self.net.at(t, None, partial(self._issue, r), prio=2)
        self.schedule_faults()
        t, stop = 0.0, self.cfg.max_time
        while t < stop and not self.members_done() and not self.net.idle():
            t = min(stop, t + 1.0)
            self.net.run_until(t)
        if not self.tasks.all_done():
            out = self.out | set(self.removed)
            self.report.stalled = [r for r in self.robots if r not in out and not self._on_way(r)]

    def all_records(self) -> dict[str, list[TaskRecord]]:
        out: dict[str, list[TaskRecord]] = {}
        for r in self.robots:
            recs = dict(self.records[r])
            for rec in self.nodes[r].core.records:
                old = recs.get(rec.task_id)
                if old is None or rec.departure is not None or old.departure is None:
                    recs[rec.task_id] = rec
            out[r] = list(recs.values())
        return out


def _parks_at(entry: Trajectory, halt: Trajectory) -> bool:
    """Φ's ``entry`` has the robot standing where ``halt`` holds it, from then on."""
    (x, y), (hx, hy) = entry.goal, halt.start
    return entry.end_time <= halt.start_time and abs(x - hx) < 1e-9 and abs(y - hy) < 1e-9


def _from(traj: Trajectory, t: float) -> Trajectory:
    """``traj`` from time ``t`` on."""
    x, y = traj.position(t)
    return Trajectory([(t, x, y), *[tuple(k) for k in traj.to_wire() if k[0] > t]])


def _excuse_halts(
    fleet: Fleet,
    executed: dict[str, Trajectory],
    collisions: list[tuple[str, str, float, float]],
    radius: float,
) -> tuple[list[tuple[str, str, float, float]], list[tuple[str, str, float, float]]]:
    """Split the collisions: a body halted by a power cut, hit by a robot that follows a
    plan committed before the halted robot joined again (before that, nobody could know
    where it stands: a physical stop, which only execution by precedence holds off),
    against all the others. A pair
    whose first contact is excused is checked again after it."""
    from planner.collision import first_conflict

    def excused(h: str, o: str, t: float) -> float | None:
        """The end of the excuse (None: not excused)."""
        for cut, known, moved, _ in fleet.halt_spans[h]:
            if not cut <= t <= moved:
                continue
            times = fleet.commit_times[o]
            starts = [tr.start_time for tr in fleet.committed[o]]
            i = max((k for k, st in enumerate(starts) if st <= t), default=None)
            if i is None or times[i] < known:  # until it moves, or ``o`` takes a newer plan
                nxt = min((st for st in starts if st > t), default=math.inf)
                return max(t + 1e-3, min(moved, nxt))  # strictly later: no livelock
        return None

    kept, halted = [], []
    for a, b, t, d in collisions:
        while True:
            end = excused(a, b, t)
            end = excused(b, a, t) if end is None else end
            if end is None:
                kept.append((a, b, t, d))
                break
            halted.append((a, b, t, d))
            if end == math.inf:
                break
            c = first_conflict(_from(executed[a], end), _from(executed[b], end), radius, radius)
            if c is None:
                break
            t, d = c
    return kept, halted


def run_netsim(
    env: Environment,
    cfg: NetSimConfig,
    planner: TerpPlanner | None = None,
    setup: Callable[[Fleet], None] | None = None,
) -> tuple[RunResult, NetSimReport]:
    """Simulate the deployed fleet once; collisions are counted, not raised. ``setup``
    sees the fleet before it starts (a fault schedule arms :attr:`VirtualNet.tap`, or
    schedules :meth:`Fleet.inject`, :meth:`Fleet.roster` and :meth:`Fleet.cancel` calls)."""
    wall0 = time.perf_counter()
    params = TerpParams(delta=cfg.delta, radius=env.robot.radius, vmax=env.robot.vmax)
    if planner is None or planner.params != params:
        planner = TerpPlanner(env.roadmap, params, clock=time.monotonic)
    fleet = Fleet(env, cfg, planner)
    if setup is not None:
        setup(fleet)
    fleet.run()
    rows = task_rows(env, fleet.all_records())
    executed = executed_trajectories(
        {r: Trajectory.stationary(0, 0) for r in fleet.robots},
        fleet.committed,
        fleet.tasks.start_positions(),
    )
    collisions = check_all(executed, env.robot.radius) if cfg.check_collisions else []
    report = fleet.report
    collisions, report.halt_contacts = _excuse_halts(fleet, executed, collisions, env.robot.radius)
    report.elections = sum(n.token.elections for n in fleet.nodes.values())
    report.collisions = list(collisions)
    report.messages = fleet.net.delivered
    done = fleet.tasks.all_done() and not collisions
    result = cobra_result(env, cfg, rows, len(collisions), done, wall0, report.handovers)
    return result, report
