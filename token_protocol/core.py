"""The distributed token as a sans-IO state machine: one :class:`TokenNode` per robot.

Inputs are method calls, each with ``now`` (seconds on the shared clock); each returns a
list of actions for the binding (:mod:`token_protocol._base`: :class:`Broadcast`,
:class:`SendHandover`, :class:`Reply`, :class:`Granted`, :class:`Passed`,
:class:`Committed`, :class:`Withdrawn`, :class:`Revoked`, :class:`Recreated`,
:class:`Log`). :meth:`TokenNode.get_timer` says when to call ``handle_timer`` next, as in
aioquic. Nothing here reads a clock, sleeps or does I/O.

The node does the handover itself and owns two parts, as aioquic's connection owns its
loss recovery: the commit rule (:class:`~token_protocol._commit.CommitRule`: the pending
update, ghosts, witnesses, commit deadlines) and recovery
(:class:`~token_protocol._recovery.Recovery`: liveliness, membership, beacons,
regeneration). The parts keep their own state and change the node's only through its
:class:`~token_protocol._node.Owner` methods.

The specification (messages, the transition table in words, preconditions and the safety
argument) is ``docs/PROTOCOL.md``; the machine-checked table is
:data:`token_protocol._state.TRANSITIONS`, against which every input is checked.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping

from token_protocol._base import (
    GHOST,
    TRAJECTORY,
    Action,
    Broadcast,
    Committed,
    Granted,
    Log,
    Passed,
    Recreated,
    Reply,
    Revoked,
    SendHandover,
    TokenConfig,
    Withdrawn,
    compact,
    ghost_key,
    ghost_owner,
)
from token_protocol._commit import CommitRule
from token_protocol._node import Flight
from token_protocol._recovery import Recovery
from token_protocol._regen import Key, Lineage, departure, key_of, lineage_of
from token_protocol._state import HOLDER_STATES, Event, State, StateError, check
from token_protocol.messages import (
    BroadcastMessage,
    Entry,
    Handover,
    HandoverAck,
    Regenerated,
    Snapshot,
    Token,
    TokenRequest,
    TokenSeen,
)

__all__ = [
    "GHOST",
    "HOLDER_STATES",
    "Action",
    "Broadcast",
    "Committed",
    "Granted",
    "Log",
    "Passed",
    "Recreated",
    "Reply",
    "Revoked",
    "SendHandover",
    "State",
    "StateError",
    "TokenConfig",
    "TokenNode",
    "Withdrawn",
    "compact",
    "ghost_key",
    "ghost_owner",
]

MEMORY = 32
"""Versions remembered for duplicate acks and late-ack detection."""


class TokenNode:
    """The token protocol of one robot (specification: ``docs/PROTOCOL.md``)."""

    def __init__(
        self,
        robot: str,
        config: TokenConfig | None = None,
        now: float = 0.0,
        genesis: bool = False,
        phi: Mapping[str, list[list[float]]] | None = None,
        *,
        peers: Iterable[str] = (),
        trajectory: list[list[float]] | None = None,
    ) -> None:
        """``peers``: robots alive at start (else learnt from ``on_peer_alive``);
        ``trajectory``: the one this robot follows now (its parked position), its own
        entry in regeneration snapshots until its first commit."""
        self.robot = robot
        self.config = config if config is not None else TokenConfig()
        self._token: Token | None = None  # held (holder) or in flight (handing over)
        self._flight: Flight | None = None
        self._using = False
        self._wants = False
        self._req: TokenRequest | None = None
        self._next_req = max(0, int(now * 1000))  # grows across restarts on a shared clock
        self._next_repeat: float | None = None
        self._pending: dict[str, TokenRequest] = {}
        self._suspects: set[str] = set()
        self._expired: dict[str, int] = {}
        self._decided: tuple[Key, str] | None = None  # last refused version, reason
        self._accepted: deque[Key] = deque(maxlen=MEMORY)
        self._given_up: deque[tuple[str, Key]] = deque(maxlen=MEMORY)
        self._forks = 0
        self.last_token: Token | None = None
        """The last token this node held or passed."""
        self.yielded = 0
        """Tokens dropped because their lineage was superseded or declared dead."""
        self.commit = CommitRule(robot, self.config)
        self.recovery = Recovery(self, peers)
        if trajectory is not None:
            self.recovery.remember_own(TRAJECTORY.validate_python(trajectory), (0, "", 0))
        if genesis:
            self._token = Token(epoch=0, seq=0, phi=dict(phi or {}), holder=robot, t=now)
            self._accepted.append(key_of(self._token))
            self.recovery.believe(robot, key_of(self._token))
            self.recovery.fold(self._token)

    # -- observation ----------------------------------------------------------------

    @property
    def state(self) -> State:
        """The node's current state."""
        if self._flight is not None:
            return State.HANDING_OVER
        if self._token is not None:
            return State.USING if self._using else State.IDLE
        return State.WAITING if self._wants else State.NONE

    @property
    def is_holder(self) -> bool:
        """True while using or idle-holding the token."""
        return self.state in HOLDER_STATES

    @property
    def token(self) -> Token | None:
        """The token held, or the copy in flight while handing over; else None."""
        return self._token

    @property
    def flight(self) -> Flight | None:
        """The handover in progress, if any."""
        return self._flight

    @property
    def wants(self) -> bool:
        """True while the local agent wants the token and has not been granted it."""
        return self._wants

    @property
    def request(self) -> TokenRequest | None:
        """This node's current request, while it wants the token."""
        return self._req

    @property
    def suspects(self) -> frozenset[str]:
        """Robots given up on or reported gone, since their last request."""
        return frozenset(self._suspects)

    @property
    def pending(self) -> tuple[str, ...]:
        """Robots whose requests this node saw while not holding, in arrival order."""
        return tuple(self._pending)

    @property
    def pending_update(self) -> list[list[float]] | None:
        """The agent's released Φ entry while it is neither committed nor withdrawn."""
        return self.commit.pending

    @property
    def lineage(self) -> Lineage:
        """The newest lineage ``(epoch, origin)`` this node adopted."""
        return self.recovery.lineage

    @property
    def newest_epoch(self) -> int:
        """The newest token epoch this node has seen."""
        return self.recovery.lineage[0]

    @property
    def live(self) -> frozenset[str]:
        """Peers liveliness reports alive."""
        return frozenset(self.recovery.live)

    @property
    def members(self) -> frozenset[str]:
        """Every robot ever known, this one included (majorities count these)."""
        return frozenset(self.recovery.members)

    @property
    def believed_holder(self) -> str | None:
        """Who this node believes holds the token (or receives it)."""
        return self.recovery.believed_holder

    @property
    def committed(self) -> dict[str, Entry]:
        """Each robot's newest known trajectory; this robot's is the one it follows."""
        return self.recovery.entries()

    @property
    def regenerating(self) -> bool:
        """True while this node has declared a lineage dead and no newer one is known."""
        return self.recovery.regenerating

    @property
    def settling(self) -> bool:
        """True while a token regenerated here waits before serving."""
        return self.recovery.settle_until is not None

    @property
    def regenerated(self) -> int:
        """Tokens this node regenerated."""
        return self.recovery.regenerated

    @property
    def forks(self) -> int:
        """Forks noticed: late acks of a recipient given up on, beacons of a second copy,
        competing regenerations of a lineage in use."""
        return self._forks + self.recovery.forks

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must be called next (None: no timer)."""
        times = self.recovery.times()
        if self._flight is not None:
            times.append(self._flight.deadline)
        if self._next_repeat is not None:
            times.append(self._next_repeat)
        due = self.commit.due(self._token, self._flight is None and not self._using)
        if due is not None:
            times.append(due)
        return min(times) if times else None

    # -- inputs ---------------------------------------------------------------------

    def want(self, now: float) -> list[Action]:
        """The local agent wants the token: grant at once if idle here, else ask for it."""
        return self._fire(Event.WANT, lambda: self._want(now))

    def cancel(self, now: float) -> list[Action]:
        """The local agent no longer wants the token (a later grant is passed on)."""
        if self.state is State.USING:
            raise StateError(f"{self.robot}: cancel() while using the token; release() it")
        return self._fire(Event.CANCEL, self._cancel)

    def release(
        self,
        phi_update: Mapping[str, list[list[float]]],
        now: float,
        *,
        depart_by: float | None = None,
    ) -> list[Action]:
        """The local agent is done: merge its own Φ entry, compact, serve the queue.

        With the own entry, the update is pending until :class:`Committed` or
        :class:`Withdrawn`; ``depart_by`` (default: when the trajectory leaves its start)
        is the deadline of the verdict.
        """
        if self.state is not State.USING:
            raise StateError(f"{self.robot}: release() while {self.state.value}")
        others = sorted(set(phi_update) - {self.robot})
        if others:
            raise ValueError(f"{self.robot}: release() may only update its own Φ entry: {others}")
        return self._fire(Event.RELEASE, lambda: self._release(phi_update, now, depart_by))

    def on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        """A request seen on the bus."""
        return self._fire(Event.REQUEST, lambda: self._on_request(msg, now))

    def on_handover(self, msg: Handover, now: float) -> list[Action]:
        """A handover query for this node; the first action is always its :class:`Reply`."""
        return self._fire(Event.HANDOVER, lambda: self._on_handover(msg, now))

    def on_ack(self, msg: HandoverAck, now: float) -> list[Action]:
        """The reply to one of this node's handover queries."""
        return self._fire(Event.ACK, lambda: self._on_ack(msg, now))

    def on_no_reply(
        self, recipient: str, now: float, *, sent_at: float | None = None
    ) -> list[Action]:
        """A handover query got no reply (timeout, unreachable).

        ``sent_at`` names the attempt (its :attr:`Handover.sent_at`); reports for an
        earlier attempt are ignored. Without it the current attempt is meant.
        """
        return self._fire(Event.NO_REPLY, lambda: self._on_no_reply(recipient, now, sent_at))

    def on_peer_gone(self, robot: str, now: float) -> list[Action]:
        """Liveliness says ``robot`` vanished."""
        return self._fire(Event.PEER_GONE, lambda: self._on_peer_gone(robot, now))

    def on_peer_alive(self, robot: str, now: float) -> list[Action]:
        """Liveliness says ``robot`` is alive (also for every peer already alive at start)."""
        return self._fire(Event.PEER_ALIVE, lambda: self.recovery.on_peer_alive(robot))

    def on_token_seen(
        self, holder: str, epoch: int, seq: int, now: float, *, origin: str | None = None
    ) -> list[Action]:
        """News that ``holder`` has version ``(epoch, seq)`` (a beacon or the token log);
        ``origin`` None: that of the newest lineage if the epoch matches it, else ``""``."""
        return self._fire(
            Event.TOKEN_SEEN, lambda: self.recovery.on_token_seen(holder, epoch, seq, now, origin)
        )

    def on_committed(
        self,
        robot: str,
        knots: list[list[float]],
        epoch: int,
        seq: int,
        now: float,
        *,
        origin: str | None = None,
    ) -> list[Action]:
        """``robot`` itself says it committed ``knots`` in version ``(epoch, seq)`` (its
        trajectory publication): remembered for regeneration, and its ghost is dropped."""
        return self._fire(
            Event.COMMITTED, lambda: self._on_committed(robot, knots, epoch, seq, origin)
        )

    def on_snapshot(self, msg: Snapshot, now: float) -> list[Action]:
        """A peer declared a lineage dead and reports what it knows."""
        return self._fire(Event.SNAPSHOT, lambda: self.recovery.on_snapshot(msg, now))

    def on_regenerated(self, msg: Regenerated, now: float) -> list[Action]:
        """A peer announces a regenerated lineage."""
        return self._fire(Event.REGENERATED, lambda: self.recovery.on_regenerated(msg, now))

    def on_broadcast(self, msg: BroadcastMessage, now: float) -> list[Action]:
        """Any message from the broadcast channel, dispatched by type."""
        if isinstance(msg, TokenRequest):
            return self.on_request(msg, now)
        if isinstance(msg, Snapshot):
            return self.on_snapshot(msg, now)
        if isinstance(msg, Regenerated):
            return self.on_regenerated(msg, now)
        if isinstance(msg, TokenSeen):
            return self.on_token_seen(msg.holder, msg.epoch, msg.seq, now, origin=msg.origin)
        raise TypeError(f"not a broadcast message: {type(msg).__name__}")

    def handle_timer(self, now: float) -> list[Action]:
        """Time has passed: request repeats, handover and commit deadlines, recovery."""
        return self._fire(Event.TIMER, lambda: self._on_timer(now))

    # -- what the parts may ask of the node (token_protocol._node.Owner) ----------------

    def drop(self, reason: str, now: float) -> list[Action]:
        """Yield the held or in-flight token: its lineage is superseded or dead."""
        tok = self._token
        if tok is None:
            return []
        self.yielded += 1
        self.last_token = tok
        self.recovery.on_dropped(tok)
        out: list[Action] = [Log(f"yielding {key_of(tok)}: {reason}")]
        if self._using:
            self._using, self._wants = False, True
            out.append(Revoked(tok.epoch, tok.seq, reason))
        out += self.commit.dropped(reason)
        self._token = self._flight = None
        return out + self.ask(now)

    def ask(self, now: float) -> list[Action]:
        """(Re-)broadcast this node's request under the newest epoch, if it wants."""
        if not self._wants or self._token is not None:
            return []
        epoch = self.recovery.lineage[0]
        if self._req is None:
            self._req = TokenRequest(robot=self.robot, epoch=epoch, req_id=self._next_req, t=now)
            self._next_req += 1
        else:
            self._req = self._req.model_copy(update={"t": now, "epoch": epoch})
        self._next_repeat = now + self.config.request_repeat
        return [Broadcast(self._req)]

    def serve(self, now: float) -> list[Action]:
        """Idle holder: queue the requests seen meanwhile, then serve."""
        self._merge_pending()
        return self._serve(now)

    def passed(self, f: Flight, now: float) -> list[Action]:
        """The recipient of ``f`` has the token: this node no longer holds it."""
        self._flight, self._token = None, None
        self.last_token = f.msg.token
        self._expired.pop(f.recipient, None)
        k = key_of(f.msg.token)
        self.recovery.believe(f.recipient, k)
        verdict, mine = self.commit.verdict(k, now)
        if mine is not None:
            self.recovery.remember_own(mine, k)
        return [Passed(f.recipient, f.msg.token.seq), *verdict]

    def install(self, tok: Token) -> None:
        """Hold the regenerated token ``tok`` (idle, settling)."""
        self._token, self._next_repeat = tok, None
        self._accepted.append(key_of(tok))
        self._merge_pending()

    def forgive(self, robot: str) -> None:
        """``robot`` is back: no longer a suspect."""
        self._suspects.discard(robot)

    # -- handlers -------------------------------------------------------------------

    def _fire(self, event: Event, handler: Callable[[], list[Action]]) -> list[Action]:
        src = self.state
        out = handler()
        check(src, event, self.state)
        return out

    def _want(self, now: float) -> list[Action]:
        if self._wants or self._using:
            return []
        self._wants = True
        self._req = TokenRequest(
            robot=self.robot, epoch=self.recovery.lineage[0], req_id=self._next_req, t=now
        )
        self._next_req += 1
        if self.state is State.IDLE:
            return [] if self.settling else self._grant(now)
        self._next_repeat = now + self.config.request_repeat
        return [Broadcast(self._req)]

    def _cancel(self) -> list[Action]:
        self._wants, self._req, self._next_repeat = False, None, None
        return []

    def _release(
        self, phi_update: Mapping[str, list[list[float]]], now: float, depart_by: float | None
    ) -> list[Action]:
        tok = self._held()
        phi = dict(tok.phi)
        if self.robot in phi_update:
            knots = TRAJECTORY.validate_python(phi_update[self.robot])
            mine = self.recovery.own()
            prev = mine if mine is not None else tok.phi.get(self.robot)
            phi[self.robot] = knots
            phi.pop(ghost_key(self.robot), None)  # we are back: no need to reserve our start
            if depart_by is None:
                depart_by = departure(knots)
            self.commit.released(knots, prev, lineage_of(tok), tok.seq + 1, depart_by)
        tok = tok.model_copy(update={"phi": phi, "seq": tok.seq + 1, "t": now})
        self._token = compact(tok, now, self.config.keep)
        self._using = False
        return self._serve(now)

    def _on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        if msg.robot == self.robot:
            return []
        self._suspects.discard(msg.robot)
        out = self.recovery.on_request(msg, now)
        if not self.is_holder:
            old = self._pending.get(msg.robot)
            if old is None or msg.req_id > old.req_id:  # a newer want counts from now
                self._pending.pop(msg.robot, None)
                self._pending[msg.robot] = msg
            return out
        tok = self._held()
        if msg.robot in tok.queue or msg.req_id <= tok.served.get(msg.robot, -1):
            return out
        self._token = tok.model_copy(update={"queue": [*tok.queue, msg.robot]})
        return out + ([] if self._using else self._serve(now))

    def _on_handover(self, msg: Handover, now: float) -> list[Action]:
        tok = msg.token
        v, k, lin = tok.version, key_of(tok), lineage_of(tok)

        def refuse(reason: str, remember: bool) -> list[Action]:
            if remember:
                self._decided = (k, reason)
            ack = HandoverAck(robot=self.robot, epoch=v[0], seq=v[1], accepted=False, reason=reason)
            return [Reply(ack), Log(f"refused {v} from {msg.sender}: {reason}")]

        if tok.holder != self.robot or msg.sender == self.robot:
            return refuse("misaddressed", remember=False)
        fresh, clash = self.recovery.offered(lin, msg.sender, now)
        if not fresh:
            return [*refuse("stale-epoch", remember=False), *clash]
        if k in self._accepted:
            dup = HandoverAck(
                robot=self.robot, epoch=v[0], seq=v[1], accepted=True, reason="duplicate"
            )
            return [Reply(dup)]
        if self._decided is not None and k <= self._decided[0]:
            same = k == self._decided[0]
            return refuse(self._decided[1] if same else "stale-seq", remember=False)
        if self._accepted and k < self._accepted[-1]:
            return refuse("stale-seq", remember=False)
        out: list[Action] = []
        f = self._flight
        if f is not None and lin == lineage_of(f.msg.token) and k > key_of(f.msg.token):
            # the token came back before our recipient's ack: it must have accepted
            out += self.passed(f, now)
        if self._token is not None and lineage_of(self._token) < lin:
            out += self.drop(f"{msg.sender} offers the newer lineage {lin}", now)
        if self._token is not None:
            return [*refuse("busy", remember=True), *out]
        if now > msg.take_by:
            return [*refuse("expired", remember=True), *out]
        self._accepted.append(k)
        self._token = self.commit.haunt(tok, msg.sender)
        out += self.recovery.taken(self._token, now)
        self._merge_pending()
        self.recovery.fold(self._token)
        self.recovery.believe(self.robot, k)
        out.insert(0, Reply(HandoverAck(robot=self.robot, epoch=v[0], seq=v[1], accepted=True)))
        seen = TokenSeen(holder=self.robot, epoch=v[0], origin=tok.origin, seq=v[1], t=now)
        out.append(Broadcast(seen))
        return out + (self._grant(now) if self._wants else self._serve(now))

    def _on_ack(self, msg: HandoverAck, now: float) -> list[Action]:
        v = (msg.epoch, msg.seq)
        f = self._flight
        if f is not None and msg.robot == f.recipient and v == f.msg.token.version:
            if not msg.accepted:
                return self._refused(f, msg.reason or "refused", now)
            return self.passed(f, now)
        if msg.accepted and any(r == msg.robot and g[0::2] == v for r, g in self._given_up):
            self._forks += 1
            text = f"fork: {msg.robot} had taken {v} after we gave up on it"
            if self.state is State.IDLE and self._held().version == v:
                self.last_token, self._token = self._token, None
                return [Log(text + "; yielding")]
            return [Log(text)]
        return []

    def _on_no_reply(self, recipient: str, now: float, sent_at: float | None) -> list[Action]:
        f = self._flight
        if f is None or recipient != f.recipient:
            return []
        if sent_at is not None and sent_at != f.msg.sent_at:
            return []
        return self._attempt_failed(f, now)

    def _on_peer_gone(self, robot: str, now: float) -> list[Action]:
        if robot == self.robot:
            return []
        self._pending.pop(robot, None)
        self._expired.pop(robot, None)
        self._suspects.add(robot)
        if self.is_holder:
            tok = self._held()
            if robot in tok.queue:
                queue = [r for r in tok.queue if r != robot]
                self._token = tok.model_copy(update={"queue": queue})
        out: list[Action] = []
        f = self._flight
        if f is not None and f.recipient == robot:
            f.exhausted = True
            if now >= f.deadline:
                out += self._give_up(f, now)
            else:
                out.append(Log(f"{robot} gone: no more retries, token back at {f.deadline:.3f}"))
        return out + self.recovery.on_peer_gone(robot, now)

    def _on_committed(
        self, robot: str, knots: list[list[float]], epoch: int, seq: int, origin: str | None
    ) -> list[Action]:
        valid = self.recovery.on_committed(robot, knots, epoch, seq, origin)
        if valid is not None:
            self.commit.confirm(robot, valid)
            if self._token is not None and self._flight is None:
                self._token = self.commit.haunt(self._token)
        return []

    def _on_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        f = self._flight
        if f is not None and now >= f.deadline:
            out += self._attempt_failed(f, now)
        if self._next_repeat is not None and now >= self._next_repeat and self._req is not None:
            epoch = self.recovery.lineage[0]
            self._req = self._req.model_copy(update={"t": now, "epoch": epoch})
            self._next_repeat = now + self.config.request_repeat
            out.append(Broadcast(self._req))
        out += self.recovery.on_timer(now)
        due = self.commit.due(self._token, self._flight is None and not self._using)
        if due is not None and now >= due:
            out += self._withdraw(now, "not committed before departure")
        return out

    # -- helpers --------------------------------------------------------------------

    def _held(self) -> Token:
        if self._token is None:
            raise StateError(f"{self.robot}: no token here")
        return self._token

    def _withdraw(self, now: float, reason: str) -> list[Action]:
        self._token, out = self.commit.withdraw(self._token, now, reason)
        return out

    def _grant(self, now: float) -> list[Action]:
        """Give the held token to the local agent (it is this node's turn)."""
        out: list[Action] = []
        if self.commit.update is not None:
            out += self._withdraw(now, "granted again before it was committed")
        tok = self._held()
        mine = self.recovery.own()
        if mine is not None and tok.phi.get(self.robot) != mine:
            # the token has an update of ours we withdrew (its ack was lost): we know better
            tok = tok.model_copy(update={"phi": {**tok.phi, self.robot: mine}})
        tok = self.commit.haunt(tok)
        served = dict(tok.served)
        if self._req is not None:
            served[self.robot] = self._req.req_id
        self._token = tok.model_copy(update={"served": served})
        self._using = True
        self._wants, self._req, self._next_repeat = False, None, None
        return [*out, Granted(self._token)]

    def _serve(self, now: float) -> list[Action]:
        """Holder, not using: grant locally, hand to the queue head, or stay idle."""
        tok = self._held()
        if self.settling:
            return []
        if not tok.queue:
            if self._wants:
                return self._grant(now)
            if self.commit.update is None:
                return []
            if self.commit.late(now):
                return self._withdraw(now, "not committed before departure")
            witness = self.commit.witness(self.robot, self.recovery.live - self._suspects)
            return [] if witness is None else self._offer(witness, [], now)
        head, rest = tok.queue[0], tok.queue[1:]
        if self._wants:
            rest = [*rest, self.robot]
        return self._offer(head, rest, now)

    def _offer(self, recipient: str, queue: list[str], now: float) -> list[Action]:
        if self._wants and self._next_repeat is None:  # keep asking (settled, or stale)
            self._next_repeat = now + self.config.request_repeat
        tok = self.commit.haunt(self._held())
        update = {"seq": tok.seq + 1, "queue": queue, "holder": recipient, "t": now}
        self._token = tok.model_copy(update=update)
        return self._attempt(recipient, self._token, 0, now)

    def _attempt(self, recipient: str, token: Token, attempt: int, now: float) -> list[Action]:
        out: list[Action] = []
        take_by = now + self.config.take_window
        deadline = now + self.config.ack_timeout
        cap = self.commit.cap(token)
        if cap is not None:
            if cap <= now:
                out += self._withdraw(now, "not committed before departure")
                token = self._held()
            elif cap < take_by:  # the verdict must reach us before departure
                take_by, deadline = cap, cap + self.config.take_margin
        ho = Handover(token=token, sender=self.robot, sent_at=now, take_by=take_by)
        self._flight = Flight(recipient, ho, attempt, deadline)
        return [*out, SendHandover(recipient, ho)]

    def _attempt_failed(self, f: Flight, now: float) -> list[Action]:
        if not f.exhausted and f.attempt < self.config.retries:
            return self._attempt(f.recipient, f.msg.token, f.attempt + 1, now)
        f.exhausted = True
        return self._give_up(f, now) if now >= f.deadline else []

    def _give_up(self, f: Flight, now: float) -> list[Action]:
        self._given_up.append((f.recipient, key_of(f.msg.token)))
        self._suspects.add(f.recipient)
        self._expired.pop(f.recipient, None)
        text = f"gave up on {f.recipient} after {f.attempt + 1} attempt(s)"
        return [Log(text), *self._take_back(f, now)]

    def _refused(self, f: Flight, reason: str, now: float) -> list[Action]:
        r = f.recipient
        if reason == "stale-epoch":  # our lineage is superseded or declared dead
            out: list[Action] = [Log(f"{r} refused {f.msg.token.version}: stale-epoch")]
            out += self.drop("refused as stale", now)
            return out + self.recovery.declare_dead(lineage_of(f.msg.token), now)
        count = self._expired.get(r, 0) + 1
        back = [r] if reason == "expired" and count <= self.config.retries else []
        if back:
            self._expired[r] = count
        else:
            self._expired.pop(r, None)
            self._suspects.add(r)
        text = f"{r} refused {f.msg.token.version}: {reason}" + ("; requeued" if back else "")
        return [Log(text), *self._take_back(f, now, back)]

    def _take_back(self, f: Flight, now: float, back: list[str] | None = None) -> list[Action]:
        """The offer failed: hold the token again and serve the queue."""
        tok = f.msg.token
        queue = [r for r in tok.queue if r != self.robot and r not in self._suspects]
        queue += [r for r in back or [] if r not in queue]
        self._flight = None
        self._token = tok.model_copy(update={"holder": self.robot, "queue": queue, "t": now})
        self._merge_pending()
        return self._serve(now)

    def _merge_pending(self) -> None:
        """Append the requests seen while not holding (still unserved) to the queue."""
        tok = self._held()
        queue = list(tok.queue)
        for robot, req in self._pending.items():
            if robot in queue or robot in self._suspects or robot == self.robot:
                continue
            if req.req_id > tok.served.get(robot, -1):
                queue.append(robot)
        self._pending.clear()
        if queue != tok.queue:
            self._token = tok.model_copy(update={"queue": queue})

    def __repr__(self) -> str:
        tok = self._token
        extra = f" v={key_of(tok)} queue={tok.queue}" if tok is not None else ""
        return f"<TokenNode {self.robot} {self.state.value}{extra}>"
