"""Deferred handling of background messages in an idle robot.

Every token handover makes two broadcasts that every robot receives: the new holder's
``TokenSeen`` beacon and, once it is committed, the previous holder's trajectory. When 50
robots share 2 cores, waking 50 event loops for them at the same moment is what delays
the next handover (the recipient waits for a core behind the others; BENCHMARKS.md, #5).
A robot that neither wants nor holds the token, and awaits no verdict on its own plan,
gains nothing from handling them at once.

So the Zenoh callback (on Zenoh's thread) only appends the message with its arrival time
to the inbox; ``push`` says whether the loop must handle the inbox now. It must when the
robot is *urgent* (waiting for the token, holder, handing over, or a released plan waits
for its verdict), and for every message that is not deferrable (anything but beacons,
requests and trajectories, e.g. an operator's roster change; anything unreadable is not
deferrable either). The token's accepts, prepares and handovers are queries, which never
pass through the inbox: an acceptor answers at once.
Otherwise the loop drains the inbox before it handles any other input and at its next
timer tick (at most 0.25 s later, at a phase of its own, so the fleet's work is spread).

Deferring is equivalent to a longer delivery delay of those messages. The loop handles
them in arrival order, with their arrival time as ``now``, and before any later input.
So a core sees the same inputs in the same order as without the inbox, only later.

Pure: no zenoh, no asyncio; ``push`` may be called from any thread.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

from token_protocol.token_messages import peek_type

DEFERRABLE: frozenset[str] = frozenset({"TokenSeen", "TokenRequest"})
"""Broadcast types an idle robot may handle late."""


class Item(NamedTuple):
    """One received message: ``kind`` (``broadcast`` or ``trajectory``), key, payload,
    arrival time (fleet s)."""

    kind: str
    key: str
    data: bytes
    now: float


def deferrable(kind: str, data: bytes) -> bool:
    """May an idle robot handle this message late?"""
    if kind == "trajectory":
        return True
    return kind == "broadcast" and peek_type(data) in DEFERRABLE


class Inbox:
    """FIFO of received messages, filled on Zenoh's thread, drained on the loop."""

    def __init__(self) -> None:
        self._q: deque[Item] = deque()
        self.urgent = True
        """Set by the loop: the robot must handle every message at once."""

    def push(self, kind: str, key: str, data: bytes, now: float) -> bool:
        """Queue a message; True if the loop must drain the inbox now."""
        self._q.append(Item(kind, key, data, now))
        return self.urgent or not deferrable(kind, data)

    def drain(self) -> list[Item]:
        """Every queued message, oldest first (safe against concurrent ``push``)."""
        out = []
        while True:
            try:
                out.append(self._q.popleft())
            except IndexError:
                return out

    def __len__(self) -> int:
        return len(self._q)
