"""The commit rule of a node: witnesses, commit deadlines, ghosts (see :mod:`.core`)."""

from __future__ import annotations

from token_protocol._base import Action, Log, Withdrawn, ghost_key, ghost_owner
from token_protocol._node import NodeState
from token_protocol._regen import lineage_of
from token_protocol.messages import Token


class CommitRule(NodeState):
    """A robot departs on its Φ update only once a live peer holds it."""

    @property
    def pending_update(self) -> list[list[float]] | None:
        """The agent's released Φ entry while it is neither committed nor withdrawn."""
        return self._update.knots if self._update is not None else None

    def _haunt(self, tok: Token, sender: str | None = None) -> Token:
        """Keep the ghosts of Φ right (commit rule): reserve the start of ``sender``'s entry
        until its owner confirms it (``on_committed``); drop confirmed ones and our own.

        A sender whose ack is lost (partition, or its crash before it reads the ack) never
        learns that its update was taken and stays where the update starts.
        """
        phi = dict(tok.phi)
        if sender is not None and sender != self.robot:
            knots = phi.get(sender)
            if knots is not None and len(knots) > 1 and self._confirmed.get(sender) != knots:
                phi.setdefault(ghost_key(sender), [list(knots[0])])
        for key in [k for k in phi if ghost_owner(k) is not None]:
            owner = ghost_owner(key)
            if owner == self.robot or self._confirmed.get(owner) == phi.get(owner, []):
                del phi[key]
        return tok.model_copy(update={"phi": phi}) if phi != tok.phi else tok

    def _witness(self) -> str | None:
        """A live peer to hand an idle token to so that its new Φ entry is committed."""
        peers = sorted(self._live - self._suspects - {self.robot})
        after = [p for p in peers if p > self.robot]
        return (after or peers)[0] if peers else None

    def _update_late(self, now: float) -> bool:
        """The pending update can no longer be offered in time for its departure."""
        u = self._update
        return (
            u is not None
            and u.depart_by is not None
            and now >= u.depart_by - self.config.take_margin
        )

    def _withdraw_due(self) -> float | None:
        """When an idle holder must withdraw its pending update (None: not applicable)."""
        u = self._update
        if u is None or u.depart_by is None or self._flight is not None or self._using:
            return None
        if self._token is None or lineage_of(self._token) != u.lineage:
            return None
        return u.depart_by - self.config.take_margin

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

    def _commit_times(self) -> list[float]:
        due = self._withdraw_due()
        return [] if due is None else [due]

    def _commit_timer(self, now: float) -> list[Action]:
        due = self._withdraw_due()
        if due is not None and now >= due:
            return self._withdraw(now, "not committed before departure")
        return []
