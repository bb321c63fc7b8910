"""Records the parts of a :class:`~token_protocol.core.TokenNode` keep, and what the parts
may ask of the node that owns them (:class:`Owner`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from token_protocol._regen import Knots, Lineage
from token_protocol.messages import Handover, Snapshot, Token, TokenRequest

if TYPE_CHECKING:
    from token_protocol._base import Action, TokenConfig
    from token_protocol._state import State


@dataclass
class Flight:
    """The handover in progress: the current attempt and when it fails."""

    recipient: str
    msg: Handover
    attempt: int
    deadline: float
    exhausted: bool = False


@dataclass
class Update:
    """The agent's own Φ entry released as ``(lineage, seq)``, not yet committed."""

    knots: Knots
    prev: Knots | None
    lineage: Lineage
    seq: int
    depart_by: float | None


@dataclass
class Round:
    """This node declared ``lineage`` dead; snapshots received for it, by sender."""

    lineage: Lineage
    next_repeat: float
    reports: dict[str, Snapshot] = field(default_factory=dict)


class Owner(Protocol):
    """What :class:`~token_protocol._recovery.Recovery` may read of and ask from the node
    that owns it: the handover state is the node's, changed only by these methods."""

    robot: str
    config: TokenConfig

    @property
    def state(self) -> State: ...

    @property
    def token(self) -> Token | None: ...

    @property
    def flight(self) -> Flight | None: ...

    @property
    def wants(self) -> bool: ...

    @property
    def request(self) -> TokenRequest | None: ...

    def drop(self, reason: str, now: float) -> list[Action]: ...

    def ask(self, now: float) -> list[Action]: ...

    def serve(self, now: float) -> list[Action]: ...

    def passed(self, f: Flight, now: float) -> list[Action]: ...

    def install(self, tok: Token) -> None: ...

    def forgive(self, robot: str) -> None: ...
