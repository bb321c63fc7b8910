"""One robot as a sans-IO state machine: :class:`RobotNode`.

A node joins the robot's COBRA logic (:class:`agents.agent_core.AgentCore`), its end of the
distributed token (:class:`token_protocol.node.TokenNode`), its task journal
(:class:`agents.journal.Journal`) and its task book (:class:`agents.taskbook.TaskBook`).
Inputs are method calls with ``now`` (fleet seconds)
passed in; each returns a list of :data:`RobotAction` for the driver to carry out. It
never reads a clock, sleeps, or does I/O; the Zenoh agent (:mod:`agents.process`), the
fast simulation over the in-memory network (:mod:`memnet.netsim`) and the tests drive
this same class.

Inputs: :meth:`start` (ask to join), :meth:`on_task_message` (bytes on the robot's task
key: a task or a cancel; typed: :meth:`submit` a :class:`~fleet.messages.Task`,
:meth:`cancel` a task id), :meth:`on_broadcast` (a token-protocol broadcast),
:meth:`on_trajectory` (another robot's committed trajectory; a task waiting for that
robot's goal asks for the token at once when it leaves), :meth:`on_query` (a token query
for this robot: an accept, a prepare or a handover; its stores and answer only, then
:meth:`after_query` for what follows), :meth:`on_reply` (the answer to one
of this robot's queries, or None: none came; with the driver's measure of how long it
took, an accepted handover is logged), :meth:`on_peer` (liveliness),
:meth:`on_progress` (a body's progress), :meth:`on_plan` (the planner's answer),
:meth:`handle_timer` (at :meth:`next_timer`). Questions without actions:
:meth:`task_status` (a :class:`~fleet.messages.TaskState`), :meth:`status`.

Actions (:data:`RobotAction`), to be carried out in order: :class:`Persist` (write the
journal), ``token_protocol`` :class:`~token_protocol.node.Store` (write the acceptor's
state), :class:`~token_protocol.node.Reply` (answer the query being handled: only
:meth:`on_query` gives one, after the stores it needs and before everything else),
:class:`~token_protocol.node.Send` (a query to one robot; feed its answer to
:meth:`on_reply`), :class:`~token_protocol.node.Broadcast`, :class:`Publish` (an event, a
committed trajectory or a token log, on this robot's keys),
:class:`~agents.agent_core.Plan` (run the planner, answer with :meth:`on_plan`),
:class:`Note` (a log line).

The node owns the robot's task book (:class:`agents.taskbook.TaskBook`): every event it
emits updates its tasks' records, and the journal is persisted (one :class:`Persist`, with
the fresh journal, where the first write was due) whenever a task or the robot's position
changes in a way a restart must know.

What it decides (the protocol and its safety argument: ``docs/PROTOCOL.md``):

- **Joining.** At the first grant the robot puts its parked position into Φ, or, after a
  restart, learns from Φ where it is (or will stop); only then it reports ``joined`` and
  replays its journal.
- **Publishing only on Committed.** A released plan is published, and the robot departs
  on it, only once the token node reports it held by a live peer (the commit rule);
  :class:`~token_protocol.node.Withdrawn` puts the robot back on its previous trajectory
  and plans the task again; :class:`~token_protocol.node.Revoked` drops the plan.
- **Who takes part.** Broadcasts and handovers count only from robots whose liveliness
  token this robot sees.
- **Departure** of a committed trajectory: :func:`departure_of`, the one definition.
- **Amnesia** (issue 25): a robot whose stored state is in doubt (``amnesiac``: missing,
  torn, or not synced before a reboot; ``blank``: none at all) neither asks for the token
  nor answers as an acceptor until its acceptor has recovered from a quorum
  (:attr:`~token_protocol.node.TokenNode.amnesiac`); it then takes its position from the
  chosen Φ, never from its journal.
- **The physical interlock**: once the body's pose is known (its own
  :class:`~fleet.messages.Progress`), the robot joins only where its body is and never
  plans a departure while its body is more than ``RobotConfig.interlock`` from the
  trajectory it follows; it says so with an ``interlock`` event. A body stranded off
  every endpoint takes no task (it needs the operator).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

from pydantic import ValidationError

from agents.agent_core import (
    Action,
    AgentConfig,
    AgentCore,
    Commit,
    Emit,
    Plan,
    ReleaseToken,
    RequestToken,
    endpoint_at,
)
from agents.clockwatch import ClockWatch
from agents.journal import Journal
from agents.speculation import PhiView, Speculated, changed_since
from agents.taskbook import PERSISTED, TaskBook, cancel_of, command_of
from fleet.messages import (
    Event,
    Progress,
    RobotCommand,
    Task,
    TaskState,
    TokenLog,
    TrajectoryMsg,
)
from fleet.wire import MAX_PAYLOAD, WireError, from_json
from planner.collision import first_conflicting
from planner.environment import RADIUS
from planner.trajectory import Trajectory
from token_protocol import node as tp
from token_protocol.token_messages import (
    BroadcastMessage,
    DirectMessage,
    Handover,
    HandoverAck,
    ReplyMessage,
    Token,
    TokenRequest,
    TokenSeen,
)


@dataclass(frozen=True)
class Publish:
    """Publish ``msg`` on this robot's key for ``topic`` (events as JSON, the rest msgpack)."""

    topic: Literal["events", "trajectory", "token_log"]
    msg: Event | TrajectoryMsg | TokenLog


@dataclass(frozen=True)
class Persist:
    """Write the journal (``data``: JSON-serialisable) before anything else happens."""

    data: dict[str, Any]


@dataclass(frozen=True)
class Note:
    """A line for the robot's log."""

    text: str


@dataclass(frozen=True)
class Hold:
    """Tell the body to hold at its next safe point (``hold``) or to go on: the driver
    carries it (:class:`fleet.messages.BodyHold` on the robot's ``hold`` key, which the
    world obeys); ``seq`` grows with every order."""

    hold: bool
    seq: int


RobotAction: TypeAlias = (
    Publish | Persist | Note | Hold | tp.Broadcast | tp.Send | tp.Store | tp.Reply | Plan
)

LEG = "#"
"""Leg ids of a task of several stops: ``<task_id>#<i>`` for stop i > 0 (task ids have no
``#``); the core sees each leg as a task of its own, the fleet only the task."""

_WRITE = Persist({})
"""Where the journal must be written (the node puts the fresh journal there)."""


@dataclass(frozen=True)
class RobotConfig:
    """A robot's settings, in fleet time (s): its logic, its token protocol, its body.

    ``think``: fault injection, hold each grant this long before planning (a slow planner).
    ``clock_bound``: the largest offset of the robot's clock from the fleet's reference
    (:mod:`agents.clockwatch`, fed by :meth:`RobotNode.on_clock`) with which it departs;
    its verdicts must come that much before a departure (None: no clock check).
    """

    agent: AgentConfig = field(default_factory=AgentConfig)
    token: tp.TokenConfig = field(default_factory=tp.TokenConfig)
    radius: float = RADIUS
    think: float = 0.0
    clock_bound: float | None = None
    clock_window: float = 10.0
    """The clock check's window (fleet s): its smallest sample is the estimate."""
    interlock: float = 0.5
    """How far (m) the body may be from where its trajectory says before it is not moved."""
    speculative: bool = False
    """Plan while waiting for the token, against the robot's view of Φ; at the grant the
    plan is checked against what changed and committed at once if still valid
    (:mod:`agents.speculation`, docs/PROTOCOL.md, *Speculative planning*). Off by default
    for now: it wins 3.6x tasks/s where each robot has its own computer (``cobra bench
    throughput``), but 50 agents sharing 2 cores committed slower with it (BENCHMARKS,
    issue 27), and the figures measured with planning on grant are not yet rerun."""
    spec_lead: float = 0.5
    """A speculative plan is used only if it departs at least this long (s) after the grant
    (its commit must be chosen before it departs)."""


