"""Configuration, actions and compaction of the token protocol (see :mod:`token_protocol.core`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

from pydantic import TypeAdapter

from token_protocol.messages import (
    BroadcastMessage,
    Handover,
    HandoverAck,
    Phi,
    Token,
    WireTrajectory,
)

TRAJECTORY: TypeAdapter[list[list[float]]] = TypeAdapter(WireTrajectory)
"""Validates one wire trajectory."""
GHOST = "@start"
"""Suffix of the Φ key reserving the start of a robot's unconfirmed update (commit rule).
The only definition: everything else asks :func:`ghost_key` and :func:`ghost_owner`."""


def ghost_key(robot: str) -> str:
    """The Φ key of ``robot``'s ghost (the reserved start of its unconfirmed update)."""
    return robot + GHOST


def ghost_owner(key: str) -> str | None:
    """The robot whose ghost Φ key ``key`` is (None: ``key`` names a robot)."""
    return key[: -len(GHOST)] if key.endswith(GHOST) else None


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
    """

    ack_timeout: float = 0.5
    retries: int = 2
    take_margin: float = 0.25
    request_repeat: float = 1.0
    keep: float = 0.0
    regen_delay: float = 0.5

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
    """The agent's last Φ update is held by a live peer (version ``(epoch, seq)``) and the
    verdict came before its departure: the robot departs on it (and publishes it)."""

    robot: str
    epoch: int
    seq: int


@dataclass(frozen=True)
class Withdrawn:
    """The agent's Φ update released as version ``(epoch, seq)`` is not committed: the
    robot stays on ``trajectory`` (its previous one, None if it had none), must not publish
    the update and must plan again (call ``want``). If a peer took it after all (its ack was
    lost, or came after departure), Φ also reserves where the update starts (a ghost)."""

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
class Recreated:
    """This node regenerated the lost token as lineage ``(epoch, origin)``."""

    epoch: int
    origin: str


@dataclass(frozen=True)
class Log:
    """Something worth a log line (give-ups, refusals, forks)."""

    text: str


Action: TypeAlias = (
    Broadcast
    | SendHandover
    | Reply
    | Granted
    | Passed
    | Committed
    | Withdrawn
    | Revoked
    | Recreated
    | Log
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
