"""The robot agent process: the sans-IO :class:`AgentCore` and :class:`TokenNode` over Zenoh.

One asyncio loop; Zenoh callbacks are handed to it (:mod:`fleet.bus`). Planning runs in a
worker thread with the departure as its deadline. Order on commit: publish the trajectory,
then release the token. On start the agent *joins*: it takes the token once to put its
parked position into Φ (or, after a restart, to learn where Φ says it is), and only then
reports ``joined``.

    python -m agents --id r3 --env warehouse --start E5 --fleet demo --epoch E [--genesis]
"""

from __future__ import annotations

import asyncio
import gc
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from agents.core import (
    Action,
    AgentConfig,
    AgentCore,
    Commit,
    Emit,
    Plan,
    ReleaseToken,
    RequestToken,
)
from agents.inbox import Inbox
from agents.journal import Journal
from fleet.bus import Bus, client_config, open_bus
from fleet.clock import SharedClock
from fleet.keys import Keys, check_name, robot_of
from fleet.messages import Event, Task, TokenLog, TrajectoryMsg
from fleet.wire import MAX_PAYLOAD, WireError, from_json, pack, to_json, unpack
from planner.envjson import load_environment
from planner.terp import TerpParams, TerpPlanner
from planner.trajectory import Trajectory
from token_protocol import core as tp
from token_protocol.messages import (
    Handover,
    HandoverAck,
    ProtocolError,
    Regenerated,
    Snapshot,
    TokenRequest,
    TokenSeen,
    decode,
    encode,
    remember_knots,
)


class AgentProcessConfig(BaseModel):
    """Settings of one agent process (CLI flags map 1:1)."""

    id: str
    env: str = "warehouse"
    start: str = Field(description="endpoint where the robot stands at start")
    fleet: str = "demo"
    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    epoch: float = 0.0
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    window: float = Field(default=3.0, gt=0, description="planning window w (s)")
    adaptive: bool = False
    delta: float = Field(default=0.65, gt=0, description="TERP time step δ (s)")
    genesis: bool = Field(default=False, description="create the token (one agent per fleet)")
    lease_ms: int = Field(default=2000, ge=500, description="Zenoh lease: liveliness timeout")
    ack_timeout: float = Field(default=0.5, gt=0, description="handover ack timeout (wall s)")
    fault_tolerant: bool = Field(
        default=True,
        description="regenerate a lost token and depart only on committed plans "
        "(docs/PROTOCOL.md); off: the plain protocol of issue 5",
    )
    regen_delay: float = Field(
        default=0.3, gt=0, description="quiet period and settle time of regeneration (wall s)"
    )
    beacon_delay: float = Field(
        default=0.01,
        ge=0,
        le=0.1,
        description="a new holder's TokenSeen (and any broadcast after it) goes out this much "
        "later (wall s), after the ack has reached the sender: the beacon wakes every "
        "robot's Zenoh thread, which would otherwise compete with the ack for the CPU",
    )
    think: float = Field(
        default=0.0,
        ge=0,
        description="fault injection: hold each grant this long (fleet s) before planning, "
        "like a slow planner; tests use it to kill or freeze a robot while it holds the token",
    )
    state_dir: str | None = Field(
        default=None, description="folder for the task journal (none: tasks live in memory)"
    )


_CALM = (tp.State.NONE,)
"""Token states in which beacons and trajectories may wait in the inbox. Not ``waiting``:
a handover may come at any moment, and its ack should not wait behind the inbox (which is
drained first); few robots wait at a time, so keeping them prompt costs little."""