def departure_of(traj: Trajectory) -> float:
    """When ``traj`` leaves its start (its end if it never moves)."""
    t = tp.departure(traj.to_wire())
    return traj.end_time if t is None else t


def sender_of(msg: BroadcastMessage) -> str | None:
    """The robot that broadcast ``msg`` (None: the operator)."""
    if isinstance(msg, TokenRequest):
        return msg.robot
    if isinstance(msg, TokenSeen):
        return msg.holder
    return None


def proposer_of(msg: DirectMessage) -> str:
    """The robot that sent the query ``msg``."""
    if isinstance(msg, Handover):
        return msg.sender
    return msg.token.ballot.robot if hasattr(msg, "token") else msg.ballot.robot


class TrajectoryCache:
    """Φ entries as :class:`Trajectory` objects, reused while an entry is unchanged (the
    planner's caches are keyed by trajectory object).

    The wire decoder gives equal entries the same list object, so identity tells an
    unchanged entry; failing that, an entry equal by value to one remembered is that one
    (a committed trajectory received on its own and then in a token is one object). One
    cache per process: robots simulated in one process share it.
    """

    KEEP = 3
    """Versions remembered per robot (robots may hold Φ of slightly different ages)."""

    def __init__(self) -> None:
        self._seen: dict[str, list[tuple[Any, Trajectory]]] = {}

    def convert(self, phi: Mapping[str, Any]) -> dict[str, Trajectory]:
        """Φ (wire knots by robot) as trajectories."""
        out: dict[str, Trajectory] = {}
        for robot, knots in phi.items():
            seen = self._seen.setdefault(robot, [])
            hit = next((tr for k, tr in seen if k is knots), None)
            if hit is None:
                hit = self.intern(robot, knots)
            out[robot] = hit
        return out

    def intern(self, robot: str, knots: Any) -> Trajectory:
        """``robot``'s entry ``knots`` as a trajectory: a remembered equal one if any."""
        tr = Trajectory.from_wire(knots)
        seen = self._seen.setdefault(robot, [])
        hit = next((t for _, t in seen if t == tr), tr)
        seen.insert(0, (knots, hit))
        del seen[self.KEEP :]
        return hit


@dataclass
class _Speculation:
    """A robot's speculative planning (issue 27): its view of Φ, the plan it is making
    (``asked``), the one it made (``made``: request and answer), the grant's plan request
    that waits for it (``deferred``), the offer made at a grant (``offered``: request
    number, candidate, its departure), and counts."""

    view: PhiView = field(default_factory=PhiView)
    asked: Plan | None = None
    made: tuple[Plan, Trajectory] | None = None
    deferred: Plan | None = None
    offered: tuple[int, Trajectory, float] | None = None
    counter: int = 0
    heard: list[Trajectory] = field(default_factory=list)
    """Commits received while ``asked`` is being made (its view lacks them)."""
    asked_at: int = 0
    """The view's update count when ``asked`` was asked."""
    failed: tuple[int, str] | None = None
    """(view update count, goal) of a speculative plan the planner found none for: not
    asked again until the view changes (else it would be asked again at once, for ever)."""
    waiting_since: float | None = None
    last_wait: float = 0.0
    counts: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(("asked", "used", "replans", "unfit", "dropped"), 0)
    )
    """``asked``: speculative plans asked for; ``used``: committed after validation;
    ``replans``: offered but failed validation (planned afresh while holding); ``unfit``:
    made but not offered (another task, too late to depart, the robot moved meanwhile);
    ``dropped``: made, then blocked by a commit heard while waiting (made again at once)."""


@dataclass
class _Stops:
    """A task of several stops in progress: the stop its current leg heads for
    (``index``); ``dwell_until``: it stands at the stop before until then (the next leg
    is not given to the core yet); ``deadline``: the task's, in fleet s."""

    task: Task
    tid: str
    index: int = 0
    dwell_until: float | None = None
    deadline: float | None = None


@dataclass
class _Unpublished:
    """A released plan waiting for its verdict (commit rule)."""

    trajectory: Trajectory
    task_id: str | None
    departure: float | None


