"""The distributed token as a sans-IO state machine: one :class:`TokenNode` per robot.

Inputs are method calls (``want``, ``cancel``, ``release``, ``on_request``,
``on_handover``, ``on_ack``, ``on_no_reply``, ``on_peer_gone``, ``handle_timer``), each
with ``now`` (seconds on the shared clock); each returns a list of actions for the
binding: :class:`Broadcast` a request, :class:`SendHandover` as a query, :class:`Reply`
to the query being handled, :class:`Granted` (the local agent holds the token),
:class:`Passed`, :class:`Log`. :meth:`TokenNode.get_timer` says when to call
``handle_timer`` next, as in aioquic. Nothing here reads a clock, sleeps or does I/O.

Token versions. ``(epoch, seq)`` identifies one copy of the token. ``seq`` grows on every
release and on every new recipient the token is offered to, so each version is offered
to one recipient only; retries of an offer repeat the same version. A recipient's answer
is a function of the version (it remembers its decisions), so every copy and retry of an
offer gets the same answer. ``epoch`` changes only when a lost token is regenerated (a
later issue); a node refuses tokens older than the newest epoch it has seen.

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
holder and is served, unless the token dies with a crashed holder (regeneration is a
later issue). A recipient that never answers or dies costs at most ``retries + 1``
attempts of ``ack_timeout``; the token stays with the sender.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeAlias

from pydantic import TypeAdapter

from token_protocol._state import HOLDER_STATES, Event, State, StateError, check
from token_protocol.messages import (
    Handover,
    HandoverAck,
    Phi,
    Token,
    TokenRequest,
    Version,
    WireTrajectory,
)

__all__ = [
    "HOLDER_STATES",
    "Action",
    "Broadcast",
    "Granted",
    "Log",
    "Passed",
    "Reply",
    "SendHandover",
    "State",
    "StateError",
    "TokenConfig",
    "TokenNode",
    "compact",
]

_TRAJECTORY: TypeAdapter[list[list[float]]] = TypeAdapter(WireTrajectory)
_MEMORY = 32  # versions remembered for duplicate acks and late-ack detection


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
    """

    ack_timeout: float = 0.5
    retries: int = 2
    take_margin: float = 0.25
    request_repeat: float = 1.0
    keep: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.take_margin < self.ack_timeout:
            raise ValueError("TokenConfig: need 0 < take_margin < ack_timeout")
        if self.retries < 0 or self.request_repeat <= 0.0 or self.keep < 0.0:
            raise ValueError("TokenConfig: need retries >= 0, request_repeat > 0, keep >= 0")

    @property
    def take_window(self) -> float:
        """How long after ``sent_at`` a recipient may still accept: ``take_by - sent_at``."""
        return self.ack_timeout - self.take_margin


@dataclass(frozen=True)
class Broadcast:
    """Publish ``msg`` to every node (pub/sub)."""

    msg: TokenRequest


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
class Log:
    """Something worth a log line (give-ups, refusals, forks)."""

    text: str


Action: TypeAlias = Broadcast | SendHandover | Reply | Granted | Passed | Log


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


