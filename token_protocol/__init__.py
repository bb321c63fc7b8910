"""COBRA fleet: the distributed token (sans-IO core, wire messages, in-memory network).

``messages``: pydantic models and the msgpack envelope; ``core``: :class:`TokenNode`,
one state machine per robot, with regeneration of lost tokens and the commit rule;
The in-memory network is :mod:`simulator.vnet`. The protocol and its
guarantees: ``docs/PROTOCOL.md``. The Zenoh binding is ``agents.process``.
"""

from token_protocol._state import HOLDER_STATES, State, StateError
from token_protocol.core import (
    GHOST,
    Action,
    Broadcast,
    Committed,
    Granted,
    Log,
    Passed,
    Recreated,
    Reply,
    Revoked,
    SendHandover,
    TokenConfig,
    TokenNode,
    Withdrawn,
    compact,
    ghost_key,
    ghost_owner,
)
from token_protocol.messages import (
    MAX_MESSAGE_BYTES,
    BroadcastMessage,
    Entry,
    Handover,
    HandoverAck,
    ProtocolError,
    Regenerated,
    Snapshot,
    Token,
    TokenRequest,
    TokenSeen,
    decode,
    encode,
)

__all__ = [
    "GHOST",
    "HOLDER_STATES",
    "MAX_MESSAGE_BYTES",
    "Action",
    "Broadcast",
    "BroadcastMessage",
    "Committed",
    "Entry",
    "Granted",
    "Handover",
    "HandoverAck",
    "Log",
    "Passed",
    "Recreated",
    "ProtocolError",
    "Regenerated",
    "Reply",
    "Revoked",
    "SendHandover",
    "Snapshot",
    "State",
    "StateError",
    "Token",
    "TokenConfig",
    "TokenNode",
    "TokenRequest",
    "TokenSeen",
    "Withdrawn",
    "compact",
    "ghost_key",
    "ghost_owner",
    "decode",
    "encode",
]