class RobotNode:
    """One robot (see the module docstring)."""

    def __init__(
        self,
        robot: str,
        endpoints: Mapping[str, tuple[float, float]],
        start: str,
        config: RobotConfig,
        now: float,
        *,
        genesis: bool = False,
        journal: Journal | None = None,
        restarted: bool = False,
        peers: tuple[str, ...] = (),
        trajectories: TrajectoryCache | None = None,
        roster: tuple[str, ...] = (),
        acceptors: tuple[str, ...] | None = None,
        stored: bytes | None = None,
        inc: int | None = None,
        parked: Mapping[str, list[list[float]]] | None = None,
        amnesiac: bool = False,
        blank: bool = False,
        await_pose: bool = False,
    ) -> None:
        """``journal``: the robot's journal (None: tasks live in memory only);
        ``restarted``: the robot ran before under this name (its journal existed); its
        position is then the journal's last departed trajectory; ``peers``: robots known
        alive at start; ``trajectories``: the process's decoded Φ entries (shared by robots
        simulated in one process); ``roster`` / ``acceptors``: the fleet's members and
        acceptor set at genesis; ``stored``: this robot's acceptor state (None after a
        restart: it lost it, and answers no acceptor query); ``parked``: for the genesis
        robot, where every member stands (Φ reserves them before they join);
        ``amnesiac`` / ``blank``: its stored state is in doubt / absent (module docstring);
        ``await_pose``: join only once the body's pose is known (after a power cut)."""
        self.robot = robot
        self.endpoints = dict(endpoints)
        self.config = config
        self.start_endpoint = start
        self.core = AgentCore(robot, self.endpoints, start, config.agent, t0=now)
        # a fresh robot stands at its start; after a restart its journal says where it is
        # (the last trajectory it departed on); an old journal without one: Φ says
        own = None if restarted else self.core.trajectory.to_wire()
        if restarted and journal is not None and journal.trajectory is not None:
            own = journal.trajectory
        if amnesiac or blank:
            own = None  # learned from the chosen Φ, never from a journal in doubt
        self.token = tp.TokenNode(
            robot, config.token, now, genesis=genesis, phi=parked, trajectory=own,
            peers=peers,
            roster=roster, acceptors=acceptors, stored=stored,
            amnesiac=(restarted and stored is None) or amnesiac, inc=inc, blank=blank,
        )  # fmt: skip
        self.journal = journal
        self.tasks = TaskBook(robot, journal.states if journal is not None else None)
        """Every recent task's state (in the journal, when the robot has one)."""
        self.joined = False
        self.clock = (
            ClockWatch(config.clock_bound, config.clock_window)
            if config.clock_bound is not None
            else None
        )
        """The robot's clock against the fleet's (None: unchecked); beyond the bound it
        plans no departure (issue 26, item 4, docs/PROTOCOL.md)."""
        self.alive: set[str] = set(peers) | {robot}
        self._unpublished: _Unpublished | None = None
        self._after_query: list[tp.Action] = []  # what follows the last query's answer
        self._trajectories = trajectories if trajectories is not None else TrajectoryCache()
        self._think: (
            tuple[tuple[tuple[int, str, int], int], float, dict[str, Trajectory]] | None
        ) = None
        self._released_at: float | None = None
        self._await_join = False  # start() waits for recovery (and the pose, if asked)
        self._await_pose = await_pose
        self._body: tuple[float, float, float, float, bool] | None = None
        """(t, x, y, late, stopped): where the body was at fleet time t, how late it was
        (s), and whether it is stopped for good (it stays there)."""
        self._interlocked = False
        self.stranded = False
        """The body stands off every endpoint, away from its trajectory: it takes no task."""
        # the operator's side (pause, several stops, wait timeouts): see "operator" below
        self.holds: set[str] = set(journal.holds) if journal is not None else set()
        """Who paused the robot (``robot``, ``fleet``): no departure while any holds it."""
        self._body_held = journal.body_held if journal is not None else False
        self._hold_seq = 0
        self._stops: dict[str, _Stops] = {}
        self._wait_until: dict[str, tuple[float, float]] = {}  # core task id -> (until, s)
        self._timed_out: dict[str, str] = {}  # core task id -> why its wait ended
        self._suppressed = False  # a token request was held back (paused, dwelling)
        self._catching_up = False  # resumed on its way: the core waits for the late body
        self.spec: _Speculation | None = _Speculation() if config.speculative else None
        """Speculative planning's state (None: off; issue 27)."""

    # ---------------------------------------------------------------- observation
    @property
    def urgent(self) -> bool:
        """The robot must handle every message at once (it wants or holds the token, or a
        released plan waits for its verdict); else beacons and trajectories may wait."""
        return self._unpublished is not None or self.token.state is not tp.State.NONE

    @property
    def joining(self) -> bool:
        """The robot joined with an entry Φ does not hold yet (its commit is pending)."""
        u = self._unpublished
        return u is not None and u.task_id is None

    def next_timer(self) -> float | None:
        """When :meth:`handle_timer` must be called next (None: nothing scheduled)."""
        core = None if self._frozen() else self.core.next_timer()
        times = [core, self.token.get_timer(), *self._operator_times()]
        if self._think is not None:
            times.append(self._think[1])
        times.append(self._spec_refresh_at())
        due = [t for t in times if t is not None]
        return min(due) if due else None

    def status(self, now: float | None = None) -> dict[str, Any]:
        """What an operator wants to know about this robot (``now``: its fleet time, put
        in as ``t``): :func:`fleet.operator.fleet_list` reads it. ``speculation``: the
        counts of speculative planning (:class:`_Speculation`; None: off)."""
        core = self.core
        goal = core.trajectory.goal
        body = self._body
        return {
            "robot": self.robot,
            "joined": self.joined,
            "phase": core.phase,
            "at": core.at,
            "queue": self._public_queue(),
            "current": self._public_id(core.current.task_id) if core.current else None,
            "stop": self._current_stop(),
            "finished": self.journal.finished if self.journal else core.finished(),
            "token": self.token.state.value,
            "epoch": self.token.newest_epoch,
            "regenerated": self.token.regenerated,
            "roster": self.roster(),
            "position": [float(goal[0]), float(goal[1])],
            "paused": bool(self.holds),
            "holds": sorted(self.holds),
            "late_s": body[3] if body is not None else 0.0,
            "stopped": bool(body[4]) if body is not None else False,
            "speculation": dict(self.spec.counts) if self.spec is not None else None,
            "t": now,
        }

    def task_states(self) -> list[TaskState]:
        """Every task record this robot keeps, oldest first (``cobra task list``)."""
        return list(self.tasks.records.values())

    def roster(self) -> dict[str, Any] | None:
        """The newest roster this robot knows (the token it holds, last held or last
        accepted as an acceptor): its version ``[ballot key, seq]``, members, acceptors and
        where Φ has each robot end up (``ends``: robot -> [x, y], ghosts included). What
        ``cobra fleet add/remove`` checks a change against before sending it (None: no
        token seen yet)."""
        acc = self.token.acceptor.accepted
        seen = [self.token.token, self.token.last_token, acc.token if acc else None]
        toks = [t for t in seen if t is not None]
        if not toks:
            return None
        tok = max(toks, key=lambda t: t.version)
        ends: dict[str, list[float]] = {}
        for key, knots in tok.phi.items():
            if knots:
                ends[key] = [float(knots[-1][1]), float(knots[-1][2])]
        return {"version": [list(tok.ballot.key), tok.seq], "members": list(tok.members),
                "acceptors": list(tok.acceptors), "ends": ends}  # fmt: skip

    def task_status(self, task_id: str) -> TaskState | None:
        """What this robot knows of task ``task_id`` (None: nothing): the answer on
        ``cobra/<fleet>/tasks/<task_id>``."""
        return self.tasks.get(task_id)

    # ---------------------------------------------------------------- inputs
    def start(self, now: float) -> list[RobotAction]:
        """Store the new incarnation, then ask for the token once to join the fleet."""
        out = self._token_actions(self.token.boot(), now)
        self._await_join = True  # recovery first (and the body's pose, if asked)
        return self._out(out + self._maybe_join(now))

    def on_task_message(self, data: bytes, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """Bytes on the robot's task key: a task (:meth:`submit`) or a cancel request
        (``{"cancel": id}``, :meth:`cancel`); the answer for the sender, and actions."""
        try:
            cancel = cancel_of(data)
        except WireError as exc:
            return {"cancelled": False, "reason": f"bad cancel: {exc}"}, []
        if cancel is not None:
            return self.cancel(cancel, now)
        try:
            cmd = command_of(data)
        except WireError as exc:
            return {"robot": self.robot, "ok": False, "paused": bool(self.holds),
                    "reason": f"bad command: {exc}"}, []  # fmt: skip
        if cmd is not None:
            return self.command(cmd, now)
        return self.submit(data, now)

    def submit(self, task: bytes | Task, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """A task arrives (JSON bytes or a model): the answer for its sender, and actions."""
        if isinstance(task, bytes):
            try:
                task = from_json(task, Task, limit=MAX_PAYLOAD)
            except WireError as exc:
                ev = Event(robot=self.robot, kind="rejected", t=now, reason=f"bad task: {exc}")
                return {"accepted": False, "reason": ev.reason}, [Publish("events", ev)]
        if self.stranded:
            why = "the body stands off the roadmap, away from its trajectory (interlock)"
            ev = Event(robot=self.robot, kind="rejected", t=now, task_id=task.task_id, reason=why)
            return {"accepted": False, "reason": why}, self._out([Publish("events", ev)])
        if len(task.stops) > 1:
            return self._submit_stops(task, now)
        actions = self.core.handle_task(task, now)
        for a in actions:
            if isinstance(a, Emit) and a.event.kind == "rejected":
                answer = {"accepted": False, "reason": a.event.reason, "task_id": a.event.task_id}
                return answer, self._out(self._core_actions(actions, now))
        tid = next(
            a.event.task_id for a in actions if isinstance(a, Emit) and a.event.kind == "accepted"
        )
        out: list[RobotAction] = []
        if self.journal is not None and tid is not None:
            self.journal.add(tid, task.model_dump(exclude_none=True) | {"task_id": tid}, now)
            out.append(_WRITE)
        answer = {"accepted": True, "task_id": tid}
        return answer, self._out(out + self._core_actions(actions, now))

    def cancel(self, task_id: str, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """Cancel ``task_id`` (:meth:`agents.agent_core.AgentCore.handle_cancel`: a queued
        task or one being planned; never one whose trajectory is committed): the answer
        for the sender, and actions."""
        if task_id in self._stops:
            return self._cancel_stops(task_id, now)
        why, actions = self.core.handle_cancel(task_id, now)
        if why is not None:
            return {"cancelled": False, "task_id": task_id, "reason": why}, []
        return {"cancelled": True, "task_id": task_id}, self._out(self._core_actions(actions, now))

    def on_broadcast(self, msg: BroadcastMessage, now: float) -> list[RobotAction]:
        """A broadcast of the token protocol (requests, beacons, roster changes); ignored
        unless its sender is alive (access control is the real guard; roster changes come
        from the operator, whom the router's ACL alone admits)."""
        sender = sender_of(msg)
        if sender is not None and sender not in self.alive:
            return []
        return self._out(self._token_actions(self.token.on_broadcast(msg, now), now))

    def on_clock(self, source: str, ref: float, now: float) -> list[RobotAction]:
        """A time stamp ``ref`` of the fleet's reference clock (a router's, by ``source``)
        on a sample received at ``now``: beyond the bound the robot stops departing
        (grants are passed on, tasks wait) and says so; back within it, it asks again."""
        if self.clock is None:
            return []
        change = self.clock.sample(source, ref, now)
        if change is None:
            return []
        off, bound = self.clock.offset or 0.0, self.clock.bound
        head = f"clock {off:+.3f} s off the fleet's"
        if change == "beyond":
            why = f"{head} (bound {bound:g} fleet s): no departures"
        else:
            why = f"{head}, within {bound:g} fleet s again"
        ev = Event(robot=self.robot, kind="clock", t=now, reason=why)
        out: list[RobotAction] = [Publish("events", ev)]
        if change == "within" and self.joined and self.core.phase == "waiting":
            out += self._token_actions(self.token.want(now), now)
        return self._out(out)

    def on_trajectory(self, msg: TrajectoryMsg, now: float) -> list[RobotAction]:
        """Another robot's departure: its ghost may go; a task waiting for that robot's
        goal asks for the token at once if the goal is free now
        (:meth:`agents.agent_core.AgentCore.goal_moved`)."""
        if msg.robot == self.robot:
            return []
        knots = [list(k) for k in msg.knots]
        try:
            out = self._token_actions(self.token.on_committed(msg.robot, knots, now), now)
        except (ValueError, tp.StateError):
            out = []
        out += self._spec_commit(msg.robot, msg.knots, now)
        if msg.knots:
            goal = (msg.knots[-1][1], msg.knots[-1][2])
            if self.core.goal_moved(msg.robot, goal, now):
                out += self._core_actions(self.core.handle_timer(now), now)
        return self._out(out)

    def on_query(self, msg: DirectMessage, now: float) -> list[RobotAction]:
        """A query for this robot (an accept, a prepare or a handover): only what must be
        done before the answer leaves (:class:`~token_protocol.node.Store`) and the answer
        (:class:`~token_protocol.node.Reply`; none: stay silent). The driver carries them
        out at once, then calls :meth:`after_query` for what follows: taking a handed-over
        token (Φ read, the best response asked for) is work its sender must not wait for."""
        self._after_query = []
        sender = proposer_of(msg)
        if sender not in self.alive and sender != self.robot:
            return []  # a robot this one cannot see: no answer (the sender retries)
        actions = self.token.on_query(msg, now)
        first: list[RobotAction] = [a for a in actions if isinstance(a, tp.Store)]
        first += [a for a in actions if isinstance(a, tp.Reply)][:1]
        self._after_query = [a for a in actions if not isinstance(a, (tp.Store, tp.Reply))]
        return first

    def after_query(self, now: float) -> list[RobotAction]:
        """What follows the answer to the last query (:meth:`on_query`): for a handover,
        the grant; for an accept or a prepare, nothing."""
        rest, self._after_query = self._after_query, []
        return self._out(self._token_actions(rest, now))

    def on_reply(
        self,
        recipient: str,
        query: DirectMessage,
        answer: ReplyMessage | None,
        now: float,
        elapsed_ms: float | None = None,
    ) -> list[RobotAction]:
        """The answer of ``recipient`` to this robot's ``query`` (None: none came);
        ``elapsed_ms``: how long it took (the driver's measure: a handover this robot
        offered and ``recipient`` took is logged with it)."""
        if answer is None:
            acts = self.token.on_no_reply(recipient, query, now)
            return self._out(self._token_actions(acts, now))
        out = self._token_actions(self.token.on_reply(recipient, answer, now), now)
        out += self._maybe_join(now)
        if isinstance(answer, HandoverAck) and answer.accepted and isinstance(query, Handover):
            log = TokenLog(robot=self.robot, kind="handover", t=now, epoch=query.token.epoch,
                           seq=answer.seq, handover_ms=elapsed_ms)  # fmt: skip
            out.append(Publish("token_log", log))
        return self._out(out)

    def on_peer(self, robot: str, alive: bool, now: float) -> list[RobotAction]:
        """Liveliness: ``robot`` appeared or vanished."""
        if alive:
            self.alive.add(robot)
        else:
            self.alive.discard(robot)
        if robot == self.robot:
            return []
        if alive:
            return self._out(self._token_actions(self.token.on_peer_alive(robot, now), now))
        return self._out(self._token_actions(self.token.on_peer_gone(robot, now), now))

    def on_progress(self, msg: Progress, now: float) -> list[RobotAction]:
        """A body's progress, from the world (used with ``AgentConfig.use_progress``)."""
        pos = (msg.knots[-1][1], msg.knots[-1][2]) if msg.knots else None
        extra: list[RobotAction] = []
        if msg.robot == self.robot and msg.knots:
            t, x, y = msg.knots[-1]
            self._body = (t, x, y, msg.late_s, msg.stopped and msg.resume_at is None)
            extra = self._maybe_join(now)
        acts = self.core.handle_progress(
            msg.robot, msg.t, msg.late_s, msg.stopped, pos, now, msg.resume_at
        )
        return self._out(extra + self._core_actions(acts, now))

    def on_plan(self, traj: Trajectory | None, n: int, now: float) -> list[RobotAction]:
        """The planner's answer to :class:`Plan` number ``n`` (None: no plan in time)."""
        if n < 0:  # a speculative plan's (issue 27)
            return self._out(self._spec_answer(traj, n, now))
        departs = self._spec_outcome(traj, n)
        acts = self.core.handle_plan(traj, now, n, departs)
        return self._out(self._core_actions(acts, now))

    def handle_timer(self, now: float) -> list[RobotAction]:
        """Time has passed: the logic's, the token's and the thinking time's timers."""
        out = [] if self._frozen() else self._core_actions(self.core.handle_timer(now), now)
        out += self._token_actions(self.token.handle_timer(now), now)
        out += self._operator_timers(now)
        th = self._think
        if th is not None and now >= th[1]:
            self._think = None
            held = self.token.token
            if self.token.state is tp.State.USING and held is not None and held.version == th[0]:
                out += self._core_actions(self.core.handle_token(th[2], now), now)
        return self._out(out + self._speculate(now))

    # ---------------------------------------------------------------- amnesia, interlock
    def _maybe_join(self, now: float) -> list[RobotAction]:
        """Ask for the token to join once the acceptor has recovered (and the body's pose
        is known, if :meth:`__init__` was told to wait for it)."""
        if not self._await_join or self.token.amnesiac:
            return []
        if self._await_pose and self._body is None:
            return []
        self._await_join = False
        return self._token_actions(self.token.want(now), now)

    def _body_far(
        self, traj: Trajectory, now: float, late_ok: bool = False
    ) -> tuple[float, float] | None:
        """Where the body is, if it is farther than the interlock's tolerance from where
        ``traj`` says it is, its lateness taken off (None: near, or the pose is unknown).
        ``late_ok``: a late body that still goes on is left to the world's execution by
        precedence (it may be finishing an earlier trajectory)."""
        body = self._body
        if body is None:
            return None
        t, x, y, late, stopped = body
        if late_ok and late > 0.0 and not stopped:
            return None
        ex, ey = traj.position(max(now if stopped else t - late, traj.start_time))
        off = math.hypot(ex - x, ey - y)
        if stopped:  # a body stopped for good follows no motion: none of it may be left
            later = [math.hypot(k[1] - x, k[2] - y) for k in traj.to_wire() if k[0] > now]
            off = max([off, *later])
        if off <= self.config.interlock:
            self._interlocked = False
            return None
        return (x, y)

    def _interlock(
        self, where: tuple[float, float], traj: Trajectory, now: float
    ) -> list[RobotAction]:
        """The alert (once until the body is back where it should be)."""
        if self._interlocked:
            return []
        self._interlocked = True
        ex, ey = traj.position(max(now, traj.start_time))
        d = math.hypot(ex - where[0], ey - where[1])
        why = (f"body at ({where[0]:.2f}, {where[1]:.2f}), {d:.2f} m from its trajectory: "
               "not moving it")  # fmt: skip
        ev = Event(robot=self.robot, kind="interlock", t=now, reason=why)
        return [Note(f"interlock: {why}"), Publish("events", ev)]

    # ---------------------------------------------------------------- the task book
    def _out(self, actions: list[RobotAction]) -> list[RobotAction]:
        """An input's actions as they must be carried out: the task book updated from
        their events, and the journal written once, fresh, where the first write was due
        (or first, when only a task's state asks for it: :data:`~agents.taskbook.PERSISTED`)."""
        write = False
        first: int | None = None
        for i, a in enumerate(actions):
            if isinstance(a, Publish):
                if isinstance(a.msg, Event) and self.tasks.apply(a.msg):
                    write = write or a.msg.kind in PERSISTED
            elif isinstance(a, Persist) and first is None:
                first = i
        if first is None and not write:
            return actions
        rest: list[RobotAction] = [a for a in actions if not isinstance(a, Persist)]
        if self.journal is None:
            return rest
        at = 0 if first is None else first
        return [*rest[:at], Persist(self.journal.data()), *rest[at:]]

    # ---------------------------------------------------------------- token side
    def _token_actions(self, actions: list[tp.Action], now: float) -> list[RobotAction]:
        out: list[RobotAction] = []
        for i, a in enumerate(actions):  # a handover need not wait for the journal's sync
            if isinstance(a, tp.Committed):
                sends = [x for x in actions[i + 1 :] if isinstance(x, tp.Send)]
                rest = [x for x in actions[i + 1 :] if not isinstance(x, tp.Send)]
                actions = [*actions[:i], *sends, a, *rest]
                break
        for a in actions:
            if isinstance(a, (tp.Broadcast, tp.Send, tp.Store)):
                out.append(a)
            elif isinstance(a, tp.Granted):
                out += self._granted(a.token, now)
            elif isinstance(a, tp.Committed):
                out += self._committed(a, now)
            elif isinstance(a, tp.Withdrawn):
                out += self._withdrawn(a, now)
            elif isinstance(a, tp.Revoked):
                out.append(self._log("release", a.epoch, a.seq, now))
                out += self._core_actions(self.core.handle_revoked(a.reason, now), now)
            elif isinstance(a, tp.Recreated):
                out.append(self._log("regenerated", a.epoch, 0, now))
            elif isinstance(a, tp.RosterApplied):
                text = (
                    f"{a.change.op} {a.change.robot}: members {len(a.members)}, acceptors "
                    + ",".join(a.acceptors)
                )
                if a.refused is not None:
                    text = f"{a.change.op} {a.change.robot} refused: {a.refused}"
                refused = True if a.refused is not None else None
                ev = Event(robot=self.robot, kind="roster", t=now, task_id=a.change.change_id,
                           reason=text, refused=refused)  # fmt: skip
                out.append(Publish("events", ev))
            elif isinstance(a, tp.Log):
                out.append(Note(a.text))
            # Passed: nothing for the robot; a Reply only comes from on_query
        return out

    def _granted(self, token: Token, now: float) -> list[RobotAction]:
        out: list[RobotAction] = [self._log("grant", token.epoch, token.seq, now)]
        phi = self._phi(token)
        self._spec_granted(phi, now)
        if not self.joined:
            own = self.token.own  # the journal's (or its start), never Φ's word alone
            mine = Trajectory.from_wire(own) if own is not None else phi.get(self.robot)
            if (
                own is None
                and mine is not None
                and len({(k[1], k[2]) for k in mine.to_wire()}) == 1
            ):
                mine = Trajectory.stationary(mine.goal[0], mine.goal[1], now)  # parked: from now
            if mine is None:  # the world learns where it stands
                x, y = self.endpoints[self.start_endpoint]
                mine = Trajectory.stationary(x, y, now)
            far = self._body_far(mine, now)
            if far is not None:  # the body is elsewhere (halted at a power cut): stay there
                out += self._interlock(far, mine, now)
                mine = Trajectory.stationary(far[0], far[1], now)
            self.stranded = endpoint_at(self.endpoints, mine.goal) is None
            if token.phi.get(self.robot) != mine.to_wire():
                self._unpublished = _Unpublished(mine, None, None)
            self.core.handle_join(mine)
            phi[self.robot] = mine
            self.joined = True
            ev = Event(robot=self.robot, kind="joined", t=now, goal=self.core.at)
            out.append(Publish("events", ev))
            if not self.stranded:
                out += self._replay_journal(mine, now)
            if self.core.phase != "waiting":
                return out + self._release(phi, now, depart_by=math.inf)
        if self._gated():  # paused or dwelling: no departure now, the token goes on
            self._suppressed = True
            return out + self._release(phi, now)
        if self.clock is not None and self.clock.beyond:
            # no departure on this clock: pass the token on, and compact Φ by the fleet's
            # time (a fast clock would park trajectories that still move)
            return out + self._release(phi, now - max(0.0, self.clock.offset or 0.0))
        if self.config.think > 0:
            self._think = (token.version, now + self.config.think, phi)
            return out
        return out + self._core_actions(self.core.handle_token(phi, now), now)

    def _committed(self, a: tp.Committed, now: float) -> list[RobotAction]:
        """The released plan is chosen by a majority: record it, depart on it, tell the fleet."""
        u = self._unpublished
        out: list[RobotAction] = []
        if self._released_at is not None:
            ms = (now - self._released_at) * 1000.0
            log = TokenLog(
                robot=self.robot, kind="commit", t=now, epoch=a.epoch, seq=a.seq, commit_ms=ms
            )
            out.append(Publish("token_log", log))
            self._released_at = None
        if u is None:
            return out
        self._unpublished = None
        if self.journal is not None:
            self.journal.depart(u.trajectory.to_wire())
            out.append(_WRITE)
        return out + [self._publish(u, now, a.epoch, a.seq)]

    def _withdrawn(self, a: tp.Withdrawn, now: float) -> list[RobotAction]:
        """The released plan is not committed: stay where the robot is, plan again."""
        joining = self._unpublished is not None and self._unpublished.task_id is None
        self._unpublished = None
        prev = Trajectory.from_wire(a.trajectory) if a.trajectory else None
        out: list[RobotAction] = [Note(f"plan withdrawn: {a.reason}")]
        if self.core.phase == "moving":
            out += self._core_actions(self.core.handle_withdrawn(prev, a.reason, now), now)
        elif joining:  # the join itself: take the token once more
            self.joined = False
            out += self._token_actions(self.token.want(now), now)
        return out

    def _release(
        self, phi: dict[str, Trajectory], now: float, depart_by: float | None = None
    ) -> list[RobotAction]:
        """Release the token with this robot's Φ entry (only if it changed)."""
        tok = self.token.token
        if self.token.state is not tp.State.USING or tok is None:
            return []  # the grant was revoked meanwhile: nothing to release
        mine = phi.get(self.robot, self.core.trajectory).to_wire()
        out: list[RobotAction] = [self._log("release", tok.epoch, tok.seq, now)]
        update = {} if tok.phi.get(self.robot) == mine else {self.robot: mine}
        if not update:
            self._unpublished = None
        self._released_at = now if update else None
        return out + self._token_actions(self.token.release(update, now, depart_by=depart_by), now)

    def _phi(self, token: Token) -> dict[str, Trajectory]:
        """Φ as trajectories; unchanged entries keep their objects."""
        return self._trajectories.convert(token.phi)

    # ---------------------------------------------------------------- logic side
    def _core_actions(self, actions: list[Action], now: float) -> list[RobotAction]:
        out: list[RobotAction] = []
        for a in actions:
            if isinstance(a, Emit):
                out += self._emit(a.event)
            elif isinstance(a, RequestToken):
                if self.joined and not (self.clock is not None and self.clock.beyond):
                    if self._gated():  # paused, or standing at a stop: asked for later
                        self._suppressed = True
                    else:
                        out += self._token_actions(self.token.want(now), now)
                        out += self._speculate(now)
            elif isinstance(a, Plan):
                far = self._body_far(self.core.trajectory, now, late_ok=True)
                if far is None and not self.stranded:
                    offer = self._spec_offer(a, now)
                    if offer is not None:
                        out.append(offer)
                    continue
                if far is not None:  # no departure from where the body is not: no plan
                    out += self._interlock(far, self.core.trajectory, now)
                out += self._core_actions(self.core.handle_plan(None, now, a.n), now)
            elif isinstance(a, Commit):
                rec = self.core.current
                self._unpublished = _Unpublished(
                    a.trajectory, rec.task_id if rec else None, rec.departure if rec else None
                )
            elif isinstance(a, ReleaseToken):
                rec = self.core.current
                moving = self.core.phase == "moving" and rec is not None
                by = rec.departure if moving and rec else None
                if by is not None and self.clock is not None:
                    by -= self.clock.bound  # chosen by then on a clock up to bound off
                out += self._release(a.phi, now, by)
        return out

    def _replay_journal(self, mine: Trajectory, now: float) -> list[RobotAction]:
        """After a restart: finish tasks done meanwhile, queue the others again."""
        if self.journal is None:
            return []
        out: list[RobotAction] = []
        for entry in self.journal.pending():
            try:
                task = Task.model_validate(entry["task"])
            except ValidationError as exc:
                out.append(Note(f"journal: task {entry.get('task_id')} unreadable, dropped: "
                                f"{str(exc).splitlines()[0]}"))  # fmt: skip
                continue
            if len(task.stops) > 1:
                out += self._replay_stops(task, entry, mine, now)
                continue
            if self.core.knows(task.task_id):
                continue  # accepted before the robot joined: queued already
            if task.goal == self.core.at and mine.arrival_time <= now:
                ev = Event(
                    robot=self.robot,
                    kind="arrived",
                    t=now,
                    task_id=task.task_id,
                    goal=task.goal,
                    reason="finished while the agent was down",
                )
                out += self._emit(ev)
                continue
            acts = self.core.handle_task(task, now)
            out += self._core_actions([a for a in acts if not isinstance(a, RequestToken)], now)
        return out

    def _emit(self, ev: Event) -> list[RobotAction]:
        mapped, out = self._map_event(ev)
        if mapped is None:
            return out
        ev = mapped
        if self.journal is not None and ev.kind in ("arrived", "rejected", "cancelled"):
            # a task that ended is never replayed (a cancelled one is not finished)
            if self.journal.done(ev.task_id, finished=ev.kind == "arrived"):
                out.append(_WRITE)
        return [*out, Publish("events", ev)]

    def _publish(self, u: _Unpublished, now: float, epoch: int, seq: int) -> Publish:
        """The committed trajectory for the fleet (world, monitor, the other robots)."""
        traj = u.trajectory
        lineage = self.token.lineage
        msg = TrajectoryMsg(
            robot=self.robot,
            t_commit=now,
            departure=u.departure if u.departure is not None else departure_of(traj),
            radius=self.config.radius,
            knots=[(k[0], k[1], k[2]) for k in traj.to_wire()],
            task_id=u.task_id,
            epoch=epoch,
            seq=seq,
            origin=lineage[1] if epoch == lineage[0] else "",
        )
        return Publish("trajectory", msg)

    def _log(self, kind: str, epoch: int, seq: int, now: float) -> Publish:
        origin = self.token.lineage[1] if self.token.lineage[0] == epoch else ""
        log = TokenLog(robot=self.robot, kind=kind, t=now, epoch=epoch, seq=seq, origin=origin)  # type: ignore[arg-type]
        return Publish("token_log", log)

    # ---------------------------------------------------------------- operator: pause
    # (issue 29) Pause: no departure is planned while any hold is on (requests for the
    # token are held back, a grant is passed on unchanged, a plan being made is dropped
    # and its task queued again); a robot on its way tells its body to hold at its next
    # safe point (:class:`Hold`), and its core's clock stands still meanwhile (no
    # departure nor arrival is reported for a body that does not move). Φ keeps its
    # committed trajectory: by precedence every robot planned through where the body stands
    # waits for it (docs/PROTOCOL.md, "Pause"). Tasks are accepted and queued meanwhile.
    def command(self, cmd: RobotCommand, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """An operator command (pause, resume): the answer for its sender, and actions."""
        if cmd.command == "pause":
            return self.pause(now, cmd.scope)
        return self.resume(now, cmd.scope)

    def pause(self, now: float, by: str = "robot") -> tuple[dict[str, Any], list[RobotAction]]:
        """Hold the robot (``by``: ``robot`` or ``fleet``); see the section comment."""
        out: list[RobotAction] = []
        first = not self.holds
        if by not in self.holds:
            self.holds.add(by)
            if first:
                out += self._pause_now(now)
            why = f"paused ({by}): {self._pause_text()}"
            ev = Event(robot=self.robot, kind="paused", t=now, by=by, reason=why,
                       task_id=self._public_id(self.core.current.task_id)
                       if self.core.current else None)  # fmt: skip
            out += [Note(why), Publish("events", ev), *self._save_holds()]
        return self._command_answer(True), self._out(out)

    def resume(self, now: float, by: str = "robot") -> tuple[dict[str, Any], list[RobotAction]]:
        """Lift the hold of ``by`` (a robot resume lifts every hold, a fleet resume only
        the fleet's): with none left the body goes on and the robot asks for the token."""
        before = set(self.holds)
        if by == "robot":
            self.holds.clear()
        else:
            self.holds.discard("fleet")
        out: list[RobotAction] = []
        if before != self.holds:
            if not self.holds:
                if self._body_held:
                    self._body_held = False
                    self._catching_up = True
                    out.append(self._hold(False, now))
                out += self._lift_gate(now)
            left = ", ".join(sorted(self.holds))
            why = f"still paused by {left}" if left else "resumed"
            ev = Event(robot=self.robot, kind="unpaused", t=now, by=by, reason=why)
            out += [Note(f"unpaused ({by}): {why}"), Publish("events", ev), *self._save_holds()]
        return self._command_answer(True), self._out(out)

    def _pause_now(self, now: float) -> list[RobotAction]:
        core, out = self.core, []
        tok = self.token.token
        using = self.token.state is tp.State.USING and tok is not None
        if self._think is not None and using and core.phase == "waiting":
            self._think = None  # held for the slow planner: passed on without a plan
            self._suppressed = True
            assert tok is not None
            out += self._release(self._phi(tok), now)
        if core.phase == "planning" and using and tok is not None:
            self._think = None  # the plan is dropped: the task waits at the head of the queue
            out += self._core_actions(core.handle_revoked("paused by the operator", now), now)
            out += self._release(self._phi(tok), now)
        if core.phase == "moving":
            self._body_held = True
            out.append(self._hold(True, now))
        return out

    def _pause_text(self) -> str:
        phase = self.core.phase
        if phase == "moving":
            return "the body holds at its next safe point, Φ keeps its trajectory"
        return f"{phase}: no departure until resumed; tasks are queued"

    def _hold(self, hold: bool, now: float) -> Hold:
        self._hold_seq = max(self._hold_seq + 1, int(max(0.0, now) * 1000))
        return Hold(hold, self._hold_seq)

    def _save_holds(self) -> list[RobotAction]:
        if self.journal is None:
            return []
        self.journal.holds, self.journal.body_held = sorted(self.holds), self._body_held
        return [_WRITE]

    def _command_answer(self, ok: bool, reason: str | None = None) -> dict[str, Any]:
        return {"robot": self.robot, "ok": ok, "paused": bool(self.holds),
                "holds": sorted(self.holds), "phase": self.core.phase,
                "reason": reason or self._pause_text() if self.holds else reason}  # fmt: skip

    def _frozen(self) -> bool:
        """Paused on its way, or resumed and its body (by its progress) still behind its
        plan: the core's clock (departure, arrival) stands still, so the stop is reached
        when the body is there, not when the plan said."""
        if self.core.phase != "moving":
            self._catching_up = False
            return False
        if bool(self.holds) and self._body_held:
            return True
        body = self._body
        if not self._catching_up or body is None:
            return False
        if body[3] > self.config.agent.late_threshold or body[4]:
            return True
        self._catching_up = False
        return False

    def _gated(self) -> bool:
        """No token now: paused, or standing at a stop of a task of several stops."""
        return bool(self.holds) or any(s.dwell_until is not None for s in self._stops.values())

    def _lift_gate(self, now: float) -> list[RobotAction]:
        """Ask for the token held back while the robot was gated, if it still wants it."""
        if self._gated() or not self._suppressed or not self.joined:
            return []
        self._suppressed = False
        if self.core.phase != "waiting" or (self.clock is not None and self.clock.beyond):
            return []
        return self._token_actions(self.token.want(now), now)

    # ---------------------------------------------------------------- operator: timers
    def _operator_times(self) -> list[float]:
        out = [s.dwell_until for s in self._stops.values() if s.dwell_until is not None]
        return out + [u for u, _ in self._wait_until.values()]

    def _operator_timers(self, now: float) -> list[RobotAction]:
        """Wait timeouts that ran out, dwells that ended, a gate that lifted."""
        out: list[RobotAction] = []
        for leg, (until, wait) in list(self._wait_until.items()):
            if now < until - 1e-9:
                continue
            del self._wait_until[leg]
            rec = self.tasks.get(self._public_id(leg))
            if rec is None or rec.state != "queued":
                continue
            self._timed_out[leg] = (f"goal {rec.goal} was still another robot's destination "
                                    f"after waiting {wait:g} s (wait_timeout_s)")  # fmt: skip
            why, acts = self.core.handle_cancel(leg, now)
            if why is None:
                out += self._core_actions(acts, now)
            else:
                self._timed_out.pop(leg, None)
        for st in list(self._stops.values()):
            if st.dwell_until is not None and now >= st.dwell_until - 1e-9:
                st.dwell_until = None
                out += self._next_leg(st, now)
        return out + self._lift_gate(now)

    # ---------------------------------------------------------------- operator: stops
    # A task of several stops is given to the core one leg at a time (the leg to stop i
    # has the id ``<task>#<i>``, the first one the task's own id); the next leg goes to
    # the head of the core's queue once the dwell at the stop before is over, and until
    # then the robot asks for no token (it stands at its stop, parked in Φ). The leg's
    # events are the task's, with ``stop``/``stops``; a leg's arrival but the last is
    # ``reached``.
    @staticmethod
    def _leg_id(tid: str, i: int) -> str:
        return tid if i == 0 else f"{tid}{LEG}{i}"

    @staticmethod
    def _public_id(core_id: str) -> str:
        return core_id.split(LEG, 1)[0]

    def _public_queue(self) -> list[str]:
        out: list[str] = []
        for _, rec in self.core.queue:
            tid = self._public_id(rec.task_id)
            if tid not in out:
                out.append(tid)
        return out

    def _current_stop(self) -> int | None:
        cur = self.core.current
        if cur is not None and self._public_id(cur.task_id) in self._stops:
            st = self._stops[self._public_id(cur.task_id)]
            return st.index
        return None

    def _leg_task(self, st: _Stops, i: int, now: float) -> Task:
        last = i == len(st.task.stops) - 1
        left = None if st.deadline is None or not last else max(1e-3, st.deadline - now)
        # built, not validated: a leg's id has the ``#`` no task id given to a robot has
        return Task.model_construct(
            goal=st.task.stops[i], task_id=self._leg_id(st.tid, i), deadline_s=left,
            if_busy=st.task.if_busy, wait_timeout_s=st.task.wait_timeout_s,
        )  # fmt: skip

    def _submit_stops(self, task: Task, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """A task of several stops arrives: check every stop, give the core its first leg."""
        bad = [g for g in task.stops if g not in self.endpoints]
        known = task.task_id is not None and (task.task_id in self._stops)
        why = (f"stop {bad[0]!r} is not an endpoint" if bad
               else f"duplicate task id {task.task_id!r}" if known else None)  # fmt: skip
        if why is not None:
            ev = Event(robot=self.robot, kind="rejected", t=now, task_id=task.task_id,
                       goal=task.stops[0], reason=why)  # fmt: skip
            return {"accepted": False, "reason": why, "task_id": task.task_id}, self._out(
                [Publish("events", ev)]
            )
        first = Task(goal=task.stops[0], task_id=task.task_id, if_busy=task.if_busy,
                     wait_timeout_s=task.wait_timeout_s)  # fmt: skip
        actions = self.core.handle_task(first, now)
        for a in actions:
            if isinstance(a, Emit) and a.event.kind == "rejected":
                answer = {"accepted": False, "reason": a.event.reason, "task_id": a.event.task_id}
                return answer, self._out(self._core_actions(actions, now))
        tid = next(a.event.task_id for a in actions
                   if isinstance(a, Emit) and a.event.kind == "accepted")  # fmt: skip
        assert tid is not None
        deadline = now + task.deadline_s if task.deadline_s is not None else None
        full = task.model_copy(update={"task_id": tid})
        self._stops[tid] = _Stops(full, tid, deadline=deadline)
        out: list[RobotAction] = []
        if self.journal is not None:
            self.journal.add(tid, full.model_dump(exclude_none=True), now)
            out.append(_WRITE)
        return {"accepted": True, "task_id": tid}, self._out(out + self._core_actions(actions, now))

    def _next_leg(self, st: _Stops, now: float) -> list[RobotAction]:
        """The dwell is over: the next leg, at the head of the core's queue."""
        leg = self._leg_task(st, st.index, now)
        acts = self.core.handle_task(leg, now)
        q = self.core.queue
        if q and q[-1][1].task_id == leg.task_id:
            q.rotate(1)  # it goes on with the task the robot is in the middle of
        return self._core_actions(acts, now)

    def _cancel_stops(self, tid: str, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        st = self._stops[tid]
        leg = self._leg_id(tid, st.index)
        if st.dwell_until is not None:  # standing at a stop: its next leg is not out yet
            ev = Event(robot=self.robot, kind="cancelled", t=now, task_id=leg,
                       goal=st.task.stops[st.index - 1])  # fmt: skip
            return {"cancelled": True, "task_id": tid}, self._out(
                self._emit(ev) + self._lift_gate(now)
            )
        why, actions = self.core.handle_cancel(leg, now)
        if why is not None:
            why = why.replace(repr(leg), repr(tid)).replace(leg, tid)
            return {"cancelled": False, "task_id": tid, "reason": why}, []
        return {"cancelled": True, "task_id": tid}, self._out(self._core_actions(actions, now))

    def _replay_stops(
        self, task: Task, entry: dict[str, Any], mine: Trajectory, now: float
    ) -> list[RobotAction]:
        """After a restart: a task of several stops goes on from the stop it headed for."""
        tid = task.task_id
        if tid is None or tid in self._stops:
            return []
        n = len(task.stops)
        i = min(max(0, int(entry.get("stop", 0))), n - 1)
        st = self._stops[tid] = _Stops(task, tid, index=i)
        if task.stops[i] == self.core.at and mine.arrival_time <= now:
            ev = Event(robot=self.robot, kind="arrived", t=now, task_id=self._leg_id(tid, i),
                       goal=task.stops[i], reason="finished while the agent was down")  # fmt: skip
            return self._emit(ev)
        acts = self.core.handle_task(self._leg_task(st, i, now), now)
        return self._core_actions([a for a in acts if not isinstance(a, RequestToken)], now)

    def _map_event(self, ev: Event) -> tuple[Event | None, list[RobotAction]]:
        """A core event as the fleet sees it: a wait that timed out is a rejection, a leg's
        event is its task's (None: not shown, a later leg's acceptance); and what follows."""
        tid = ev.task_id
        if tid is None:
            return ev, []
        if ev.kind == "cancelled" and tid in self._timed_out:
            ev = ev.model_copy(update={"kind": "rejected", "reason": self._timed_out.pop(tid)})
        if ev.kind == "queued":
            task = next((t for t, r in self.core.queue if r.task_id == tid), None)
            if task is not None and task.wait_timeout_s and tid not in self._wait_until:
                self._wait_until[tid] = (ev.t + task.wait_timeout_s, task.wait_timeout_s)
        elif ev.kind in ("planned", "rejected", "cancelled", "arrived"):
            self._wait_until.pop(tid, None)
        pub = self._public_id(tid)
        st = self._stops.get(pub)
        if st is None:
            return ev, []
        i = int(tid.split(LEG, 1)[1]) if LEG in tid else 0
        n = len(st.task.stops)
        upd: dict[str, Any] = {"task_id": pub, "stop": i, "stops": n}
        out: list[RobotAction] = []
        if ev.kind == "accepted":
            if i > 0:
                return None, []
            upd |= {"goals": st.task.stops, "deadline": st.deadline}
        elif ev.kind == "arrived" and i < n - 1:
            dwell = st.task.dwell(i)
            st.index, st.dwell_until = i + 1, ev.t + dwell
            text = f"stop {i + 1} of {n}, on to {st.task.stops[i + 1]} after {dwell:g} s"
            upd |= {"kind": "reached", "reason": f"{ev.reason}; {text}" if ev.reason else text}
            if self.journal is not None:
                self.journal.reach(pub, i + 1)
                out.append(_WRITE)
        if ev.kind in ("arrived", "rejected", "cancelled") and upd.get("kind") != "reached":
            del self._stops[pub]
        return ev.model_copy(update=upd), out

    # ---------------------------------------------------------------- speculative planning
    # (issue 27; agents/speculation.py; docs/PROTOCOL.md, "Speculative planning")
    SPEC_REFRESH = 1.0
    """A speculative plan is made again this long (s) before it could no longer be used."""

    def _spec_commit(self, robot: str, knots: Any, now: float) -> list[RobotAction]:
        """A committed trajectory received (its knots as they came): the view learns it;
        a plan made ahead that it blocks is made again at once (the grant would find it
        stale; a heuristic only: the grant's check is what counts)."""
        s = self.spec
        if s is None or not knots:
            return []
        traj = self._trajectories.convert({robot: knots})[robot]
        s.view.commit(robot, traj)
        if s.asked is not None:
            s.heard.append(traj)  # checked once the plan being made comes
        if s.made is not None and self._spec_blocked(s.made[1], (traj,)):
            s.made = None
            s.counts["dropped"] += 1
            return self._speculate(now)
        return []

    def _spec_blocked(self, cand: Trajectory, others: tuple[Trajectory, ...]) -> bool:
        """``cand`` conflicts with one of ``others`` (the exact judge, this robot's radius)."""
        r = self.config.radius
        return bool(others) and first_conflicting(cand, list(others), r, r) is not None

    def _spec_granted(self, phi: dict[str, Trajectory], now: float) -> None:
        """A grant: the view becomes the token's Φ; the wait is measured."""
        s = self.spec
        if s is None:
            return
        s.view.token(phi)
        if s.waiting_since is not None:
            s.last_wait = max(0.0, now - s.waiting_since)
            s.waiting_since = None

    def _spec_usable(self, p: Plan, now: float) -> bool:
        """Plan ``p`` made ahead still fits: it departs late enough to be committed first,
        and the robot stands at its start, at rest, since its ``t_min``."""
        core = self.core
        return (
            p.start == core.at
            and p.t_depart >= now + self.config.spec_lead - 1e-9
            and core.trajectory.arrival_time <= p.t_min + 1e-9
        )

    def _spec_refresh_at(self) -> float | None:
        """When the speculative plan made must be made again (None: no timer)."""
        s = self.spec
        if s is None or s.made is None or s.asked is not None or self.core.phase != "waiting":
            return None
        return s.made[0].t_depart - self.config.spec_lead - self.SPEC_REFRESH

    def _speculate(self, now: float) -> list[RobotAction]:
        """Waiting for the token: plan the head task against the view of Φ (unless a plan
        in the making, or one made that is still good, will do)."""
        s, core = self.spec, self.core
        if s is None or core.phase != "waiting":
            return []
        if s.waiting_since is None:
            s.waiting_since = now
        if s.asked is not None:
            return []
        task = core.queue[0][0] if core.queue else None
        made, s.made = s.made, None  # kept below only if still good (else no stale timer)
        if made is not None and task is not None and made[0].goal == task.goal:
            refresh = made[0].t_depart - self.config.spec_lead - self.SPEC_REFRESH
            if now < refresh and self._spec_usable(made[0], now):
                s.made = made
                return []
        if task is None or not self.joined or self.stranded:
            return []
        if self._gated() or (self.clock is not None and self.clock.beyond):
            return []  # it asks for no token (paused, dwelling, a clock beyond the bound)
        if self.token.state is tp.State.USING or task.goal not in self.endpoints:
            return []
        if s.failed == (s.view.updates, task.goal):  # nothing changed since it failed
            return []
        goal_xy = self.endpoints[task.goal]
        if task.goal == core.at or any(
            k != self.robot and t.goal == goal_xy for k, t in s.view.entries.items()
        ):  # someone's destination (or a start still reserved): the grant decides
            return []
        if self._body_far(core.trajectory, now, late_ok=True) is not None:
            return []
        cfg, d = core.config, core.config.delta
        t_min = max(now, core.trajectory.arrival_time)
        ahead = max(0.0, s.last_wait - (now - s.waiting_since))  # the wait it expects
        t_depart = math.ceil((t_min + cfg.planning_window + ahead) / d - 1e-9) * d
        s.counter += 1
        late = core.late_robots(t_min) if cfg.use_progress else ()
        s.asked = Plan(core.at, task.goal, t_min, t_depart, s.view.others(self.robot),
                       -s.counter, late)  # fmt: skip
        s.asked_at = s.view.updates
        s.counts["asked"] += 1
        return [s.asked]

    def _spec_answer(self, traj: Trajectory | None, n: int, now: float) -> list[RobotAction]:
        """The speculative plan is made: keep it; a grant's plan request that waited for
        this computer goes on now."""
        s = self.spec
        if s is None or s.asked is None or s.asked.n != n:
            return []
        asked, s.asked = s.asked, None
        heard, s.heard = tuple(s.heard), []
        s.failed = (s.asked_at, asked.goal) if traj is None else None
        if traj is not None and self._spec_blocked(traj, heard):
            s.counts["dropped"] += 1  # a commit heard meanwhile blocks it
            traj = None if s.deferred is not None else traj
            if traj is not None:  # no grant waits: make it again against the newer view
                s.made = None
                return self._speculate(now)
        if traj is not None:
            s.made = (asked, traj)
        waiting, s.deferred = s.deferred, None
        if waiting is not None:
            if self.core.phase == "planning" and self.token.state is tp.State.USING:
                return self._core_actions([waiting], now)
            return []
        return self._speculate(now)

    def _spec_offer(self, a: Plan, now: float) -> Plan | None:
        """The core's plan request at a grant: with the speculative plan, if it fits, as a
        :class:`~agents.speculation.Speculated` request (the driver validates it against
        what changed); None: it waits for the speculative plan being made."""
        s = self.spec
        if s is None:
            return a
        if s.asked is not None:
            s.deferred = a  # this computer finishes the plan it is making first
            return None
        made, s.made = s.made, None
        if made is None:
            return a
        p, traj = made
        if p.goal != a.goal or not self._spec_usable(p, now):
            s.counts["unfit"] += 1
            return a
        s.offered = (a.n, traj, p.t_depart)
        changed = changed_since(a.reserved, p.reserved)
        return Speculated(a.start, a.goal, a.t_min, a.t_depart, a.reserved, a.n, a.late,
                          candidate=traj, changed=changed, departs=p.t_depart)  # fmt: skip

    def _spec_outcome(self, traj: Trajectory | None, n: int) -> float | None:
        """The answer to plan request ``n``: if it is the speculative candidate offered,
        its departure (the core commits it as planned), else None."""
        s = self.spec
        if s is None or s.offered is None or s.offered[0] != n:
            return None
        _, cand, departs = s.offered
        s.offered = None
        if traj is not None and traj is cand:
            s.counts["used"] += 1
            return departs
        s.counts["replans"] += 1
        return None
