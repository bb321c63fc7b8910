"""States, input events and the allowed transitions of a :class:`~token_protocol.core.TokenNode`.

The table :data:`TRANSITIONS` maps ``(state, event)`` to the set of states the node may
be in after handling that event; :class:`~token_protocol.core.TokenNode` checks every
transition against it (as h11 does with its ``_state`` table), so the table in the
``core`` module docstring and the code cannot drift apart silently. A pair that is not in
the table is a usage error (``release`` while not using, ``cancel`` while using), raised
before any state changes.

The table is built in two parts for reading: the handover (``_table``) and recovery
(``_fault_table``: yielding a stale token on news of a newer lineage or on a dead-lineage
snapshot, regenerating on a timer, serving once a regenerated token has settled). The
specification in words is ``docs/PROTOCOL.md``.
"""

from __future__ import annotations

import enum
from typing import Final


class State(enum.Enum):
    """Where a node stands with respect to the token."""

    NONE = "none"
    """Does not have the token and does not want it."""
    WAITING = "waiting"
    """Wants the token; broadcasts a request every ``request_repeat`` s."""
    USING = "using"
    """Holder; the local agent has it (granted) and will ``release`` it."""
    IDLE = "idle-holder"
    """Holder; nobody local uses it and nobody is queued."""
    HANDING_OVER = "handing-over"
    """Sent the token, waiting for the recipient's ack; not a holder."""


HOLDER_STATES: Final = frozenset({State.USING, State.IDLE})
"""States in which a node considers itself the holder (at most one node at a time)."""


class Event(enum.Enum):
    """Inputs of the state machine (one per public ``TokenNode`` method)."""

    WANT = "want"
    CANCEL = "cancel"
    REQUEST = "on_request"
    RELEASE = "release"
    HANDOVER = "on_handover"
    ACK = "on_ack"
    NO_REPLY = "on_no_reply"
    PEER_GONE = "on_peer_gone"
    TIMER = "handle_timer"
    PEER_ALIVE = "on_peer_alive"
    TOKEN_SEEN = "on_token_seen"
    COMMITTED = "on_committed"
    SNAPSHOT = "on_snapshot"
    REGENERATED = "on_regenerated"


class StateError(RuntimeError):
    """An input that is not allowed in the node's current state, or an internal bug."""


_N, _W, _U, _I, _H = State.NONE, State.WAITING, State.USING, State.IDLE, State.HANDING_OVER
_PASSIVE = (Event.REQUEST, Event.ACK, Event.NO_REPLY, Event.PEER_GONE, Event.TIMER)


def _table() -> dict[tuple[State, Event], frozenset[State]]:
    t: dict[tuple[State, Event], frozenset[State]] = {}
    for s in State:  # by default an input leaves the state alone
        for e in _PASSIVE:
            t[s, e] = frozenset({s})
    t[_N, Event.WANT] = frozenset({_W})
    t[_N, Event.CANCEL] = frozenset({_N})
    t[_N, Event.HANDOVER] = frozenset({_N, _I, _H})
    t[_W, Event.WANT] = frozenset({_W})
    t[_W, Event.CANCEL] = frozenset({_N})
    t[_W, Event.HANDOVER] = frozenset({_W, _U})
    t[_U, Event.WANT] = frozenset({_U})
    t[_U, Event.RELEASE] = frozenset({_I, _H})
    t[_U, Event.HANDOVER] = frozenset({_U})
    t[_I, Event.WANT] = frozenset({_U})
    t[_I, Event.CANCEL] = frozenset({_I})
    t[_I, Event.REQUEST] = frozenset({_I, _H})
    t[_I, Event.HANDOVER] = frozenset({_I})
    t[_I, Event.ACK] = frozenset({_I, _N})  # _N: a late ack shows the recipient has it
    for e in (Event.WANT, Event.CANCEL, Event.REQUEST):
        t[_H, e] = frozenset({_H})
    t[_H, Event.HANDOVER] = frozenset(State)  # a newer version implies our ack
    t[_H, Event.ACK] = frozenset({_N, _W, _H, _U, _I})
    for e in (Event.NO_REPLY, Event.PEER_GONE, Event.TIMER):
        t[_H, e] = frozenset({_H, _U, _I})
    return t


def _fault_table() -> dict[tuple[State, Event], frozenset[State]]:
    t: dict[tuple[State, Event], frozenset[State]] = {}
    for s in State:  # pure bookkeeping inputs
        t[s, Event.PEER_ALIVE] = t[s, Event.COMMITTED] = frozenset({s})
    # news of a newer lineage or of this lineage's death: a stale token is dropped
    for e in (Event.TOKEN_SEEN, Event.SNAPSHOT, Event.REGENERATED, Event.REQUEST,
              Event.PEER_GONE):  # fmt: skip
        t[_N, e] = frozenset({_N})
        t[_W, e] = frozenset({_W})
        t[_U, e] = frozenset({_U, _W})  # revoked: the agent still wants the token
        t[_I, e] = frozenset({_I, _N, _W})
        t[_H, e] = frozenset({_H, _N, _W})
    t[_N, Event.TIMER] = frozenset({_N, _I})  # every vote is in: regenerate
    t[_W, Event.TIMER] = frozenset({_W, _I})
    t[_I, Event.TIMER] = frozenset({_I, _H, _U})  # a regenerated token settled: serve
    t[_I, Event.WANT] = frozenset({_I})  # settling: no grant yet
    t[_U, Event.HANDOVER] = frozenset({_U, _W})  # a newer lineage arrives
    t[_I, Event.HANDOVER] = frozenset({_I, _N, _W, _U, _H})
    return t


def _union(
    *tables: dict[tuple[State, Event], frozenset[State]],
) -> dict[tuple[State, Event], frozenset[State]]:
    out: dict[tuple[State, Event], frozenset[State]] = {}
    for table in tables:
        for key, dsts in table.items():
            out[key] = out.get(key, frozenset()) | dsts
    return out


TRANSITIONS: Final[dict[tuple[State, Event], frozenset[State]]] = _union(_table(), _fault_table())
"""Every allowed transition: ``(state, input)`` -> the states a node may be in next."""


def check(src: State, event: Event, dst: State) -> None:
    """Raise :class:`StateError` unless ``src --event--> dst`` is in :data:`TRANSITIONS`."""
    allowed = TRANSITIONS.get((src, event))
    if allowed is None or dst not in allowed:
        raise StateError(f"transition {src.value} --{event.value}--> {dst.value} not allowed")
