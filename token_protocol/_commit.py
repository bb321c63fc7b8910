"""The commit rule, an object its node owns: a robot departs on its Φ update only once a
live peer holds it (the argument: ``docs/PROTOCOL.md``).

It keeps the pending update and what each robot itself said it committed; it reads the
tokens the node hands it and returns new ones, never touching the node's state.
"""

from __future__ import annotations

from collections.abc import Iterable

from token_protocol._base import Action, Committed, Log, TokenConfig, Withdrawn, ghost_key
from token_protocol._base import ghost_owner as _owner
from token_protocol._node import Update
from token_protocol._regen import Key, Knots, Lineage, lineage_of
from token_protocol.messages import Token


class CommitRule:
    """The pending update of one robot and the ghosts it keeps in Φ."""

    def __init__(self, robot: str, config: TokenConfig) -> None:
        self.robot = robot
        self.config = config
        self.update: Update | None = None
        """The agent's released Φ entry, neither committed nor withdrawn yet."""
        self.confirmed: dict[str, Knots] = {}
        """What each robot said it committed (its trajectory publication)."""

    @property
    def pending(self) -> Knots | None:
        """The released entry while it is neither committed nor withdrawn."""
        return self.update.knots if self.update is not None else None

    def released(
        self, knots: Knots, prev: Knots | None, lineage: Lineage, seq: int, depart_by: float | None
    ) -> None:
        """The agent released ``knots`` in version ``(lineage, seq)``; verdict due by
        ``depart_by``."""
        self.update = Update(knots, prev, lineage, seq, depart_by)

    def confirm(self, robot: str, knots: Knots) -> None:
        """``robot`` published ``knots`` as committed."""
        self.confirmed[robot] = knots

    def haunt(self, tok: Token, sender: str | None = None) -> Token:
        """``tok`` with its ghosts right: reserve the start of ``sender``'s entry until its
        owner confirms it; drop confirmed ghosts and our own.

        A sender whose ack is lost (partition, or its crash before it reads the ack) never
        learns that its update was taken and stays where the update starts.
        """
        phi = dict(tok.phi)
        if sender is not None and sender != self.robot:
            knots = phi.get(sender)
            if knots is not None and len(knots) > 1 and self.confirmed.get(sender) != knots:
                phi.setdefault(ghost_key(sender), [list(knots[0])])
        for key in list(phi):
            owner = _owner(key)
            if owner is not None and (
                owner == self.robot or self.confirmed.get(owner) == phi.get(owner, [])
            ):
                del phi[key]
        return tok.model_copy(update={"phi": phi}) if phi != tok.phi else tok

    @staticmethod
    def witness(robot: str, candidates: Iterable[str]) -> str | None:
        """The live peer to hand an idle token to, so that its new entry is committed: the
        next name after ``robot`` (a ring), else the first."""
        peers = sorted(set(candidates) - {robot})
        after = [p for p in peers if p > robot]
        return (after or peers)[0] if peers else None

    def late(self, now: float) -> bool:
        """The pending update can no longer be offered in time for its departure."""
        u = self.update
        return u is not None and u.depart_by is not None and now >= u.depart_by - self.margin

    @property
    def margin(self) -> float:
        """How long before departure the verdict must be in (the take margin)."""
        return self.config.take_margin

    def cap(self, tok: Token) -> float | None:
        """The latest ``take_by`` for an offer of ``tok``: the verdict on our update must
        reach us before its departure (None: no limit)."""
        u = self.update
        if u is None or u.depart_by is None or lineage_of(tok) != u.lineage:
            return None
        return u.depart_by - self.margin

    def due(self, tok: Token | None, idle: bool) -> float | None:
        """When an idle holder of ``tok`` must withdraw the pending update (None: never)."""
        u = self.update
        if u is None or u.depart_by is None or not idle:
            return None
        if tok is None or lineage_of(tok) != u.lineage:
            return None
        return u.depart_by - self.margin

    def withdraw(
        self, tok: Token | None, now: float, reason: str
    ) -> tuple[Token | None, list[Action]]:
        """Take the pending update out of ``tok`` (held or offered); the new token and the
        actions telling the agent."""
        u = self.update
        assert u is not None
        self.update = None
        if tok is not None and lineage_of(tok) == u.lineage:
            phi = dict(tok.phi)
            if u.prev is None:
                phi.pop(self.robot, None)
            else:
                phi[self.robot] = u.prev
            tok = tok.model_copy(update={"phi": phi, "seq": tok.seq + 1, "t": now})
        text = f"withdrew update {(u.lineage[0], u.seq)}: {reason}"
        return tok, [Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason), Log(text)]

    def verdict(self, key: Key, now: float) -> tuple[list[Action], Knots | None]:
        """A peer took version ``key``: the verdict on the update it carries, and the
        entry this robot now follows (None: no update of that lineage was pending)."""
        u = self.update
        if u is None or u.lineage != key[:2]:
            return [], None
        self.update = None
        if u.depart_by is not None and now > u.depart_by:  # we were paused: too late
            reason = "the verdict came after departure; the start stays reserved"
            return [Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason)], None
        return [Committed(self.robot, key[0], key[2])], u.knots

    def dropped(self, reason: str) -> list[Action]:
        """The node dropped its token (superseded lineage): the update is withdrawn."""
        u = self.update
        if u is None:
            return []
        self.update = None
        return [Withdrawn(self.robot, u.lineage[0], u.seq, u.prev, reason)]
