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

Safety: at most one node is a holder at any time, provided that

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
emitted when a recipient acknowledges a handover carrying it (or the token comes back),
i.e. once a live peer holds it. An idle holder with a pending update hands the token to a
*witness* (a live peer) for that. Offers carrying the update must be taken by
``departure - take_margin`` (``departure``: when the trajectory leaves its start, or
``release(..., depart_by=)``), so the verdict is known before departure; past that, the
update is taken out of the token again and :class:`Withdrawn` tells the agent to stay on
its previous trajectory. A node cut off from every peer thus never commits.

Regeneration (``TokenConfig.regenerate``). Every accepted token is announced with a
:class:`TokenSeen` beacon, so nodes know the holder. When the believed holder is reported
gone, a node waits ``regen_delay`` without news of the token, then declares the lineage
dead: it drops any token of that lineage (and never accepts one again) and broadcasts a
:class:`Snapshot` of what it knows (its own committed trajectory, the newest entry it saw
for each robot, the token it dropped), repeated every ``regen_delay``; nodes that receive
a snapshot do the same, and so does a holder that loses contact with a majority of the
members (every robot ever seen). The smallest live robot id regenerates once it has the
snapshot of every live peer and of a majority of members: lineage ``(newest + 1, itself)``,
``seq`` 0, Φ from :func:`token_protocol._regen.merge`; it broadcasts :class:`Regenerated`
and keeps the token idle for ``regen_delay`` before serving, so a concurrent regeneration
(a higher lineage wins; the loser drops its token and counts it in ``yielded``) is settled
before anyone uses either. Messages of older lineages are answered with the announcement;
a holder of an older lineage that learns of a newer one drops its token (:class:`Revoked`
if in use, :class:`Withdrawn` for a pending update). Preconditions and the argument:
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

import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TypeAlias

from pydantic import TypeAdapter

from token_protocol._regen import Key, Knots, Lineage, departure, key_of, lineage_of, merge
from token_protocol._state import HOLDER_STATES, Event, State, StateError, check
from token_protocol.messages import (
    BroadcastMessage,
    Entry,
    Handover,
    HandoverAck,
    Phi,
    Regenerated,
    Snapshot,
    Token,
    TokenRequest,
    TokenSeen,
    WireTrajectory,
)

__all__ = [
    "HOLDER_STATES",
    "Action",
    "Broadcast",
    "Committed",
    "Granted",
    "Log",
    "Passed",
    "Reply",
    "Revoked",
    "SendHandover",
    "State",
    "StateError",
    "TokenConfig",
    "TokenNode",
    "Withdrawn",
    "compact",
]

_TRAJECTORY: TypeAdapter[list[list[float]]] = TypeAdapter(WireTrajectory)
_MEMORY = 32  # versions remembered for duplicate acks and late-ack detection
GHOST = "@start"
"""Suffix of the Φ key reserving the start of a gone robot's trajectory (commit rule)."""


@dataclass(frozen=True)
class TokenConfig:
    """Protocol parameters (seconds); all nodes of a fleet should use the same.

    ``ack_timeout`` (0.5): a handover attempt fails if not acked this long after it was
    sent. ``take_margin`` (0.25): an attempt must be accepted by ``sent_at + ack_timeout
    - take_margin``, leaving ``take_margin`` for the ack's flight plus twice the clock
    error (precondition B). ``retries`` (2): attempts after the first before giving up on
    a recipient; also how often a recipient that refused as ``expired`` is requeued.
    ``request_repeat`` (1.0): period of re-broadcasting a request while waiting.
    ``keep`` (0.0): :func:`compact` parks trajectories that ended before ``now - keep``.
    ``regen_delay`` (0.5): quiet period before a lost token's lineage is declared dead,
    snapshot repeat period, and how long a regenerated token settles before use.
    ``regenerate`` (False): regenerate lost tokens (needs ``on_peer_alive`` fed).
    ``commit_rule`` (False): witnesses for idle releases and commit deadlines.
    """

    ack_timeout: float = 0.5
    retries: int = 2
    take_margin: float = 0.25
    request_repeat: float = 1.0
    keep: float = 0.0
    regen_delay: float = 0.5
    regenerate: bool = False
    commit_rule: bool = False

    def __post_init__(self) -> None:
        if not 0.0 < self.take_margin < self.ack_timeout:
            raise ValueError("TokenConfig: need 0 < take_margin < ack_timeout")
        if self.retries < 0 or self.request_repeat <= 0.0 or self.keep < 0.0:
            raise ValueError("TokenConfig: need retries >= 0, request_repeat > 0, keep >= 0")
        if self.regen_delay <= 0.0:
            raise ValueError("TokenConfig: need regen_delay > 0")

    @property
    def take_window(self) -> float:
        """How long after ``sent_at`` a recipient may still accept: ``take_by - sent_at``."""
        return self.ack_timeout - self.take_margin


