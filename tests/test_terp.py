"""TERP on tiny hand-made roadmaps with exact expected arrival times, and properties."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from planner.collision import first_conflict
from planner.environment import Roadmap, make_roadmap
from planner.terp import TerpParams, TerpPlanner, plan_best_response
from planner.trajectory import Trajectory

P1 = TerpParams(delta=1.0, radius=0.4, vmax=1.0)  # contact distance 0.8 m, 1 m per step


def build(points, edges):
    rm = make_roadmap([(float(x), float(y)) for x, y in points], edges)
    return rm, {p: i for i, p in enumerate(points)}


def assert_safe(traj, reserved, radius=0.4):
    for r in reserved:
        assert first_conflict(traj, r, radius, radius) is None


def test_straight_run_timing():
    rm, ix = build([(0, 0), (1, 0), (2, 0)], [(0, 1), (1, 2)])
    tr = TerpPlanner(rm, P1).plan(ix[(0, 0)], ix[(2, 0)], 0.3, 2.2, [])
    assert tr.start_time == pytest.approx(0.3)
    assert tr.position(2.9) == pytest.approx((0.0, 0.0))  # waits until departure step 3
    assert tr.arrival_time == pytest.approx(5.0)
    assert tr.goal == pytest.approx((2.0, 0.0))


def test_head_on_swap_uses_passing_bay():
    corridor = [(x, 0) for x in range(9)]
    pts = corridor + [(4, 1), (4, 2), (8, 1), (8, 2)]
    edges = [(i, i + 1) for i in range(8)]
    ix = {p: i for i, p in enumerate(pts)}
    edges += [(ix[(4, 0)], ix[(4, 1)]), (ix[(4, 1)], ix[(4, 2)])]
    edges += [(ix[(8, 0)], ix[(8, 1)]), (ix[(8, 1)], ix[(8, 2)])]
    rm = make_roadmap([(float(x), float(y)) for x, y in pts], edges)
    # A runs right along the corridor and parks up at (8, 2)
    a = Trajectory([(0, 0, 0), (8, 8, 0), (10, 8, 2)])
    tr = plan_best_response(rm, ix[(6, 0)], ix[(0, 0)], 0.0, 0.0, [a], P1)
    assert tr is not None
    assert tr.arrival_time == pytest.approx(10.0)
    x, y = tr.position(4.0)
    assert x == pytest.approx(4.0) and y >= 1.0  # in the bay while A passes
    assert_safe(tr, [a])


def test_crossing_waits_at_intersection():
    pts = [(x, 0) for x in range(-3, 4)] + [(0, y) for y in range(-3, 4) if y != 0]
    ix = {p: i for i, p in enumerate(pts)}
    edges = [(ix[(x, 0)], ix[(x + 1, 0)]) for x in range(-3, 3)]
    edges += [(ix[(0, y)], ix[(0, y + 1)]) for y in range(-3, 3)]
    rm = make_roadmap([(float(x), float(y)) for x, y in pts], edges)
    a = Trajectory([(0, -3, 0), (6, 3, 0)])
    tr = plan_best_response(rm, ix[(0, -3)], ix[(0, 3)], 0.0, 0.0, [a], P1)
    assert tr.arrival_time == pytest.approx(8.0)  # 2 s later than the free run
    assert_safe(tr, [a])
    free = plan_best_response(rm, ix[(0, -3)], ix[(0, 3)], 0.0, 0.0, [], P1)
    assert free.arrival_time == pytest.approx(6.0)


def test_waits_for_parked_robot_to_leave_goal():
    pts = [(x, 0) for x in range(7)] + [(3, 1), (3, 2)]
    ix = {p: i for i, p in enumerate(pts)}
    edges = [(i, i + 1) for i in range(6)] + [(ix[(3, 0)], ix[(3, 1)]), (ix[(3, 1)], ix[(3, 2)])]
    rm = make_roadmap([(float(x), float(y)) for x, y in pts], edges)
    a = Trajectory([(0, 3, 0), (5, 3, 0), (7, 3, 2)])
    tr = plan_best_response(rm, ix[(0, 0)], ix[(3, 0)], 0.0, 0.0, [a], P1)
    assert tr.arrival_time == pytest.approx(7.0)
    assert_safe(tr, [a])


def test_goal_blocked_forever_returns_none_fast():
    rm, ix = build([(0, 0), (1, 0), (2, 0), (3, 0)], [(0, 1), (1, 2), (2, 3)])
    parked = Trajectory.stationary(3.0, 0.0, 0.0)
    planner = TerpPlanner(rm, P1, clock=time.monotonic)
    assert planner.plan(ix[(0, 0)], ix[(3, 0)], 0.0, 0.0, [parked]) is None
    assert planner.stats.result == "goal blocked forever"
    assert planner.stats.expanded == 0  # decided before any search
    # a body parked 0.5 m beside the goal blocks it too (contact 0.8 m)
    near = Trajectory.stationary(3.0, 0.5, 0.0)
    assert planner.plan(ix[(0, 0)], ix[(3, 0)], 0.0, 0.0, [near]) is None


def grid(n: int, spacing: float = 1.0) -> Roadmap:
    pts = [(x * spacing, y * spacing) for y in range(n) for x in range(n)]
    edges = []
    for y in range(n):
        for x in range(n):
            i = y * n + x
            if x + 1 < n:
                edges.append((i, i + 1))
            if y + 1 < n:
                edges.append((i, i + n))
            if x + 1 < n and y + 1 < n:
                edges.append((i, i + n + 1))
    return make_roadmap(pts, edges)


def test_deadline_respected():
    rm = grid(40)
    planner = TerpPlanner(rm, P1, clock=time.monotonic)
    # the goal is occupied until t = 150 s, so the search has many states to go through
    # (~10^5: a 2 ms deadline stops it at its first check, after 256)
    reserved = [Trajectory([(0, 39.0, 39.0), (150, 39.0, 39.0), (153, 36.0, 39.0)])]
    tr = planner.plan(0, 40 * 40 - 1, 0.0, 0.0, reserved, deadline=time.monotonic() - 0.001)
    assert tr is None and planner.stats.result == "deadline"
    assert planner.stats.expanded == 0  # a passed deadline stops it before the search
    # a deadline that passes during the search stops it within one check interval
    stop = time.monotonic() + 0.002
    tr = planner.plan(0, 40 * 40 - 1, 0.0, 0.0, reserved, deadline=stop)
    if tr is None:
        assert planner.stats.result == "deadline"
    free = planner.plan(0, 40 * 40 - 1, 0.0, 0.0, reserved)
    assert free is not None and planner.stats.expanded > 256


def test_off_grid_reservations_are_respected():
    rm = grid(6)
    # a robot of another radius crossing diagonally at an odd speed, off the time grid
    a = Trajectory([(0.3, 0.0, 5.0), (7.7, 5.0, 0.0)])
    tr = plan_best_response(rm, 0, 35, 0.0, 0.0, [(a, 0.6)], P1)
    assert tr is not None
    assert first_conflict(tr, a, 0.4, 0.6) is None


def _sequential_token(rm, rng, n, params):
    """Plan n robots one after another, each avoiding the previous ones (as in COBRA)."""
    verts = rng.choice(rm.n_vertices, size=2 * n, replace=False).tolist()
    starts, goals = verts[:n], verts[n:]
    parked = {i: Trajectory.stationary(*rm.pos[starts[i]], 0.0) for i in range(n)}
    planner = TerpPlanner(rm, params)
    trajs = dict(parked)
    t = 0.0
    for i in range(n):
        t += float(rng.uniform(0, 2))
        others = [trajs[j] for j in range(n) if j != i]
        tr = planner.plan(starts[i], goals[i], t, t + 1.0, others)
        if tr is not None:
            trajs[i] = tr
    return planner, trajs, starts, goals


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(2, 8), delta=st.sampled_from([0.5, 0.65, 1.0]))
@example(seed=0, n=5, delta=1.0)  # once found a piece mapped against its direction
def test_property_plans_are_conflict_free(seed, n, delta):
    rng = np.random.default_rng(seed)
    rm = grid(7, spacing=1.3)
    params = TerpParams(delta=delta, radius=0.4, vmax=1.0)
    planner, trajs, starts, goals = _sequential_token(rm, rng, n, params)
    for i, tr in trajs.items():
        for j, other in trajs.items():
            if i < j:
                assert first_conflict(tr, other, 0.4, 0.4) is None, (i, j)
        if tr.duration > 0:
            assert tr.start == pytest.approx(tuple(rm.pos[starts[i]]))
            assert tr.goal == pytest.approx(tuple(rm.pos[goals[i]]))
            # knots after the first lie on the step grid
            steps = np.asarray(tr.t[1:]) / delta
            assert np.allclose(steps, np.round(steps), atol=1e-6)
    # edges are traversed at most at v_max
    for tr in trajs.values():
        dt = np.diff(tr.t)
        dist = np.hypot(*np.diff(tr.xy, axis=0).T)
        assert np.all(dist <= dt * 1.0 + 1e-9)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    k=st.integers(1, 4),
)
def test_property_random_reservations(seed, k):
    """Arbitrary straight-line reservations (off the roadmap and the time grid)."""
    rng = np.random.default_rng(seed)
    rm = grid(6, spacing=1.3)
    reserved = []
    for _ in range(k):
        p = rng.uniform(0, 6.5, 2)
        q = rng.uniform(0, 6.5, 2)
        t0 = float(rng.uniform(0, 3))
        dur = max(0.5, float(np.hypot(*(q - p))) / float(rng.uniform(0.3, 1.0)))
        reserved.append(Trajectory([(t0, p[0], p[1]), (t0 + dur, q[0], q[1])]))
    planner = TerpPlanner(rm, P1, clock=time.monotonic)
    tr = planner.plan(0, rm.n_vertices - 1, 0.0, 0.0, reserved)
    if tr is None:
        assert planner.stats.result in {
            "goal blocked forever",
            "start blocked before departure",
            "no path",
        }
        return
    for r in reserved:
        assert first_conflict(tr, r, 0.4, 0.4) is None
    assert tr.goal == pytest.approx(tuple(rm.pos[-1]))
    assert math.isclose(tr.start_time, 0.0)


def test_occupancy_cache_keeps_only_the_last_plans_reservations():
    rm, ix = build([(x, 0) for x in range(6)], [(i, i + 1) for i in range(5)])
    planner = TerpPlanner(rm, P1, clock=time.monotonic)
    a = Trajectory([(0, 0, 0), (2, 2, 0)])
    b = Trajectory([(0, 5, 0), (1, 4, 0)])
    planner.plan(ix[(3, 0)], ix[(3, 0)], 0.0, 0.0, [a, b])
    assert len(planner.mapper._cache) == 2
    c = Trajectory([(0, 5, 0), (1, 5, 0)])
    planner.plan(ix[(3, 0)], ix[(3, 0)], 0.0, 0.0, [b, c])  # a left Φ: forgotten
    kept = [t for t, _ in planner.mapper._cache.values()]
    assert len(kept) == 2 and any(t is b for t in kept) and any(t is c for t in kept)
    hit = planner.mapper.occupancy(b, P1.radius)
    assert hit is planner.mapper.occupancy(b, P1.radius)  # still served from the cache
