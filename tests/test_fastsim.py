"""Fast simulation: exact metrics on a hand-computable case, determinism, safety."""

from __future__ import annotations

import math

import pytest

from evaluation.fastsim import run_cobra
from planner.builtin import builtin
from planner.environment import Environment, RobotSpec, make_roadmap
from simulator.metrics import base_duration
from simulator.runs import SimConfig


def tiny() -> Environment:
    """Three vertices: (0,0) - (1,0) - (2,1); endpoints at both ends and one spare."""
    rm = make_roadmap([(0.0, 0.0), (1.0, 0.0), (2.0, 1.0), (0.0, 3.0)], [(0, 1), (1, 2), (0, 3)])
    return Environment(
        name="tiny",
        boundary=[(-1, -1), (3, -1), (3, 4), (-1, 4)],
        obstacles=[],
        roadmap=rm,
        endpoints={"E0": 0, "E1": 2, "E2": 3},
        robot=RobotSpec(radius=0.2, vmax=1.0),
    )


def test_one_robot_metrics_are_exact():
    env = tiny()
    cfg = SimConfig(
        robots=1,
        seed=0,
        delta=1.0,
        window=3.0,
        planning_cost="zero",
        first_task_max_delay=0.0,
        starts=["E0"],
        script={"r0": ["E1", "E0"]},
    )
    res = run_cobra(env, cfg)
    assert res.success and res.collisions == 0
    t1, t2 = res.tasks
    t0 = 1.0 + math.sqrt(2.0)
    assert base_duration(env, "E0", "E1") == pytest.approx(t0)
    assert t1["issued"] == 0.0 and t1["t0"] == pytest.approx(t0)
    assert t1["departure"] == pytest.approx(3.0)  # 3 s window on the 1 s grid
    assert t1["arrival"] == pytest.approx(6.0)  # edges take 1 + ceil(1.414) = 3 steps
    assert t1["window"] == pytest.approx(3.0)
    assert t1["token_wait"] == pytest.approx(0.0)
    assert t1["travel_prolongation"] == pytest.approx(3.0 - t0)
    assert t1["total_prolongation"] == pytest.approx(6.0 - t0)
    # the next task is issued on arrival and follows the same rules
    assert t2["issued"] == pytest.approx(6.0)
    assert t2["departure"] == pytest.approx(9.0) and t2["arrival"] == pytest.approx(12.0)
    assert res.makespan == pytest.approx(12.0)


def test_deterministic_with_zero_planning_cost():
    env = builtin("warehouse")
    cfg = dict(robots=12, delta=0.65, planning_cost="zero")
    a = run_cobra(env, SimConfig(seed=4, **cfg))
    b = run_cobra(env, SimConfig(seed=4, **cfg))
    c = run_cobra(env, SimConfig(seed=5, **cfg))
    strip = [{k: v for k, v in t.items() if k != "plan_ms"} for t in a.tasks]
    assert strip == [{k: v for k, v in t.items() if k != "plan_ms"} for t in b.tasks]
    assert [t["goal"] for t in a.tasks] != [t["goal"] for t in c.tasks]
    assert a.success and a.collisions == 0 and len(a.tasks) == 48


def test_adaptive_window_departs_sooner_and_stays_safe():
    env = builtin("office")
    fixed = run_cobra(env, SimConfig(robots=10, seed=2, planning_cost="zero"))
    adaptive = run_cobra(env, SimConfig(robots=10, seed=2, planning_cost="zero", adaptive=True))
    assert fixed.success and adaptive.success
    assert adaptive.collisions == 0
    assert max(adaptive.column("window")) < min(fixed.column("window"))


def test_tasks_are_never_lost_under_contention():
    env = builtin("hall")
    res = run_cobra(env, SimConfig(robots=30, seed=3, tasks_per_robot=2, first_task_max_delay=1.0))
    assert res.success
    assert len(res.tasks) == 60 and all(t["arrival"] is not None for t in res.tasks)
    assert max(res.column("token_wait")) > 0  # robots really did wait for each other