@dataclass(frozen=True)
class Broadcast:
    """Publish ``msg`` to every node (pub/sub)."""

    msg: BroadcastMessage


@dataclass(frozen=True)
class SendHandover:
    """Send ``msg`` as a query to ``recipient``; report its reply to ``on_ack``."""

    recipient: str
    msg: Handover


@dataclass(frozen=True)
class Reply:
    """Answer the handover query being handled with ``msg``."""

    msg: HandoverAck


@dataclass(frozen=True)
class Granted:
    """The local agent holds ``token`` now; it must call ``release`` when done."""

    token: Token


@dataclass(frozen=True)
class Passed:
    """``recipient`` acknowledged version ``seq``: this node no longer holds the token."""

    recipient: str
    seq: int


@dataclass(frozen=True)
class Committed:
    """The agent's last Φ update is held by a peer (version ``(epoch, seq)``): it may
    depart on it. ``late``: the verdict came after the departure time (see E)."""

    robot: str
    epoch: int
    seq: int
    late: bool = False


@dataclass(frozen=True)
class Withdrawn:
    """The agent's Φ update released as version ``(epoch, seq)`` will never be committed:
    the robot stays on ``trajectory`` (its previous one, None if it had none) and must
    plan again (call ``want``)."""

    robot: str
    epoch: int
    seq: int
    trajectory: list[list[float]] | None
    reason: str


@dataclass(frozen=True)
class Revoked:
    """The token version ``(epoch, seq)`` granted to the agent is void (a newer lineage
    exists): drop the plan, do not ``release``; the node asks for the token again."""

    epoch: int
    seq: int
    reason: str


@dataclass(frozen=True)
class Log:
    """Something worth a log line (give-ups, refusals, forks)."""

    text: str


Action: TypeAlias = (
    Broadcast | SendHandover | Reply | Granted | Passed | Committed | Withdrawn | Revoked | Log
)


def compact(token: Token, now: float, keep: float = 0.0) -> Token:
    """Replace each trajectory whose last knot is before ``now - keep`` by that one knot."""
    phi: Phi = {}
    changed = False
    for robot, traj in token.phi.items():
        if len(traj) > 1 and traj[-1][0] < now - keep:
            phi[robot] = [list(traj[-1])]
            changed = True
        else:
            phi[robot] = traj
    return token.model_copy(update={"phi": phi}) if changed else token


@dataclass
class _Flight:
    """The handover in progress: the current attempt and when it fails."""

    recipient: str
    msg: Handover
    attempt: int
    deadline: float
    exhausted: bool = False


@dataclass
class _Update:
    """The agent's own Φ entry released as ``(lineage, seq)``, not yet committed."""

    knots: Knots
    prev: Knots | None
    lineage: Lineage
    seq: int
    depart_by: float | None


@dataclass
class _Round:
    """This node declared ``lineage`` dead; snapshots received for it, by sender."""

    lineage: Lineage
    next_repeat: float
    reports: dict[str, Snapshot] = field(default_factory=dict)


