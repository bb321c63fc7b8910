"""Execution by precedence: occurrences, the dependency graph, late robots in a corridor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.fastsim import run_cobra
from execution.delays import DelayConfig, ScriptedStop
from execution.precedence import (
    PrecedenceGraph,
    find_cycle,
    occurrences,
    segment_distance,
    segment_distance1,
)
from fleet.recording import Recorder
from planner.builtin import builtin
from planner.collision import check_all, min_distance
from planner.environment import Environment, RobotSpec, make_roadmap
from planner.trajectory import Trajectory
from simulator.runs import SimConfig


def corridor() -> Environment:
    """A 1-wide corridor y=0, x=0..12, docks north of it and a crossing at x=6.

    W (0,0) and E (12,0) end the corridor; D1 (1,2) and D2 (11,2) are docks on spurs; S
    (6,-5) and N (6,3) are joined by a line crossing the corridor at (6,0).
    """
    pts = [(float(x), 0.0) for x in range(13)]
    pts += [(1.0, 2.0), (11.0, 2.0), (6.0, -5.0), (6.0, -3.5), (6.0, -2.0)]
    pts += [(6.0, 1.5), (6.0, 3.0)]
    idx = {p: i for i, p in enumerate(pts)}
    edges = [(idx[(float(x), 0.0)], idx[(float(x + 1), 0.0)]) for x in range(12)]
    edges += [(idx[(1.0, 2.0)], idx[(1.0, 0.0)]), (idx[(11.0, 2.0)], idx[(11.0, 0.0)])]
    line = [(6.0, -5.0), (6.0, -3.5), (6.0, -2.0), (6.0, 0.0), (6.0, 1.5), (6.0, 3.0)]
    edges += [(idx[a], idx[b]) for a, b in zip(line, line[1:], strict=False)]
    return Environment(
        name="corridor",
        boundary=[(-1, -6), (13, -6), (13, 4), (-1, 4)],
        obstacles=[],
        roadmap=make_roadmap(pts, edges),
        endpoints={
            "W": idx[(0.0, 0.0)],
            "E": idx[(12.0, 0.0)],
            "D1": idx[(1.0, 2.0)],
            "D2": idx[(11.0, 2.0)],
            "S": idx[(6.0, -5.0)],
            "N": idx[(6.0, 3.0)],
        },
        robot=RobotSpec(radius=0.4, vmax=1.0),
    )


def late_in_corridor(execution: str, stop: str, max_time: float = 200.0) -> SimConfig:
    """r0 drives W→E and stops in the corridor; r1 follows it from D1 to D2; r2 crosses
    the corridor S→N just after r0 (as planned). All tasks are issued at t = 0: r0 plans
    first, then r1, then r2."""
    return SimConfig(
        robots=3,
        seed=1,
        delta=0.5,
        planning_cost="zero",
        first_task_max_delay=0.0,
        starts=["W", "D1", "S"],
        script={"r0": ["E"], "r1": ["D2"], "r2": ["N"]},
        execution=execution,  # type: ignore[arg-type]
        delays=DelayConfig(script=(ScriptedStop.parse(stop),)),
        fail_on_collision=False,
        max_time=max_time,
    )


def test_occurrences_cut_a_trajectory_into_short_pieces_then_the_park() -> None:
    tr = Trajectory([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (3.0, 2.0, 0.0), (4.0, 2.0, 0.0)])
    occ = occurrences(tr, delta=0.5, sub=2)
    assert occ[0].t0 == 0.0 and occ[0].t1 == 1.0 and not occ[0].moving
    moving = [o for o in occ if o.moving]
    assert len(moving) == 8 and all(o.t1 - o.t0 == pytest.approx(0.25) for o in moving)
    points = [o for o in occ if o.t0 == o.t1]
    assert len(points) == 7  # between two pieces, the instant at their shared point
    for a, b in zip(occ, occ[1:], strict=False):
        assert a.t1 == pytest.approx(b.t0) and a.b == pytest.approx(b.a)
        assert a.moving or b.moving  # waits are merged
    assert occ[-1].t1 == math.inf and occ[-1].a == (2.0, 0.0)
    assert occ[-1].t0 == 3.0  # the wait at the goal is part of the park


def test_segment_distance_against_brute_force() -> None:
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.uniform(-2, 2, size=(200, 2)) for _ in range(4))
    d = segment_distance(a0, a1, b0, b1)
    u = np.linspace(0, 1, 401)
    for k in range(0, 200, 7):
        pa = a0[k] + u[:, None] * (a1[k] - a0[k])
        pb = b0[k] + u[:, None] * (b1[k] - b0[k])
        brute = np.min(np.hypot(*(pa[:, None, :] - pb[None, :, :]).T))
        assert d[k] <= brute + 1e-12 and d[k] == pytest.approx(brute, abs=0.02)


def test_the_one_pair_distance_is_the_row_wise_one() -> None:
    """segment_distance1 (plain floats, for one pair) agrees with segment_distance, also
    for points, touching and crossing segments."""
    rng = np.random.default_rng(5)
    a0, a1, b0, b1 = (np.round(rng.uniform(-2, 2, size=(500, 2)), 1) for _ in range(4))
    a1[:50] = a0[:50]  # points
    b1[50:100] = b0[50:100]
    b0[100:150] = a1[100:150]  # touching at an end
    d = segment_distance(a0, a1, b0, b1)
    for k in range(500):
        one = segment_distance1(*(tuple(map(float, x[k])) for x in (a0, a1, b0, b1)))
        assert one == pytest.approx(d[k], abs=1e-12), k


def test_fleet_graph_points_forward_in_planned_time_and_has_no_cycle() -> None:
    env = builtin("warehouse")
    cfg = SimConfig(robots=10, seed=3, planning_cost="zero", execution="precedence")
    g = PrecedenceGraph(env.robot.radius, cfg.delta)
    run_cobra(env, cfg)  # the fleet's commits, judged there; now replay them into a graph
    rec = Recorder("warehouse", env.name, "fastsim", {})
    run_cobra(env, SimConfig(robots=10, seed=3, planning_cost="zero", record=rec))
    for c in rec.rec.commits:  # the parked starts (no task) first, then the commits
        if c.task_id is None:
            g.start(c.robot, Trajectory(c.knots))
        else:
            g.commit(c.robot, Trajectory(c.knots))
    edges = [(p, q) for q, ps in g.preds.items() for p in ps]
    assert len(edges) > 100
    backward = [(p, q) for p, q in edges if g.occ(p).t1 > g.occ(q).t0 + 1e-9]
    assert len(backward) <= g.overlaps  # only overlapping pairs may point backward
    assert g.flips == 0
    assert find_cycle(g) is None


def test_find_cycle_sees_a_forced_cycle() -> None:
    g = PrecedenceGraph(radius=0.4, delta=0.5)
    g.start("a", Trajectory([(0.0, 0.0, 0.0), (2.0, 2.0, 0.0)]))
    g.start("b", Trajectory([(0.0, 0.0, 5.0), (2.0, 2.0, 5.0)]))
    assert find_cycle(g) is None
    # a's second piece waits for b's first, b's second for a's first: a cycle
    g.preds.setdefault(("a", 1), set()).add(("b", 0))
    g.succs.setdefault(("b", 0), set()).add(("a", 1))
    g.preds.setdefault(("b", 1), set()).add(("a", 0))
    g.succs.setdefault(("a", 0), set()).add(("b", 1))
    assert find_cycle(g) is not None


def test_late_robot_in_a_corridor_timed_execution_collides() -> None:
    res = run_cobra(corridor(), late_in_corridor("timed", "r0@6+20"))
    assert res.collisions > 0  # the scenario is a real test: by the clock they meet


def test_late_robot_in_a_corridor_precedence_no_collision_no_deadlock() -> None:
    env = corridor()
    res = run_cobra(env, late_in_corridor("precedence", "r0@6+20"))
    assert res.collisions == 0 and res.deadlocks == 0
    assert res.success and all(t["arrival"] is not None for t in res.tasks)
    assert not check_all(res.executed, env.robot.radius)
    arr = {t["robot"]: t["arrival"] for t in res.tasks}
    assert arr["r0"] >= 20.0 + 12.0 + 3.0 - 1e-9  # its body really was late
    assert arr["r1"] > arr["r0"] - 2.0  # the follower came in behind it
    assert arr["r2"] > 26.0 + 3.0  # the crossing robot let it pass first, as planned
    # nobody drove faster than v_max
    for tr in res.executed.values():
        v = np.hypot(*np.diff(tr.xy, axis=0).T) / np.diff(tr.t)
        assert np.all(v <= env.robot.vmax + 1e-9)


def test_frozen_robot_is_late_forever_and_nobody_runs_into_it() -> None:
    env = corridor()
    res = run_cobra(env, late_in_corridor("precedence", "r0@6+inf", max_time=120.0))
    assert res.collisions == 0 and res.deadlocks == 0
    assert not res.success
    arrived = {t["robot"] for t in res.tasks if t["arrival"] is not None}
    assert "r0" not in arrived and "r1" not in arrived  # r1 is stuck behind it
    r0 = res.executed["r0"]
    for r in ("r1", "r2"):
        assert min_distance(r0, res.executed[r])[1] >= 2 * env.robot.radius - 1e-9


def test_delay_options_parse_and_refuse_bad_input() -> None:
    c = DelayConfig.parse("1:2-10", 0.25, ["r3@20+15", "r4@0+inf"])
    assert (c.stop_rate_per_min, c.stop_min_s, c.stop_max_s, c.slow_fraction) == (1, 2, 10, 0.25)
    assert c.script[1].duration == math.inf
    for bad in ("1:10-2", "x", "1:2"):
        with pytest.raises(ValueError, match="delay-stops"):
            DelayConfig.parse(bad)
    with pytest.raises(ValueError, match="ROBOT@T"):
        DelayConfig.parse(script=["r3 at 20"])
    with pytest.raises(ValueError, match="delay-slow"):
        DelayConfig.parse(slow=1.5)


def test_random_delays_are_seeded_and_precedence_stays_safe() -> None:
    env = builtin("warehouse")
    d = DelayConfig.parse("2:2-10", 0.2, seed=5)
    runs = [
        run_cobra(
            env,
            SimConfig(
                robots=8,
                seed=5,
                planning_cost="zero",
                execution="precedence",
                delays=d,
                fail_on_collision=False,
            ),
        )  # fmt: skip
        for _ in range(2)
    ]
    a, b = runs
    assert a.collisions == 0 and a.deadlocks == 0 and a.success
    assert a.injected_delay_s > 0 and a.injected_delay_s == b.injected_delay_s
    assert [t["arrival"] for t in a.tasks] == [t["arrival"] for t in b.tasks]


def test_replacing_a_late_robots_rest_keeps_the_waits_it_implied() -> None:
    g = PrecedenceGraph(radius=0.4, delta=0.5)
    # a goes out to x = 6 and back, passing x = 3 twice; b crosses x = 3 later
    g.start("a", Trajectory([(0.0, 0.0, 0.0), (6.0, 6.0, 0.0), (12.0, 0.0, 0.0)]))
    g.start("b", Trajectory([(0.0, 3.0, -5.0)]))
    g.commit("b", Trajectory([(15.0, 3.0, -5.0), (25.0, 3.0, 5.0)]))
    crossing = sorted(n for n in g.preds if n[0] == "b")
    assert crossing  # b waits for a (its last pass reduces the edges to itself)
    # a, late at its start, gets a new rest from t = 6 on (out at x = 6, away from x = 3):
    # its way back is gone, but its first pass at x = 3 is still ahead of it
    g.commit("a", Trajectory([(6.0, 6.0, 0.0), (10.0, 10.0, 0.0)]))
    first_pass = [i for i, o in enumerate(g.seq["a"]) if o.t1 <= 6.0 and abs(o.b[0] - 3.0) < 0.8]
    waits = {p for n in crossing for p in g.waiting_for(n)}
    assert waits and max(p[1] for p in waits if p[0] == "a") >= max(first_pass) - 1
    assert find_cycle(g) is None


def _overlap_edges(order: tuple[str, str], turn: bool) -> set[tuple[tuple, tuple]]:
    """b follows a 1.05 m behind on one line (synchronously 2r clear, swept pieces not):
    their simultaneous pieces conflict with overlapping planned intervals. Returns the
    edges (first, then) between occurrences whose planned intervals overlap."""
    a = Trajectory([(0.0, 0.0, 0.0), (3.0, 3.0, 0.0)])
    b = Trajectory([(0.0, -1.05, 0.0), (3.0, 1.95, 0.0)])
    g = PrecedenceGraph(0.5, 0.65, turn_overlaps=turn)
    for r in order:
        g.start(r, {"a": a, "b": b}[r])
    assert g.overlaps > 0  # the case meant
    out = set()
    for q, ps in g.preds.items():
        for p in ps:
            oq, op = g.occ(q), g.occ(p)
            entered = p[1] == 0 or q[1] == 0  # both start in their first: it goes first
            if p[0] != q[0] and op.t1 > oq.t0 + 1e-9 and oq.t1 > op.t0 + 1e-9 and not entered:
                out.add((p, q))
    return out


def test_overlaps_are_ordered_alike_whatever_order_a_graph_learnt_the_robots_in() -> None:
    """Each robot's own graph (ROS 2 bodies) must order every pair as every other robot's
    does: an overlap goes by planned start, then robot name, not by when a graph first
    saw each robot."""
    ab, ba = _overlap_edges(("a", "b"), False), _overlap_edges(("b", "a"), False)
    assert ab and ab == ba
    assert all(first[0] == "a" for first, _ in ab)  # same start: by name


def test_a_follower_first_by_name_is_turned_round_alike_on_every_graph() -> None:
    """The leader is "b", its follower "a" 1.05 m behind: their simultaneous pieces
    overlap and "a" would go first by name, but each of its pieces must wait for the point
    the leader stands in before the leader's piece: a cycle on a robot's own graph, which
    never turns an edge round by what it holds. Planned times and geometry turn it
    (``PrecedenceGraph.blocked``): the leader first, the same whichever robot a graph
    learnt first, and no cycle."""
    plans = {
        "b": Trajectory([(1.0, 0.0, 0.0), (4.0, 3.0, 0.0)]),
        "a": Trajectory([(1.0, -1.05, 0.0), (4.0, 1.95, 0.0)]),
    }
    edges = []
    for order in (("a", "b"), ("b", "a")):
        g = PrecedenceGraph(0.5, 0.65, turn_overlaps=False)
        for r in order:
            x, y = plans[r].start
            g.start(r, Trajectory.stationary(x, y, 0.0))
        for r in order:
            g.commit(r, plans[r])
        assert g.overlaps > 0 and find_cycle(g) is None and g.untangled > 0
        edges.append({
            (p, q) for q, ps in g.preds.items() for p in ps
            if g.occ(p).t1 > g.occ(q).t0 + 1e-9 and g.occ(q).t1 > g.occ(p).t0 + 1e-9
        })  # fmt: skip
        assert edges[-1] and all(p[0] == "b" for p, q in edges[-1])
    assert edges[0] == edges[1]
