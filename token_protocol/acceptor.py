"""The acceptor of the token's Paxos (sans-IO): what every robot stores for the fleet.

Notation (``docs/PROTOCOL.md``, after Lamport's "Paxos Made Simple"): an acceptor keeps
the highest ballot it promised (``promised``) and the highest-version proposal it
accepted (``accepted``: an :class:`~token_protocol.token_messages.Accept`, i.e. a token and
the ballot it reserves for the next holder, if any).

- ``Prepare(b)``: promise if ``b`` > ``promised``, or ``b`` = ``promised`` and that promise
  came from a Prepare of ``b`` (a duplicate); answer with ``accepted``.
- ``Accept(token at (b, s), next)``: accept if ``b`` ≥ ``promised``; store it if its
  version is higher than the stored one; then ``promised`` = max(``promised``, ``b``,
  ``next``). Accepting a reservation therefore refuses every Prepare at or below the
  reserved ballot, so no election can slip in between a holder and its successor. A
  resend of the proposal stored now is answered as the first copy was (ok), even though
  its reservation raised ``promised`` above its ballot.
- Membership: a robot that is not on the roster of the stored proposal is refused, as a
  candidate (Prepare) and as a proposer (Accept), except for the one proposal that hands
  its token over to a member (issue 25: a removed robot loses its rights at once).

The state must survive a restart (:meth:`dump` / :meth:`load`; the binding writes it
durably before it sends the answer, as :class:`~token_protocol.actions.Store` says). An
acceptor whose state may have lost answered writes (``amnesiac``: its store was missing,
torn, or written without ``fdatasync`` before a reboot) answers no Prepare and no Accept
until it has *recovered* (:meth:`recover`): learned the ballot floor and the newest
proposal from a quorum of the other acceptors, which it asks with a *probe*, a Prepare of
ballot ``n`` = 0 that every acceptor refuses while saying what it holds (:meth:`on_prepare`;
``reason`` "probe", "amnesiac" or "blank"). The flag is stored with the state
(:meth:`dump`), so it lasts over further restarts until recovery completes. ``blank``:
the robot had no state at all (a first start, or a replaced disk: they look the same).
A short *stickiness* (``sticky_until``, fed by the holder's beacons) makes it refuse the
Prepares of other robots while a holder is visibly active: that affects only liveness (a
returning minority does not depose a working holder), never safety.
"""

from __future__ import annotations

import msgpack

from token_protocol.token_messages import (
    ZERO,
    Accept,
    Accepted,
    Ballot,
    Prepare,
    Promise,
    ProtocolError,
    decode,
    encode,
)