class TokenNode:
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
    ) -> None:
        self.robot = robot
        self.config = config if config is not None else TokenConfig()
        self._token: Token | None = None  # held (holder) or in flight (handing over)
        self._flight: _Flight | None = None
        self._using = False
        self._wants = False
        self._req: TokenRequest | None = None
        self._next_req = max(0, int(now * 1000))  # grows across restarts on a shared clock
        self._next_repeat: float | None = None
        self._pending: dict[str, TokenRequest] = {}
        self._suspects: set[str] = set()
        self._expired: dict[str, int] = {}
        self._lineage: Lineage = (0, "")  # newest adopted
        self._dead: Lineage | None = None  # newest this node declared dead
        self._decided: tuple[Key, str] | None = None  # last refused version, reason
        self._accepted: deque[Key] = deque(maxlen=_MEMORY)
        self._given_up: deque[tuple[str, Key]] = deque(maxlen=_MEMORY)
        self._live: set[str] = set(peers) - {robot}
        self._members: set[str] = {robot} | self._live
        self._believed: tuple[str, Key] | None = None
        self._quiet_until: float | None = None
        self._round: _Round | None = None
        self._dropped: Token | None = None
        self._announce: Regenerated | None = None
        self._next_announce = -math.inf
        self._settle_until: float | None = None
        self._committed: dict[str, tuple[Knots, Key]] = {}
        self._update: _Update | None = None
        self.last_token: Token | None = None
        """The last token this node held or passed."""
        self.forks = 0
        """Late acks showing that a recipient we gave up on had taken the token."""
        self.yielded = 0
        """Tokens dropped because their lineage was superseded or declared dead."""
        self.regenerated = 0
        """Tokens this node regenerated."""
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

    @property
    def lineage(self) -> Lineage:
        """The newest lineage ``(epoch, origin)`` this node adopted."""
        return self._lineage

    @property
    def live(self) -> frozenset[str]:
        """Peers liveliness reports alive."""
        return frozenset(self._live)

    @property
    def members(self) -> frozenset[str]:
        """Every robot ever known, this one included (majorities count these)."""
        return frozenset(self._members)

    @property
    def believed_holder(self) -> str | None:
        """Who this node believes holds the token (or receives it)."""
        return self._believed[0] if self._believed is not None else None

    @property
    def committed(self) -> dict[str, Entry]:
        """Each robot's newest known trajectory; this robot's is the one it follows."""
        return {
            r: Entry.model_construct(knots=k, epoch=key[0], origin=key[1], seq=key[2])
            for r, (k, key) in self._committed.items()
        }

    @property
    def pending_update(self) -> list[list[float]] | None:
        """The agent's released Φ entry while it is neither committed nor withdrawn."""
        return self._update.knots if self._update is not None else None

    @property
    def regenerating(self) -> bool:
        """True while this node has declared a lineage dead and no newer one is known."""
        return self._round is not None

    @property
    def settling(self) -> bool:
        """True while a token regenerated here waits before serving."""
        return self._settle_until is not None

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must be called next (None: no timer)."""
        times = []
        if self._flight is not None:
            times.append(self._flight.deadline)
        if self._next_repeat is not None:
            times.append(self._next_repeat)
        if self._quiet_until is not None:
            times.append(self._quiet_until)
        if self._round is not None:
            times.append(self._round.next_repeat)
        if self._settle_until is not None:
            times.append(self._settle_until)
        u = self._update
        if u is not None and u.depart_by is not None and self._flight is None:
            times.append(u.depart_by - self.config.take_margin)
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

    def on_peer_alive(self, robot: str, now: float) -> list[Action]:
        """Liveliness says ``robot`` is alive (also for every peer already alive at start)."""
        return self._fire(Event.PEER_ALIVE, lambda: self._on_peer_alive(robot))

    def on_token_seen(
        self, holder: str, epoch: int, seq: int, now: float, *, origin: str | None = None
    ) -> list[Action]:
        """News that ``holder`` has version ``(epoch, seq)`` (a beacon or the token log);
        ``origin`` None: that of the newest lineage if the epoch matches it, else ``""``."""
        return self._fire(
            Event.TOKEN_SEEN, lambda: self._on_token_seen(holder, epoch, seq, now, origin)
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
        """``robot`` committed ``knots`` in version ``(epoch, seq)`` (e.g. from the
        trajectory topic): remembered for regeneration if newer than what is known."""
        return self._fire(
            Event.COMMITTED, lambda: self._on_committed(robot, knots, epoch, seq, origin)
        )

    def on_snapshot(self, msg: Snapshot, now: float) -> list[Action]:
        """A peer declared a lineage dead and reports what it knows."""
        return self._fire(Event.SNAPSHOT, lambda: self._on_snapshot(msg, now))

    def on_regenerated(self, msg: Regenerated, now: float) -> list[Action]:
        """A peer announces a regenerated lineage."""
        return self._fire(Event.REGENERATED, lambda: self._on_regenerated(msg, now))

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
            knots = _TRAJECTORY.validate_python(phi_update[self.robot])
            mine = self._committed.get(self.robot)
            prev = mine[0] if mine is not None else tok.phi.get(self.robot)
            phi[self.robot] = knots
            phi.pop(self.robot + GHOST, None)  # we are back: no need to reserve our start
            if depart_by is None and self.config.commit_rule:
                depart_by = departure(knots)
            self._update = _Update(knots, prev, lineage_of(tok), tok.seq + 1, depart_by)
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
        elif msg.epoch < self._lineage[0] and self.config.regenerate:
            out += self._reannounce(now)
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
        self._members.add(msg.sender)
        if lin < self._lineage or self._is_dead(lin):
            return refuse("stale-epoch", remember=False)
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
        self._token = tok
        if lin > self._lineage:
            out += self._adopt(lin, now)
        self._merge_pending()
        self._fold(tok)
        self._believe(self.robot, k)
        out.insert(0, Reply(HandoverAck(robot=self.robot, epoch=v[0], seq=v[1], accepted=True)))
        if self.config.regenerate:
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
        if not self.config.regenerate:
            return out
        if self._token is not None:
            if not self._majority(self._live | {self.robot}):
                out.append(Log("lost contact with a majority: the token may be doubled"))
                out += self._declare_dead(self._lineage, now)
        elif self._believed is not None and self._believed[0] == robot:
            if self._round is None and self._quiet_until is None:
                self._quiet_until = now + self.config.regen_delay
                out.append(Log(f"holder {robot} gone; declaring the token lost if quiet"))
        return out + self._maybe_regenerate(now)

    def _on_peer_alive(self, robot: str) -> list[Action]:
        if robot != self.robot:
            self._live.add(robot)
            self._members.add(robot)
            if self._believed is not None and self._believed[0] == robot:
                self._quiet_until = None  # it is back before we declared anything
        return []

    def _on_token_seen(
        self, holder: str, epoch: int, seq: int, now: float, origin: str | None
    ) -> list[Action]:
        lin = (epoch, self._origin(epoch, origin))
        self._members.add(holder)
        if lin < self._lineage or self._is_dead(lin):
            return []
        out = self._adopt(lin, now) if lin > self._lineage else []
        self._believe(holder, (*lin, seq))
        return out

    def _on_committed(
        self, robot: str, knots: list[list[float]], epoch: int, seq: int, origin: str | None
    ) -> list[Action]:
        if robot != self.robot:
            self._members.add(robot)
            valid = _TRAJECTORY.validate_python(knots)
            self._remember(robot, valid, (epoch, self._origin(epoch, origin), seq))
        return []

    def _on_snapshot(self, msg: Snapshot, now: float) -> list[Action]:
        if not self.config.regenerate or msg.robot == self.robot:
            return []
        self._members.add(msg.robot)
        lin = (msg.epoch, msg.origin)
        if lin < self._lineage:  # the sender is behind: tell it
            return self._reannounce(now)
        out = self._declare_dead(lin, now)
        r = self._round
        if r is not None and r.lineage == lin:
            r.reports[msg.robot] = msg
        return out + self._maybe_regenerate(now)

    def _on_regenerated(self, msg: Regenerated, now: float) -> list[Action]:
        lin = (msg.epoch, msg.origin)
        self._members.add(msg.origin)
        if lin < self._lineage or self._is_dead(lin):
            return self._reannounce(now)
        if lin == self._lineage:  # a duplicate, or our own
            if self._announce is None:
                self._announce = msg
            return []
        return self._adopt(lin, now, msg)

    def _on_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        f = self._flight
        if f is not None and now >= f.deadline:
            out += self._attempt_failed(f, now)
        if self._next_repeat is not None and now >= self._next_repeat and self._req is not None:
            self._req = self._req.model_copy(update={"t": now, "epoch": self._lineage[0]})
            self._next_repeat = now + self.config.request_repeat
            out.append(Broadcast(self._req))
        if self.config.regenerate:
            if self._quiet_until is not None and now >= self._quiet_until:
                self._quiet_until = None
                out += self._declare_dead(self._lineage, now)
            r = self._round
            if r is not None and now >= r.next_repeat:
                r.next_repeat = now + self.config.regen_delay
                out.append(Broadcast(self._snapshot(now)))
            out += self._maybe_regenerate(now)
        if self._settle_until is not None and now >= self._settle_until:
            self._settle_until = None
            if self.state is State.IDLE:
                self._merge_pending()
                out += self._serve(now)
        if self._update_late(now) and self._flight is None and not self._using:
            out += self._withdraw(now, "not committed before departure")
        return out

    # -- helpers: handover ----------------------------------------------------------

    def _held(self) -> Token:
        if self._token is None:
            raise StateError(f"{self.robot}: no token here")
        return self._token

    def _grant(self, now: float) -> list[Action]:
        """Give the held token to the local agent (it is this node's turn)."""
        out: list[Action] = []
        if self._update is not None and self.config.commit_rule:
            out += self._withdraw(now, "granted again before it was committed")
        tok = self._haunt(self._held())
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
            if self._update is None or not self.config.commit_rule:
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
        tok = self._haunt(self._held())
        update = {"seq": tok.seq + 1, "queue": queue, "holder": recipient, "t": now}
        self._token = tok.model_copy(update=update)
        return self._attempt(recipient, self._token, 0, now)

    def _haunt(self, tok: Token) -> Token:
        """With the commit rule, also reserve where each gone robot's trajectory starts.

        A robot that died while its update was on offer may never have learnt that it
        was committed: its vehicle stays at the start of the trajectory Φ has for it.
        """
        if not self.config.commit_rule:
            return tok
        add = {
            robot + GHOST: [list(knots[0])]
            for robot, knots in tok.phi.items()
            if GHOST not in robot
            and robot != self.robot
            and robot not in self._live
            and len(knots) > 1
            and robot + GHOST not in tok.phi
        }
        return tok.model_copy(update={"phi": {**tok.phi, **add}}) if add else tok

    def _witness(self) -> str | None:
        """A live peer to hand an idle token to so that its new Φ entry is committed."""
        peers = sorted(self._live - self._suspects - {self.robot})
        after = [p for p in peers if p > self.robot]
        return (after or peers)[0] if peers else None

    def _passed(self, f: _Flight, now: float) -> list[Action]:
        self._flight, self._token = None, None
        self.last_token = f.msg.token
        self._expired.pop(f.recipient, None)
        k = key_of(f.msg.token)
        self._believe(f.recipient, k)
        out: list[Action] = [Passed(f.recipient, f.msg.token.seq)]
        u = self._update
        if u is not None and u.lineage == k[:2]:
            self._update = None
            self._committed[self.robot] = (u.knots, k)
            late = u.depart_by is not None and now > u.depart_by
            out.append(Committed(self.robot, k[0], k[2], late))
        return out

    def _attempt(self, recipient: str, token: Token, attempt: int, now: float) -> list[Action]:
        out: list[Action] = []
        take_by = now + self.config.take_window
        deadline = now + self.config.ack_timeout
        u = self._update
        if u is not None and u.depart_by is not None and lineage_of(token) == u.lineage:
            cap = u.depart_by - self.config.take_margin
            if cap < now:
                out += self._withdraw(now, "not committed before departure")
                token = self._held()
            elif cap < take_by:  # the verdict must reach us before departure
                take_by, deadline = cap, cap + self.config.take_margin
        ho = Handover(token=token, sender=self.robot, sent_at=now, take_by=take_by)
        self._flight = _Flight(recipient, ho, attempt, deadline)
        return [*out, SendHandover(recipient, ho)]

    def _attempt_failed(self, f: _Flight, now: float) -> list[Action]:
        if not f.exhausted and f.attempt < self.config.retries:
            return self._attempt(f.recipient, f.msg.token, f.attempt + 1, now)
        f.exhausted = True
        return self._give_up(f, now) if now >= f.deadline else []

    def _give_up(self, f: _Flight, now: float) -> list[Action]:
        self._given_up.append((f.recipient, key_of(f.msg.token)))
        self._suspects.add(f.recipient)
        self._expired.pop(f.recipient, None)
        text = f"gave up on {f.recipient} after {f.attempt + 1} attempt(s)"
        return [Log(text), *self._take_back(f, now)]

    def _refused(self, f: _Flight, reason: str, now: float) -> list[Action]:
        r = f.recipient
        if reason == "stale-epoch":  # our lineage is superseded or declared dead
            out: list[Action] = [Log(f"{r} refused {f.msg.token.version}: stale-epoch")]
            out += self._drop("refused as stale", now)
            if self.config.regenerate:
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

    def _take_back(self, f: _Flight, now: float, back: list[str] | None = None) -> list[Action]:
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

    # -- helpers: commit rule -------------------------------------------------------

    def _update_late(self, now: float) -> bool:
        """The pending update can no longer be offered in time for its departure."""
        u = self._update
        return (
            u is not None
            and u.depart_by is not None
            and now > u.depart_by - self.config.take_margin
        )

    def _withdraw(self, now: float, reason: str) -> list[Action]:
        """Take the pending update out of the held (or offered) token."""
        u = self._update
        assert u is not None
        self._update = None
        tok = self._token
        if tok is not None and lineage_of(tok) == u.lineage:
            phi = dict(tok.phi)
            if u.prev is None:
                phi.pop(self.robot, None)
            else:
                phi[self.robot] = u.prev
            self._token = tok.model_copy(update={"phi": phi, "seq": tok.seq + 1, "t": now})
        text = f"withdrew update {(u.lineage[0], u.seq)}: {reason}"
        return [Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason), Log(text)]

    # -- helpers: regeneration ------------------------------------------------------

    def _origin(self, epoch: int, origin: str | None) -> str:
        if origin is not None:
            return origin
        return self._lineage[1] if epoch == self._lineage[0] else ""

    def _is_dead(self, lin: Lineage) -> bool:
        return self._dead is not None and lin <= self._dead

    def _majority(self, voters: set[str]) -> bool:
        return 2 * len(voters & self._members) > len(self._members)

    def _remember(self, robot: str, knots: Knots, key: Key) -> None:
        cur = self._committed.get(robot)
        if cur is None or key >= cur[1]:
            self._committed[robot] = (knots, key)

    def _fold(self, tok: Token) -> None:
        """Remember every entry of ``tok``'s Φ (our own only if we know none)."""
        key = key_of(tok)
        for robot, knots in tok.phi.items():
            if robot != self.robot or robot not in self._committed:
                self._remember(robot, knots, key)

    def _believe(self, holder: str, key: Key) -> None:
        if self._believed is not None and key < self._believed[1]:
            return
        fresh = self._believed is None or key > self._believed[1]
        self._believed = (holder, key)
        if fresh and (holder == self.robot or holder in self._live):
            self._quiet_until = None  # the token is alive after all

    def _ask(self, now: float) -> list[Action]:
        """(Re-)broadcast this node's request under the newest epoch."""
        if not self._wants or self._token is not None:
            return []
        if self._req is None:
            self._req = TokenRequest(
                robot=self.robot, epoch=self._lineage[0], req_id=self._next_req, t=now
            )
            self._next_req += 1
        else:
            self._req = self._req.model_copy(update={"t": now, "epoch": self._lineage[0]})
        self._next_repeat = now + self.config.request_repeat
        return [Broadcast(self._req)]

    def _drop(self, reason: str, now: float) -> list[Action]:
        """Yield the held or in-flight token: its lineage is superseded or dead."""
        tok = self._token
        if tok is None:
            return []
        self.yielded += 1
        self.last_token = self._dropped = tok
        out: list[Action] = [Log(f"yielding {key_of(tok)}: {reason}")]
        if self._using:
            self._using, self._wants = False, True
            out.append(Revoked(tok.epoch, tok.seq, reason))
        u = self._update
        if u is not None:
            self._update = None
            out.append(Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason))
        self._token = self._flight = self._settle_until = None
        return out + self._ask(now)

    def _adopt(self, lin: Lineage, now: float, ann: Regenerated | None = None) -> list[Action]:
        """A newer lineage exists: drop older tokens, close older rounds, re-ask."""
        self._lineage = lin
        out: list[Action] = []
        if self._token is not None and lineage_of(self._token) < lin:
            out += self._drop(f"lineage {lin} supersedes it", now)
        if self._round is not None and self._round.lineage < lin:
            self._round = None
        self._quiet_until = None
        if ann is not None:
            self._announce = ann
            for robot, knots in ann.phi.items():
                if robot != self.robot or robot not in self._committed:
                    self._remember(robot, knots, (*lin, 0))
            self._believe(ann.origin, (*lin, 0))
        if not any(isinstance(a, Broadcast) for a in out):
            out += self._ask(now)
        return out

    def _reannounce(self, now: float) -> list[Action]:
        """Tell a node that is behind about the newest lineage (rate-limited)."""
        if now < self._next_announce:
            return []
        ann = self._announce
        if ann is None or (ann.epoch, ann.origin) != self._lineage:
            tok = self._token
            if tok is None or lineage_of(tok) != self._lineage or not tok.origin:
                return []
            ann = self._announce = Regenerated(
                epoch=tok.epoch, origin=tok.origin, phi=tok.phi, t=now
            )
        self._next_announce = now + self.config.regen_delay
        return [Broadcast(ann)]

    def _declare_dead(self, lin: Lineage, now: float) -> list[Action]:
        """Never accept ``lin`` or older again; drop such a token; report what we know."""
        if self._dead is None or lin > self._dead:
            self._dead = lin
        out: list[Action] = []
        if self._token is not None and lineage_of(self._token) <= lin:
            out += self._drop(f"lineage {lin} declared dead", now)
        self._quiet_until = None
        if self._round is None or self._round.lineage < lin:
            self._round = _Round(lin, now + self.config.regen_delay)
            out.append(Broadcast(self._snapshot(now)))
        return out

    def _snapshot(self, now: float) -> Snapshot:
        r = self._round
        assert r is not None
        d = self._dropped if self._dropped is not None else None
        if d is not None and lineage_of(d) != r.lineage:
            d = None
        return Snapshot(
            robot=self.robot,
            epoch=r.lineage[0],
            origin=r.lineage[1],
            entries=self.committed,
            held_seq=d.seq if d is not None else None,
            queue=list(d.queue) if d is not None else [],
            served=dict(d.served) if d is not None else {},
            waiting=self._req if self._wants else None,
            t=now,
        )

    def _maybe_regenerate(self, now: float) -> list[Action]:
        """Regenerate if this node is the candidate and every vote is in."""
        r = self._round
        if r is None or not self.config.regenerate or self._token is not None:
            return []
        # votes must be fresh (voters repeat every regen_delay): a node that was paused
        # must not act on the snapshots it buffered meanwhile
        horizon = now - 2 * self.config.regen_delay
        fresh = {name for name, snap in r.reports.items() if snap.t >= horizon}
        if min(self._live | {self.robot}) != self.robot or not self._live <= fresh:
            return []
        if not self._majority(fresh | {self.robot}):
            return []
        reports = {**r.reports, self.robot: self._snapshot(now)}
        phi, queue, served = merge(reports)
        epoch = max(self._lineage[0], r.lineage[0], *(s.epoch for s in reports.values())) + 1
        queue = [q for q in queue if q != self.robot and q in self._live]
        tok = Token(
            epoch=epoch,
            seq=0,
            phi=phi,
            queue=queue,
            holder=self.robot,
            t=now,
            served=served,
            origin=self.robot,
        )
        self._lineage, self._round, self._dropped = lineage_of(tok), None, None
        self._token, self._next_repeat = tok, None
        self._accepted.append(key_of(tok))
        self._settle_until = now + self.config.regen_delay
        self._announce = Regenerated(epoch=epoch, origin=self.robot, phi=phi, t=now)
        self._next_announce = now + self.config.regen_delay
        self.regenerated += 1
        self._merge_pending()
        self._fold(tok)
        self._believe(self.robot, key_of(tok))
        voters = ", ".join(sorted(reports))
        return [Log(f"regenerated {key_of(tok)} from {voters}"), Broadcast(self._announce)]

    def __repr__(self) -> str:
        tok = self._token
        extra = f" v={key_of(tok)} queue={tok.queue}" if tok is not None else ""
        return f"<TokenNode {self.robot} {self.state.value}{extra}>"
