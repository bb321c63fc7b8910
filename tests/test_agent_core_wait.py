"""Tasks whose goal is busy wait (queued) and tasks are cancelled: the agent core."""

from __future__ import annotations

import pytest
from test_agent_core import EP, kinds, plan_of, straight

from agents.agent_core import AgentConfig, AgentCore, ReleaseToken
from fleet.messages import Task
from planner.trajectory import Trajectory

AT_E2 = Trajectory.stationary(10.0, 0.0)  # r2 parked at E2 (its destination)


def core() -> AgentCore:
    return AgentCore("r1", EP, "E0", AgentConfig(planning_window=3.0, delta=0.5))


def test_a_busy_goal_queues_the_task_until_its_owner_leaves():
    a = core()
    a.handle_task(Task(goal="E2", task_id="t1"), 0.0)
    out = a.handle_token({"r2": AT_E2}, 1.0)
    assert kinds(out) == ["queued", "ReleaseToken"]
    assert out[0].event.reason == "goal E2 is the destination of robot r2"
    assert a.phase == "idle" and [r.task_id for _, r in a.queue] == ["t1"]
    assert a.next_timer() == pytest.approx(4.0)  # polls after one window
    # a trajectory of another robot, or of r2 still ending at E2, changes nothing
    assert not a.goal_moved("r3", (5.0, 0.0), 1.5)
    assert not a.goal_moved("r2", (10.0, 0.0), 1.5)
    # the poll: still busy, the token goes back without a second queued event
    assert kinds(a.handle_timer(4.0)) == ["RequestToken"]
    assert kinds(a.handle_token({"r2": AT_E2}, 4.1)) == ["ReleaseToken"]
    assert a.next_timer() == pytest.approx(4.1 + 6.0)  # the poll backs off
    # r2 commits a move away from E2: ask for the token at once, and plan
    assert a.goal_moved("r2", (5.0, 5.0), 5.0)
    assert kinds(a.handle_timer(5.0)) == ["RequestToken"]
    away = Trajectory([(5.0, 10.0, 0.0), (6.0, 10.0, 0.0), (11.0, 5.0, 0.0)])
    out = a.handle_token({"r2": away}, 5.2)
    p = plan_of(out)
    assert (p.start, p.goal) == ("E0", "E2")
    out = a.handle_plan(straight(p), 5.3)
    assert kinds(out) == ["planned", "Commit", "ReleaseToken"]
    assert out[0].event.token_wait == pytest.approx(0.2)  # from its last request


def test_a_waiting_task_holds_back_the_tasks_behind_it():
    a = core()
    a.handle_task(Task(goal="E2", task_id="t1"), 0.0)
    a.handle_task(Task(goal="E3", task_id="t2"), 0.0)
    assert kinds(a.handle_token({"r2": AT_E2}, 1.0)) == ["queued", "ReleaseToken"]
    assert [r.task_id for _, r in a.queue] == ["t1", "t2"]  # FIFO: t2 waits behind t1


def test_if_busy_reject_rejects_as_before():
    a = core()
    a.handle_task(Task(goal="E2", task_id="t1", if_busy="reject"), 0.0)
    out = a.handle_token({"r2": AT_E2}, 1.0)
    assert kinds(out) == ["rejected", "ReleaseToken"]


def test_cancel_a_waiting_task_lets_the_next_one_go():
    a = core()
    a.handle_task(Task(goal="E2", task_id="t1"), 0.0)
    a.handle_task(Task(goal="E3", task_id="t2"), 0.0)
    a.handle_token({"r2": AT_E2}, 1.0)
    why, out = a.handle_cancel("t1", 2.0)
    assert why is None and kinds(out) == ["cancelled"]
    assert out[0].event.task_id == "t1"
    assert kinds(a.handle_timer(2.0)) == ["RequestToken"]  # t2 asks at once
    assert plan_of(a.handle_token({"r2": AT_E2}, 2.5)).goal == "E3"
    why, _ = a.handle_cancel("t1", 3.0)
    assert why == "task t1 is cancelled already"
    assert a.handle_cancel("nope", 3.0)[0] == "robot r1 has no task 'nope'"


def test_cancel_while_planning_drops_the_plan_and_after_commit_is_refused():
    a = core()
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    p = plan_of(a.handle_token({}, 1.0))
    why, out = a.handle_cancel("t1", 1.1)
    assert why is None and kinds(out) == ["cancelled"]
    out = a.handle_plan(straight(p), 1.2, p.n)
    assert kinds(out) == ["ReleaseToken"]  # nothing committed
    rel = out[0]
    assert isinstance(rel, ReleaseToken) and "r1" not in rel.phi
    assert a.phase == "idle" and a.current is None and a.at == "E0"

    a.handle_task(Task(goal="E1", task_id="t2"), 2.0)
    p = plan_of(a.handle_token({}, 2.5))
    a.handle_plan(straight(p), 2.6, p.n)
    why, out = a.handle_cancel("t2", 2.7)
    assert out == [] and why is not None and why.startswith("task t2 is planned")
    a.handle_timer(p.t_depart)
    why, _ = a.handle_cancel("t2", p.t_depart + 0.1)
    assert why is not None and why.startswith("task t2 departed at")
    a.handle_timer(100.0)
    assert a.handle_cancel("t2", 101.0)[0] == "task t2 has arrived"


def test_cancel_while_planning_then_revoked_drops_the_task():
    a = core()
    a.handle_task(Task(goal="E1", task_id="t1"), 0.0)
    a.handle_task(Task(goal="E3", task_id="t2"), 0.0)
    a.handle_token({}, 1.0)
    a.handle_cancel("t1", 1.1)
    assert a.handle_revoked("holder lost", 1.2) == []
    assert [r.task_id for _, r in a.queue] == ["t2"] and a.phase == "idle"
    assert kinds(a.handle_timer(1.2)) == ["RequestToken"]
