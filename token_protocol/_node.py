"""The state every part of a :class:`~token_protocol.core.TokenNode` shares."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from token_protocol._base import Action, TokenConfig
from token_protocol._regen import Key, Knots, Lineage
from token_protocol._state import Event, State
from token_protocol.messages import Handover, Regenerated, Snapshot, Token, TokenRequest

MEMORY = 32
"""Versions remembered for duplicate acks and late-ack detection."""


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


class NodeState:
    """Every field of a node; the parts (handover, commit rule, recovery) subclass it."""

    def __init__(
        self,
        robot: str,
        config: TokenConfig | None,
        now: float,
        peers: Iterable[str],
    ) -> None:
        self.robot = robot
        self.config = config if config is not None else TokenConfig()
        self._token: Token | None = None  # held (holder) or in flight (handing over)
        self._flight: Flight | None = None
        self._using = False
        self._wants = False
        self._req: TokenRequest | None = None
        self._next_req = max(0, int(now * 1000))  # grows across restarts on a shared clock
        self._next_repeat: float | None = None
        self._pending: dict[str, TokenRequest] = {}
        self._suspects: set[str] = set()
        self._expired: dict[str, int] = {}
        self._lineage: Lineage = (0, "")  # newest adopted
        self._dead: Lineage | None = None  # newest this node declared dead
        self._decided: tuple[Key, str] | None = None  # last refused version, reason
        self._accepted: deque[Key] = deque(maxlen=MEMORY)
        self._given_up: deque[tuple[str, Key]] = deque(maxlen=MEMORY)
        self._live: set[str] = set(peers) - {robot}
        self._members: set[str] = {robot} | self._live
        self._believed: tuple[str, Key] | None = None
        self._holder_back = False  # the believed holder vanished and came back since
        self._quiet_until: float | None = None
        self._round: Round | None = None
        self._dropped: Token | None = None
        self._announce: Regenerated | None = None
        self._next_announce = -math.inf
        self._settle_until: float | None = None
        self._engaged: Lineage | None = None  # a lineage whose token this node took or served
        self._decide_at: float | None = None
        self._committed: dict[str, tuple[Knots, Key]] = {}
        self._confirmed: dict[str, Knots] = {}  # what each robot said it committed
        self._update: Update | None = None
        self.last_token: Token | None = None
        """The last token this node held or passed."""
        self.forks = 0
        """Late acks showing that a recipient we gave up on had taken the token."""
        self.yielded = 0
        """Tokens dropped because their lineage was superseded or declared dead."""
        self.regenerated = 0
        """Tokens this node regenerated."""

    if TYPE_CHECKING:  # defined by TokenNode, used by the parts

        @property
        def state(self) -> State: ...

        def _fire(self, event: Event, handler: Callable[[], list[Action]]) -> list[Action]: ...

        def _held(self) -> Token: ...

        def _serve(self, now: float) -> list[Action]: ...

        def _passed(self, f: Flight, now: float) -> list[Action]: ...

        def _merge_pending(self) -> None: ...

        def on_request(self, msg: TokenRequest, now: float) -> list[Action]: ...
