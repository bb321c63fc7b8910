"""COBRA fleet: the distributed token (sans-IO core, wire messages, in-memory network).

``messages``: pydantic models and the msgpack envelope; ``core``: :class:`TokenNode`,
one state machine per robot; ``memnet``: an in-memory network for tests and simulation.
The Zenoh binding is a later issue.
"""

from token_protocol._state import HOLDER_STATES, State, StateError
from token_protocol.core import (
    Action,
    Broadcast,
    Granted,
    Log,
    Passed,
    Reply,
    SendHandover,
    TokenConfig,
    TokenNode,
    compact,
)
from token_protocol.messages import (
    MAX_MESSAGE_BYTES,
    Handover,
    HandoverAck,
    ProtocolError,
    Token,
    TokenRequest,
    decode,
    encode,
)

__all__ = [
    "HOLDER_STATES",
    "MAX_MESSAGE_BYTES",
    "Action",
    "Broadcast",
    "Granted",
    "Handover",
    "HandoverAck",
    "Log",
    "Passed",
    "ProtocolError",
    "Reply",
    "SendHandover",
    "State",
    "StateError",
    "Token",
    "TokenConfig",
    "TokenNode",
    "TokenRequest",
    "compact",
    "decode",
    "encode",
]
