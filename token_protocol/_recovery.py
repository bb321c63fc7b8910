"""Recovery of a lost token, an object its node owns: liveliness and membership, beacons,
regeneration rounds, announcements, and every robot's newest known trajectory (the
argument: ``docs/PROTOCOL.md``).

It keeps its own state and changes the node's handover state only through the node's
:class:`~token_protocol._node.Owner` methods (drop, ask, serve, install, ...).
"""

from __future__ import annotations

from collections.abc import Iterable

from token_protocol._base import TRAJECTORY, Action, Broadcast, Log, Recreated
from token_protocol._node import Owner, Round
from token_protocol._regen import Key, Knots, Lineage, key_of, lineage_of, merge
from token_protocol._state import State
from token_protocol.messages import Entry, Regenerated, Snapshot, Token, TokenRequest


class Recovery:
    """Tracks live peers, the holder and every robot's trajectory; regenerates lost tokens."""

    def __init__(self, node: Owner, peers: Iterable[str]) -> None:
        self.node = node
        self.robot = node.robot
        self.config = node.config
        self.lineage: Lineage = (0, "")
        """The newest lineage this node adopted."""
        self.live: set[str] = set(peers) - {self.robot}
        self.members: set[str] = {self.robot} | self.live
        """Every robot ever known, this one included (majorities count these)."""
        self.committed: dict[str, tuple[Knots, Key]] = {}
        """Each robot's newest known trajectory; this robot's is the one it follows."""
        self.settle_until: float | None = None
        self.engaged: Lineage | None = None  # a lineage whose token this node took or served
        self.dropped: Token | None = None  # the last token dropped, for the snapshot
        self.regenerated = 0
        self.forks = 0
        self._dead: Lineage | None = None  # newest this node declared dead
        self._believed: tuple[str, Key] | None = None
        self._holder_back = False  # the believed holder vanished and came back since
        self._quiet_until: float | None = None
        self._round: Round | None = None
        self._announce: Regenerated | None = None
        self._next_announce = -float("inf")
        self._decide_at: float | None = None

    # -- observation ----------------------------------------------------------------

    @property
    def believed_holder(self) -> str | None:
        """Who this node believes holds the token (or receives it)."""
        return self._believed[0] if self._believed is not None else None

    @property
    def regenerating(self) -> bool:
        """True while this node has declared a lineage dead and no newer one is known."""
        return self._round is not None

    @property
    def announcement(self) -> Regenerated | None:
        """The newest lineage's announcement this node knows."""
        return self._announce

    def entries(self) -> dict[str, Entry]:
        """:attr:`committed` as snapshot entries."""
        return {
            r: Entry.model_construct(knots=k, epoch=key[0], origin=key[1], seq=key[2])
            for r, (k, key) in self.committed.items()
        }

    def times(self) -> list[float]:
        """When the timer must fire for recovery."""
        times = [self._quiet_until, self.settle_until, self._decide_at]
        if self._round is not None:
            times.append(self._round.next_repeat)
        return [t for t in times if t is not None]

    def origin(self, epoch: int, origin: str | None) -> str:
        """``origin`` of a message, or that of the newest lineage if the epoch matches it."""
        if origin is not None:
            return origin
        return self.lineage[1] if epoch == self.lineage[0] else ""

    def is_dead(self, lin: Lineage) -> bool:
        """``lin`` (or a newer one) was declared dead here."""
        return self._dead is not None and lin <= self._dead

    # -- inputs from the node -----------------------------------------------------------

    def on_peer_alive(self, robot: str) -> list[Action]:
        """Liveliness says ``robot`` is alive."""
        if robot != self.robot:
            back = robot not in self.live
            self.live.add(robot)
            self.members.add(robot)
            self.node.forgive(robot)  # back (after a partition or a restart)
            if self._believed is not None and self._believed[0] == robot:
                self._quiet_until = None  # it is back before we declared anything
                self._holder_back = self._holder_back or back
        return []

    def on_peer_gone(self, robot: str, now: float) -> list[Action]:
        """``robot`` vanished: lost the majority while holding, or the holder is gone."""
        self.live.discard(robot)
        out: list[Action] = []
        if self.node.token is not None:
            if not self._majority(self.live | {self.robot}):
                out.append(Log("lost contact with a majority: the token may be doubled"))
                out += self.declare_dead(self.lineage, now)
        elif (self._believed[0] == robot) if self._believed is not None else self.node.wants:
            # the holder vanished; or we wait for a token we never heard of (the genesis
            # holder may have died before its first handover): suspect any loss
            if self._round is None and self._quiet_until is None:
                self._quiet_until = now + self.config.regen_delay
                out.append(Log(f"holder {robot} gone; declaring the token lost if quiet"))
        return out + self._maybe_regenerate(now)

    def on_request(self, msg: TokenRequest, now: float) -> list[Action]:
        """A request: its epoch tells of newer or older lineages; a holder that came back
        and asks does not hold the token."""
        self.members.add(msg.robot)
        out: list[Action] = []
        if msg.epoch > self.lineage[0]:  # a newer epoch exists: ours is stale
            self.lineage = (msg.epoch, "")
            if self.node.token is not None:
                out += self.node.drop(f"{msg.robot} asks under epoch {msg.epoch}", now)
        elif msg.epoch < self.lineage[0]:
            out += self.reannounce(now)
        if self.node.token is None or self.node.state is State.HANDING_OVER:
            out += self._holder_asks(msg.robot, now)
        return out

    def on_token_seen(
        self, holder: str, epoch: int, seq: int, now: float, origin: str | None
    ) -> list[Action]:
        """News that ``holder`` has version ``(epoch, seq)``."""
        lin = (epoch, self.origin(epoch, origin))
        self.members.add(holder)
        if lin < self.lineage or self.is_dead(lin):
            return []
        clash = self.sibling(lin, now)
        if clash is not None:
            return clash
        out = self.adopt(lin, now) if lin > self.lineage else []
        self.believe(holder, (*lin, seq))
        tok, f = self.node.token, self.node.flight
        if holder == self.robot or tok is None or lineage_of(tok) != lin:
            return out
        if f is not None:
            if holder == f.recipient and seq == tok.seq:  # as good as its ack
                out += self.node.passed(f, now)
        elif seq >= tok.seq:
            # someone else holds this lineage at our version or later: an ack was lost or
            # late and the token forked; let regeneration merge both branches
            self.forks += 1
            out.append(Log(f"fork: {holder} holds {(epoch, seq)} while we hold {tok.version}"))
            out += self.declare_dead(lin, now)
        return out

    def on_committed(
        self, robot: str, knots: Knots, epoch: int, seq: int, origin: str | None
    ) -> Knots | None:
        """``robot`` itself says it committed ``knots``; returns them validated (None: our own)."""
        if robot == self.robot:
            return None
        self.members.add(robot)
        valid = TRAJECTORY.validate_python(knots)
        self._remember(robot, valid, (epoch, self.origin(epoch, origin), seq))
        return valid

    def on_snapshot(self, msg: Snapshot, now: float) -> list[Action]:
        """A peer declared a lineage dead and reports what it knows."""
        if msg.robot == self.robot:
            return []
        self.members.add(msg.robot)
        lin = (msg.epoch, msg.origin)
        if lin < self.lineage:  # the sender is behind: tell it
            return self.reannounce(now)
        out = self.declare_dead(lin, now)
        r = self._round
        if r is not None and r.lineage == lin:
            r.reports[msg.robot] = msg
        return out + self._maybe_regenerate(now)

    def on_regenerated(self, msg: Regenerated, now: float) -> list[Action]:
        """A peer announces a regenerated lineage."""
        lin = (msg.epoch, msg.origin)
        self.members.add(msg.origin)
        if lin < self.lineage or self.is_dead(lin):
            return self.reannounce(now)
        if lin == self.lineage:  # a duplicate, or our own
            if self._announce is None:
                self._announce = msg
            return []
        clash = self.sibling(lin, now)
        return clash if clash is not None else self.adopt(lin, now, msg)

    def on_timer(self, now: float) -> list[Action]:
        """Quiet periods, snapshot repeats, the regeneration decision, settling."""
        out: list[Action] = []
        if self._quiet_until is not None and now >= self._quiet_until:
            self._quiet_until = None
            out += self.declare_dead(self.lineage, now)
        r = self._round
        if r is not None and now >= r.next_repeat:
            r.next_repeat = now + self.config.regen_delay
            out.append(Broadcast(self._snapshot(now)))
        self._decide_at = None
        if self._ready(now):
            out += self._regenerate(now)
        if self.settle_until is not None and now >= self.settle_until:
            self.settle_until = None
            self.engaged = self.lineage
            if self.node.state is State.IDLE:
                out += self.node.serve(now)
        return out

    # -- helpers the node uses ----------------------------------------------------------

    def offered(self, lin: Lineage, sender: str, now: float) -> tuple[bool, list[Action]]:
        """A token of ``lin`` is offered: may it be taken (False: refuse as stale)?"""
        self.members.add(sender)
        if lin < self.lineage or self.is_dead(lin):
            return False, []
        clash = self.sibling(lin, now)
        if clash is not None:
            return False, clash
        return True, []

    def taken(self, tok: Token, now: float) -> list[Action]:
        """This node accepted ``tok`` (the handover's token, its ghosts set)."""
        lin = lineage_of(tok)
        self.engaged = lin
        return self.adopt(lin, now) if lin > self.lineage else []

    def fold(self, tok: Token) -> None:
        """Remember every entry of ``tok``'s Φ (our own only if we know none)."""
        key = key_of(tok)
        for robot, knots in tok.phi.items():
            if robot != self.robot or robot not in self.committed:
                self._remember(robot, knots, key)

    def believe(self, holder: str, key: Key) -> None:
        """``holder`` has (or receives) version ``key``."""
        if self._believed is not None and key < self._believed[1]:
            return
        fresh = self._believed is None or key > self._believed[1]
        if self._believed is None or self._believed[0] != holder:
            self._holder_back = False
        self._believed = (holder, key)
        if fresh and (holder == self.robot or holder in self.live):
            self._quiet_until = None  # the token is alive after all

    def on_dropped(self, tok: Token) -> None:
        """The node dropped ``tok`` (its lineage is superseded or dead)."""
        self.dropped = tok
        self.settle_until = None

    def remember_own(self, knots: Knots, key: Key) -> None:
        """This robot now follows ``knots`` (committed in version ``key``)."""
        self.committed[self.robot] = (knots, key)

    def own(self) -> Knots | None:
        """The trajectory this robot follows, as far as this node knows."""
        mine = self.committed.get(self.robot)
        return mine[0] if mine is not None else None

    def sibling(self, lin: Lineage, now: float) -> list[Action] | None:
        """``lin`` is a concurrent regeneration of our epoch while ours is in use: it wins
        only over an unused token, so declare both dead (a new round merges them)."""
        mine = self.lineage
        if lin[0] != mine[0] or lin <= mine or self.engaged != mine:
            return None
        self.forks += 1
        return [Log(f"{lin} competes with {mine}, which is in use"), *self.declare_dead(lin, now)]

    def adopt(self, lin: Lineage, now: float, ann: Regenerated | None = None) -> list[Action]:
        """A newer lineage exists: drop older tokens, close older rounds, re-ask."""
        self.lineage = lin
        out: list[Action] = []
        tok = self.node.token
        if tok is not None and lineage_of(tok) < lin:
            out += self.node.drop(f"lineage {lin} supersedes it", now)
        if self._round is not None and self._round.lineage < lin:
            self._round, self._decide_at = None, None
        self._quiet_until = None
        if ann is not None:
            self._announce = ann
            for robot, knots in ann.phi.items():
                if robot != self.robot or robot not in self.committed:
                    self._remember(robot, knots, (*lin, 0))
            self.believe(ann.origin, (*lin, 0))
        if not any(isinstance(a, Broadcast) for a in out):
            out += self.node.ask(now)
        return out

    def reannounce(self, now: float) -> list[Action]:
        """Tell a node that is behind about the newest lineage (rate-limited)."""
        if now < self._next_announce:
            return []
        ann = self._announce
        if ann is None or (ann.epoch, ann.origin) != self.lineage:
            tok = self.node.token
            if tok is None or lineage_of(tok) != self.lineage or not tok.origin:
                return []
            ann = self._announce = Regenerated(
                epoch=tok.epoch, origin=tok.origin, phi=tok.phi, t=now
            )
        self._next_announce = now + self.config.regen_delay
        return [Broadcast(ann)]

    def declare_dead(self, lin: Lineage, now: float) -> list[Action]:
        """Never accept ``lin`` or older again; drop such a token; report what we know."""
        if self._dead is None or lin > self._dead:
            self._dead = lin
        out: list[Action] = []
        tok = self.node.token
        if tok is not None and lineage_of(tok) <= lin:
            out += self.node.drop(f"lineage {lin} declared dead", now)
        self._quiet_until = None
        if self._round is None or self._round.lineage < lin:
            self._round = Round(lin, now + self.config.regen_delay)
            out.append(Broadcast(self._snapshot(now)))
        return out

    # -- internals ------------------------------------------------------------------

    def _holder_asks(self, robot: str, now: float) -> list[Action]:
        """The robot believed to hold the token vanished, came back and asks for it: it does
        not hold it (it was restarted before its loss was declared). Unless news of the
        token arrives meanwhile, declare the token lost after ``regen_delay``."""
        b = self._believed
        if b is None or b[0] != robot or not self._holder_back:
            return []  # (a holder that never left may ask while it hands the token over)
        if self._round is not None or self._quiet_until is not None:
            return []
        self._quiet_until = now + self.config.regen_delay
        return [Log(f"{robot}, believed to hold the token, asks for it; lost if quiet")]

    def _majority(self, voters: set[str]) -> bool:
        return 2 * len(voters & self.members) > len(self.members)

    def _remember(self, robot: str, knots: Knots, key: Key) -> None:
        cur = self.committed.get(robot)
        if cur is None or key >= cur[1]:
            self.committed[robot] = (knots, key)

    def _snapshot(self, now: float) -> Snapshot:
        r = self._round
        assert r is not None
        d = self.dropped
        if d is not None and lineage_of(d) != r.lineage:
            d = None  # we dropped it for another lineage's sake
        return Snapshot(
            robot=self.robot,
            epoch=r.lineage[0],
            origin=r.lineage[1],
            entries=self.entries(),
            held_seq=d.seq if d is not None else None,
            queue=list(d.queue) if d is not None else [],
            served=dict(d.served) if d is not None else {},
            waiting=self.node.request if self.node.wants else None,
            t=now,
        )

    def _maybe_regenerate(self, now: float) -> list[Action]:
        """Every vote is in: decide at the next timer (after any buffered input)."""
        if self._ready(now):
            self._decide_at = now
        return []

    def _ready(self, now: float) -> bool:
        """This node is the candidate and has a fresh vote of every live peer and a
        majority of members (voters repeat every ``regen_delay``; a node that was paused
        must not act on the snapshots it buffered meanwhile)."""
        r = self._round
        if r is None or self.node.token is not None:
            return False
        horizon = now - 2 * self.config.regen_delay
        fresh = {name for name, snap in r.reports.items() if snap.t >= horizon}
        if min(self.live | {self.robot}) != self.robot or not self.live <= fresh:
            return False
        return self._majority(fresh | {self.robot})

    def _regenerate(self, now: float) -> list[Action]:
        """Create lineage ``(newest + 1, self)`` from the votes; announce it; settle."""
        r = self._round
        assert r is not None
        reports = {**r.reports, self.robot: self._snapshot(now)}
        phi, queue, served = merge(reports)
        epoch = max(self.lineage[0], r.lineage[0], *(s.epoch for s in reports.values())) + 1
        queue = [q for q in queue if q != self.robot and q in self.live]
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
        self.lineage, self._round, self.dropped = lineage_of(tok), None, None
        self._decide_at = None
        self.settle_until = now + self.config.regen_delay
        self._announce = Regenerated(epoch=epoch, origin=self.robot, phi=phi, t=now)
        self._next_announce = now + self.config.regen_delay
        self.regenerated += 1
        self.node.install(tok)
        self.fold(tok)
        self.believe(self.robot, key_of(tok))
        voters = ", ".join(sorted(reports))
        return [
            Log(f"regenerated {key_of(tok)} from {voters}"),
            Recreated(epoch, self.robot),
            Broadcast(self._announce),
        ]
