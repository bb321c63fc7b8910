"""Configuration, actions and compaction of the token protocol (see :mod:`token_protocol.node`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias

from pydantic import TypeAdapter

from token_protocol.token_messages import (
    BroadcastMessage,
    DirectMessage,
    Phi,
    ReplyMessage,
    RosterChange,
    Token,
    WireTrajectory,
)

TRAJECTORY: TypeAdapter[list[list[float]]] = TypeAdapter(WireTrajectory)
"""Validates one wire trajectory."""
GHOST = "@start"
"""Suffix of the Φ key reserving the trajectory a robot follows while its newer one is
unconfirmed (it departs on the newer one only if that is chosen in time).
The only definition: everything else asks :func:`ghost_key` and :func:`ghost_owner`."""


def ghost_key(robot: str) -> str:
    """The Φ key of ``robot``'s ghost (the trajectory it follows if its update fails)."""
    return robot + GHOST


def ghost_owner(key: str) -> str | None:
    """The robot whose ghost Φ key ``key`` is (None: ``key`` names a robot)."""
    return key[: -len(GHOST)] if key.endswith(GHOST) else None


@dataclass(frozen=True)
class TokenConfig:
    """Protocol parameters (seconds); all nodes of a fleet should use the same. None of
    them matters for safety (``docs/PROTOCOL.md``), only for how fast the fleet recovers.

    ``ack_timeout`` (0.5): an unanswered query (accept, prepare, handover) is sent again
    after this long; ``retries`` (2): handover attempts after the first before the sender
    settles the offer by an election. ``request_repeat`` (1.0): period of a waiting
    robot's request. ``keep`` (0.0): :func:`compact` parks trajectories that ended before
    ``now - keep``. ``regen_delay`` (0.5): the election back-off unit (robot of rank k
    waits (k + 1) × this after suspecting the holder). ``heartbeat`` (1.0): a holder's
    beacon period; ``watchdog`` (3.0): a holder not heard of this long is suspected even
    if its liveliness is still there (a hung event loop). ``sticky`` (1.5): an acceptor
    refuses other elections this long after it heard from the holder. ``acceptors`` (5):
    size of the acceptor set taken from the roster. ``widen`` (0.03): a proposal goes
    first to just enough acceptors for a quorum (thrifty Paxos); the others get it if no
    quorum has answered this long after, at once if one of the first refuses or is gone,
    and with every resend (0: to all acceptors at once). ``reply_window`` (0: four
    ``ack_timeout``): how long a query's answer still counts (the drivers' query timeout,
    :attr:`query_timeout`; a member that answers late is slow, not gone, issue 25).
    ``roster_ttl`` (10.0): a roster change not applied this long after a node first saw
    it is dropped (the holder tells the operator), so a failed change never takes effect
    later.
    """

    ack_timeout: float = 0.5
    retries: int = 2
    request_repeat: float = 1.0
    keep: float = 0.0
    regen_delay: float = 0.5
    heartbeat: float = 1.0
    watchdog: float = 3.0
    sticky: float = 1.5
    acceptors: int = 5
    widen: float = 0.03
    reply_window: float = 0.0
    roster_ttl: float = 10.0

    @property
    def query_timeout(self) -> float:
        """How long the drivers keep a query open for its answer (``reply_window``, or
        four ``ack_timeout`` s if 0)."""
        return self.reply_window if self.reply_window > 0 else 4.0 * self.ack_timeout

    def __post_init__(self) -> None:
        if self.ack_timeout <= 0.0 or self.retries < 0 or self.request_repeat <= 0.0:
            raise ValueError("TokenConfig: need ack_timeout > 0, retries >= 0, request_repeat > 0")
        if self.keep < 0.0 or self.regen_delay <= 0.0 or self.heartbeat <= 0.0:
            raise ValueError("TokenConfig: need keep >= 0, regen_delay > 0, heartbeat > 0")
        if self.watchdog <= self.heartbeat or self.sticky < 0.0 or self.acceptors < 1:
            raise ValueError("TokenConfig: need watchdog > heartbeat, sticky >= 0, acceptors >= 1")
        if self.widen < 0.0:
            raise ValueError("TokenConfig: need widen >= 0")
        if 0.0 < self.reply_window < self.ack_timeout or self.reply_window < 0.0:
            raise ValueError("TokenConfig: need reply_window 0 or >= ack_timeout")
        if self.roster_ttl <= 0.0:
            raise ValueError("TokenConfig: need roster_ttl > 0")


