"""The distributed token as a sans-IO state machine: one :class:`TokenNode` per robot.

Inputs are method calls (``want``, ``cancel``, ``release``, ``on_request``,
``on_handover``, ``on_ack``, ``on_no_reply``, ``on_peer_gone``, ``handle_timer``; for
fault tolerance also ``on_peer_alive``, ``on_token_seen``, ``on_committed``,
``on_snapshot``, ``on_regenerated``, or ``on_broadcast`` for any broadcast message), each
with ``now`` (seconds on the shared clock); each returns a list of actions for the
binding: :class:`Broadcast` a message, :class:`SendHandover` as a query, :class:`Reply`
to the query being handled, :class:`Granted` (the local agent holds the token),
:class:`Passed`, :class:`Committed` / :class:`Withdrawn` (the fate of the agent's own Φ
update), :class:`Revoked` (a grant became void), :class:`Log`. :meth:`TokenNode.get_timer`
says when to call ``handle_timer`` next, as in aioquic. Nothing here reads a clock, sleeps
or does I/O.

Token versions. ``(epoch, seq)`` identifies one copy of the token. ``seq`` grows on every
release and on every new recipient the token is offered to, so each version is offered
to one recipient only; retries of an offer repeat the same version. A recipient's answer
is a function of the version (it remembers its decisions), so every copy and retry of an
offer gets the same answer. ``epoch`` changes only when a lost token is regenerated; a
token's lineage is ``(epoch, origin)`` (``origin``: the regenerator, ``""`` for genesis)
and a node refuses tokens of a lineage older than the newest it adopted, or of one it
declared dead, with reason ``stale-epoch``.

Transitions (states: none, waiting, using, idle-holder, handing-over; "holder" means
using or idle-holder; ``wants`` is the local agent's pending wish, kept across states;
the machine-checked version of this table is :data:`token_protocol._state.TRANSITIONS`)

============== ============= ======================================= ====================
state          input         condition -> actions                    next state
============== ============= ======================================= ====================
none           want          Broadcast(request)                      waiting
waiting        timer         every request_repeat: Broadcast again   waiting
waiting        cancel        stop asking                             none
none, waiting  on_request    remember it in ``pending``              same
none, waiting  on_handover   fresh, addressed here, now <= take_by:  waiting: using;
                             Reply(ack ok), merge ``pending`` into   none: idle-holder or
                             the queue; Granted if wanted, else      handing-over
                             hand on to the queue head or keep idle
any            on_handover   version already accepted: Reply(ok),    same
                             no second grant
any            on_handover   stale epoch/seq, misaddressed, expired  same
                             (now > take_by), busy (we hold or hand
                             over a token): Reply(refused, reason)
idle-holder    want          Granted (queue is empty when idle)      using
idle-holder    on_request    new requester: queue it, SendHandover   handing-over
using          on_request    new requester: append to token.queue    using
using          release       merge own Φ entry, seq+1, compact;      handing-over
                             queue non-empty: SendHandover(head)
using          release       queue empty: keep the token             idle-holder
handing-over   on_ack        accepted: Passed(recipient, seq)        none / waiting
handing-over   on_handover   newer version of the same epoch: the    as for none/waiting
                             token came back, so the recipient took
                             it: Passed, then accept or refuse it
                             as above
handing-over   on_ack        refused: requeue (reason ``expired``,   handing-over / using /
                             at most ``retries`` times) or suspect;  idle-holder
                             take the token back, serve next
handing-over   on_no_reply,  attempts left: SendHandover again,      handing-over
               timer         same version, fresh take_by
handing-over   on_no_reply,  no attempts left, once the last         handing-over / using /
               timer         attempt's deadline (sent_at +           idle-holder
                             ack_timeout) has passed: suspect it,
                             take the token back, serve next
handing-over   on_peer_gone  recipient: no more retries; take the    handing-over / using /
                             token back at the attempt's deadline    idle-holder
holder         on_peer_gone  drop the robot from the queue           same
idle-holder    on_ack        late ok for the version we hold: the    none
                             recipient has it after all, yield
handing-over   want, cancel, as in none/waiting (kept for when it    handing-over
               on_request    takes the token back)
any            other         no-op (repeated want, stray acks,       same
                             unknown peers, early timers)
============== ============= ======================================= ====================

Taking the token back (refusal, give-up) serves the queue again; a node that wants the
token then either gets it (queue empty) or queues itself at the tail. ``release`` while
not using and ``cancel`` while using raise :class:`StateError` and change nothing.

Safety: at most one node is a holder at any time (with regeneration: at most one node uses
each lineage, and a node holding a superseded lineage can no longer commit anything; see
``docs/PROTOCOL.md``), provided that

A. no HandoverAck is lost: each is delivered to the handover's sender (unless that
   sender crashed), also when the recipient crashes right after sending it;
B. every HandoverAck arrives within ``d_ack`` of being sent, with
   ``d_ack + 2 * eps < take_margin``, where ``eps`` bounds each node's clock error
   against the shared clock;
C. the binding keeps a handover query open until ``sent_at + ack_timeout`` and feeds a
   node its inputs in arrival order (an ack that arrived before a deadline is handled
   before the timer or ``on_no_reply`` for that deadline), also after a pause;
D. exactly one node starts with ``genesis=True``, and a node restarted under the same
   name waits ``ack_timeout`` before handling handovers.

Everything else may be lost, duplicated, reordered or delayed without bound: a handover
that arrives after ``take_by`` is refused, and ``on_peer_gone`` may even be wrong. Why:
an attempt is accepted only by ``take_by = sent_at + ack_timeout - take_margin`` (on the
recipient's clock), so by A and B its ack reaches the sender before the sender's deadline
``sent_at + ack_timeout``; the sender takes the token back only after a refusal (final:
the answer is per version) or after the deadline of its last attempt with no ack, i.e.
when no attempt was accepted; a newer version of the token coming back to it proves the
acceptance even before the ack arrives. A can't be weakened to "acks may be lost" with a
one-phase handover: a sender that never hears from a recipient cannot tell "not
received" from "accepted, ack lost", and must keep the token to not lose it. If A fails
anyway, a late ok lets an idle sender yield, and the fork is counted in
:attr:`TokenNode.forks`.

Liveness and FIFO: robots are served in the order they are appended to the token's queue
(at the holder when their request reaches it, or, for requests seen by a node before it
gets the token, when it accepts the token, after the entries already queued). A waiting
node repeats its request, so with independent losses below 1 every request reaches a
holder and is served, unless the token dies with a crashed holder (then regeneration,
below). A recipient that never answers or dies costs at most ``retries + 1`` attempts of
``ack_timeout``; the token stays with the sender.

Commit rule (``TokenConfig.commit_rule``). ``release`` with the robot's own entry makes a
*pending update*; the robot must not depart on it before :class:`Committed`, which is
emitted when a recipient acknowledges a handover carrying it (or the token comes back,
or the recipient's beacon says it took that version), i.e. once a live peer holds it. An
idle holder with a pending update hands the token to a *witness* (a live peer) for that.
Offers carrying the update must be taken by ``departure - take_margin`` (``departure``:
when the trajectory leaves its start, or ``release(..., depart_by=)``), so the verdict is
due before departure; with no verdict by then, or one handled too late (the node was
paused), :class:`Withdrawn` tells the agent to stay on its previous trajectory. A
recipient that takes an update its owner has not yet confirmed (``on_committed``, fed
from the owner's trajectory publication) also reserves where the update starts (a
*ghost* entry ``robot + GHOST`` in Φ), so an owner whose ack was lost, or who died or was
paused before reading it, is covered whether or not it departed; a node cut off from
every peer never commits. At a grant a node puts back its own committed entry in Φ.

Regeneration (``TokenConfig.regenerate``). Every accepted token is announced with a
:class:`TokenSeen` beacon, so nodes know the holder. When the believed holder is reported
gone (or any peer, by a node waiting for a token it never heard of), a node waits
``regen_delay`` without news of the token, then declares the lineage dead: it drops any
token of that lineage (and never accepts one again) and broadcasts a :class:`Snapshot` of
what it knows (its own committed trajectory, the newest entry it saw for each robot, the
token it dropped), repeated every ``regen_delay``; nodes that receive a snapshot do the
same, and so do a holder that loses contact with a majority of the members (every robot
ever seen) and a holder that hears a beacon of another copy of its lineage (a fork). The
smallest live robot id regenerates, at a timer, once it has a fresh snapshot (sent within
``2 * regen_delay``) of every live peer and of a majority of members: lineage
``(newest + 1, itself)``, ``seq`` 0, Φ from :func:`token_protocol._regen.merge`; it
broadcasts :class:`Regenerated` and keeps the token idle for ``regen_delay`` before
serving, so a concurrent regeneration is settled before anyone uses either: the higher
lineage wins over an unused token (the loser drops it and counts it in ``yielded``), and
a node that already uses one lineage declares a same-epoch competitor dead (a new round
merges both). Messages of older lineages are answered with the announcement; a holder of
an older lineage that learns of a newer one drops its token (:class:`Revoked` if in use,
:class:`Withdrawn` for a pending update). Preconditions and the argument:
``docs/PROTOCOL.md``.

Fault-tolerance transitions (only with ``regenerate`` / ``commit_rule``; the
machine-checked set is :data:`token_protocol._state.FAULT_TRANSITIONS`):

============== ============= ======================================= ====================
state          input         condition -> actions                    next state
============== ============= ======================================= ====================
holder,        snapshot,     the lineage is declared dead or a newer none / waiting
handing-over   regenerated,  one exists: drop the token (Revoked if  (using: waiting)
               token_seen,   using, Withdrawn for a pending update),
               request,      re-request if wanted
               peer_gone     (peer_gone: lost the majority)
idle-holder,   handover      a newer lineage: drop ours, then as     as for none/waiting
using                        for none/waiting
none, waiting  timer         quiet period over: declare dead;        same / idle-holder
                             candidate with all votes: regenerate
idle-holder    want          settling: remember the wish             idle-holder
idle-holder    timer         settled: serve; deadline: Withdrawn     idle-holder /
                                                                     handing-over / using
any            peer_alive,   bookkeeping (live set, committed map)   same
               committed
============== ============= ======================================= ====================
"""