class AgentProcess:
    """Glue between the cores and Zenoh (see module docstring)."""

    def __init__(self, cfg: AgentProcessConfig, bus: Bus, clock: SharedClock) -> None:
        self.cfg = cfg
        self.bus = bus
        self.clock = clock
        self.keys = Keys(cfg.fleet)
        self.env = load_environment(cfg.env)
        self.robot = check_name("robot", cfg.id)
        ep = {n: self.env.endpoint_position(n) for n in self.env.endpoint_names}
        acfg = AgentConfig(
            planning_window=cfg.window, adaptive=cfg.adaptive, delta=cfg.delta, keep_records=200
        )
        self.core = AgentCore(self.robot, ep, cfg.start, acfg, t0=clock.now())
        self.planner = TerpPlanner(
            self.env.roadmap, TerpParams(cfg.delta, self.env.robot.radius, self.env.robot.vmax)
        )
        # the protocol runs on fleet time; Zenoh timeouts are wall time
        tcfg = tp.TokenConfig(
            ack_timeout=cfg.ack_timeout * cfg.speed,
            take_margin=0.25 * cfg.ack_timeout * cfg.speed,
            request_repeat=1.0 * cfg.speed,
            regen_delay=cfg.regen_delay * cfg.speed,
            regenerate=cfg.fault_tolerant,
            commit_rule=cfg.fault_tolerant,
        )
        journal = Path(cfg.state_dir) / f"{cfg.fleet}-{self.robot}.json" if cfg.state_dir else None
        fresh = journal is None or not journal.exists()
        # a fresh robot stands at --start (its entry in regeneration snapshots and what it
        # keeps if its first plan is withdrawn); after a restart Φ will say where it is
        parked = self.core.trajectory.to_wire() if fresh else None
        self.token = tp.TokenNode(
            self.robot, tcfg, clock.now(), genesis=cfg.genesis, trajectory=parked
        )
        # the released plan waits here for its verdict (commit rule): trajectory, task, departure
        self._unpublished: tuple[Trajectory, str | None, float | None] | None = None
        self._regenerated = 0
        self.joined = False
        self.wake = asyncio.Event()
        self.stop = asyncio.Event()
        self._decoded: dict[str, tuple[Any, Trajectory]] = {}
        self._grant_t: float | None = None
        self._handover_started: dict[str, float] = {}  # recipient -> send-to-ack ms
        # recipient -> seq of a token passed (on its beacon) before its ack was in: every
        # handover is timed by its ack, not only those whose ack beat the beacon
        self._passed_early: dict[str, int] = {}
        self.alive_peers: set[str] = set()
        self.inbox = Inbox()  # beacons and trajectories, handled late while idle
        self._held_back: list[bytes] | None = None  # broadcasts waiting for the beacon delay
        self.journal = Journal(journal) if journal is not None else None

    # ------------------------------------------------------------ wiring
    def start(self) -> None:
        """Declare subscriptions, queryables and liveliness; ask to join."""
        k = self.keys
        self.bus.subscribe(k.task(self.robot), self._on_task_put)
        self.bus.queryable(k.task(self.robot), self._on_task_query)
        self.bus.queryable(k.status(self.robot), self._on_status)
        self.bus.subscribe_raw(
            k.token_request, lambda key, data: self._received("broadcast", key, data)
        )
        self.bus.subscribe_raw(
            k.all_trajectories, lambda key, data: self._received("trajectory", key, data)
        )
        self.bus.queryable(k.token_handover(self.robot), self._on_handover)
        self.bus.alive(k.alive(self.robot))
        self.bus.watch_alive(k.all_alive, self._on_alive)
        self._token_actions(self.token.want(self.clock.now()))

    async def timers(self) -> None:
        """Fire the cores' timers."""
        while not self.stop.is_set():
            self._drain()
            now = self.clock.now()
            self._core_actions(self.core.handle_timer(now))
            self._token_actions(self.token.handle_timer(now))
            nxt = [t for t in (self.core.next_timer(), self.token.get_timer()) if t is not None]
            delay = min([self.clock.wall_delay(t) for t in nxt] + [0.25])
            self.wake.clear()
            try:
                await asyncio.wait_for(self.wake.wait(), timeout=max(0.0, delay))
            except TimeoutError:
                pass

    # ------------------------------------------------------------ tasks
    def _parse_task(self, data: bytes) -> tuple[Task | None, str]:
        try:
            return from_json(data, Task, limit=MAX_PAYLOAD), ""
        except WireError as exc:
            return None, str(exc)

    def _submit(self, data: bytes) -> dict[str, Any]:
        self._drain()
        now = self.clock.now()
        task, why = self._parse_task(data)
        if task is None:
            ev = Event(robot=self.robot, kind="rejected", t=now, reason=f"bad task: {why}")
            self._emit(ev)
            return {"accepted": False, "reason": ev.reason}
        actions = self.core.handle_task(task, now)
        for a in actions:
            if isinstance(a, Emit) and a.event.kind == "rejected":
                self._core_actions(actions)
                return {"accepted": False, "reason": a.event.reason, "task_id": a.event.task_id}
        tid = next(
            a.event.task_id for a in actions if isinstance(a, Emit) and a.event.kind == "accepted"
        )
        if self.journal is not None and tid is not None:
            self.journal.add(tid, task.model_dump(exclude_none=True) | {"task_id": tid}, now)
        self._core_actions(actions)
        return {"accepted": True, "task_id": tid}

    def _on_task_put(self, key: str, data: bytes) -> None:
        self._submit(data)

    def _on_task_query(self, key: str, data: bytes, reply: Any) -> None:
        reply(json.dumps(self._submit(data)).encode())

    def _on_status(self, key: str, data: bytes, reply: Any) -> None:
        reply(json.dumps(self.status()).encode())

    def status(self) -> dict[str, Any]:
        """What an operator wants to know about this robot."""
        return {
            "robot": self.robot,
            "joined": self.joined,
            "phase": self.core.phase,
            "at": self.core.at,
            "queue": [rec.task_id for _, rec in self.core.queue],
            "current": self.core.current.task_id if self.core.current else None,
            "finished": self.journal.finished if self.journal else self.core.finished(),
            "token": self.token.state.value,
            "epoch": self.token.newest_epoch,
            "regenerated": self.token.regenerated,
        }

    # ------------------------------------------------------------ token glue
    def _received(self, kind: str, key: str, data: bytes) -> None:
        """On Zenoh's thread: queue a broadcast or trajectory; wake the loop if it must
        handle it now (:mod:`agents.inbox`)."""
        if self.inbox.push(kind, key, data, self.clock.now()):
            self.bus.post(self._drain)

    def _drain(self) -> None:
        """Handle every queued message in arrival order, each at its arrival time."""
        for it in self.inbox.drain():
            if it.kind == "broadcast":
                self._on_token_request(it.key, it.data, it.now)
            else:
                self._on_trajectory(it.key, it.data, it.now)

    def _on_token_request(self, key: str, data: bytes, now: float) -> None:
        """Any broadcast of the protocol: requests, beacons, snapshots, regenerations."""
        try:
            msg = decode(data)
        except ProtocolError:
            return
        # only robots whose liveliness token we see take part (a forged or stale message
        # from a robot that is not alive is ignored; access control is the real guard)
        sender = _sender(msg)
        if sender is None or sender not in self.alive_peers:
            self._trace(lambda: f"ignored {type(msg).__name__} of {sender}")
            return
        self._trace(lambda: f"got {msg!r}"[:300])
        self._token_actions(self.token.on_broadcast(msg, now))
        self._trace(lambda: f"now {self.token!r}")

    def _on_trajectory(self, key: str, data: bytes, now: float) -> None:
        """Another robot's commit: the token node keeps it for regeneration (and drops
        that robot's ghost); the core keeps it for its destination check."""
        self._trace(lambda: f"trajectory on {key}")
        try:
            msg = unpack(data, TrajectoryMsg)
        except WireError:
            return
        if msg.robot == self.robot or msg.robot != robot_of(key):
            return
        knots = [list(k) for k in msg.knots]
        remember_knots(knots)  # the next token that carries it decodes it from the cache
        try:
            acts = self.token.on_committed(
                msg.robot, knots, msg.epoch, msg.seq, now, origin=msg.origin
            )
        except (ValueError, tp.StateError):
            return
        self._token_actions(acts)

    def _on_handover(self, key: str, data: bytes, reply: Any) -> None:
        self._drain()
        try:
            msg = decode(data)
            if not isinstance(msg, Handover):
                raise ProtocolError(f"expected a Handover, got {type(msg).__name__}")
            if msg.sender not in self.alive_peers:
                raise ProtocolError(f"sender {msg.sender!r} is not alive in this fleet")
        except ProtocolError as exc:
            reply(
                encode(
                    HandoverAck(
                        robot=self.robot,
                        epoch=0,
                        seq=0,
                        accepted=False,
                        reason=f"bad handover: {exc}"[:200],
                    )
                )
            )
            return
        actions = self.token.on_handover(msg, self.clock.now())
        for a in actions:
            if isinstance(a, tp.Reply):
                reply(encode(a.msg))
        self._token_actions([a for a in actions if not isinstance(a, tp.Reply)])

    def _on_alive(self, key: str, alive: bool) -> None:
        self._drain()
        robot = key.rsplit("/", 1)[-1]
        if alive:
            self.alive_peers.add(robot)
        else:
            self.alive_peers.discard(robot)
        if robot == self.robot:
            return
        now = self.clock.now()
        if alive:
            self._token_actions(self.token.on_peer_alive(robot, now))
        else:
            self._token_actions(self.token.on_peer_gone(robot, now))

    async def _handover(self, recipient: str, msg: Any) -> None:
        t0 = time.perf_counter()
        replies = await self.bus.get(
            self.keys.token_handover(recipient),
            encode(msg),
            timeout=self.cfg.ack_timeout,
            first=True,
        )
        self._drain()
        now = self.clock.now()
        for data in replies:
            try:
                ack = decode(data)
            except ProtocolError:
                continue
            if not isinstance(ack, HandoverAck):
                continue
            ms = (time.perf_counter() - t0) * 1000
            self._handover_started[recipient] = ms
            self._token_actions(self.token.on_ack(ack, now))
            seq = self._passed_early.pop(recipient, None)
            if seq is not None:  # passed on the recipient's beacon, which outran this ack
                self._handover_started.pop(recipient, None)
                self._log_handover(seq, ms)
            return
        seq = self._passed_early.pop(recipient, None)
        if seq is not None:
            self._log_handover(seq, None)  # passed (beacon), but the ack never came: untimed
        self._token_actions(self.token.on_no_reply(recipient, now, sent_at=msg.sent_at))

    def _phi(self, token: Any) -> dict[str, Trajectory]:
        """Φ as trajectories; unchanged entries keep their objects (the planner caches them).

        The wire decoder gives equal entries the same list object, so identity tells
        an unchanged entry (a changed or re-decoded one is simply converted again).
        """
        out: dict[str, Trajectory] = {}
        fresh: dict[str, tuple[Any, Trajectory]] = {}
        for robot, knots in token.phi.items():
            hit = self._decoded.get(robot)
            tr = hit[1] if hit is not None and hit[0] is knots else Trajectory.from_wire(knots)
            fresh[robot] = (knots, tr)
            out[robot] = tr
        self._decoded = fresh  # only the current entries: bounded memory
        return out

    def _token_actions(self, actions: list[Any]) -> None:
        for a in actions:
            self._trace(lambda a=a: _brief(a))
            if isinstance(a, tp.Broadcast):
                self._broadcast(a.msg)
            elif isinstance(a, tp.SendHandover):
                asyncio.ensure_future(self._handover(a.recipient, a.msg))
            elif isinstance(a, tp.Granted):
                self._granted(a.token)
            elif isinstance(a, tp.Committed):
                self._committed(a)
            elif isinstance(a, tp.Withdrawn):
                self._withdrawn(a)
            elif isinstance(a, tp.Revoked):
                self._revoked(a)
            elif isinstance(a, tp.Log):
                print(f"{self.robot} {self.clock.now():.3f}: {a.text}", file=sys.stderr)
            elif isinstance(a, tp.Passed):
                ms = self._handover_started.pop(a.recipient, None)
                if ms is None:  # the recipient's beacon came before its ack: time the ack
                    self._passed_early[a.recipient] = a.seq
                else:
                    self._log_handover(a.seq, ms)
        if self.token.regenerated != self._regenerated:
            self._regenerated = self.token.regenerated
            self._log("regenerated", self.token.newest_epoch, 0)
        st = self.token.state
        self.inbox.urgent = self._unpublished is not None or st not in _CALM
        self.wake.set()

    def _log_handover(self, seq: int, ms: float | None) -> None:
        """Tell the monitor about a passed token and its send -> ack time."""
        log = TokenLog(
            robot=self.robot,
            kind="handover",
            t=self.clock.now(),
            epoch=self.token.newest_epoch,
            seq=seq,
            handover_ms=ms,
        )
        self.bus.put(self.keys.token_log, pack(log))

    def _broadcast(self, msg: Any) -> None:
        """Put a broadcast; a beacon (and whatever follows it) waits ``beacon_delay``."""
        data = encode(msg)
        if self._held_back is not None:  # keep the order of broadcasts
            self._held_back.append(data)
        elif isinstance(msg, TokenSeen) and self.cfg.beacon_delay > 0:
            self._held_back = [data]
            asyncio.get_running_loop().call_later(self.cfg.beacon_delay, self._flush_broadcasts)
        else:
            self.bus.put(self.keys.token_request, data)

    def _flush_broadcasts(self) -> None:
        held, self._held_back = self._held_back or [], None
        for data in held:
            self.bus.put(self.keys.token_request, data)

    def _trace(self, text: Callable[[], str]) -> None:
        """Trace line (``COBRA_TRACE=1``); ``text`` is only formatted when tracing."""
        if TRACE:
            print(f"{self.robot} {self.clock.now():.3f}: {text()}", file=sys.stderr)

    def _log(self, kind: str, epoch: int, seq: int) -> None:
        log = TokenLog(robot=self.robot, kind=kind, t=self.clock.now(), epoch=epoch, seq=seq)  # type: ignore[arg-type]
        self.bus.put(self.keys.token_log, pack(log))

    def _committed(self, a: tp.Committed) -> None:
        """The released plan is held by a live peer: depart on it, tell the fleet."""
        if self._unpublished is None:
            return
        traj, task_id, departure = self._unpublished
        self._unpublished = None
        self._commit(traj, self.clock.now(), task_id, departure, a.epoch, a.seq)

    def _withdrawn(self, a: tp.Withdrawn) -> None:
        """The released plan is not committed: stay where the robot is, plan again."""
        joining = self._unpublished is not None and self._unpublished[1] is None
        self._unpublished = None
        now = self.clock.now()
        prev = Trajectory.from_wire(a.trajectory) if a.trajectory else None
        print(f"{self.robot} {now:.3f}: plan withdrawn: {a.reason}", file=sys.stderr)
        if self.core.phase == "moving":
            self._core_actions(self.core.handle_withdrawn(prev, a.reason, now))
        elif joining:  # the join itself: take the token once more
            self.joined = False
            self._token_actions(self.token.want(now))

    def _revoked(self, a: tp.Revoked) -> None:
        """The grant is void (a newer lineage exists): drop the plan; never release it."""
        self._log("release", a.epoch, a.seq)
        self._core_actions(self.core.handle_revoked(a.reason, self.clock.now()))

    def _granted(self, token: Any) -> None:
        now = self.clock.now()
        self._log("grant", token.epoch, token.seq)
        phi = self._phi(token)
        if not self.joined:
            mine = phi.get(self.robot)
            if mine is None:
                x, y = self.env.endpoint_position(self.cfg.start)
                mine = Trajectory.stationary(x, y, now)
                self._publish_later(mine, None, None)  # the world learns where it stands
            else:  # a restart: Φ says where this robot is (or will stop); nothing new
                self.core.at = self._endpoint_at(mine.goal) or self.core.at
            self.core.trajectory = mine
            phi[self.robot] = mine
            self.joined = True
            self._emit(Event(robot=self.robot, kind="joined", t=now, goal=self.core.at))
            self._replay_journal(mine, now)
            if self.core.phase != "waiting":
                self._release(phi, depart_by=math.inf)
                return
        if self.cfg.think > 0:
            wall = self.cfg.think / self.cfg.speed
            asyncio.get_running_loop().call_later(wall, self._think_done, token, phi)
            return
        self._core_actions(self.core.handle_token(phi, now))

    def _think_done(self, token: Any, phi: dict[str, Trajectory]) -> None:
        """The thinking time of a grant is over: plan, unless the grant became void."""
        held = self.token.token
        self._trace(lambda: f"think done {self.token!r}")
        if self.token.state is not tp.State.USING or held is None:
            return
        if (held.epoch, held.origin, held.seq) != (token.epoch, token.origin, token.seq):
            return
        self._core_actions(self.core.handle_token(phi, self.clock.now()))

    def _replay_journal(self, mine: Trajectory, now: float) -> None:
        """After a restart: finish tasks done meanwhile, queue the others again."""
        if self.journal is None:
            return
        for entry in self.journal.pending():
            task = Task.model_validate(entry["task"])
            if task.goal == self.core.at and mine.arrival_time <= now:
                self._emit(
                    Event(
                        robot=self.robot,
                        kind="arrived",
                        t=now,
                        task_id=task.task_id,
                        goal=task.goal,
                        reason="finished while the agent was down",
                    )
                )
                self.journal.done(task.task_id)
                continue
            acts = self.core.handle_task(task, now)
            self._core_actions([a for a in acts if not isinstance(a, RequestToken)])

    def _endpoint_at(self, p: tuple[float, float]) -> str | None:
        for name in self.env.endpoint_names:
            x, y = self.env.endpoint_position(name)
            if abs(x - p[0]) < 1e-6 and abs(y - p[1]) < 1e-6:
                return name
        return None

    def _release(self, phi: dict[str, Trajectory], depart_by: float | None = None) -> None:
        """Release the token with this robot's Φ entry (only if it changed)."""
        tok = self.token.token
        if self.token.state is not tp.State.USING or tok is None:
            return  # the grant was revoked meanwhile: nothing to release
        mine = phi.get(self.robot, self.core.trajectory).to_wire()
        now = self.clock.now()
        self._log("release", tok.epoch, tok.seq)
        update = {} if tok.phi.get(self.robot) == mine else {self.robot: mine}
        self._trace(lambda: f"release {tok.version} queue {tok.queue}")
        if not update:
            self._unpublished = None
        self._token_actions(self.token.release(update, now, depart_by=depart_by))

    # ------------------------------------------------------------ core glue
    def _publish_later(
        self, traj: Trajectory, task_id: str | None, departure: float | None
    ) -> None:
        """Publish at once, or (commit rule) once the token node reports it committed."""
        if self.cfg.fault_tolerant:
            self._unpublished = (traj, task_id, departure)
        else:
            self._commit(traj, self.clock.now(), task_id, departure)

    def _commit(
        self,
        traj: Trajectory,
        now: float,
        task_id: str | None,
        departure: float | None = None,
        epoch: int = 0,
        seq: int = 0,
    ) -> None:
        """Publish a committed trajectory; ``departure`` is when the new plan sets off."""
        if departure is None:
            moving = [
                float(t)
                for t, a, b in zip(traj.t[:-1], traj.xy[:-1], traj.xy[1:], strict=True)
                if (a != b).any()
            ]
            departure = moving[0] if moving else traj.end_time
        msg = TrajectoryMsg(
            robot=self.robot,
            t_commit=now,
            departure=departure,
            radius=self.env.robot.radius,
            knots=[(k[0], k[1], k[2]) for k in traj.to_wire()],
            task_id=task_id,
            epoch=epoch,
            seq=seq,
            origin=self.token.lineage[1] if epoch == self.token.lineage[0] else "",
        )
        self.bus.put(self.keys.trajectory(self.robot), pack(msg))

    def _emit(self, ev: Event) -> None:
        if self.journal is not None and ev.kind in ("arrived", "rejected"):
            self.journal.done(ev.task_id, finished=ev.kind == "arrived")
        self.bus.put(self.keys.events(self.robot), to_json(ev))

    def _core_actions(self, actions: list[Action]) -> None:
        for a in actions:
            if isinstance(a, Emit):
                self._emit(a.event)
            elif isinstance(a, RequestToken):
                if self.joined:
                    self._token_actions(self.token.want(self.clock.now()))
            elif isinstance(a, Plan):
                asyncio.ensure_future(self._plan(a))
            elif isinstance(a, Commit):
                rec = self.core.current
                self._publish_later(
                    a.trajectory, rec.task_id if rec else None, rec.departure if rec else None
                )
            elif isinstance(a, ReleaseToken):
                rec = self.core.current
                moving = self.core.phase == "moving" and rec is not None
                self._release(a.phi, rec.departure if moving and rec else None)
        self.wake.set()

    async def _plan(self, p: Plan) -> None:
        s, g = self.env.endpoint_vertex(p.start), self.env.endpoint_vertex(p.goal)
        budget = max(0.01, self.clock.wall_delay(p.t_depart) - 0.05)
        deadline = time.monotonic() + budget
        traj = await asyncio.to_thread(
            self.planner.plan, s, g, p.t_min, p.t_depart, p.reserved, deadline
        )
        self._core_actions(self.core.handle_plan(traj, self.clock.now(), p.n))


