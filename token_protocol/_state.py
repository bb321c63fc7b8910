"""States, input events and the allowed transitions of a :class:`~token_protocol.node.TokenNode`.

The table :data:`TRANSITIONS` maps ``(state, event)`` to the set of states the node may
be in after handling that event; the node checks every transition against it (as h11
does with its ``_state`` table). A pair that is not in the table is a usage error
(``release`` while not using), raised before any state changes. The specification in
words is ``docs/PROTOCOL.md``.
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
    """Holder; its state is chosen, nobody local uses it, nobody is queued."""
    PROPOSING = "proposing"
    """Holder; a proposal (a commit, a reservation for the next holder, a roster change)
    waits for a majority of acceptors."""
    HANDING_OVER = "handing-over"
    """The reservation for the next holder is chosen; the token is on its way to it."""
    ELECTING = "electing"
    """Asking the acceptors for promises of a new ballot (the token was lost)."""


HOLDER_STATES: Final = frozenset({State.USING, State.IDLE, State.PROPOSING})
"""States in which a node proposes under its ballot."""


class Event(enum.Enum):
    """Inputs of the state machine (one per public ``TokenNode`` method)."""

    WANT = "want"
    CANCEL = "cancel"
    RELEASE = "release"
    REQUEST = "on_request"
    HANDOVER = "on_handover"
    REPLY = "on_reply"
    NO_REPLY = "on_no_reply"
    PEER_GONE = "on_peer_gone"
    PEER_ALIVE = "on_peer_alive"
    TOKEN_SEEN = "on_token_seen"
    COMMITTED = "on_committed"
    ROSTER = "on_roster"
    TIMER = "handle_timer"


class StateError(RuntimeError):
    """An input that is not allowed in the node's current state, or an internal bug."""


_ALL: Final = frozenset(State)
_N, _W, _U, _I, _P, _H, _E = (State.NONE, State.WAITING, State.USING, State.IDLE,
                              State.PROPOSING, State.HANDING_OVER, State.ELECTING)  # fmt: skip
_LOSE: Final = frozenset({_N, _W})
"""Where a holder, sender or candidate ends up when it learns it was superseded."""
_WIN: Final = frozenset({_E, _P, _I, _U, _H})
"""Where an election may lead at once (a one-acceptor fleet decides synchronously)."""


def _table() -> dict[tuple[State, Event], frozenset[State]]:
    t: dict[tuple[State, Event], frozenset[State]] = {}
    for s in State:  # bookkeeping leaves the state alone
        for e in (Event.PEER_ALIVE, Event.COMMITTED):
            t[s, e] = frozenset({s})
    # the agent's wishes
    t[_N, Event.WANT] = frozenset({_W})
    t[_W, Event.WANT] = frozenset({_W})
    t[_U, Event.WANT] = frozenset({_U})
    t[_I, Event.WANT] = frozenset({_U, _I, _P, _H}) | _LOSE  # a removed holder hands over
    for s in (_P, _H, _E):
        t[s, Event.WANT] = frozenset({s})
    for s in (_N, _I, _P, _H, _E):
        t[s, Event.CANCEL] = frozenset({s})
    t[_W, Event.CANCEL] = frozenset({_N})
    t[_U, Event.RELEASE] = frozenset({_I, _P, _H}) | _LOSE  # its own acceptor may refuse
    # a holder serves a request or a roster change by proposing; others just note it
    for e in (Event.REQUEST, Event.ROSTER):
        for s in (_N, _W, _U, _P, _H, _E):
            t[s, e] = frozenset({s})
        t[_I, e] = frozenset({_I, _P, _H}) | _LOSE  # its own acceptor may refuse at once
    # a handover makes its recipient a holder (any older token it had is dropped)
    for s in State:
        t[s, Event.HANDOVER] = frozenset({s, _U, _I, _P}) | (_LOSE if s in (_U, _I, _P) else set())
    # answers: chosen (commit, hand over, serve), superseded, elected, handed over
    t[_N, Event.REPLY] = frozenset({_N})
    t[_W, Event.REPLY] = frozenset({_W})
    t[_U, Event.REPLY] = frozenset({_U})
    t[_I, Event.REPLY] = frozenset({_I})
    t[_P, Event.REPLY] = frozenset({_P, _I, _U, _H}) | _LOSE
    t[_H, Event.REPLY] = _WIN | _LOSE
    t[_E, Event.REPLY] = _WIN | _LOSE
    for s in State:
        t[s, Event.NO_REPLY] = t[s, Event.REPLY] | {s}
    # liveliness loss and news of another holder
    for e in (Event.PEER_GONE, Event.TOKEN_SEEN):
        for s in (_N, _W):
            t[s, e] = frozenset({s})
        t[_U, e] = frozenset({_U}) | _LOSE
        t[_I, e] = frozenset({_I, _P, _H}) | _LOSE  # its own acceptor may refuse at once | _LOSE
        t[_P, e] = frozenset({_P}) | _LOSE
        t[_H, e] = _WIN | _LOSE
        t[_E, e] = frozenset({_E}) | _LOSE
    # time: request repeats, retransmissions, withdrawals, elections, heartbeats
    t[_N, Event.TIMER] = _WIN | {_N}  # the sender of an unsettled offer elects again
    t[_W, Event.TIMER] = _WIN | {_W}
    t[_U, Event.TIMER] = frozenset({_U})
    t[_I, Event.TIMER] = frozenset({_I, _P, _H}) | _LOSE  # a passed-over robot is due
    t[_P, Event.TIMER] = frozenset({_P})
    t[_H, Event.TIMER] = _WIN | _LOSE
    t[_E, Event.TIMER] = _WIN | _LOSE
    return t


TRANSITIONS: Final[dict[tuple[State, Event], frozenset[State]]] = _table()
"""Every allowed transition: ``(state, input)`` -> the states a node may be in next."""


def check(src: State, event: Event, dst: State) -> None:
    """Raise :class:`StateError` unless ``src --event--> dst`` is in :data:`TRANSITIONS`."""
    allowed = TRANSITIONS.get((src, event))
    if allowed is None or dst not in allowed:
        raise StateError(f"transition {src.value} --{event.value}--> {dst.value} not allowed")
