"""COBRA fleet: the distributed token (sans-IO core, wire messages, in-memory network).

``messages``: pydantic models and the msgpack envelope; ``core``: :class:`TokenNode`,
one state machine per robot, with regeneration of lost tokens and the commit rule;
The in-memory network is :mod:`simulator.vnet`. The protocol and its
guarantees: ``docs/PROTOCOL.md``. The robot that runs it is ``agents.robot``, its Zenoh
binding ``agents.process``. Import what you need from ``core`` and ``messages``.
"""

from token_protocol._base import GHOST, ghost_key, ghost_owner

__all__ = ["GHOST", "ghost_key", "ghost_owner"]
