"""The distributed token: Paxos with a moving proposer, as a sans-IO state machine.

:mod:`token_protocol.node`: :class:`TokenNode`, one per robot (commits stored by a
majority of acceptors, handovers, elections, roster changes); :mod:`token_protocol.acceptor`:
the acceptor it owns; :mod:`token_protocol.actions`: its config, the actions it returns
and the quorum rules; :mod:`token_protocol.token_messages`: the pydantic wire models and
their msgpack envelope; ``_state``: the transition table. The protocol and its
guarantees: ``docs/PROTOCOL.md``. The robot that runs it is :mod:`agents.robot`.

May import: nothing else of ours.
"""

from token_protocol.actions import GHOST, ghost_key, ghost_owner

__all__ = ["GHOST", "ghost_key", "ghost_owner"]
