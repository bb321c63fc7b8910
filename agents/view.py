"""The planning view for an agent's planner: late robots as extra obstacles.

The core (:class:`agents.agent_core.AgentCore` with ``use_progress``) puts the late robots'
Φ entries and lateness into :attr:`agents.agent_core.Plan.late`; :func:`plan_with_view` plans
against Φ plus where those bodies will be (:func:`execution.planning_view.shifted_obstacle`:
each robot alone, from its lateness; an agent has no precedence graph, so unlike the fast
simulation's view it does not foresee who will wait for whom). If nothing can be planned
against the view, it plans against Φ alone. A planner takes extra obstacles if its
``occupancy`` gives one (:class:`planner.planners.BestResponsePlanner`: TERP does); the
others plan against Φ.
"""

from __future__ import annotations

from agents.agent_core import Plan
from execution.planning_view import shifted_obstacle
from planner.planners import BestResponsePlanner
from planner.reservations import Occupancy
from planner.trajectory import Trajectory

VIEW_PLANNERS: tuple[str, ...] = ("terp",)
"""Planners that take the view's extra obstacles (``--use-progress`` needs one)."""


def plan_with_view(
    planner: BestResponsePlanner, start: int, goal: int, p: Plan, deadline: float | None
) -> Trajectory | None:
    """The best response to ``p`` (see module docstring)."""
    extra: list[Occupancy] = []
    for other, late, resume in p.late:
        occ = planner.occupancy(other)
        if occ is None:
            break  # a planner without extra obstacles: Φ alone
        o = shifted_obstacle(occ, other, late, p.t_min, planner.params.delta, resume=resume)
        if o is not None:
            extra.append(o)
    if extra:
        traj = planner.plan(start, goal, p.t_min, p.t_depart, p.reserved, deadline, extra)
        if traj is not None:
            return traj
    return planner.plan(start, goal, p.t_min, p.t_depart, p.reserved, deadline)
