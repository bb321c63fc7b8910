"""The sans-IO agent core on scripted event sequences."""

from __future__ import annotations

import pytest

from agents.agent_core import (
    AgentConfig,
    AgentCore,
    Commit,
    Emit,
    Plan,
    ReleaseToken,
    RequestToken,
)
from fleet.messages import Task
from planner.trajectory import Trajectory

EP = {"E0": (0.0, 0.0), "E1": (5.0, 0.0), "E2": (10.0, 0.0), "E3": (0.0, 5.0)}


def kinds(actions):
    out = []
    for a in actions:
        out.append(a.event.kind if isinstance(a, Emit) else type(a).__name__)
    return out


def plan_of(actions) -> Plan:
    (p,) = [a for a in actions if isinstance(a, Plan)]
    return p


def straight(p: Plan, speed: float = 1.0) -> Trajectory:
    x0, y0 = EP[p.start]
    x1, y1 = EP[p.goal]
    dur = ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 / speed
    return Trajectory([(p.t_min, x0, y0), (p.t_depart, x0, y0), (p.t_depart + dur, x1, y1)])


def test_full_cycle_and_fifo_queue():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    out = a.handle_task(Task(goal="E1", task_id="t1"), 0.2)
    assert kinds(out) == ["accepted", "RequestToken"]
    # a second task while waiting is queued, no second request
    assert kinds(a.handle_task(Task(goal="E2", task_id="t2"), 0.3)) == ["accepted"]
    out = a.handle_token({}, 1.0)
    p = plan_of(out)
    assert (p.start, p.goal) == ("E0", "E1")
    assert p.t_depart == pytest.approx(4.0)  # 1.0 + 3 s, on the 0.5 s grid
    traj = straight(p)
    out = a.handle_plan(traj, 1.01)
    assert kinds(out) == ["planned", "Commit", "ReleaseToken"]  # published before release
    rel = out[-1]
    assert isinstance(rel, ReleaseToken) and rel.phi["r1"] is traj
    assert a.next_timer() == pytest.approx(4.0)
    assert kinds(a.handle_timer(4.0)) == ["departed"]
    assert a.next_timer() == pytest.approx(traj.arrival_time)
    out = a.handle_timer(traj.arrival_time)
    assert kinds(out) == ["arrived", "RequestToken"]  # next queued task starts
    p2 = plan_of(a.handle_token({"r1": traj}, 10.0))
    assert (p2.start, p2.goal) == ("E1", "E2")
    assert [r.task_id for r in a.records] == ["t1", "t2"]


def test_rejects_goal_that_is_not_an_endpoint():
    a = AgentCore("r1", EP, "E0")
    out = a.handle_task(Task(goal="E99"), 0.0)
    assert kinds(out) == ["rejected"]
    assert out[0].event.reason == "goal 'E99' is not an endpoint"
    assert a.phase == "idle"
    assert kinds(a.handle_task(Task(goal="E1"), 1.0)) == ["accepted", "RequestToken"]


def test_rejects_goal_that_is_another_robots_destination_and_goes_on():
    a = AgentCore("r1", EP, "E0")
    a.handle_task(Task(goal="E2", task_id="bad", if_busy="reject"), 0.0)
    a.handle_task(Task(goal="E3", task_id="good"), 0.0)
    other = Trajectory([(0.0, 5.0, 0.0), (5.0, 10.0, 0.0)])  # r2 heads for E2
    out = a.handle_token({"r2": other}, 1.0)
    assert kinds(out) == ["rejected", "Plan"]
    assert out[0].event.reason == "goal E2 is the destination of robot r2"
    assert plan_of(out).goal == "E3"
    assert plan_of(out).reserved == (other,)


def test_only_rejected_tasks_release_the_token():
    a = AgentCore("r1", EP, "E0")
    a.handle_task(Task(goal="E2", if_busy="reject"), 0.0)
    out = a.handle_token({"r2": Trajectory.stationary(10.0, 0.0)}, 1.0)
    assert kinds(out) == ["rejected", "ReleaseToken"]
    assert a.phase == "idle"


def test_failed_plan_is_retried_later_while_holding_the_token():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1"), 0.0)
    p1 = plan_of(a.handle_token({}, 0.0))
    out = a.handle_plan(None, 0.0)  # no plan (zero planning cost: time did not move)
    assert kinds(out) == ["replanned", "Plan"]
    p2 = plan_of(out)
    assert p2.t_depart > p1.t_depart
    assert a.records[0].replans == 1
    # a plan that arrives after its departure time is not used either
    late = straight(p2)
    out = a.handle_plan(late, p2.t_depart + 0.1)
    assert kinds(out) == ["replanned", "Plan"]
    assert "after departure" in out[0].event.reason
    p3 = plan_of(out)
    out = a.handle_plan(straight(p3), p3.t_depart - 1.0)
    assert kinds(out) == ["planned", "Commit", "ReleaseToken"]
    assert a.records[0].replans == 2


