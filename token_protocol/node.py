"""The distributed token as a sans-IO state machine: one :class:`TokenNode` per robot.

The token is Paxos with a moving proposer (``docs/PROTOCOL.md``): the holder of ballot
``b`` is its only proposer; a commit is a proposal stored by a majority of the
acceptors; a handover is a proposal that also reserves the next holder's ballot, so the
recipient proposes at once under it; a lost token is recovered by an election (phase 1)
that takes the highest proposal a majority stored. A robot departs on a trajectory only
once the proposal carrying it is chosen.

Inputs are method calls, each with ``now`` (seconds on the fleet clock); each returns a
list of actions (:mod:`token_protocol.actions`). :meth:`TokenNode.get_timer` says when to
call ``handle_timer`` next, as in aioquic. Nothing here reads a clock, sleeps or does
I/O. Every input is checked against :data:`token_protocol._state.TRANSITIONS`.

Notation: ``b`` a ballot, ``s`` a sequence number, version ``(b, s)``; ``Q`` a quorum (a
majority of an acceptor set); Pmax the highest-version proposal among the promises.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from token_protocol._state import HOLDER_STATES, Event, State, StateError, check
from token_protocol.acceptor import Acceptor
from token_protocol.actions import (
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
    RosterApplied,
    Send,
    Store,
    TokenConfig,
    Withdrawn,
    compact,
    departure,
    ghost_key,
    ghost_owner,
    majority,
)
from token_protocol.token_messages import (
    ZERO,
    Accept,
    Accepted,
    Ballot,
    BroadcastMessage,
    DirectMessage,
    Handover,
    HandoverAck,
    Prepare,
    Promise,
    ReplyMessage,
    RosterChange,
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
    "RosterApplied",
    "Send",
    "State",
    "StateError",
    "Store",
    "TokenConfig",
    "TokenNode",
    "Withdrawn",
    "compact",
    "departure",
    "ghost_key",
    "ghost_owner",
]

Knots = list[list[float]]
ROSTER_MEMORY = 64
"""Applied roster changes remembered in the token (duplicates are ignored)."""


@dataclass
class _Proposal:
    """A proposal in flight (phase 2) and the acceptors' answers."""

    msg: Accept
    oks: set[str] = field(default_factory=set)
    nos: dict[str, Ballot] = field(default_factory=dict)
    resend: float = 0.0
    since: float = 0.0
    """When it was first sent."""
    change: RosterChange | None = None
    sent: set[str] = field(default_factory=set)
    widen_at: float | None = None
    """When the acceptors not asked yet get it (thrifty: first only a quorum is asked)."""

    @property
    def sets(self) -> list[list[str]]:
        tok = self.msg.token
        return [tok.acceptors] + ([self.msg.prior] if self.msg.prior != tok.acceptors else [])

    @property
    def everyone(self) -> list[str]:
        return sorted(set(self.msg.token.acceptors) | set(self.msg.prior))


@dataclass
class _Update:
    """The agent's own Φ entry, proposed, not yet chosen."""

    knots: Knots
    prev: Knots | None
    version: tuple[tuple[int, str, int], int]
    depart_by: float


@dataclass
class _Flight:
    """The handover in progress (its reservation is chosen)."""

    recipient: str
    msg: Handover
    attempt: int
    deadline: float


@dataclass
class _Election:
    """Phase 1 in progress."""

    ballot: Ballot
    promises: dict[str, Promise] = field(default_factory=dict)
    nos: dict[str, Ballot] = field(default_factory=dict)
    asked: set[str] = field(default_factory=set)
    resend: float = 0.0
    give_up: float = 0.0


def _same_stand(a: Knots, b: Knots) -> bool:
    """Both entries stand still at one same spot (one holds every place the other does)."""
    spots = {(k[1], k[2]) for k in a} | {(k[1], k[2]) for k in b}
    return len(spots) == 1


def _quorum(sets: Iterable[list[str]], have: set[str]) -> bool:
    return all(len(have & set(a)) >= majority(a) for a in sets)


def _hopeless(sets: Iterable[list[str]], against: set[str]) -> bool:
    return any(len(set(a) - against) < majority(a) for a in sets)


def _no_op(ch: RosterChange, tok: Token) -> bool:
    """The change would change nothing: an add of a member, a remove of a non-member
    (unless it says where the body of a robot Φ still reserves ended up)."""
    if ch.op == "add":
        return ch.robot in tok.members
    return ch.robot not in tok.members and (ch.at is None or ghost_key(ch.robot) not in tok.phi)


def _parked_at(phi: Mapping[str, Knots], change: RosterChange) -> dict[str, Knots]:
    """Φ after the removal of ``change.robot`` whose body, the operator says, ends up at
    ``change.at``: of its entry and its ghost (one it follows, the other it never took)
    only the one that ends there stays, as its entry. If both or neither end there, both
    stay: ``at`` only picks between what the protocol already reserves, it never
    invents a position."""
    r, g = change.robot, ghost_key(change.robot)
    x, y = change.at or (0.0, 0.0)
    ends = [k for k in (r, g) if k in phi and math.dist(phi[k][-1][1:], (x, y)) < 1e-3]
    if len(ends) != 1 or g not in phi:
        return dict(phi)
    out = {k: v for k, v in phi.items() if k not in (r, g)}
    out[r] = phi[ends[0]]
    return out


def _queued(tok: Token, robot: str, inc: int) -> Token:
    """``tok`` with ``robot`` (incarnation ``inc``) at the end of its queue; a new
    incarnation's requests start again from 0, so the old one's ``served`` goes."""
    served = tok.served
    if tok.incs.get(robot, inc) != inc and robot in served:
        served = {r: v for r, v in served.items() if r != robot}
    incs = {**tok.incs, robot: inc}
    return tok.model_copy(update={"queue": [*tok.queue, robot], "incs": incs, "served": served})