TRACE = bool(os.environ.get("COBRA_TRACE"))
"""``COBRA_TRACE=1``: print every token action to stderr (the agent's log)."""


def _brief(a: Any) -> str:
    """One line about a token action, for the trace."""
    if isinstance(a, (tp.Broadcast, tp.SendHandover)):
        m = a.msg
        to = f" to {a.recipient}" if isinstance(a, tp.SendHandover) else ""
        return f"{type(a).__name__}{to} {type(m).__name__} epoch {getattr(m, 'epoch', '')}"
    if isinstance(a, tp.Granted):
        return f"Granted {a.token.version} queue {a.token.queue} served {a.token.served}"
    return repr(a)[:200]


def _sender(msg: Any) -> str | None:
    """The robot that broadcast ``msg`` (None: not a broadcast message)."""
    if isinstance(msg, (TokenRequest, Snapshot)):
        return msg.robot
    if isinstance(msg, Regenerated):
        return msg.origin
    if isinstance(msg, TokenSeen):
        return msg.holder
    return None


def ready_line(robot: str) -> str:
    """What agent ``robot`` prints (stderr) once it listens and has asked to join."""
    return f"agent {robot}: ready"


async def run(cfg: AgentProcessConfig) -> None:
    """Run one agent until SIGTERM/SIGINT."""
    clock = SharedClock(cfg.epoch, cfg.speed)
    conf = client_config("agent", cfg.connect, lease_ms=cfg.lease_ms)
    bus = await open_bus(conf)
    agent = AgentProcess(cfg, bus, clock)
    # modules, site and planner tables live as long as the process: out of the cyclic
    # collector's reach, so a full collection scans only what came later (it scanned
    # ~40 k objects, tens of ms on a busy host, at random moments such as a handover)
    gc.collect()
    gc.freeze()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, agent.stop.set)
    try:
        agent.start()
        print(ready_line(cfg.id), file=sys.stderr, flush=True)  # for launchers
        timers = asyncio.ensure_future(agent.timers())
        await agent.stop.wait()
        timers.cancel()
    finally:
        bus.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m agents`` / ``cobra agent``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m agents", description=__doc__)
    p.add_argument("--id", required=True)
    p.add_argument("--env", default="warehouse")
    p.add_argument("--start", required=True, help="start endpoint, e.g. E5")
    p.add_argument("--fleet", default="demo")
    p.add_argument("--connect", action="append", default=None)
    p.add_argument("--epoch", type=float, default=None, help="shared clock epoch (Unix s)")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--window", type=float, default=3.0)
    p.add_argument("--adaptive", action="store_true")
    p.add_argument("--delta", type=float, default=0.65)
    p.add_argument("--genesis", action="store_true")
    p.add_argument("--lease-ms", type=int, default=2000)
    p.add_argument("--regen-delay", type=float, default=0.3, help="regeneration quiet time (s)")
    p.add_argument("--state-dir", default=None, help="keep a task journal here")
    p.add_argument("--think", type=float, default=0.0, help="fault injection: see --help")
    p.add_argument(
        "--beacon-delay", type=float, default=0.01, help="delay of a new holder's beacon (wall s)"
    )
    p.add_argument(
        "--plain-token",
        action="store_true",
        help="no regeneration and no commit rule (the issue-5 protocol, for comparison)",
    )
    a = p.parse_args(argv)
    try:
        cfg = AgentProcessConfig(
            id=a.id, env=a.env, start=a.start, fleet=a.fleet,
            connect=a.connect or ["tcp/127.0.0.1:7447"],
            epoch=a.epoch if a.epoch is not None else time.time(), speed=a.speed,
            window=a.window, adaptive=a.adaptive, delta=a.delta, genesis=a.genesis,
            lease_ms=a.lease_ms, state_dir=a.state_dir, think=a.think,
            fault_tolerant=not a.plain_token, regen_delay=a.regen_delay,
            beacon_delay=a.beacon_delay,
        )  # fmt: skip
        env = load_environment(cfg.env)
        if cfg.start not in env.endpoints:
            raise ValueError(f"--start {cfg.start!r} is not an endpoint of {env.name}")
        check_name("robot", cfg.id)
    except Exception as exc:  # noqa: BLE001 - one-line user error
        print(f"agent: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    asyncio.run(run(cfg))
    return 0
