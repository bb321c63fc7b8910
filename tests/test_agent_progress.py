"""The agent core with the bodies' progress: late robots in the plan, arrival by the body."""

from __future__ import annotations

import pytest
from test_planning_view import late_corridor
from test_precedence import corridor

from agents.agent_core import AgentConfig, AgentCore, Emit, Plan
from agents.view import plan_with_view
from evaluation.fastsim import run_cobra
from fleet.messages import Task
from fleet.recording import Recorder
from planner.terp import TerpParams, TerpPlanner
from planner.trajectory import Trajectory

EP = {"E0": (0.0, 0.0), "E1": (5.0, 0.0), "E2": (10.0, 0.0)}


def kinds(actions: list) -> list[str]:
    return [a.event.kind if isinstance(a, Emit) else type(a).__name__ for a in actions]


def test_progress_puts_late_robots_into_the_plan_and_the_body_completes_the_task() -> None:
    core = AgentCore("r0", EP, "E0", AgentConfig(use_progress=True))
    other = Trajectory([(0.0, 10.0, 0.0), (4.0, 10.0, 4.0)])
    core.handle_task(Task(goal="E1"), 0.0)
    core.handle_progress("r1", 1.0, 3.0, True, None, 1.0)  # r1 stopped, 3 s late at t = 1
    core.handle_progress("r2", 1.0, 0.1, False, None, 1.0)  # r2 on time (below threshold)
    core.handle_progress("r3", 1.0, 2.0, True, None, 1.0, resume_at=9.0)  # stopped until 9
    phi = {"r1": other, "r2": other, "r3": other}
    (p,) = [a for a in core.handle_token(phi, 2.0) if isinstance(a, Plan)]
    # r1 stands: 1 s later by now; r3 said when it goes on
    assert [(round(late, 6), resume) for _, late, resume in p.late] == [(4.0, None), (3.0, 9.0)]
    traj = Trajectory([(p.t_min, 0.0, 0.0), (p.t_depart, 0.0, 0.0), (p.t_depart + 5, 5.0, 0.0)])
    core.handle_plan(traj, 2.5)
    arrive = traj.arrival_time
    core.handle_progress("r0", 3.0, 0.0, False, (0.0, 0.0), 3.0)  # the body reports
    assert "departed" in kinds(core.handle_timer(p.t_depart))
    assert core.next_timer() is None  # from now on its progress says when it has arrived
    assert kinds(core.handle_timer(arrive + 1.0)) == []  # the plan says so, the body not
    assert kinds(core.handle_progress("r0", arrive + 2, 2.0, False, (4.0, 0.0), arrive + 2)) == []
    done = core.handle_progress("r0", arrive + 3, 0.0, False, (5.0, 0.0), arrive + 3.1)
    assert kinds(done) == ["arrived"] and core.phase == "idle"
    assert core.records[-1].arrival == arrive + 3  # the body's arrival, as its progress said


def test_without_progress_the_core_is_as_before() -> None:
    core = AgentCore("r0", EP, "E0", AgentConfig())
    core.handle_task(Task(goal="E1"), 0.0)
    assert core.handle_progress("r1", 1.0, 3.0, True, None, 1.0) == []
    (p,) = [a for a in core.handle_token({}, 1.0) if isinstance(a, Plan)]
    assert p.late == ()


def test_plan_with_view_waits_for_a_late_robot_and_falls_back_to_phi() -> None:
    env = corridor()
    rec = Recorder("corridor", env.name, "fastsim", {})
    run_cobra(env, late_corridor(False, rec))
    r0 = Trajectory(rec.rec.commits_of("r0")[0].knots)
    tp = TerpPlanner(env.roadmap, TerpParams(delta=0.5, radius=0.4, vmax=1.0))
    s, g = env.endpoint_vertex("D1"), env.endpoint_vertex("D2")
    plain = Plan("D1", "D2", 10.0, 13.0, (r0,))
    late = Plan("D1", "D2", 10.0, 13.0, (r0,), late=((r0, 14.0, None),))  # r0 stands at x = 3
    a = plan_with_view(tp, s, g, plain, None)
    b = plan_with_view(tp, s, g, late, None)
    assert a is not None and b is not None
    assert a.arrival_time < 28.0  # against Φ alone: as if r0 were gone
    assert b.arrival_time >= r0.arrival_time + 14.0  # behind r0 as it will really drive
    # a late robot parked on the goal's only way in: no plan against the view, Φ is used
    stuck = Plan("D1", "D2", 10.0, 13.0, (r0,), late=((r0, 1e4, None),))
    c = plan_with_view(tp, s, g, stuck, None)
    assert c is not None and c.arrival_time == a.arrival_time


def test_plan_with_view_takes_any_planner_of_the_one_interface() -> None:
    """SIPP (``occupancy`` None) takes the view as holds through the same call: behind the
    late r0 as it will really drive, Φ alone when the view leaves no plan; TERP's
    step-grid obstacles are refused (issue 28)."""
    from planner.planners import make_planner

    env = corridor()
    rec = Recorder("corridor", env.name, "fastsim", {})
    run_cobra(env, late_corridor(False, rec))
    r0 = Trajectory(rec.rec.commits_of("r0")[0].knots)
    params = TerpParams(delta=0.5, radius=0.4, vmax=1.0)
    sipp = make_planner("sipp", env.roadmap, params)
    s, g = env.endpoint_vertex("D1"), env.endpoint_vertex("D2")
    plain = Plan("D1", "D2", 10.0, 13.0, (r0,))
    late = Plan("D1", "D2", 10.0, 13.0, (r0,), late=((r0, 14.0, None),))
    a, b = plan_with_view(sipp, s, g, plain, None), plan_with_view(sipp, s, g, late, None)
    assert sipp.occupancy(r0) is None and a is not None and b is not None
    assert a.arrival_time < 28.0 and b.arrival_time >= r0.arrival_time + 14.0
    stuck = Plan("D1", "D2", 10.0, 13.0, (r0,), late=((r0, 1e4, None),))
    c = plan_with_view(sipp, s, g, stuck, None)
    assert c is not None and c.arrival_time == a.arrival_time
    occ = TerpPlanner(env.roadmap, params).occupancy(r0)
    with pytest.raises(ValueError, match="holds"):
        sipp.plan(s, g, 10.0, 13.0, [r0], None, [occ])