class TokenNode:
    """The token protocol of one robot (specification: ``docs/PROTOCOL.md``)."""

    def __init__(
        self,
        robot: str,
        config: TokenConfig | None = None,
        now: float = 0.0,
        genesis: bool = False,
        phi: Mapping[str, Knots] | None = None,
        *,
        peers: Iterable[str] = (),
        trajectory: Knots | None = None,
        roster: Iterable[str] = (),
        acceptors: Iterable[str] | None = None,
        stored: bytes | None = None,
        amnesiac: bool = False,
        inc: int | None = None,
        blank: bool = False,
    ) -> None:
        """``roster``: the fleet's members at genesis (every node should be given the
        same; the genesis node's is what counts); ``acceptors``: the acceptor set (default:
        the first ``config.acceptors`` members by name); ``trajectory``: the one this
        robot follows now (a journal's last departed trajectory, or its parked start);
        ``stored``: this robot's acceptor state from before a restart; ``amnesiac``: it had
        one and lost it (or may have: it recovers from a quorum, :meth:`amnesiac`); ``blank``:
        it has no state at all; ``inc``: its incarnation (default: one more than the
        stored one)."""
        self.robot = robot
        self.config = cfg = config if config is not None else TokenConfig()
        self.acceptor = Acceptor(robot, stored, amnesiac=amnesiac, blank=blank, sticky=cfg.sticky)
        members = sorted(set(roster) | {robot}) if genesis else sorted(set(roster))
        accs = list(acceptors) if acceptors is not None else members[: cfg.acceptors]
        stored_tok = self.acceptor.accepted.token if self.acceptor.accepted else None
        if not accs and stored_tok is not None:
            accs, members = list(stored_tok.acceptors), list(stored_tok.members)
        self.inc = inc if inc is not None else max(self.acceptor.inc + 1, int(now * 1000) + 1)
        self.acceptor.inc = self.inc
        self._members, self._acceptors = members, accs
        self._top: Ballot = ZERO
        self._held_top: Ballot = ZERO
        """The highest ballot known to be held (proposed under, beaconed, handed over):
        unlike ``_top``, not raised by Prepares of elections that may have failed."""
        self._epoch_seen = 0
        self._settling = 0
        self._retry_at: float | None = None
        self._saw_ballot(self.acceptor.promised)  # what this robot knew before a restart
        if self.acceptor.accepted is not None:
            self._saw_held(self.acceptor.accepted.token.ballot)
        self._token: Token | None = None
        self._chosen_here = False
        self._using = False
        self._wants = False
        self._req: TokenRequest | None = None
        self._next_req = 0
        self._next_repeat: float | None = None
        self._pending: dict[str, TokenRequest] = {}
        self._incs: dict[str, int] = {}
        self._prop: _Proposal | None = None
        self._update: _Update | None = None
        self._flight: _Flight | None = None
        self._election: _Election | None = None
        self._own: Knots | None = TRAJECTORY.validate_python(trajectory) if trajectory else None
        self._confirmed: dict[str, Knots] = {}
        self._changes: dict[str, RosterChange] = {}
        self._change_seen: dict[str, float] = {}  # when this node first saw each change
        self._dropped: list[str] = []  # changes this node dropped (the newest ROSTER_MEMORY)
        self._recovering = False  # won an election; its first proposal is not chosen yet
        self._passed_until: dict[str, float] = {}
        """Robots whose handover went unanswered, passed over in the queue until then."""
        self._unanswered: dict[str, int] = {}  # how often in a row (the back-off doubles)
        self.live: set[str] = set(peers) - {robot}
        self._holder: str | None = None
        self._heard = now
        self._suspect_since: float | None = None
        self._tries = 0
        self._next_beacon: float | None = None
        self._stale_log = -1.0
        self.last_token: Token | None = None
        self.regenerated = 0
        self.elections = 0
        self._probe: dict[str, Promise] | None = {} if self.acceptor.amnesiac else None
        """An amnesiac acceptor's probe answers so far (None: not recovering)."""
        self._probe_at: float | None = None
        self._boot: list[Action] = [Store(self.acceptor.dump())]
        if self._probe is not None:
            self._boot += self._send_probe(now)
        if genesis:
            b = Ballot(n=1, robot=robot, inc=self.inc)
            self._top = b
            tok = Token(ballot=b, seq=0, phi=dict(phi or {}), holder=robot, t=now,
                        members=members, acceptors=accs)  # fmt: skip
            self._token = tok
            self._next_beacon = now
            self._boot += self._propose(tok, None, now, prior=accs)

    # -- observation ----------------------------------------------------------------

    @property
    def state(self) -> State:
        """The node's current state."""
        if self._flight is not None:
            return State.HANDING_OVER
        if self._election is not None:
            return State.ELECTING
        if self._token is not None:
            if self._using:
                return State.USING
            return State.PROPOSING if self._prop is not None else State.IDLE
        return State.WAITING if self._wants else State.NONE

    @property
    def is_holder(self) -> bool:
        """True while this node proposes under its ballot (using, idle, proposing)."""
        return self.state in HOLDER_STATES

    @property
    def token(self) -> Token | None:
        """The token held (or in flight); else None."""
        return self._token

    @property
    def amnesiac(self) -> bool:
        """This robot's acceptor may have lost answered writes and has not yet recovered
        from a quorum (it answers no Prepare or Accept meanwhile)."""
        return self.acceptor.amnesiac

    @property
    def own(self) -> Knots | None:
        """The trajectory this robot follows (its last chosen-in-time commit)."""
        return self._own

    @property
    def verdict_pending(self) -> bool:
        """The agent's released entry waits for its verdict (chosen in time or not)."""
        return self._update is not None

    @property
    def newest_epoch(self) -> int:
        """The newest epoch this node knows of (its token's, or a beacon's)."""
        tok = self._token or self.last_token
        return max(tok.epoch if tok is not None else 0, self._epoch_seen)

    @property
    def lineage(self) -> tuple[int, str]:
        """``(epoch, origin)`` of the newest token this node knows."""
        tok = self._token or self.last_token
        return (tok.epoch, tok.origin) if tok is not None else (0, "")

    @property
    def top(self) -> Ballot:
        """The highest ballot this node has heard of."""
        return self._top

    @property
    def members(self) -> tuple[str, ...]:
        """The roster as this node knows it."""
        return tuple(self._members)

    @property
    def acceptors(self) -> tuple[str, ...]:
        """The acceptor set as this node knows it."""
        return tuple(self._acceptors)

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must be called next (None: no timer)."""
        repeat = self._next_repeat if self.state is State.WAITING else None
        times = [repeat, self._next_beacon, self._suspicion_due(), self._retry_at]
        times += [self._roster_due(), *self._change_expiries(), self._passed_over_until()]
        times.append(self._probe_at)
        if self._prop is not None:
            times += [self._prop.resend, self._prop.widen_at]
        if self._update is not None:
            times.append(self._update.depart_by)
        if self._flight is not None:
            times.append(self._flight.deadline)
        if self._election is not None:
            times += [self._election.resend, self._election.give_up]
        due = [t for t in times if t is not None]
        return min(due) if due else None

    # -- inputs ---------------------------------------------------------------------

    def boot(self) -> list[Action]:
        """The actions of construction (store the new incarnation; genesis proposes)."""
        out, self._boot = self._boot, []
        return out

    def want(self, now: float) -> list[Action]:
        """The local agent wants the token: grant at once if idle here, else ask for it."""
        return self._fire(Event.WANT, lambda: self._want(now))

    def cancel(self, now: float) -> list[Action]:
        """The local agent no longer wants the token."""
        if self.state is State.USING:
            raise StateError(f"{self.robot}: cancel() while using the token; release() it")
        return self._fire(Event.CANCEL, self._cancel)

    def release(
        self, phi_update: Mapping[str, Knots], now: float, *, depart_by: float | None = None
    ) -> list[Action]:
        """The local agent is done: propose its own Φ entry (if any) with the handover to
        the queue's head. The robot departs on the entry only on :class:`Committed`,
        which must come by ``depart_by`` (default: when the trajectory leaves its start)."""
        if self.state is not State.USING:
            raise StateError(f"{self.robot}: release() while {self.state.value}")
        others = sorted(set(phi_update) - {self.robot})
        if others:
            raise ValueError(f"{self.robot}: release() may only update its own Φ entry: {others}")
        return self._fire(Event.RELEASE, lambda: self._release(phi_update, now, depart_by))

    def on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        """A request seen on the bus."""
        return self._fire(Event.REQUEST, lambda: self._on_request(msg, now))

    def on_roster(self, msg: RosterChange, now: float) -> list[Action]:
        """An operator's roster change seen on the bus (the holder proposes it)."""
        return self._fire(Event.ROSTER, lambda: self._on_roster(msg, now))

    def on_query(self, msg: DirectMessage, now: float) -> list[Action]:
        """A query for this node (accept, prepare, handover). The first action is the
        :class:`Store` to do before answering (if the acceptor state changed), then the
        :class:`Reply` (absent if the node stays silent)."""
        if isinstance(msg, Handover):
            return self._fire(Event.HANDOVER, lambda: self._on_handover(msg, now))
        ans: Accepted | Promise | None
        if isinstance(msg, Accept):
            member = self.acceptor.is_member(msg.token.ballot.robot)
            ans, changed = self.acceptor.on_accept(msg, now)
            if member or (ans is not None and ans.ok):  # a removed robot's ballots don't count
                self._saw_ballot(msg.token.ballot)
            if ans is not None and ans.ok:
                self._saw_held(msg.token.ballot)
        else:
            member = self.acceptor.is_member(msg.ballot.robot)
            ans, changed = self.acceptor.on_prepare(msg, now)
            if member:
                self._saw_ballot(msg.ballot)
        out: list[Action] = [Store(self.acceptor.dump())] if changed else []
        return out + ([Reply(ans)] if ans is not None else [])

    def on_reply(self, sender: str, msg: ReplyMessage, now: float) -> list[Action]:
        """The answer of ``sender`` to one of this node's queries."""
        return self._fire(Event.REPLY, lambda: self._on_reply(sender, msg, now))

    def on_no_reply(self, recipient: str, msg: DirectMessage, now: float) -> list[Action]:
        """A query of this node got no answer in time (timeout, unreachable)."""
        return self._fire(Event.NO_REPLY, lambda: self._on_no_reply(recipient, msg, now))

    def on_peer_gone(self, robot: str, now: float) -> list[Action]:
        """Liveliness says ``robot`` vanished."""
        return self._fire(Event.PEER_GONE, lambda: self._on_peer_gone(robot, now))

    def on_peer_alive(self, robot: str, now: float) -> list[Action]:
        """Liveliness says ``robot`` is alive (also for every peer already alive at start)."""

        def alive() -> list[Action]:
            if robot != self.robot:
                self.live.add(robot)
            return []

        return self._fire(Event.PEER_ALIVE, alive)

    def on_token_seen(self, msg: TokenSeen, now: float) -> list[Action]:
        """A holder's beacon."""
        return self._fire(Event.TOKEN_SEEN, lambda: self._on_token_seen(msg, now))

    def on_committed(self, robot: str, knots: Knots, now: float) -> list[Action]:
        """``robot`` itself says it departed on ``knots`` (its trajectory publication): its
        ghost can go once Φ has exactly that entry."""

        def note() -> list[Action]:
            if robot != self.robot:
                self._confirmed[robot] = TRAJECTORY.validate_python(knots)
            return []

        return self._fire(Event.COMMITTED, note)

    def on_broadcast(self, msg: BroadcastMessage, now: float) -> list[Action]:
        """Any message from the broadcast channel, dispatched by type."""
        if isinstance(msg, TokenRequest):
            return self.on_request(msg, now)
        if isinstance(msg, TokenSeen):
            return self.on_token_seen(msg, now)
        if isinstance(msg, RosterChange):
            return self.on_roster(msg, now)
        raise TypeError(f"not a broadcast message: {type(msg).__name__}")

    def handle_timer(self, now: float) -> list[Action]:
        """Time has passed: repeats, retransmissions, withdrawals, elections, heartbeats."""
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
        self._req = TokenRequest(robot=self.robot, inc=self.inc, req_id=self._next_req, t=now,
                                 epoch=self.newest_epoch)  # fmt: skip
        self._next_req += 1
        if self.state is State.IDLE:
            tok = self._held()
            if tok.members and self.robot not in tok.members:
                return self._serve(now)  # no member any more: it hands the token over
            return self._grant(now)
        if self._token is not None or self._election is not None:
            return []  # served when the proposal, handover or election is settled
        return self._ask(now)

    def _ask(self, now: float) -> list[Action]:
        if not self._wants or self._req is None:
            return []
        if self._suspect_since is None and not self._holder_ok(now):
            self._suspect_since = now
        self._req = self._req.model_copy(update={"t": now, "epoch": self.newest_epoch})
        self._next_repeat = now + self.config.request_repeat
        return [Broadcast(self._req)]

    def _cancel(self) -> list[Action]:
        self._wants, self._req, self._next_repeat = False, None, None
        self._suspect_since = None
        return []

    def _release(
        self, phi_update: Mapping[str, Knots], now: float, depart_by: float | None
    ) -> list[Action]:
        tok = self._held()
        self._using = False
        phi = dict(tok.phi)
        update = None
        if self.robot in phi_update:
            knots = TRAJECTORY.validate_python(phi_update[self.robot])
            prev = self._own if self._own is not None else tok.phi.get(self.robot)
            phi[self.robot] = knots
            phi.pop(ghost_key(self.robot), None)
            if prev is not None and prev != knots and not _same_stand(prev, knots):
                phi[ghost_key(self.robot)] = prev  # followed if this one is not chosen in time
            if depart_by is None:
                depart_by = departure(knots)
            update = (knots, prev, depart_by if depart_by is not None else float("inf"))
        tok = compact(tok.model_copy(update={"phi": phi, "t": now}), now, self.config.keep)
        self._token = tok
        if update is None and not self._needs_proposal(tok, now):
            return self._serve(now)
        if update is not None:
            v = (tok.ballot.key, tok.seq + 1)  # the version _propose_next gives it
            self._update = _Update(update[0], update[1], v, update[2])
        return self._propose_next(now)

    def _on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        if msg.robot == self.robot:
            return []
        self._incs[msg.robot] = msg.inc
        tok = self._token
        if tok is None or not self.is_holder or self._prop is not None:
            # Not holding, or proposing: the proposal's token is fixed, and the one it
            # chooses replaces ours, so a request queued into ours now would be lost (and
            # served on its first repeat only, after ``request_repeat``). It waits here
            # and is merged (``_merge_pending``) when this node serves again, or stays
            # for nothing once the token left (its next holder heard it too).
            old = self._pending.get(msg.robot)
            if old is not None and msg.inc < old.inc:
                return []  # a delayed request of an incarnation that is gone
            if old is None or msg.req_id > old.req_id or msg.inc != old.inc:
                self._pending.pop(msg.robot, None)
                self._pending[msg.robot] = msg
            return []
        if msg.robot not in tok.members:
            return self._not_member(msg.robot, now)
        known = self._token_inc(msg.robot)
        if msg.inc < known:
            return []  # a delayed request of an incarnation that is gone
        served = tok.served.get(msg.robot, -1)
        if msg.robot in tok.queue or (msg.req_id <= served and msg.inc == known):
            return []
        self._token = _queued(tok, msg.robot, msg.inc)
        return self._serve(now) if self.state is State.IDLE else []

    def _on_roster(self, msg: RosterChange, now: float) -> list[Action]:
        tok = self._newest_known()
        if tok is not None and msg.change_id in tok.roster_done:
            return []
        if msg.change_id in self._changes:
            return []  # the operator repeats it until it hears the answer
        if msg.change_id in self._dropped:
            return []  # a late copy of a change this node dropped
        out: list[Action] = []
        for old in list(self._changes.values()):
            if old.robot != msg.robot:
                continue
            if old.t > msg.t:
                return []  # a newer change of this robot is pending: this one is superseded
            out += self._drop_change(old, f"superseded by {msg.op} {msg.robot}")
        self._changes[msg.change_id] = msg
        self._change_seen[msg.change_id] = now
        return out + (self._serve(now) if self.state is State.IDLE else [])

    def _drop_change(self, ch: RosterChange, why: str) -> list[Action]:
        """Forget a pending change; the holder (its state chosen) tells the operator."""
        self._changes.pop(ch.change_id, None)
        self._change_seen.pop(ch.change_id, None)
        self._dropped = [*self._dropped, ch.change_id][-ROSTER_MEMORY:]
        out: list[Action] = [Log(f"roster change {ch.op} {ch.robot} dropped: {why}")]
        if self._token is not None and self._chosen_here:
            tok = self._token
            out.append(RosterApplied(ch, tuple(tok.members), tuple(tok.acceptors), refused=why))
        return out

    def _settle_changes(self, tok: Token, now: float) -> list[Action]:
        """Drop the pending changes that are done, expired (not applied within
        ``roster_ttl`` of being seen) or, with this holder's state chosen, that would
        change nothing (an add of a member, a remove of a non-member: refused)."""
        out: list[Action] = []
        for ch in list(self._changes.values()):
            if ch.change_id in tok.roster_done:
                self._changes.pop(ch.change_id, None)
                self._change_seen.pop(ch.change_id, None)
            elif now - self._change_seen.get(ch.change_id, now) > self.config.roster_ttl:
                why = f"not applied within {self.config.roster_ttl:g} s"
                out += self._drop_change(ch, why)
            elif self._chosen_here and _no_op(ch, tok):
                why = f"{ch.robot} is {'already' if ch.op == 'add' else 'not'} a member"
                out += self._drop_change(ch, why)
        return out

    def _on_handover(self, msg: Handover, now: float) -> list[Action]:
        tok = msg.token
        b = tok.ballot

        def answer(ok: bool, reason: str | None = None) -> Reply:
            return Reply(HandoverAck(robot=self.robot, ballot=b, seq=tok.seq, accepted=ok,
                                     reason=reason))  # fmt: skip

        if tok.holder != self.robot or b.robot != self.robot:
            return [answer(False, "misaddressed")]
        if b.inc != self.inc:
            return [answer(False, "stale-incarnation")]
        mine = self._token
        if mine is not None and mine.ballot == b:
            return [answer(True, "duplicate")]
        if b.key < self._held_top.key or (mine is not None and b.key < mine.ballot.key):
            # a newer ballot is held (a failed election's ballot does not count: taking
            # the token under b is safe either way, acceptors that promised more refuse)
            self._saw_ballot(b)
            return [answer(False, "stale-ballot"), Log(f"refused {b.key} from {msg.sender}: stale")]
        out: list[Action] = [answer(True)]
        if self._token is not None or self._election is not None:
            out += self._drop(f"{msg.sender} hands over the newer ballot {b.key}", now, ask=False)
        self._saw_ballot(b)
        self._saw_held(b)
        self._token, self._chosen_here = tok, True
        self._believe(self.robot, now)
        self._merge_pending()
        out.append(Broadcast(self._beacon(now)))
        self._next_beacon = now + self.config.heartbeat
        return out + self._serve(now)

    def _on_reply(self, sender: str, msg: ReplyMessage, now: float) -> list[Action]:
        if isinstance(msg, Accepted):
            return self._on_accepted(sender, msg, now)
        if isinstance(msg, Promise):
            return self._on_promise(sender, msg, now)
        return self._on_ack(msg, now)

    def _on_accepted(self, sender: str, msg: Accepted, now: float) -> list[Action]:
        self._saw_ballot(msg.promised)
        p = self._prop
        if p is None or (msg.ballot, msg.seq) != (p.msg.token.ballot, p.msg.token.seq):
            return []
        if msg.ok:
            p.oks.add(sender)
            p.nos.pop(sender, None)
            if _quorum(p.sets, p.oks):
                return self._chosen(p, now)
            return []
        p.nos[sender] = msg.promised
        if _hopeless(p.sets, set(p.nos)):
            top = max(p.nos.values(), key=lambda b: b.key)
            return self._drop(f"superseded: acceptors promised {top.key}", now)
        return self._widen(p, now)  # a quorum now needs the acceptors not asked yet

    def _on_promise(self, sender: str, msg: Promise, now: float) -> list[Action]:
        self._saw_ballot(msg.promised)
        if msg.ballot.n == 0:
            return self._on_probe(sender, msg, now)
        e = self._election
        if e is None or msg.ballot != e.ballot:
            return []
        if msg.accepted is not None:
            self._saw_ballot(msg.accepted.token.ballot)
            self._saw_held(msg.accepted.token.ballot)
            if msg.accepted.next is not None:
                self._saw_ballot(msg.accepted.next)
        if not msg.ok:
            e.nos[sender] = msg.promised
            return self._election_progress(e, now)
        e.promises[sender] = msg
        e.nos.pop(sender, None)
        return self._election_progress(e, now)

    def _on_ack(self, msg: HandoverAck, now: float) -> list[Action]:
        f = self._flight
        if f is None or msg.robot != f.recipient or msg.ballot != f.msg.token.ballot:
            return []
        if msg.accepted:
            return self._passed(f, now)
        if msg.reason == "stale-ballot":
            self._flight = None
            return self._drop(f"{f.recipient} knows a newer ballot", now)
        return [Log(f"{f.recipient} refused the handover: {msg.reason}"),
                *self._settle_by_election(f, now)]  # fmt: skip

    def _on_no_reply(self, recipient: str, msg: DirectMessage, now: float) -> list[Action]:
        f = self._flight
        if isinstance(msg, Handover) and f is not None and f.msg == msg:
            return self._retry_handover(f, now)
        return []  # accepts and prepares are resent by the timer

    def _on_peer_gone(self, robot: str, now: float) -> list[Action]:
        if robot == self.robot:
            return []
        self.live.discard(robot)
        self._pending.pop(robot, None)
        out: list[Action] = []
        p = self._prop
        if p is not None and robot in p.sent and robot not in p.oks:
            out += self._widen(p, now)
        f = self._flight
        if f is not None and f.recipient == robot:
            out += [Log(f"{robot} gone during the handover"), *self._settle_by_election(f, now)]
        if robot == self._holder and self._suspect_since is None and self.state is State.WAITING:
            self._suspect_since = now
        return out

    def _on_token_seen(self, msg: TokenSeen, now: float) -> list[Action]:
        if msg.holder == self.robot or self._removed(msg.holder, msg.ballot):
            return []
        self._saw_ballot(msg.ballot)
        self._saw_held(msg.ballot)
        self._epoch_seen = max(self._epoch_seen, msg.epoch)
        self.acceptor.holder_seen(msg.ballot, now)
        f = self._flight
        if f is not None and msg.holder == f.recipient and msg.ballot == f.msg.token.ballot:
            return self._passed(f, now)  # the beacon says what the ack would have said
        mine = self._token.ballot if self._token is not None and self._flight is None else None
        e = self._election
        if mine is not None and msg.ballot.key > mine.key:
            return self._drop(f"{msg.holder} holds the newer ballot {msg.ballot.key}", now)
        if msg.ballot.key >= self._top.key:
            self._settling, self._retry_at = 0, None  # someone holds the newest ballot
        if e is not None and msg.ballot.key > e.ballot.key:
            self._believe(msg.holder, now)
            self._election = None
            return [
                Log(f"election {e.ballot.key} abandoned: {msg.holder} holds the token")
            ] + self._ask(now)
        if mine is None and (self._holder is None or msg.ballot.key >= self._top.key):
            self._believe(msg.holder, now)
            if msg.acceptors:
                self._acceptors = list(msg.acceptors)
        return []

    def _on_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        u = self._update
        if u is not None and now >= u.depart_by:
            out += self._withdraw("not chosen before departure", now)
        p = self._prop
        if p is not None and now >= p.resend:
            out += self._send_accept(p, now, only_silent=True)
        elif p is not None and p.widen_at is not None and now >= p.widen_at:
            out += self._widen(p, now)
        f = self._flight
        if f is not None and now >= f.deadline:
            out += self._retry_handover(f, now)
        e = self._election
        if e is not None:
            if now >= e.give_up:
                out += self._election_failed(e, "no majority answered", now)
            elif now >= e.resend:
                out += self._send_prepare(e, now)
        if self._next_repeat is not None and now >= self._next_repeat:
            if self.state is State.WAITING:
                out += self._ask(now)
            else:
                self._next_repeat = None
        if self._next_beacon is not None and now >= self._next_beacon:
            if self._token is not None and self._flight is None:
                self._next_beacon = now + self.config.heartbeat
                if not self._stuck(now):
                    self.acceptor.holder_seen(self._token.ballot, now)
                    out.append(Broadcast(self._beacon(now)))
            else:
                self._next_beacon = None
        if self._retry_at is not None and now >= self._retry_at:
            self._retry_at = None
            if self.state is State.NONE:
                out += self._elect(now)
        for cid, seen in list(self._change_seen.items()):
            ch = self._changes.get(cid)
            if ch is None:
                self._change_seen.pop(cid)
            elif now - seen > self.config.roster_ttl and self._token is None:
                out += self._drop_change(ch, f"not applied within {self.config.roster_ttl:g} s")
        due = self._passed_over_until()
        if due is not None and now >= due:
            for r in [r for r, until in self._passed_until.items() if until <= now]:
                del self._passed_until[r]  # due again
            out += self._serve(now)
        due = self._roster_due()
        if due is not None and now >= due:
            out += [Log("a roster change waits and no holder is heard of"), *self._elect(now)]
        if self._probe_at is not None and now >= self._probe_at:
            out += self._send_probe(now)
        due = self._suspicion_due()
        if due is not None and now >= due and self.state is State.WAITING:
            if self._holder_ok(now):
                self._suspect_since = None  # news came meanwhile
            elif self._suspect_since is None:
                self._suspect_since = now
            else:
                out += self._elect(now)
        return out

    # -- proposing -------------------------------------------------------------------

    def _needs_proposal(self, tok: Token, now: float) -> bool:
        if tok.members and self.robot not in tok.members and self._successor(tok) is not None:
            return True  # a removed holder hands its token to a member
        return bool(self._ready(tok.queue, now)) or self._change_for(tok) is not None

    def _ready(self, queue: list[str], now: float) -> list[str]:
        """The queued robots not passed over now (their last handover went unanswered:
        a slow or dying member waits its back-off, the others go first)."""
        return [r for r in queue if self._passed_until.get(r, now) <= now]

    def _passed_over_until(self) -> float | None:
        """When a robot passed over in an idle holder's queue is due again."""
        tok = self._token
        if self.state is not State.IDLE or tok is None:
            return None
        due = [self._passed_until[r] for r in tok.queue if r in self._passed_until]
        return min(due) if due else None

    def _successor(self, tok: Token) -> str | None:
        """Whom a holder that is no member (any more) hands the token to: the queue's
        head, else the first live member by name, else the first member."""
        members = [m for m in tok.members if m != self.robot]
        queue = [r for r in tok.queue if r in members]
        live = [m for m in members if m in self.live]
        pick = queue or live or members
        return pick[0] if pick else None

    def _propose_next(self, now: float) -> list[Action]:
        """Propose the held token: the head of the queue gets the next ballot; one roster
        change (or acceptor top-up) rides along if the state is chosen in this ballot."""
        tok = self._with_confirmations(self._held())
        change = self._change_for(tok)
        prior = list(tok.acceptors)
        if change is not None:
            tok = self._apply(tok, change)
        nxt = None
        queue = [r for r in tok.queue if r in tok.members and r != self.robot]
        if not queue and tok.members and self.robot not in tok.members:
            queue = [r for r in [self._successor(tok)] if r is not None]  # removed: hand over
        ready = self._ready(queue, now)
        if ready:
            head = ready[0]  # if we want it again, we ask the next holder
            queue = [r for r in queue if r != head]
            nxt = Ballot(n=max(self._top.n, tok.ballot.n) + 1, robot=head,
                         inc=self._incs.get(head, self._token_inc(head)))  # fmt: skip
        tok = tok.model_copy(update={"queue": queue, "seq": tok.seq + 1, "t": now})
        self._token = tok
        out = self._propose(tok, nxt, now, prior=prior)
        if self._prop is not None:
            self._prop.change = change if isinstance(change, RosterChange) else None
        return out

    def _propose(
        self, tok: Token, nxt: Ballot | None, now: float, *, prior: list[str]
    ) -> list[Action]:
        p = _Proposal(Accept(token=tok, next=nxt, prior=prior), since=now)
        self._prop = p
        if nxt is not None:
            self._saw_ballot(nxt)
        return self._send_accept(p, now, only_silent=False)

    def _send_accept(self, p: _Proposal, now: float, *, only_silent: bool) -> list[Action]:
        p.resend = now + self.config.ack_timeout
        targets = p.everyone
        if only_silent:
            targets = [a for a in targets if a not in p.oks and a not in p.nos]
            p.widen_at = None
        else:
            targets = self._thrifty(p)
            p.widen_at = now + self.config.widen if len(targets) < len(p.everyone) else None
        return self._accept_to(p, targets, now)

    def _thrifty(self, p: _Proposal) -> list[str]:
        """Just enough acceptors for a quorum of every set: this robot's own first, then
        the live ones, in an order that turns with the sequence number (so every acceptor
        stores about as many proposals)."""
        every = p.everyone
        if self.config.widen <= 0.0:
            return every
        others = [a for a in every if a != self.robot]
        k = p.msg.token.seq % len(others) if others else 0
        turned = others[k:] + others[:k]
        order = [a for a in turned if a in self.live] + [a for a in turned if a not in self.live]
        chosen = {self.robot} & set(every)
        for a in order:
            if _quorum(p.sets, chosen):
                break
            chosen.add(a)
        return sorted(chosen)

    def _widen(self, p: _Proposal, now: float) -> list[Action]:
        """Ask the acceptors not asked yet (no quorum came from the first ones)."""
        p.widen_at = None
        rest = [a for a in p.everyone if a not in p.sent]
        return self._accept_to(p, rest, now) if rest else []

    def _accept_to(self, p: _Proposal, targets: list[str], now: float) -> list[Action]:
        p.sent.update(targets)
        out: list[Action] = [Send(a, p.msg) for a in targets if a != self.robot]
        if self.robot in targets:  # our own acceptor answers at once
            ans, changed = self.acceptor.on_accept(p.msg, now)
            if changed:  # stored while the queries travel, before anything acts on its vote
                out.append(Store(self.acceptor.dump()))
            if ans is not None:
                out += self._on_accepted(self.robot, ans, now)
        return out

    def _chosen(self, p: _Proposal, now: float) -> list[Action]:
        """A majority stored ``p``: commit, apply, hand over or serve."""
        self._prop = None
        tok = p.msg.token
        self._token = tok
        self._chosen_here = True
        self._members, self._acceptors = list(tok.members), list(tok.acceptors)
        out: list[Action] = []
        u = self._update
        if u is not None and u.version == tok.version:
            if now <= u.depart_by:
                self._update = None
                self._own = u.knots
                out.append(Committed(self.robot, tok.epoch, tok.seq))
            else:  # chosen, but we learn it too late to leave on time: stay (Φ has the ghost)
                out += self._withdraw("chosen after its departure time", now)
        if p.change is not None:
            out.append(RosterApplied(p.change, tuple(tok.members), tuple(tok.acceptors)))
            self._changes.pop(p.change.change_id, None)
            self._change_seen.pop(p.change.change_id, None)
        for cid in [c for c in self._changes if c in tok.roster_done]:
            ch = self._changes.pop(cid)
            self._change_seen.pop(cid, None)
            if self._recovering:  # an election found it stored: in force now, say so
                out.append(RosterApplied(ch, tuple(tok.members), tuple(tok.acceptors)))
        self._recovering = False
        if p.msg.next is None:
            return out + self._serve(now)
        out += self._settle_changes(tok, now)  # refusals too, before the token leaves
        nxt = p.msg.next
        given = tok.model_copy(update={"ballot": nxt, "holder": nxt.robot})
        ho = Handover(token=given, sender=self.robot, sent_at=now)
        self._flight = _Flight(nxt.robot, ho, 0, now + self.config.ack_timeout)
        self._believe(nxt.robot, now)
        return [*out, Send(nxt.robot, ho)]

    def _serve(self, now: float) -> list[Action]:
        """Holder, not using, state chosen: grant locally, propose the next handover or a
        roster change, or stay idle."""
        if self._token is None or self._prop is not None or self._flight is not None or self._using:
            return []
        self._merge_pending()
        tok = self._held()
        out = self._settle_changes(tok, now)
        member = self.robot in tok.members or not tok.members
        if self._wants and member and self._change_for(tok) is None:
            return out + self._grant(now)
        if self._needs_proposal(tok, now):
            return out + self._propose_next(now)
        return out

    def _grant(self, now: float) -> list[Action]:
        tok = self._with_confirmations(self._held())
        if self._own is not None and tok.phi.get(self.robot) != self._own:
            phi = dict(tok.phi)  # we know better what we follow (an update not chosen in time)
            phi[self.robot] = self._own
            phi.pop(ghost_key(self.robot), None)
            tok = tok.model_copy(update={"phi": phi})
        served = dict(tok.served)
        if self._req is not None:
            served[self.robot] = self._req.req_id
        incs = {**tok.incs, self.robot: self.inc}
        self._token = tok.model_copy(update={"served": served, "incs": incs})
        self._using = True
        self._wants, self._req, self._next_repeat = False, None, None
        self._suspect_since = None
        return [Granted(self._token)]

    def _passed(self, f: _Flight, now: float) -> list[Action]:
        self._unanswered.pop(f.recipient, None)
        self._passed_until.pop(f.recipient, None)
        self._flight = None
        self.last_token, self._token = f.msg.token, None
        self._chosen_here = False
        out: list[Action] = [Passed(f.recipient, f.msg.token.seq)]
        if self._wants:
            self._suspect_since = None
            out += self._ask(now)
        return out

    def _retry_handover(self, f: _Flight, now: float) -> list[Action]:
        if f.attempt < self.config.retries:
            ho = f.msg.model_copy(update={"sent_at": now})
            self._flight = _Flight(f.recipient, ho, f.attempt + 1, now + self.config.ack_timeout)
            return [Send(f.recipient, ho)]
        n = self._unanswered[f.recipient] = self._unanswered.get(f.recipient, 0) + 1
        self._passed_until[f.recipient] = now + min(60.0, 5.0 * 2 ** (n - 1))  # passed over
        return [Log(f"no answer from {f.recipient}"), *self._settle_by_election(f, now)]

    def _settle_by_election(self, f: _Flight, now: float) -> list[Action]:
        """The offer got no verdict: never take the token back; let a quorum decide."""
        self._flight = None
        self.last_token, self._token = f.msg.token, None
        self._chosen_here = False
        self._settling = 3  # elections it will try itself if nobody else takes over
        return self._elect(now)

    def _withdraw(self, reason: str, now: float) -> list[Action]:
        u = self._update
        if u is None:
            return []
        self._update = None
        tok = self._token or self.last_token
        epoch, seq = (tok.epoch, tok.seq) if tok is not None else (0, 0)
        return [Withdrawn(self.robot, epoch, seq, u.prev, reason)]

    def _drop(self, reason: str, now: float, *, ask: bool = True) -> list[Action]:
        """Superseded: give up the token, the proposal, the handover or the election."""
        tok = self._token
        out: list[Action] = [Log(f"yielding: {reason}")]
        if tok is not None:
            self.last_token = tok
        if self._using:
            self._using, self._wants = False, True
            if self._req is None:
                self._req = TokenRequest(robot=self.robot, inc=self.inc, req_id=self._next_req,
                                         t=now)  # fmt: skip
                self._next_req += 1
            out.append(Revoked(tok.epoch if tok else 0, tok.seq if tok else 0, reason))
        out += self._withdraw(reason, now)
        self._token = None
        self._prop = self._flight = self._election = None
        self._chosen_here = False
        self._next_beacon = None
        self._suspect_since = None
        self._tries = 0
        return out + (self._ask(now) if ask else [])

    # -- elections --------------------------------------------------------------------

    def _elect(self, now: float) -> list[Action]:
        if not self._acceptors:  # never saw a token nor a beacon: nobody to ask yet
            self._suspect_since, self._tries = now, self._tries + 1
            return [Log("no acceptor set known yet: waiting for a beacon")] + self._ask(now)
        self._next_repeat = None
        b = Ballot(n=self._top.n + 1, robot=self.robot, inc=self.inc)
        self._saw_ballot(b)
        self.elections += 1
        e = _Election(b, give_up=now + 4 * self.config.ack_timeout)
        self._election = e
        return [Log(f"election {b.key}")] + self._send_prepare(e, now)

    def _config_sets(self, e: _Election) -> list[list[str]]:
        """The acceptor sets whose majorities the election needs: the one this node knows
        and those of the highest proposal among the promises."""
        sets = [list(self._acceptors)]
        best = self._pmax(e)
        if best is not None:
            for s in (best.token.acceptors, best.prior):
                if s and s not in sets:
                    sets.append(list(s))
        return sets

    def _pmax(self, e: _Election) -> Accept | None:
        accs = [p.accepted for p in e.promises.values() if p.accepted is not None]
        return max(accs, key=lambda a: a.token.version) if accs else None

    def _send_prepare(self, e: _Election, now: float, *, only_new: bool = False) -> list[Action]:
        e.resend = now + self.config.ack_timeout
        msg = Prepare(ballot=e.ballot, t=now)
        targets = sorted(
            {a for s in self._config_sets(e) for a in s} - set(e.promises) - set(e.nos)
        )
        if only_new:
            targets = [a for a in targets if a not in e.asked]
        e.asked.update(targets)
        out: list[Action] = [Send(a, msg) for a in targets if a != self.robot]
        if self.robot in targets:
            ans, changed = self.acceptor.on_prepare(msg, now)
            if changed:
                out.insert(0, Store(self.acceptor.dump()))
            if ans is not None:
                out += self._on_promise(self.robot, ans, now)
        return out

    def _election_progress(self, e: _Election, now: float) -> list[Action]:
        sets = self._config_sets(e)
        if _quorum(sets, set(e.promises)):
            return self._elected(e, now)
        if _hopeless(sets, set(e.nos)):
            return self._election_failed(e, "refused by a majority", now)
        missing = {a for s in sets for a in s} - e.asked
        return self._send_prepare(e, now, only_new=True) if missing else []

    def _election_failed(self, e: _Election, why: str, now: float) -> list[Action]:
        self._election = None
        self._tries += 1
        self._suspect_since = now
        top = max(e.nos.values(), key=lambda b: b.key, default=None)
        if top is not None:
            self._saw_ballot(top)
        out: list[Action] = [Log(f"election {e.ballot.key} failed: {why}")]
        if self._settling > 0 and not self._wants:  # the sender of an unsettled offer
            self._settling -= 1
            self._retry_at = now + self.config.regen_delay * 2**self._tries
            return out
        return out + self._ask(now)

    def _elected(self, e: _Election, now: float) -> list[Action]:
        best = self._pmax(e)
        self._election = None
        self._tries = 0
        self._suspect_since = None
        self._settling, self._retry_at = 0, None
        self.regenerated += 1
        if best is not None:
            base = best.token
            epoch = base.epoch + 1
        else:
            members = sorted(set(self._members) | set(self._acceptors))
            base = Token(ballot=e.ballot, seq=0, phi={}, holder=self.robot, t=now,
                         members=members, acceptors=list(self._acceptors))  # fmt: skip
            epoch = 1
        queue = [r for r in base.queue if r != self.robot]
        tok = base.model_copy(update={"ballot": e.ballot, "holder": self.robot, "epoch": epoch,
                                      "origin": self.robot, "queue": queue, "t": now})  # fmt: skip
        self._token, self._chosen_here = tok, False
        self._recovering = True
        self._members, self._acceptors = list(tok.members), list(tok.acceptors)
        self._believe(self.robot, now)
        self._merge_pending()
        self._next_beacon = now + self.config.heartbeat
        out: list[Action] = [Recreated(epoch, self.robot), Broadcast(self._beacon(now))]
        return out + self._first_proposal(now)

    def _first_proposal(self, now: float) -> list[Action]:
        """After an election: propose the recovered state under the new ballot at once, so
        that it is chosen (and the roster may change) before anything else."""
        tok = self._with_confirmations(self._held())
        if self._own is not None:
            phi = dict(tok.phi)
            if phi.get(self.robot) != self._own:
                phi[self.robot] = self._own
                phi.pop(ghost_key(self.robot), None)
            tok = tok.model_copy(update={"phi": phi})
        tok = tok.model_copy(update={"seq": tok.seq + 1})
        self._token = tok
        return self._propose(tok, None, now, prior=list(tok.acceptors))

    def _suspicion_due(self) -> float | None:
        """When a waiting node re-checks the holder: when the watchdog would expire, or,
        once it suspects the holder, when its rank's back-off ends and it elects."""
        if self.state is not State.WAITING:
            return None
        if self._suspect_since is None:
            return self._heard + self.config.watchdog
        rank = self._rank()
        back = min(2**self._tries, 8)
        return self._suspect_since + self.config.regen_delay * (1 + rank) * back

    def _stuck(self, now: float) -> bool:
        """The holder's proposal has found no quorum for ``query_timeout`` s: its
        heartbeats pause (a slow or dying holder must not keep the others waiting for it;
        if it is only slow, its proposal is chosen and they resume). Not at genesis,
        while the fleet's agents start."""
        p = self._prop
        if p is None or now - p.since <= self.config.query_timeout:
            return False
        tok = p.msg.token
        return not (tok.epoch == 0 and tok.seq == 0)

    def _roster_due(self) -> float | None:
        """When a node that neither holds nor wants the token elects because an
        operator's roster change waits and no holder was heard of for ``watchdog`` s (the
        holder died while nobody wanted the token: someone must apply the change)."""
        if self.state is not State.NONE or not self._changes or self._retry_at is not None:
            return None
        since = self._heard
        if self._suspect_since is not None:
            since = max(since, self._suspect_since)
        back = self.config.regen_delay * (1 + self._rank()) * min(2**self._tries, 8)
        return since + self.config.watchdog + back

    def _change_expiries(self) -> list[float]:
        ttl = self.config.roster_ttl
        return [t + ttl + 1e-6 for t in self._change_seen.values()] if self._token is None else []

    def _rank(self) -> int:
        holder = self._holder
        cands = sorted((self.live | {self.robot}) - ({holder} if holder else set()))
        return cands.index(self.robot) if self.robot in cands else len(cands)

    def _holder_ok(self, now: float) -> bool:
        h = self._holder
        if h is None:  # never heard of one: a grace period from start
            return now < self._heard + self.config.watchdog  # as _suspicion_due computes it
        if h == self.robot:
            return self._token is not None
        return h in self.live and now < self._heard + self.config.watchdog

    # -- recovery of an amnesiac acceptor ----------------------------------------------

    def _send_probe(self, now: float) -> list[Action]:
        """Ask the other acceptors what they hold (a Prepare of ballot 0: all refuse it)."""
        if self._probe is None:
            self._probe_at = None
            return []
        self._probe_at = now + self.config.ack_timeout
        msg = Prepare(ballot=Ballot(n=0, robot=self.robot, inc=self.inc), t=now)
        return [Send(a, msg) for a in self._acceptors if a != self.robot and a not in self._probe]

    def _on_probe(self, sender: str, msg: Promise, now: float) -> list[Action]:
        """A probe answer: recover once a quorum of the others (without this robot, whose
        memory is in doubt) has said what it holds. Blank acceptors, this one included,
        count only while every other answer shows a fleet that has chosen nothing beyond
        its genesis proposal (a fleet's first start, when every robot is blank)."""
        got = self._probe
        if got is None or msg.ballot.robot != self.robot or msg.ballot.inc != self.inc:
            return []
        if msg.accepted is not None:
            self._saw_ballot(msg.accepted.token.ballot)
        got[sender] = msg
        good = {a: m for a, m in got.items() if m.reason == "probe"}
        fresh = all(m.accepted is None or m.accepted.token.seq == 0 for m in good.values())
        if fresh:
            good |= {a: m for a, m in got.items() if m.reason == "blank"}
        accs = [m.accepted for m in good.values() if m.accepted is not None]
        newest = max(accs, key=lambda a: a.token.version) if accs else None
        sets = [list(self._acceptors)]
        if newest is not None:
            sets += [list(s) for s in (newest.token.acceptors, newest.prior) if s]
        counted = set(good) - {self.robot}
        if fresh and self.acceptor.blank:  # nothing to forget in a fleet that chose nothing
            counted.add(self.robot)
        if not all(len(counted & set(a)) >= majority(a) for a in sets):
            return []
        floor = max((m.promised for m in good.values()), key=lambda b: b.key)
        self._probe, self._probe_at = None, None
        self.acceptor.recover(floor, newest)
        self._saw_ballot(floor)
        if newest is not None and not self._members:
            tok = newest.token
            self._members, self._acceptors = list(tok.members), list(tok.acceptors)
        why = f"recovered from {','.join(sorted(good))}: floor {floor.key}"
        return [Store(self.acceptor.dump()), Log(why)]

    # -- helpers --------------------------------------------------------------------

    def _held(self) -> Token:
        if self._token is None:
            raise StateError(f"{self.robot}: no token here")
        return self._token

    def _believe(self, holder: str, now: float) -> None:
        self._holder, self._heard = holder, now
        if holder != self.robot:
            self._suspect_since = None
            self._tries = 0

    def _saw_ballot(self, b: Ballot) -> None:
        if b.key > self._top.key:
            self._top = b

    def _saw_held(self, b: Ballot) -> None:
        if b.key > self._held_top.key:
            self._held_top = b

    def _beacon(self, now: float) -> TokenSeen:
        tok = self._held()
        return TokenSeen(holder=self.robot, ballot=tok.ballot, seq=tok.seq, epoch=tok.epoch, t=now,
                         acceptors=list(tok.acceptors))  # fmt: skip

    def _token_inc(self, robot: str) -> int:
        tok = self._token
        inc = tok.incs.get(robot) if tok is not None else None
        return inc if inc is not None else self._incs.get(robot, 0)

    def _newest_known(self) -> Token | None:
        """The highest-version token this node knows (held, last held, or stored)."""
        toks = [t for t in (self._token, self.last_token) if t is not None]
        if self.acceptor.accepted is not None:
            toks.append(self.acceptor.accepted.token)
        return max(toks, key=lambda t: t.version) if toks else None

    def _removed(self, robot: str, ballot: Ballot) -> bool:
        """``robot`` is not on the roster of a token at least as new as ``ballot``: what
        it says under that ballot is ignored (a removed robot loses its rights at once)."""
        tok = self._newest_known()
        if tok is None or not tok.members or robot in tok.members:
            return False
        return ballot.key <= tok.ballot.key

    def _not_member(self, robot: str, now: float) -> list[Action]:
        if now - self._stale_log < 5.0:
            return []
        self._stale_log = now
        return [Log(f"request of {robot} ignored: not on the roster (cobra fleet add {robot})")]

    def _merge_pending(self) -> None:
        tok = self._held()
        for robot, req in self._pending.items():
            if robot in tok.queue or robot == self.robot or robot not in tok.members:
                continue
            known = tok.incs.get(robot, req.inc)
            if req.inc < known:
                continue  # an incarnation that is gone
            if req.req_id > tok.served.get(robot, -1) or req.inc != known:
                tok = _queued(tok, robot, req.inc)
        self._pending.clear()
        self._token = tok

    def _with_confirmations(self, tok: Token) -> Token:
        """Drop ghosts whose owners published that they departed on their Φ entry."""
        drop = []
        for k in tok.phi:
            o = ghost_owner(k)
            if o is not None and o != self.robot and o in self._confirmed:
                if tok.phi.get(o) == self._confirmed[o]:
                    drop.append(k)
        if not drop:
            return tok
        return tok.model_copy(update={"phi": {k: v for k, v in tok.phi.items() if k not in drop}})

    def _change_for(self, tok: Token) -> RosterChange | tuple[str, str] | None:
        """The one roster change the next proposal may carry (only once the state is
        chosen under this ballot, so two acceptor changes are never in flight)."""
        if not self._chosen_here:
            return None
        for ch in sorted(self._changes.values(), key=lambda c: c.t):
            if ch.change_id in tok.roster_done:
                continue
            if _no_op(ch, tok):
                continue  # nothing to do (refused by _settle_changes)
            return ch
        want = min(self.config.acceptors, len(tok.members))
        if len(tok.acceptors) < want:
            spare = [m for m in tok.members if m not in tok.acceptors]
            return ("add-acceptor", spare[0])
        return None

    def _apply(self, tok: Token, change: RosterChange | tuple[str, str]) -> Token:
        members, accs = list(tok.members), list(tok.acceptors)
        done = list(tok.roster_done)
        if isinstance(change, tuple):
            accs.append(change[1])
        else:
            if change.op == "add":
                members = sorted(set(members) | {change.robot})
                if change.at is not None and change.robot not in tok.phi:
                    x, y = change.at  # it stands there: nobody plans through it
                    t0 = min(change.t, tok.t)  # the operator's clock may not be the fleet's
                    phi = {**tok.phi, change.robot: [[t0, x, y]]}
                    tok = tok.model_copy(update={"phi": phi})
            else:  # (of a non-member: only where its body ended up, see _no_op)
                members = [m for m in members if m != change.robot]
                if change.robot in accs and len(accs) > 1:
                    accs.remove(change.robot)
                if change.at is not None:  # where the operator says its body ends up
                    tok = tok.model_copy(update={"phi": _parked_at(tok.phi, change)})
            done = [*done, change.change_id][-ROSTER_MEMORY:]
        queue = [r for r in tok.queue if r in members]
        return tok.model_copy(update={"members": members, "acceptors": accs,
                                      "roster_done": done, "queue": queue})  # fmt: skip

    def __repr__(self) -> str:
        tok = self._token
        extra = f" b={tok.ballot.key} s={tok.seq} queue={tok.queue}" if tok is not None else ""
        return f"<TokenNode {self.robot} {self.state.value}{extra}>"
