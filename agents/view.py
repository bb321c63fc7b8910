"""The planning view for an agent's planner: late robots as extra obstacles.

The core (:class:`agents.agent_core.AgentCore` with ``use_progress``) puts the late robots'
Φ entries and lateness into :attr:`agents.agent_core.Plan.late`; :func:`plan_with_view` plans
against Φ plus where those bodies will be (:func:`execution.planning_view.shifted_obstacle`:
each robot alone, from its lateness; an agent has no precedence graph, so unlike the fast
simulation's view it does not foresee who will wait for whom). If nothing can be planned
against the view, it plans against Φ alone. Every planner takes the view, in its own
form (:func:`execution.planning_view.shifted_view`: TERP's step grid, SIPP's holds).

A :class:`~agents.speculation.Speculated` request (speculative planning, issue 27) is
answered with its candidate if the exact judge finds it still valid against what changed
(:func:`~agents.speculation.still_valid`, discs of the planner's radius); else planned.
"""

from __future__ import annotations

from agents.agent_core import Plan
from agents.speculation import Speculated, still_valid
from execution.planning_view import shifted_view
from planner.planners import PLANNERS, BestResponsePlanner, Obstacle
from planner.trajectory import Trajectory

VIEW_PLANNERS: tuple[str, ...] = PLANNERS
"""Planners that take the view's extra obstacles (all of them, since issue 28)."""


def plan_with_view(
    planner: BestResponsePlanner, start: int, goal: int, p: Plan, deadline: float | None
) -> Trajectory | None:
    """The best response to ``p`` (see module docstring)."""
    if isinstance(p, Speculated) and still_valid(p, planner.params.radius):
        return p.candidate
    extra: list[Obstacle] = []
    for other, late, resume in p.late:
        extra += shifted_view(planner, other, late, p.t_min, resume=resume)
    if extra:
        traj = planner.plan(start, goal, p.t_min, p.t_depart, p.reserved, deadline, extra)
        if traj is not None:
            return traj
    return planner.plan(start, goal, p.t_min, p.t_depart, p.reserved, deadline)
