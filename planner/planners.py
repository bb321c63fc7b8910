"""The choice of best-response planner: ``make_planner(name, roadmap, params)``.

``terp`` = TERP (arrival step, δ grid); ``terp-ref`` = TERP with the 2015 study's cost
(free waiting at the goal, 1% motion penalty); ``sipp`` = continuous-time SIPP.

Both planners share one interface, :class:`BestResponsePlanner`: ``plan(start, goal, t_min,
t_depart, reserved, deadline=None, extra=()) -> Trajectory | None`` with vertex ids, plus
``params``, ``stats`` and ``occupancy(traj)``. ``extra`` are more obstacles (the planning
view of late robots, :mod:`execution.planning_view`) in the form the planner takes: a
planner whose ``occupancy(traj)`` gives a step-grid :class:`~planner.reservations.Occupancy`
(TERP) takes those; one whose ``occupancy`` is None (SIPP: continuous time) takes
:class:`~planner.sipp.Hold`s (a disc standing somewhere during an interval). The view
builds whichever the planner's ``occupancy`` says (:func:`execution.planning_view.view_obstacles`):
no planner is named anywhere.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any, Final, Protocol

from planner.environment import Roadmap
from planner.reservations import Occupancy
from planner.sipp import Hold, SippPlanner
from planner.terp import PlanStats, Reserved, TerpParams, TerpPlanner
from planner.trajectory import Trajectory

Obstacle = Occupancy | Hold
"""An ``extra`` obstacle: a step-grid occupancy (TERP) or a hold (SIPP)."""

PLANNERS: Final[tuple[str, ...]] = ("terp", "terp-ref", "sipp")
"""Planner names accepted by :func:`make_planner` (and ``--planner`` on the CLI)."""

DEFAULT_PLANNER: Final[str] = "sipp"
"""The planner used when none is named (SIPP since issue 14: earlier arrivals, and at 50
robots no slower than TERP at the median; docs/BENCHMARKS.md)."""

PLANNING_WINDOW: Final[float] = 3.0
"""The default planning window w (s): a robot departs w after it asks to plan (rounded up
to δ; the adaptive window starts there). Every component's default (the agents, the
simulations, the monitor's deadline bound, the launchers and ``cobra sim``) is this one."""


class BestResponsePlanner(Protocol):
    """What the simulator and the agents need from a planner."""

    roadmap: Roadmap
    params: TerpParams
    stats: PlanStats

    def plan(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_depart: float,
        reserved: Iterable[Reserved],
        deadline: float | None = None,
        extra: Sequence[Any] = (),
    ) -> Trajectory | None:
        """Best response from ``start`` to ``goal`` avoiding ``reserved`` and ``extra``
        (:data:`Obstacle`s of this planner's form, see the module docstring; each
        planner types its own); ``deadline``: an instant of the planner's clock, past
        which it returns None."""
        ...

    def occupancy(self, traj: Trajectory) -> Occupancy | None:
        """``traj`` (a body of our radius) on the step grid, what a grid planner's
        ``extra`` is built from; None: this planner takes :class:`~planner.sipp.Hold`s."""
        ...


def make_planner(
    name: str,
    roadmap: Roadmap,
    params: TerpParams,
    *,
    reference_cost: bool = False,
    clock: Callable[[], float] | None = None,
) -> BestResponsePlanner:
    """A new planner by name; ``reference_cost`` selects TERP's 2015-study cost; ``clock``
    (the driver's, e.g. ``time.monotonic``) times plans and bounds them by ``deadline``."""
    if name in ("terp", "terp-ref"):
        ref = reference_cost or name == "terp-ref"
        return TerpPlanner(roadmap, params, clock=clock, reference_cost=ref)
    if name == "sipp":
        if reference_cost:
            raise ValueError("planner: --reference-cost is a TERP option")
        return SippPlanner(roadmap, params, clock=clock)
    raise ValueError(f"planner: unknown planner {name!r} (choose from {', '.join(PLANNERS)})")
