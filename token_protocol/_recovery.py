"""Regeneration of a lost token: liveliness, beacons, rounds, announcements (see :mod:`.core`)."""

from __future__ import annotations

from token_protocol._base import (
    TRAJECTORY,
    Action,
    Broadcast,
    Log,
    Recreated,
    Revoked,
    Withdrawn,
)
from token_protocol._commit import CommitRule
from token_protocol._node import Round
from token_protocol._regen import Key, Knots, Lineage, key_of, lineage_of, merge
from token_protocol._state import Event, State
from token_protocol.messages import (
    BroadcastMessage,
    Entry,
    Regenerated,
    Snapshot,
    Token,
    TokenRequest,
    TokenSeen,
)


class Recovery(CommitRule):
    """Tracks live peers, the holder and every robot's trajectory; regenerates lost tokens."""

    # -- observation ----------------------------------------------------------------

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
    def regenerating(self) -> bool:
        """True while this node has declared a lineage dead and no newer one is known."""
        return self._round is not None

    @property
    def settling(self) -> bool:
        """True while a token regenerated here waits before serving."""
        return self._settle_until is not None

    # -- inputs ---------------------------------------------------------------------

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
        """``robot`` itself says it committed ``knots`` in version ``(epoch, seq)`` (its
        trajectory publication): remembered for regeneration, and its ghost is dropped."""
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

    # -- handlers -------------------------------------------------------------------

    def _on_peer_alive(self, robot: str) -> list[Action]:
        if robot != self.robot:
            back = robot not in self._live
            self._live.add(robot)
            self._members.add(robot)
            self._suspects.discard(robot)  # back (after a partition or a restart)
            if self._believed is not None and self._believed[0] == robot:
                self._quiet_until = None  # it is back before we declared anything
                self._holder_back = self._holder_back or back
        return []

    def _on_token_seen(
        self, holder: str, epoch: int, seq: int, now: float, origin: str | None
    ) -> list[Action]:
        lin = (epoch, self._origin(epoch, origin))
        self._members.add(holder)
        if lin < self._lineage or self._is_dead(lin):
            return []
        clash = self._sibling(lin, now)
        if clash is not None:
            return clash
        out = self._adopt(lin, now) if lin > self._lineage else []
        self._believe(holder, (*lin, seq))
        tok, f = self._token, self._flight
        if holder == self.robot or tok is None or lineage_of(tok) != lin:
            return out
        if f is not None:
            if holder == f.recipient and seq == tok.seq:  # as good as its ack
                out += self._passed(f, now)
        elif seq >= tok.seq:
            # someone else holds this lineage at our version or later: an ack was lost or
            # late and the token forked; let regeneration merge both branches
            self.forks += 1
            out.append(Log(f"fork: {holder} holds {(epoch, seq)} while we hold {tok.version}"))
            out += self._declare_dead(lin, now)
        return out

    def _on_committed(
        self, robot: str, knots: list[list[float]], epoch: int, seq: int, origin: str | None
    ) -> list[Action]:
        if robot != self.robot:
            self._members.add(robot)
            valid = TRAJECTORY.validate_python(knots)
            self._remember(robot, valid, (epoch, self._origin(epoch, origin), seq))
            self._confirmed[robot] = valid
            if self._token is not None and self._flight is None:
                self._token = self._haunt(self._token)
        return []

    def _on_snapshot(self, msg: Snapshot, now: float) -> list[Action]:
        if msg.robot == self.robot:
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
        clash = self._sibling(lin, now)
        return clash if clash is not None else self._adopt(lin, now, msg)

    def _recovery_on_gone(self, robot: str, now: float) -> list[Action]:
        """``robot`` vanished: lost the majority while holding, or the holder is gone."""
        out: list[Action] = []
        if self._token is not None:
            if not self._majority(self._live | {self.robot}):
                out.append(Log("lost contact with a majority: the token may be doubled"))
                out += self._declare_dead(self._lineage, now)
        elif (self._believed[0] == robot) if self._believed is not None else self._wants:
            # the holder vanished; or we wait for a token we never heard of (the genesis
            # holder may have died before its first handover): suspect any loss
            if self._round is None and self._quiet_until is None:
                self._quiet_until = now + self.config.regen_delay
                out.append(Log(f"holder {robot} gone; declaring the token lost if quiet"))
        return out + self._maybe_regenerate(now)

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

    def _recovery_times(self) -> list[float]:
        times = [self._quiet_until, self._settle_until, self._decide_at]
        if self._round is not None:
            times.append(self._round.next_repeat)
        return [t for t in times if t is not None]

    def _recovery_timer(self, now: float) -> list[Action]:
        out: list[Action] = []
        if self._quiet_until is not None and now >= self._quiet_until:
            self._quiet_until = None
            out += self._declare_dead(self._lineage, now)
        r = self._round
        if r is not None and now >= r.next_repeat:
            r.next_repeat = now + self.config.regen_delay
            out.append(Broadcast(self._snapshot(now)))
        self._decide_at = None
        if self._ready(now):
            out += self._regenerate(now)
        if self._settle_until is not None and now >= self._settle_until:
            self._settle_until = None
            self._engaged = self._lineage
            if self.state is State.IDLE:
                self._merge_pending()
                out += self._serve(now)
        return out

    # -- helpers --------------------------------------------------------------------

    def _origin(self, epoch: int, origin: str | None) -> str:
        if origin is not None:
            return origin
        return self._lineage[1] if epoch == self._lineage[0] else ""

    def _sibling(self, lin: Lineage, now: float) -> list[Action] | None:
        """``lin`` is a concurrent regeneration of our epoch while ours is in use: it wins
        only over an unused token, so declare both dead (a new round merges them)."""
        mine = self._lineage
        if lin[0] != mine[0] or lin <= mine:
            return None
        if self._engaged != mine:
            return None
        self.forks += 1
        return [Log(f"{lin} competes with {mine}, which is in use"), *self._declare_dead(lin, now)]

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
        if self._believed is None or self._believed[0] != holder:
            self._holder_back = False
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
            self._round, self._decide_at = None, None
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
            self._round = Round(lin, now + self.config.regen_delay)
            out.append(Broadcast(self._snapshot(now)))
        return out

    def _snapshot(self, now: float) -> Snapshot:
        r = self._round
        assert r is not None
        d = self._dropped
        if d is not None and lineage_of(d) != r.lineage:
            d = None  # we dropped it for another lineage's sake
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
        """Every vote is in: decide at the next timer (after any buffered input)."""
        if self._ready(now):
            self._decide_at = now
        return []

    def _ready(self, now: float) -> bool:
        """This node is the candidate and has a fresh vote of every live peer and a
        majority of members (voters repeat every ``regen_delay``; a node that was paused
        must not act on the snapshots it buffered meanwhile)."""
        r = self._round
        if r is None or self._token is not None:
            return False
        horizon = now - 2 * self.config.regen_delay
        fresh = {name for name, snap in r.reports.items() if snap.t >= horizon}
        if min(self._live | {self.robot}) != self.robot or not self._live <= fresh:
            return False
        return self._majority(fresh | {self.robot})

    def _regenerate(self, now: float) -> list[Action]:
        """Create lineage ``(newest + 1, self)`` from the votes; announce it; settle."""
        r = self._round
        assert r is not None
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
        self._decide_at = None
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
        return [
            Log(f"regenerated {key_of(tok)} from {voters}"),
            Recreated(epoch, self.robot),
            Broadcast(self._announce),
        ]