def test_adaptive_window_starts_at_one_step_and_doubles():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5, adaptive=True))
    a.handle_task(Task(goal="E1"), 0.0)
    p = plan_of(a.handle_token({}, 10.0))
    assert p.t_depart == pytest.approx(10.5)
    windows = []
    now = 10.0
    for _ in range(4):
        now = p.t_depart + 0.01  # planning overran the departure
        p = plan_of(a.handle_plan(straight(p), now))
        windows.append(round(p.t_depart - now, 2))
    # w = 1 s, 2 s, then capped at the 3 s window; departures round up to the 0.5 s grid
    assert windows == [1.49, 2.49, 3.49, 3.49]


def test_stale_grant_is_passed_on():
    a = AgentCore("r1", EP, "E0")
    out = a.handle_token({"r2": Trajectory.stationary(5.0, 0.0)}, 0.0)
    assert kinds(out) == ["ReleaseToken"]


def test_bad_start_is_refused():
    with pytest.raises(ValueError, match="not an endpoint"):
        AgentCore("r1", EP, "nowhere")
    assert RequestToken() == RequestToken() and Commit is not None


def test_duplicate_task_ids_are_rejected_but_the_first_is_kept():
    a = AgentCore("r1", EP, "E0")
    assert kinds(a.handle_task(Task(goal="E1", task_id="x"), 0.0)) == ["accepted", "RequestToken"]
    out = a.handle_task(Task(goal="E2", task_id="x"), 0.1)
    assert kinds(out) == ["rejected"] and out[0].event.reason == "duplicate task id 'x'"
    assert [rec.task_id for _, rec in a.queue] == ["x"]


def test_plan_committed_while_still_moving_keeps_the_motion():
    """After a restart the robot may still be finishing a move when it plans again."""
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=1.0, delta=0.5))
    moving = Trajectory([(0.0, 0.0, 0.0), (10.0, 5.0, 0.0)])  # E0 -> E1, arrives at 10 s
    a.trajectory, a.at = moving, "E1"
    a.handle_task(Task(goal="E2"), 2.0)
    p = plan_of(a.handle_token({"r1": moving}, 2.0))
    assert p.t_min == pytest.approx(10.0)  # not before it has arrived
    out = a.handle_plan(straight(p), 2.1)
    (commit,) = [x for x in out if isinstance(x, Commit)]
    tr = commit.trajectory
    assert tr.start_time == pytest.approx(2.1)
    assert tr.position(5.0) == pytest.approx((2.5, 0.0))  # still the old motion
    assert tr.goal == pytest.approx((10.0, 0.0))


def test_plan_after_arrival_is_not_prefixed():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=1.0, delta=0.5))
    a.handle_task(Task(goal="E1"), 2.0)
    p = plan_of(a.handle_token({}, 2.0))
    out = a.handle_plan(straight(p), 2.1)
    (commit,) = [x for x in out if isinstance(x, Commit)]
    assert commit.trajectory.start_time == pytest.approx(2.0)


def test_withdrawn_plan_keeps_the_robot_put_and_replans_the_same_task():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    parked = a.trajectory
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    a.handle_task(Task(goal="E2", task_id="t2"), 0.0)
    p = plan_of(a.handle_token({}, 1.0))
    a.handle_plan(straight(p), 1.1)
    assert (a.phase, a.at) == ("moving", "E1")
    out = a.handle_withdrawn(None, "not committed before departure", 3.5)
    assert kinds(out) == ["replanned", "RequestToken"]
    assert "withdrawn" in (out[0].event.reason or "")
    assert (a.phase, a.at, a.trajectory) == ("waiting", "E0", parked)
    assert a.next_timer() is None  # no departure or arrival of the withdrawn plan
    assert [rec.task_id for _, rec in a.queue] == ["t1", "t2"]  # same task first
    p2 = plan_of(a.handle_token({}, 4.0))
    assert (p2.start, p2.goal, p2.t_min) == ("E0", "E1", 4.0)
    assert [r.task_id for r in a.records] == ["t1"]  # one record per task, not two
    assert a.records[0].replans == 1


def test_withdrawn_uses_the_committed_trajectory_the_token_names():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1"), 0.0)
    a.handle_plan(straight(plan_of(a.handle_token({}, 1.0))), 1.1)
    known = Trajectory.stationary(0.0, 0.0, 0.5)
    a.handle_withdrawn(known, "lineage dropped", 2.0)
    assert a.trajectory is known


