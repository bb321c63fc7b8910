"""Planning with late robots: the planning view (issue 15, item 3)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from test_precedence import corridor

from evaluation.fastsim import run_cobra
from execution.delays import DelayConfig, ScriptedStop
from execution.planning_view import forecast, lateness, predicted_times, smeared
from execution.precedence import PrecedenceGraph, find_cycle, occurrences
from fleet.recording import Recorder
from planner.builtin import builtin
from planner.collision import check_all
from planner.planners import make_planner
from planner.reservations import Occupancy
from planner.sipp import Hold
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from simulator.runs import SimConfig


def line(t0: float, x0: float, x1: float, y: float = 0.0) -> Trajectory:
    """Drive along y from x0 at t0 to x1 at 1 m/s."""
    return Trajectory([(t0, x0, y), (t0 + abs(x1 - x0), x1, y)])


def test_predicted_times_shift_a_late_body_and_catch_up_at_a_planned_wait() -> None:
    tr = Trajectory([(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (6.0, 2.0, 0.0), (8.0, 4.0, 0.0)])
    seq = occurrences(tr, 0.5)
    # the body entered its first piece 3 s late and is still in it at t = 3.05
    times = predicted_times(seq, 0, 3.0, 3.05)
    assert times[0] == (3.0, 3.0 + seq[0].t1)
    assert predicted_times(seq, 0, 3.0, 5.0)[0][1] == 5.0  # not left by now: held till now
    moving = [(o, t) for o, t in zip(seq, times, strict=True) if o.moving]
    assert all(abs((t0 - o.t0) - 3.0) < 1e-9 for o, (t0, _) in moving if o.t1 <= 2.0)
    wait = next(i for i, o in enumerate(seq) if not o.moving and o.t1 - o.t0 > 1.0)
    assert times[wait][1] == seq[wait].t1  # 3 s late into a 4 s wait: on time after it
    assert lateness(seq, times) >= 3.0 - 1e-9
    assert times[-1][1] == math.inf
    # a stop it announced (resume at 10) holds it and everything after
    held = predicted_times(seq, 0, 3.0, 3.2, resume=10.0)
    assert held[0][1] == 10.0 + seq[0].t1  # then the rest of its piece
    assert abs(held[-1][0] - 14.0) < 1e-9  # 12 s late at the wait: 6 s late after it


def test_forecast_sees_the_knock_on_of_a_late_robot() -> None:
    g = PrecedenceGraph(radius=0.4, delta=0.5)
    g.start("a", line(0.0, 0.0, 10.0))  # a drives east along y = 0
    g.start("b", Trajectory([(0.0, 5.0, -3.0), (8.0, 5.0, -3.0), (14.0, 5.0, 3.0)]))
    assert find_cycle(g) is None
    # b crosses a's path at (5, 0) at t = 11 (planned after a); a is 8 s late, still at x=0
    fc = forecast(g, {"a": 8.0, "b": 0.0}, 8.0)
    alone = predicted_times(g.seq["b"], g.cur["b"], 0.0, 8.0)
    assert lateness(g.seq["b"], alone) == 0.0  # on its own b is on time
    assert lateness(g.seq["b"], fc["b"]) > 2.0  # but it will wait for a at the crossing
    assert abs(lateness(g.seq["a"], fc["a"]) - 8.0) < 1e-9


def test_smear_blocks_from_planned_to_predicted_and_keeps_the_park() -> None:
    occ = Occupancy(
        steps=np.array([0, 1, 2, 3]),
        elems=np.array([10, 11, 12, 13]),
        extra=((4, np.array([7, 8])),),
        end_step=5,
        park_elem=14,
        park_block=np.zeros(0, dtype=np.int64),
    )
    seq = occurrences(Trajectory([(0.0, 0.0, 0.0), (2.5, 2.5, 0.0)]), 0.5)
    times = [(t0 + 1.0, t1 + 1.0) for t0, t1 in ((o.t0, o.t1) for o in seq[:-1])]
    times.append((times[-1][1], math.inf))
    out = smeared(occ, seq, 0, times, 0.5)
    blocked = set(zip(out.steps.tolist(), out.elems.tolist(), strict=True))
    assert {(0, 10), (1, 10), (2, 10), (3, 13), (5, 13)} <= blocked  # 1 s = 2 steps later
    assert {(5, 14), (6, 14)} <= blocked and out.end_step == 7  # the park until the new end
    assert {s for s, _ in out.extra} == {4, 5, 6}


def late_corridor(view: bool, rec: Recorder | None = None) -> SimConfig:
    """r0 drives W→E and stops in the corridor at t = 6 for 20 s (its ``delayed`` event
    says so); at t = 10 r1 (at dock D1) gets a task down the corridor behind it and r2 (at
    S) one across it at x = 6."""
    return SimConfig(
        robots=3,
        seed=1,
        delta=0.5,
        planning_cost="zero",
        first_task_max_delay=0.0,
        first_issue_at={"r1": 10.0, "r2": 10.0},
        starts=["W", "D1", "S"],
        script={"r0": ["E"], "r1": ["D2"], "r2": ["N"]},
        execution="precedence",
        delays=DelayConfig(script=(ScriptedStop.parse("r0@6+20"),)),
        planning_view=view,
        view_stop_ends=True,
        fail_on_collision=False,
        max_time=200.0,
        record=rec,
    )


@pytest.mark.parametrize("name", ["terp", "sipp"])
def test_planning_view_late_robot_in_a_corridor_no_queue_behind_it(name: str) -> None:
    """The same for both planners, through the one interface (TERP's smeared grid
    occupancy, SIPP's holds)."""
    env = corridor()
    params = TerpParams(delta=0.5, radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner(name, env.roadmap, params, clock=time.monotonic)
    out = {}
    for view in (False, True):
        rec = Recorder("corridor", env.name, "fastsim", {})
        res = run_cobra(env, late_corridor(view, rec), planner)
        assert res.collisions == 0 and res.deadlocks == 0 and res.success
        assert not check_all(res.executed, env.robot.radius)
        commits = [c for c in rec.rec.commits if c.task_id is not None]
        planned = {c.robot: c.knots[-1][0] for c in commits}
        arrival = {t["robot"]: t["arrival"] for t in res.tasks}
        plan = {c.robot: Trajectory.from_wire([list(k) for k in c.knots]) for c in commits}
        ts = np.arange(10.0, 40.0, 0.1)
        off = {r: float(np.abs(res.executed[r].positions(ts) - plan[r].positions(ts)).max())
               for r in ("r1", "r2")}  # fmt: skip
        out[view] = (planned, arrival, off, res.view_plans)
    (p0, a0, off0, n0), (p1, a1, off1, n1) = out[False], out[True]
    assert n0 == 0 and n1 == 2  # r1 and r2 planned with the view
    # without the view r1 planned as if r0 were gone and queued behind it, off its plan
    assert a0["r1"] - p0["r1"] > 5.0 and off0["r1"] > 3.0
    # with it both planned their wait for r0: their bodies did exactly what they planned
    # (no wait by precedence), and r1 arrived sooner
    # (SIPP: within one piece, δ/3 at 1 m/s: its continuous plan may graze a hold's edge
    # where precedence, on pieces, makes the body wait that long)
    tol = 1e-6 if name == "terp" else 0.5 / 3 + 1e-6
    assert off1["r1"] < tol and off1["r2"] < tol
    assert abs(a1["r1"] - p1["r1"]) < tol and a1["r1"] < a0["r1"]
    assert a1["r0"] == a0["r0"]  # the late robot is not delayed by the others' view


def test_sipp_avoids_a_hold_and_refuses_grid_obstacles() -> None:
    """A hold is an obstacle for exactly its interval: SIPP waits it out, then goes."""
    env = corridor()
    sipp = make_planner("sipp", env.roadmap, TerpParams(delta=0.5, radius=0.4, vmax=1.0))
    w, e = env.endpoint_vertex("W"), env.endpoint_vertex("E")
    free = sipp.plan(w, e, 0.0, 0.0, [])
    assert free is not None and free.arrival_time == 12.0
    held = sipp.plan(w, e, 0.0, 0.0, [], extra=[Hold(6.0, 0.0, 0.5, 0.0, 20.0)])
    assert held is not None and held.arrival_time > 20.0 + 5.0
    assert min(math.dist(p, (6.0, 0.0)) for p in held.positions(np.arange(0, 20, 0.01))) >= 0.9
    with pytest.raises(ValueError, match="holds"):
        sipp.plan(w, e, 0.0, 0.0, [], extra=[sipp_grid_obstacle()])


def sipp_grid_obstacle() -> Occupancy:
    """Any step-grid occupancy (SIPP must refuse it)."""
    z = np.zeros(0, dtype=np.int64)
    return Occupancy(z, z, (), 0, -1, z)


@pytest.mark.parametrize("name", ["terp", "sipp"])
def test_planning_view_with_random_delays_is_safe_and_complete(name: str) -> None:
    env = builtin("warehouse")
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner(name, env.roadmap, params, clock=time.monotonic)
    cfg = SimConfig(
        robots=10,
        seed=3,
        planning_cost="zero",
        execution="precedence",
        delays=DelayConfig.parse("2:2-10", seed=3),
        planning_view=True,
        fail_on_collision=False,
    )
    res = run_cobra(env, cfg, planner)
    assert res.view_plans > 0  # late robots were seen
    assert res.collisions == 0 and res.deadlocks == 0 and res.success
    assert not check_all(res.executed, env.robot.radius)
