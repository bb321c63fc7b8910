"""Speculative planning (issue 27): a robot plans while it waits for the token.

A robot waiting for the token keeps its *view* of Φ (:class:`PhiView`): the last token Φ
it saw, updated by every committed trajectory it receives. It plans its next task against
that view on its own computer (a :class:`~agents.agent_core.Plan` the driver runs like any
other). When the token comes, the plan the core asks for becomes a :class:`Speculated`
plan: the driver first checks the speculative ``candidate`` against ``changed`` (the token
Φ's entries that differ from the view it was planned against) with the exact judge
(:func:`still_valid`, :func:`planner.collision.first_conflicting`) and, if none conflicts,
answers with the candidate at once; otherwise it plans afresh against the token's Φ, as
without speculation. The argument that this is exactly as safe, and what it costs in
optimality, is in ``docs/PROTOCOL.md`` (*Speculative planning*).

Pure computation: no clock, no I/O.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from agents.agent_core import Plan
from planner.collision import first_conflicting
from planner.trajectory import Trajectory
from token_protocol import ghost_key


@dataclass(frozen=True)
class Speculated(Plan):
    """A plan request at a grant that comes with a speculative answer: answer with
    ``candidate`` if :func:`still_valid`, else plan as :class:`~agents.agent_core.Plan`."""

    candidate: Trajectory | None = None
    """The plan made against the robot's view of Φ."""
    changed: tuple[Trajectory, ...] = ()
    """The token Φ's entries (other robots') not in the view the candidate was made against."""
    departs: float = 0.0
    """The candidate's departure (its :attr:`Plan.t_depart`)."""


def still_valid(p: Speculated, radius: float) -> bool:
    """The candidate conflicts with none of the entries that changed since its view
    (discs of ``radius``, the planner's, judged exactly)."""
    if p.candidate is None:
        return False
    return first_conflicting(p.candidate, list(p.changed), radius, radius) is None


def changed_since(
    reserved: Iterable[Trajectory], view: Iterable[Trajectory]
) -> tuple[Trajectory, ...]:
    """The entries of ``reserved`` (the token's Φ) that are not in ``view`` (by value)."""
    seen = set(view)
    return tuple(t for t in reserved if t not in seen)


class PhiView:
    """A robot's latest view of Φ: Φ keys to trajectories, from the tokens it sees and the
    commits it receives (a robot's newer commit replaces its entry and drops its ghost)."""

    def __init__(self) -> None:
        self.entries: dict[str, Trajectory] = {}
        self.updates = 0
        """Changes seen (tokens and commits): a plan against an older count may be stale."""

    def token(self, phi: Mapping[str, Trajectory]) -> None:
        """A token's Φ (a grant, a release): the view becomes it."""
        self.entries = dict(phi)
        self.updates += 1

    def commit(self, robot: str, traj: Trajectory) -> None:
        """``robot`` committed ``traj`` (it departs on it): its old entry and ghost go."""
        self.entries[robot] = traj
        self.entries.pop(ghost_key(robot), None)
        self.updates += 1

    def others(self, robot: str) -> tuple[Trajectory, ...]:
        """The view's entries other than ``robot``'s own, sorted by key."""
        return tuple(t for k, t in sorted(self.entries.items()) if k != robot)