def test_revoked_grant_drops_the_plan_and_ignores_its_late_answer():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    old = plan_of(a.handle_token({}, 1.0))
    out = a.handle_revoked("lineage (1, 'r2') supersedes it", 1.2)
    assert kinds(out) == ["replanned", "RequestToken"] and a.phase == "waiting"
    new = plan_of(a.handle_token({}, 2.0))
    assert new.n != old.n
    # the planner thread of the void grant answers late: ignored
    assert a.handle_plan(straight(old), 2.1, n=old.n) == []
    assert a.phase == "planning"
    assert kinds(a.handle_plan(straight(new), 2.2, n=new.n)) == [
        "planned",
        "Commit",
        "ReleaseToken",
    ]


def test_withdrawn_and_revoked_outside_their_phase_do_nothing():
    a = AgentCore("r1", EP, "E0")
    assert a.handle_withdrawn(None, "x", 0.0) == []
    assert a.handle_revoked("x", 0.0) == []
    a.handle_task(Task(goal="E1"), 0.0)
    plan_of(a.handle_token({}, 1.0))
    assert a.handle_withdrawn(None, "x", 1.0) == []  # planning, nothing released yet


def test_token_wait_of_a_queued_task_starts_when_its_robot_asks_for_it():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    a.handle_task(Task(goal="E2", task_id="t2"), 0.0)  # queued behind t1
    p = plan_of(a.handle_token({}, 1.0))
    traj = straight(p)
    a.handle_plan(traj, 1.1)
    a.handle_timer(p.t_depart)
    assert kinds(a.handle_timer(traj.arrival_time)) == ["arrived", "RequestToken"]
    out = a.handle_token({}, traj.arrival_time + 0.25)  # granted 0.25 s after it asked
    (planned,) = [x for x in out if isinstance(x, Plan)]
    t1, t2 = a.records
    assert t1.token_granted - t1.token_requested == pytest.approx(1.0)
    # not the whole trip of t1: the robot only asked for t2's token once it arrived
    assert t2.token_granted - t2.token_requested == pytest.approx(0.25)


def test_a_goal_reserved_by_a_ghost_is_retried_not_rejected():
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    ghost = {"r2@start": Trajectory.stationary(5.0, 0.0, 0.0)}  # r2 leaving E1
    out = a.handle_token(ghost, 1.0)
    assert kinds(out) == ["replanned", "ReleaseToken"]
    assert "reserved while r2 confirms" in (out[0].event.reason or "")
    assert [rec.task_id for _, rec in a.queue] == ["t1"] and a.phase == "idle"
    assert a.next_timer() == pytest.approx(4.0)
    assert kinds(a.handle_timer(4.0)) == ["RequestToken"]
    p = plan_of(a.handle_token({}, 4.5))  # the ghost is gone: plan as usual
    assert p.goal == "E1"


def test_a_robot_that_phi_blocks_gives_the_token_back_and_tries_later():
    """A robot whose plans keep failing gives the token up after a few tries and backs
    off: holding it through thousands of retries stalled a two-host fleet for 31.7 s
    (issue 13), and with zero planning cost it would stall the simulation's clock."""
    a = AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))
    a.handle_task(Task(goal="E1", task_id="k"), 0.0)
    through_us = Trajectory([(0.0, 10.0, 0.0), (8.0, 0.0, 0.0), (13.0, 0.0, 5.0)])
    out = a.handle_token({"r2": through_us}, 0.0)
    fails = 0
    while "ReleaseToken" not in kinds(out):
        p = plan_of(out)
        out = a.handle_plan(None, 0.0, p.n)
        fails += 1
        assert fails < 100
    assert fails == 3  # it does not hold the fleet's token through endless retries
    assert "no plan in 3 tries" in out[0].event.reason and a.phase == "idle"
    assert "retry in 3.0 s" in out[0].event.reason
    assert [rec.task_id for _, rec in a.queue] == ["k"]  # the task is kept
    assert kinds(a.handle_timer(2.0)) == [] and kinds(a.handle_timer(3.0)) == ["RequestToken"]
    # the next give-back of the same task waits twice as long
    out = a.handle_token({"r2": through_us}, 3.0)
    while "ReleaseToken" not in kinds(out):
        out = a.handle_plan(None, 3.0, plan_of(out).n)
    assert "retry in 6.0 s" in out[0].event.reason
    assert kinds(a.handle_timer(8.9)) == [] and kinds(a.handle_timer(9.0)) == ["RequestToken"]