@dataclass(frozen=True)
class Broadcast:
    """Publish ``msg`` to every node (pub/sub)."""

    msg: BroadcastMessage


@dataclass(frozen=True)
class Send:
    """Send ``msg`` as a query to ``recipient``; feed its answer to ``on_reply`` (or
    ``on_no_reply`` when none comes within ``TokenConfig.query_timeout``; the node resends
    on its own timer every ``ack_timeout``)."""

    recipient: str
    msg: DirectMessage


@dataclass(frozen=True)
class Reply:
    """Answer the query being handled with ``msg``."""

    msg: ReplyMessage


@dataclass(frozen=True)
class Store:
    """Write the acceptor state ``data`` to stable storage before anything else happens
    (in particular before the answer to the query being handled is sent)."""

    data: bytes


@dataclass(frozen=True)
class Granted:
    """The local agent holds ``token`` now; it must call ``release`` when done."""

    token: Token


@dataclass(frozen=True)
class Passed:
    """``recipient`` took the token: this node no longer holds it."""

    recipient: str
    seq: int


@dataclass(frozen=True)
class Committed:
    """The agent's Φ update is chosen (stored by a majority of acceptors) and the verdict
    came before its departure: the robot departs on it (and publishes it)."""

    robot: str
    epoch: int
    seq: int


@dataclass(frozen=True)
class Withdrawn:
    """The agent's Φ update is not chosen in time: the robot stays on ``trajectory`` (its
    previous one, None if it had none), must not publish the update and must plan again.
    If it is chosen later after all, Φ also keeps the previous one (its ghost)."""

    robot: str
    epoch: int
    seq: int
    trajectory: list[list[float]] | None
    reason: str


@dataclass(frozen=True)
class Revoked:
    """The token granted to the agent is superseded (a newer ballot exists): drop the
    plan, do not ``release``; the node asks for the token again."""

    epoch: int
    seq: int
    reason: str


@dataclass(frozen=True)
class Recreated:
    """This node won an election: it holds the token under a new ballot (epoch ``epoch``)."""

    epoch: int
    origin: str


@dataclass(frozen=True)
class RosterApplied:
    """A roster change is chosen (this node proposed it, or an election of this node
    found it stored), or, with ``refused``, dropped by the holder and why (it would change
    nothing, it was superseded, or it was not applied within ``roster_ttl``)."""

    change: RosterChange
    members: tuple[str, ...]
    acceptors: tuple[str, ...]
    refused: str | None = None


@dataclass(frozen=True)
class Log:
    """Something worth a log line (give-ups, refusals, elections)."""

    text: str


Action: TypeAlias = (
    Broadcast
    | Send
    | Reply
    | Store
    | Granted
    | Passed
    | Committed
    | Withdrawn
    | Revoked
    | Recreated
    | RosterApplied
    | Log
)


def majority(acceptors: list[str] | tuple[str, ...]) -> int:
    """How many of ``acceptors`` make a quorum."""
    return len(acceptors) // 2 + 1


def departure(knots: Sequence[Sequence[float]]) -> float | None:
    """When the robot leaves the first knot's position (None: it never moves)."""
    x0, y0 = knots[0][1], knots[0][2]
    last = knots[0][0]
    for t, x, y in knots:
        if x != x0 or y != y0:
            return last
        last = t
    return None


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