class TokenNode:
    """The token protocol of one robot (see the module docstring for the state table)."""

    def __init__(
        self,
        robot: str,
        config: TokenConfig | None = None,
        now: float = 0.0,
        genesis: bool = False,
        phi: Mapping[str, list[list[float]]] | None = None,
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
        self._newest_epoch = 0
        self._decided: tuple[Version, str] | None = None  # last refused version, reason
        self._accepted: deque[Version] = deque(maxlen=_MEMORY)
        self._given_up: deque[tuple[str, Version]] = deque(maxlen=_MEMORY)
        self.last_token: Token | None = None
        """The last token this node held or passed (for regeneration, a later issue)."""
        self.forks = 0
        """Late acks showing that a recipient we gave up on had taken the token."""
        if genesis:
            self._token = Token(epoch=0, seq=0, phi=dict(phi or {}), holder=robot, t=now)
            self._accepted.append(self._token.version)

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
        return self._newest_epoch

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must be called next (None: no timer)."""
        times = []
        if self._flight is not None:
            times.append(self._flight.deadline)
        if self._next_repeat is not None:
            times.append(self._next_repeat)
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

    def release(self, phi_update: Mapping[str, list[list[float]]], now: float) -> list[Action]:
        """The local agent is done: merge its own Φ entry, compact, serve the queue."""
        if self.state is not State.USING:
            raise StateError(f"{self.robot}: release() while {self.state.value}")
        others = sorted(set(phi_update) - {self.robot})
        if others:
            raise ValueError(f"{self.robot}: release() may only update its own Φ entry: {others}")
        return self._fire(Event.RELEASE, lambda: self._release(phi_update, now))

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
            robot=self.robot, epoch=self._newest_epoch, req_id=self._next_req, t=now
        )
        self._next_req += 1
        if self.state is State.IDLE:
            return self._grant(now)
        self._next_repeat = now + self.config.request_repeat
        return [Broadcast(self._req)]

    def _cancel(self) -> list[Action]:
        self._wants, self._req, self._next_repeat = False, None, None
        return []

    def _release(self, phi_update: Mapping[str, list[list[float]]], now: float) -> list[Action]:
        tok = self._held()
        phi = dict(tok.phi)
        if self.robot in phi_update:
            phi[self.robot] = _TRAJECTORY.validate_python(phi_update[self.robot])
        tok = tok.model_copy(update={"phi": phi, "seq": tok.seq + 1, "t": now})
        self._token = compact(tok, now, self.config.keep)
        self._using = False
        return self._serve(now)

    def _on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        if msg.robot == self.robot:
            return []
        self._suspects.discard(msg.robot)
        if not self.is_holder:
            old = self._pending.get(msg.robot)
            if old is None or msg.req_id > old.req_id:  # a newer want counts from now
                self._pending.pop(msg.robot, None)
                self._pending[msg.robot] = msg
            return []
        tok = self._held()
        if msg.robot in tok.queue or msg.req_id <= tok.served.get(msg.robot, -1):
            return []
        self._token = tok.model_copy(update={"queue": [*tok.queue, msg.robot]})
        return [] if self._using else self._serve(now)

    def _on_handover(self, msg: Handover, now: float) -> list[Action]:
        tok = msg.token
        v = tok.version

        def refuse(reason: str, remember: bool) -> list[Action]:
            if remember:
                self._decided = (v, reason)
            ack = HandoverAck(robot=self.robot, epoch=v[0], seq=v[1], accepted=False, reason=reason)
            return [Reply(ack), Log(f"refused {v} from {msg.sender}: {reason}")]

        if tok.holder != self.robot or msg.sender == self.robot:
            return refuse("misaddressed", remember=False)
        if tok.epoch < self._newest_epoch:
            return refuse("stale-epoch", remember=False)
        if v in self._accepted:
            dup = HandoverAck(
                robot=self.robot, epoch=v[0], seq=v[1], accepted=True, reason="duplicate"
            )
            return [Reply(dup)]
        if self._decided is not None and v <= self._decided[0]:
            same = v == self._decided[0]
            return refuse(self._decided[1] if same else "stale-seq", remember=False)
        if self._accepted and v < self._accepted[-1]:
            return refuse("stale-seq", remember=False)
        out: list[Action] = []
        f = self._flight
        if f is not None and tok.epoch == f.msg.token.epoch and v > f.msg.token.version:
            # the token came back before our recipient's ack: it must have accepted
            out += self._passed(f)
        if self._token is not None:
            return refuse("busy", remember=True)
        if now > msg.take_by:
            return refuse("expired", remember=True)
        self._accepted.append(v)
        self._newest_epoch = max(self._newest_epoch, tok.epoch)
        self._token = tok
        self._merge_pending()
        out.insert(0, Reply(HandoverAck(robot=self.robot, epoch=v[0], seq=v[1], accepted=True)))
        return out + (self._grant(now) if self._wants else self._serve(now))

    def _on_ack(self, msg: HandoverAck, now: float) -> list[Action]:
        v = (msg.epoch, msg.seq)
        f = self._flight
        if f is not None and msg.robot == f.recipient and v == f.msg.token.version:
            if not msg.accepted:
                return self._refused(f, msg.reason or "refused", now)
            return self._passed(f)
        if msg.accepted and (msg.robot, v) in self._given_up:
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
        self._pending.pop(robot, None)
        self._expired.pop(robot, None)
        self._suspects.add(robot)
        if self.is_holder:
            tok = self._held()
            if robot in tok.queue:
                queue = [r for r in tok.queue if r != robot]
                self._token = tok.model_copy(update={"queue": queue})
        f = self._flight
        if f is None or f.recipient != robot:
            return []
        f.exhausted = True
        if now >= f.deadline:
            return self._give_up(f, now)
        return [Log(f"{robot} gone: no more retries, token back at {f.deadline:.3f}")]

    def _on_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        f = self._flight
        if f is not None and now >= f.deadline:
            out += self._attempt_failed(f, now)
        if self._next_repeat is not None and now >= self._next_repeat and self._req is not None:
            self._req = self._req.model_copy(update={"t": now, "epoch": self._newest_epoch})
            self._next_repeat = now + self.config.request_repeat
            out.append(Broadcast(self._req))
        return out

    # -- helpers --------------------------------------------------------------------

    def _held(self) -> Token:
        if self._token is None:
            raise StateError(f"{self.robot}: no token here")
        return self._token

    def _grant(self, now: float) -> list[Action]:
        """Give the held token to the local agent (it is this node's turn)."""
        tok = self._held()
        served = dict(tok.served)
        if self._req is not None:
            served[self.robot] = self._req.req_id
        self._token = tok.model_copy(update={"served": served})
        self._using = True
        self._wants, self._req, self._next_repeat = False, None, None
        return [Granted(self._token)]

    def _serve(self, now: float) -> list[Action]:
        """Holder, not using: grant locally, hand to the queue head, or stay idle."""
        tok = self._held()
        if not tok.queue:
            return self._grant(now) if self._wants else []
        head, rest = tok.queue[0], tok.queue[1:]
        if self._wants:
            rest = [*rest, self.robot]
        offer = tok.model_copy(update={"seq": tok.seq + 1, "queue": rest, "holder": head, "t": now})
        self._token = offer
        return self._attempt(head, offer, 0, now)

    def _passed(self, f: _Flight) -> list[Action]:
        self._flight, self._token = None, None
        self.last_token = f.msg.token
        self._expired.pop(f.recipient, None)
        return [Passed(f.recipient, f.msg.token.seq)]

    def _attempt(self, recipient: str, token: Token, attempt: int, now: float) -> list[Action]:
        ho = Handover(
            token=token, sender=self.robot, sent_at=now, take_by=now + self.config.take_window
        )
        self._flight = _Flight(recipient, ho, attempt, now + self.config.ack_timeout)
        return [SendHandover(recipient, ho)]

    def _attempt_failed(self, f: _Flight, now: float) -> list[Action]:
        if not f.exhausted and f.attempt < self.config.retries:
            return self._attempt(f.recipient, f.msg.token, f.attempt + 1, now)
        f.exhausted = True
        return self._give_up(f, now) if now >= f.deadline else []

    def _give_up(self, f: _Flight, now: float) -> list[Action]:
        self._given_up.append((f.recipient, f.msg.token.version))
        self._suspects.add(f.recipient)
        self._expired.pop(f.recipient, None)
        text = f"gave up on {f.recipient} after {f.attempt + 1} attempt(s)"
        return [Log(text), *self._take_back(f, now)]

    def _refused(self, f: _Flight, reason: str, now: float) -> list[Action]:
        r = f.recipient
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

    def __repr__(self) -> str:
        tok = self._token
        extra = f" v={tok.version} queue={tok.queue}" if tok is not None else ""
        return f"<TokenNode {self.robot} {self.state.value}{extra}>"