from __future__ import annotations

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
from token_protocol._node import Flight, Update
from token_protocol._recovery import Recovery
from token_protocol._regen import departure, key_of, lineage_of
from token_protocol._state import HOLDER_STATES, Event, State, StateError, check
from token_protocol.messages import Handover, HandoverAck, Token, TokenRequest, TokenSeen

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


class TokenNode(Recovery):
    """The token protocol of one robot (see the module docstring for the state table)."""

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
        super().__init__(robot, config, now, peers)
        if trajectory is not None:
            self._committed[robot] = (TRAJECTORY.validate_python(trajectory), (0, "", 0))
        if genesis:
            self._token = Token(epoch=0, seq=0, phi=dict(phi or {}), holder=robot, t=now)
            self._accepted.append(key_of(self._token))
            self._believed = (robot, key_of(self._token))
            self._fold(self._token)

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
    def wants(self) -> bool:
        """True while the local agent wants the token and has not been granted it."""
        return self._wants

    @property
    def suspects(self) -> frozenset[str]:
        """Robots given up on or reported gone, since their last request."""
        return frozenset(self._suspects)

    @property
    def pending(self) -> tuple[str, ...]:
        """Robots whose requests this node saw while not holding, in arrival order."""
        return tuple(self._pending)

    @property
    def newest_epoch(self) -> int:
        """The newest token epoch this node has seen."""
        return self._lineage[0]

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must be called next (None: no timer)."""
        times = []
        if self._flight is not None:
            times.append(self._flight.deadline)
        if self._next_repeat is not None:
            times.append(self._next_repeat)
        times += self._recovery_times() + self._commit_times()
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
        :class:`Withdrawn`; ``depart_by`` (default with ``commit_rule``: when the
        trajectory leaves its start) is the deadline of the verdict.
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

    def handle_timer(self, now: float) -> list[Action]:
        """Time has passed: request repeats, handover deadlines (see :meth:`get_timer`)."""
        return self._fire(Event.TIMER, lambda: self._on_timer(now))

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
            robot=self.robot, epoch=self._lineage[0], req_id=self._next_req, t=now
        )
        self._next_req += 1
        if self.state is State.IDLE:
            return [] if self._settle_until is not None else self._grant(now)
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
            mine = self._committed.get(self.robot)
            prev = mine[0] if mine is not None else tok.phi.get(self.robot)
            phi[self.robot] = knots
            phi.pop(ghost_key(self.robot), None)  # we are back: no need to reserve our start
            if depart_by is None:
                depart_by = departure(knots)
            self._update = Update(knots, prev, lineage_of(tok), tok.seq + 1, depart_by)
        tok = tok.model_copy(update={"phi": phi, "seq": tok.seq + 1, "t": now})
        self._token = compact(tok, now, self.config.keep)
        self._using = False
        return self._serve(now)

    def _on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        if msg.robot == self.robot:
            return []
        self._members.add(msg.robot)
        self._suspects.discard(msg.robot)
        out: list[Action] = []
        if msg.epoch > self._lineage[0]:  # a newer epoch exists: ours is stale
            self._lineage = (msg.epoch, "")
            if self._token is not None:
                out += self._drop(f"{msg.robot} asks under epoch {msg.epoch}", now)
        elif msg.epoch < self._lineage[0]:
            out += self._reannounce(now)
        if not self.is_holder:
            out += self._holder_asks(msg.robot, now)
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
        self._members.add(msg.sender)
        if lin < self._lineage or self._is_dead(lin):
            return refuse("stale-epoch", remember=False)
        clash = self._sibling(lin, now)
        if clash is not None:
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
            out += self._passed(f, now)
        if self._token is not None and lineage_of(self._token) < lin:
            out += self._drop(f"{msg.sender} offers the newer lineage {lin}", now)
        if self._token is not None:
            return [*refuse("busy", remember=True), *out]
        if now > msg.take_by:
            return [*refuse("expired", remember=True), *out]
        self._accepted.append(k)
        self._engaged = lin
        self._token = self._haunt(tok, msg.sender)
        if lin > self._lineage:
            out += self._adopt(lin, now)
        self._merge_pending()
        self._fold(self._token)
        self._believe(self.robot, k)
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
            return self._passed(f, now)
        if msg.accepted and any(r == msg.robot and g[0::2] == v for r, g in self._given_up):
            self.forks += 1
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
        self._live.discard(robot)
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
        return out + self._recovery_on_gone(robot, now)

    def _on_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        f = self._flight
        if f is not None and now >= f.deadline:
            out += self._attempt_failed(f, now)
        if self._next_repeat is not None and now >= self._next_repeat and self._req is not None:
            self._req = self._req.model_copy(update={"t": now, "epoch": self._lineage[0]})
            self._next_repeat = now + self.config.request_repeat
            out.append(Broadcast(self._req))
        return out + self._recovery_timer(now) + self._commit_timer(now)

    # -- helpers --------------------------------------------------------------------

    def _held(self) -> Token:
        if self._token is None:
            raise StateError(f"{self.robot}: no token here")
        return self._token

    def _grant(self, now: float) -> list[Action]:
        """Give the held token to the local agent (it is this node's turn)."""
        out: list[Action] = []
        if self._update is not None:
            out += self._withdraw(now, "granted again before it was committed")
        tok = self._held()
        mine = self._committed.get(self.robot)
        if mine is not None and tok.phi.get(self.robot) != mine[0]:
            # the token has an update of ours we withdrew (its ack was lost): we know better
            tok = tok.model_copy(update={"phi": {**tok.phi, self.robot: mine[0]}})
        tok = self._haunt(tok)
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
        if self._settle_until is not None:
            return []
        if not tok.queue:
            if self._wants:
                return self._grant(now)
            if self._update is None:
                return []
            if self._update_late(now):
                return self._withdraw(now, "not committed before departure")
            witness = self._witness()
            return [] if witness is None else self._offer(witness, [], now)
        head, rest = tok.queue[0], tok.queue[1:]
        if self._wants:
            rest = [*rest, self.robot]
        return self._offer(head, rest, now)

    def _offer(self, recipient: str, queue: list[str], now: float) -> list[Action]:
        if self._wants and self._next_repeat is None:  # keep asking (settled, or stale)
            self._next_repeat = now + self.config.request_repeat
        tok = self._haunt(self._held())
        update = {"seq": tok.seq + 1, "queue": queue, "holder": recipient, "t": now}
        self._token = tok.model_copy(update=update)
        return self._attempt(recipient, self._token, 0, now)

    def _passed(self, f: Flight, now: float) -> list[Action]:
        self._flight, self._token = None, None
        self.last_token = f.msg.token
        self._expired.pop(f.recipient, None)
        k = key_of(f.msg.token)
        self._believe(f.recipient, k)
        out: list[Action] = [Passed(f.recipient, f.msg.token.seq)]
        u = self._update
        if u is not None and u.lineage == k[:2]:
            self._update = None
            if u.depart_by is not None and now > u.depart_by:  # we were paused: too late
                reason = "the verdict came after departure; the start stays reserved"
                out.append(Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason))
            else:
                self._committed[self.robot] = (u.knots, k)
                out.append(Committed(self.robot, k[0], k[2]))
        return out

    def _attempt(self, recipient: str, token: Token, attempt: int, now: float) -> list[Action]:
        out: list[Action] = []
        take_by = now + self.config.take_window
        deadline = now + self.config.ack_timeout
        u = self._update
        if u is not None and u.depart_by is not None and lineage_of(token) == u.lineage:
            cap = u.depart_by - self.config.take_margin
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
            out += self._drop("refused as stale", now)
            out += self._declare_dead(lineage_of(f.msg.token), now)
            return out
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
