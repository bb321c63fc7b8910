"""Pure helpers of regeneration and the commit rule (no state, no I/O).

A lineage is ``(epoch, origin)``; a key ``(epoch, origin, seq)`` orders token versions
across lineages. :func:`merge` builds the Φ, queue and ``served`` map of a regenerated
token from the :class:`~token_protocol.messages.Snapshot` of every voter; :func:`departure`
reads from a trajectory when its robot leaves its start (the commit deadline).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeAlias

from token_protocol.messages import Snapshot, Token

Lineage: TypeAlias = tuple[int, str]
"""``(epoch, origin)`` of a token; genesis is ``(0, "")``."""
Key: TypeAlias = tuple[int, str, int]
"""``(epoch, origin, seq)``: a token version, comparable across lineages."""
Knots: TypeAlias = list[list[float]]


def lineage_of(tok: Token) -> Lineage:
    """The lineage of ``tok``."""
    return (tok.epoch, tok.origin)


def key_of(tok: Token) -> Key:
    """The version key of ``tok``."""
    return (tok.epoch, tok.origin, tok.seq)


def departure(knots: Knots) -> float | None:
    """When the robot leaves the first knot's position (None: it never moves)."""
    x0, y0 = knots[0][1], knots[0][2]
    last = knots[0][0]
    for t, x, y in knots:
        if x != x0 or y != y0:
            return last
        last = t
    return None


def merge(reports: Mapping[str, Snapshot]) -> tuple[dict[str, Knots], list[str], dict[str, int]]:
    """Φ, queue and ``served`` of a token regenerated from the voters' ``reports``.

    Each robot's entry is its own report if it sent one (it knows which trajectory it is
    committed to follow), else the newest (by key) any voter has seen. The queue is the
    one of the freshest dropped token, then the other waiting voters by request time;
    ``served`` is the per-robot maximum.
    """
    best: dict[str, tuple[Key, Knots]] = {}
    own: dict[str, Knots] = {}
    for name, snap in reports.items():
        for robot, entry in snap.entries.items():
            if robot == name:
                own[robot] = entry.knots
                continue
            key = (entry.epoch, entry.origin, entry.seq)
            cur = best.get(robot)
            if cur is None or key > cur[0]:
                best[robot] = (key, entry.knots)
    phi = {robot: knots for robot, (_, knots) in best.items()}
    phi.update(own)
    queue: list[str] = []
    dropped = [s for s in reports.values() if s.held_seq is not None]
    if dropped:
        freshest = max(dropped, key=lambda s: (s.held_seq or 0, s.robot))
        queue = list(freshest.queue)
    waiting = sorted((s.waiting.t, s.robot) for s in reports.values() if s.waiting is not None)
    queue += [robot for _, robot in waiting if robot not in queue]
    served: dict[str, int] = {}
    for snap in reports.values():
        for robot, req_id in snap.served.items():
            served[robot] = max(served.get(robot, -1), req_id)
    return phi, queue, served