class Acceptor:
    """One robot's acceptor (see the module docstring)."""

    def __init__(
        self,
        robot: str,
        stored: bytes | None = None,
        *,
        amnesiac: bool = False,
        blank: bool = False,
        sticky: float = 0.0,
    ) -> None:
        """``sticky``: how long an accept or a holder's beacon keeps other elections off;
        ``amnesiac`` / ``blank``: see the module docstring (a stored flag stays set)."""
        self.robot = robot
        self.sticky = sticky
        self.promised: Ballot = ZERO
        self.prepared = False
        """``promised`` came from a Prepare of exactly that ballot (duplicates re-promise)."""
        self.accepted: Accept | None = None
        self.amnesiac = amnesiac or blank
        self.blank = blank
        self.sticky_until = -1.0
        self.sticky_holder: str | None = None
        self.inc = 0
        """The robot's incarnation, stored with the acceptor state (grows on every restart)."""
        if stored is not None:
            self.load(stored)

    # ---------------------------------------------------------------- storage
    def dump(self) -> bytes:
        """The state to store (msgpack)."""
        acc = encode(self.accepted) if self.accepted is not None else None
        data: bytes = msgpack.packb(
            {
                "promised": self.promised.model_dump(),
                "prepared": self.prepared,
                "accepted": acc,
                "inc": self.inc,
                "amnesiac": self.amnesiac,
                "blank": self.blank,
            }
        )
        return data

    def load(self, data: bytes) -> None:
        """Restore a :meth:`dump`; :class:`ProtocolError` if it is not one."""
        try:
            raw = msgpack.unpackb(data, raw=False)
            promised = Ballot.model_validate(raw["promised"], strict=True)
            acc = raw["accepted"]
            accepted = decode(acc) if acc is not None else None
            prepared = bool(raw.get("prepared", False))
            inc = int(raw.get("inc", 0))
            amnesiac, blank = bool(raw.get("amnesiac", False)), bool(raw.get("blank", False))
        except (KeyError, TypeError, ValueError) as exc:
            raise ProtocolError(f"bad acceptor state: {exc}") from None
        if accepted is not None and not isinstance(accepted, Accept):
            raise ProtocolError("bad acceptor state: accepted is not an Accept")
        self.promised, self.accepted, self.prepared, self.inc = promised, accepted, prepared, inc
        self.blank = self.blank or blank  # flags stored before recovery stay set
        self.amnesiac = self.amnesiac or amnesiac or self.blank

    def recover(self, floor: Ballot, newest: Accept | None) -> bool:
        """Take what a quorum of the other acceptors holds: promise at least ``floor``,
        keep the newest proposal among theirs and this one's; answer again. True if the
        state changed (store it)."""
        if not self.amnesiac:
            return False
        if floor.key > self.promised.key:
            self.promised, self.prepared = floor, False
        cur = self.accepted
        if newest is not None and (cur is None or newest.token.version > cur.token.version):
            self.accepted = newest
        self.amnesiac = self.blank = False
        return True

    # ---------------------------------------------------------------- inputs
    def on_prepare(self, msg: Prepare, now: float) -> tuple[Promise | None, bool]:
        """The answer to a Prepare (None: stay silent) and whether the state changed; a
        probe (ballot ``n`` = 0) is refused, with what this acceptor holds, even when
        amnesiac."""
        b = msg.ballot
        if b.n == 0:
            why = "blank" if self.blank else "amnesiac" if self.amnesiac else "probe"
            return self._promise(b, False, why), False
        if self.amnesiac:
            return None, False
        dup = b == self.promised and self.prepared
        if not self.is_member(b.robot):
            return self._promise(b, False, "not a member"), False
        if now < self.sticky_until and not dup and b.robot != self.sticky_holder:
            why = "a holder is active"
            return self._promise(b, False, why), False
        if b.key > self.promised.key or dup:
            changed = not dup
            self.promised, self.prepared = b, True
            return self._promise(b, True, None), changed
        return self._promise(b, False, "promised higher"), False

    def on_accept(self, msg: Accept, now: float) -> tuple[Accepted | None, bool]:
        """The answer to an Accept (None: stay silent) and whether the state changed."""
        if self.amnesiac:
            return None, False
        tok = msg.token
        b = tok.ballot
        cur = self.accepted
        if cur is not None and cur.token.version == tok.version:  # a resend: same answer
            ans = Accepted(acceptor=self.robot, ballot=b, seq=tok.seq, ok=True,
                           promised=self.promised)  # fmt: skip
            return ans, False
        handing = msg.next is not None and msg.next.robot in tok.members
        if b.key < self.promised.key or not (self.is_member(b.robot) or handing):
            ans = Accepted(acceptor=self.robot, ballot=b, seq=tok.seq, ok=False,
                           promised=self.promised)  # fmt: skip
            return ans, False
        changed = False
        if cur is None or tok.version > cur.token.version:
            self.accepted, changed = msg, True
        top = b if msg.next is None or msg.next.key <= b.key else msg.next
        if top.key > self.promised.key:
            self.promised, self.prepared, changed = top, False, True
        ans = Accepted(acceptor=self.robot, ballot=b, seq=tok.seq, ok=True, promised=self.promised)
        return ans, changed

    def is_member(self, robot: str) -> bool:
        """``robot`` is on the roster of the newest proposal this acceptor stored (or it
        stored none, or one without a roster): only members may propose or be elected."""
        cur = self.accepted
        return cur is None or not cur.token.members or robot in cur.token.members

    def holder_seen(self, ballot: Ballot, now: float) -> None:
        """The holder of ``ballot`` beaconed: refuse elections of other robots for
        ``sticky`` s (only if that ballot is the newest this acceptor knows)."""
        if ballot.key >= self.promised.key:
            self.sticky_until = max(self.sticky_until, now + self.sticky)
            self.sticky_holder = ballot.robot

    # ---------------------------------------------------------------- helpers
    def _promise(self, b: Ballot, ok: bool, reason: str | None) -> Promise:
        return Promise(acceptor=self.robot, ballot=b, ok=ok, promised=self.promised,
                       accepted=self.accepted, reason=reason)  # fmt: skip
