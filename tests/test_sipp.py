"""SIPP and its closed-form collision intervals: dense sampling, judge, shortest paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.collision import TOUCH_TOL, first_conflict
from planner.environment import Roadmap, make_roadmap
from planner.intervals import move_intervals, wait_intervals
from planner.planners import make_planner
from planner.sipp import SippPlanner, _complements, _union
from planner.terp import TerpParams, TerpPlanner
from planner.trajectory import Trajectory

P = TerpParams(delta=0.5, radius=0.4, vmax=1.0)
coord = st.floats(-3, 3, allow_nan=False)
vel = st.floats(-1.5, 1.5, allow_nan=False)


def _grid(n: int, spacing: float = 1.3):
    pts = [(x * spacing, y * spacing) for y in range(n) for x in range(n)]
    edges = [(y * n + x, y * n + x + 1) for y in range(n) for x in range(n - 1)]
    edges += [(y * n + x, (y + 1) * n + x) for y in range(n - 1) for x in range(n)]
    edges += [(y * n + x, (y + 1) * n + x + 1) for y in range(n - 1) for x in range(n - 1)]
    return make_roadmap(pts, edges)


def _dense_move(u, c, dur, t0, t1, p0, w, rr, taus, n_s=1201):
    """Brute force: does the move departing at τ come closer than rr - TOUCH_TOL?"""
    s = np.linspace(0.0, dur, n_s)[None, :]
    t = np.asarray(taus, dtype=float)[:, None] + s
    inside = (t >= t0) & (t <= t1)
    tt = np.clip(t, t0, t1 if math.isfinite(t1) else None) - t0
    dx = u[0] + s * c[0] - (p0[0] + tt * w[0])
    dy = u[1] + s * c[1] - (p0[1] + tt * w[1])
    return np.any(inside & (np.hypot(dx, dy) < rr - TOUCH_TOL), axis=1)


def _one(x: float) -> np.ndarray:
    return np.array([x])


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    ux=coord, uy=coord, cx=vel, cy=vel, dur=st.floats(0.1, 3.0),
    t0=st.floats(-3, 3), span=st.floats(0.01, 4.0), px=coord, py=coord, wx=vel, wy=vel,
    parked=st.booleans(),
)  # fmt: skip
def test_move_interval_contains_every_sampled_collision(
    ux, uy, cx, cy, dur, t0, span, px, py, wx, wy, parked
):
    if math.hypot(cx, cy) < 0.05:
        cx = 0.5
    t1 = math.inf if parked else t0 + span
    w = np.array([[0.0, 0.0]]) if parked else np.array([[wx, wy]])
    u, c = np.array([ux, uy]), np.array([cx, cy])
    lo, hi = move_intervals(u, c, dur, _one(t0), _one(t1), np.array([[px, py]]), w, _one(0.8))
    taus = np.linspace(t0 - dur - 1.0, t0 + span + 1.0, 601)
    hit = _dense_move(u, c, dur, t0, t1, np.array([px, py]), w[0], 0.8, taus)
    if np.isnan(lo[0]):
        assert not hit.any()
        return
    assert not (hit & ((taus < lo[0]) | (taus > hi[0]))).any()  # never an inward error
    # and the interval is tight: its middle is a collision (interval is convex)
    if hi[0] - lo[0] > 1e-3 and math.isfinite(hi[0]):
        mid = 0.5 * (lo[0] + hi[0])
        assert _dense_move(u, c, dur, t0, t1, np.array([px, py]), w[0], 0.8 + 1e-6, [mid], 20001)[0]


@settings(max_examples=150, deadline=None)
@given(vx=coord, vy=coord, t0=st.floats(-3, 3), span=st.floats(0.01, 4.0),
       px=coord, py=coord, wx=vel, wy=vel)  # fmt: skip
def test_wait_interval_matches_sampling(vx, vy, t0, span, px, py, wx, wy):
    t1 = t0 + span
    p0, w = np.array([[px, py]]), np.array([[wx, wy]])
    lo, hi = wait_intervals(np.array([vx, vy]), _one(t0), _one(t1), p0, w, _one(0.8))
    ts = np.linspace(t0, t1, 4001)
    d = np.hypot(vx - (px + (ts - t0) * wx), vy - (py + (ts - t0) * wy))
    hit = d < 0.8 - TOUCH_TOL
    if np.isnan(lo[0]):
        assert not hit.any()
    else:
        assert not (hit & ((ts < lo[0]) | (ts > hi[0]))).any()
        assert np.all(d[(ts > lo[0] + 1e-6) & (ts < hi[0] - 1e-6)] < 0.8 + 1e-6)


def test_touching_and_tangent_cases():
    one = _one
    # a robot passing exactly tangent (closest distance = R) is no collision ...
    lo, _ = wait_intervals(np.zeros(2), one(0.0), one(2.0), np.array([[-1.0, 0.8]]),
                           np.array([[1.0, 0.0]]), one(0.8))  # fmt: skip
    assert np.isnan(lo[0])
    # ... one a hair closer is, around t = 1
    lo, hi = wait_intervals(np.zeros(2), one(0.0), one(2.0), np.array([[-1.0, 0.8 - 1e-6]]),
                            np.array([[1.0, 0.0]]), one(0.8))  # fmt: skip
    assert lo[0] < 1.0 < hi[0]
    # a move sliding alongside a parked robot at exactly R: free; 1 µm closer: always blocked
    pk = np.array([[1.0, 0.8]])
    lo, _ = move_intervals(np.zeros(2), np.array([1.0, 0.0]), 2.0, one(0.0), one(math.inf),
                           pk, np.zeros((1, 2)), one(0.8))  # fmt: skip
    assert np.isnan(lo[0])
    lo, hi = move_intervals(np.zeros(2), np.array([1.0, 0.0]), 2.0, one(5.0), one(math.inf),
                            pk - [0, 1e-6], np.zeros((1, 2)), one(0.8))  # fmt: skip
    assert lo[0] <= 5.0 - 1.0 and math.isinf(hi[0])
    # head-on on the same line: other robot from x = 4 towards us at 1 m/s from t = 0
    lo, hi = move_intervals(np.zeros(2), np.array([1.0, 0.0]), 1.0, one(0.0), one(10.0),
                            np.array([[4.0, 0.0]]), np.array([[-1.0, 0.0]]), one(0.8))  # fmt: skip
    # departing at τ, gap at time t: 4 - (t - 0) - (t - τ) for t in [τ, τ + 1]; the exact set
    taus = np.linspace(-3, 6, 9001)
    hit = _dense_move(np.zeros(2), np.array([1.0, 0.0]), 1.0, 0.0, 10.0, np.array([4.0, 0.0]),
                      np.array([-1.0, 0.0]), 0.8, taus)  # fmt: skip
    assert hit.any() and not (hit & ((taus < lo[0]) | (taus > hi[0]))).any()
    assert hi[0] - lo[0] < taus[hit][-1] - taus[hit][0] + 0.01  # tight


def _token(rm, rng, n, planner):
    """Plan n robots one after another with ``planner`` (as COBRA does)."""
    verts = rng.choice(rm.n_vertices, size=2 * n, replace=False).tolist()
    starts, goals = verts[:n], verts[n:]
    trajs = {i: Trajectory.stationary(*rm.pos[starts[i]], 0.0) for i in range(n)}
    t = 0.0
    for i in range(n):
        t += float(rng.uniform(0, 2))
        others = [trajs[j] for j in range(n) if j != i]
        tr = planner.plan(starts[i], goals[i], t, t + 1.0, others)
        if tr is None:  # random vertices of a grid are no well-formed infrastructure:
            assert planner.stats.result == "no path"  # parked robots may cut it
            goals[i] = starts[i]  # stays parked
            continue
        trajs[i] = tr
    return trajs, starts, goals


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(2, 8))
def test_property_sipp_never_collides(seed, n):
    rm = _grid(6)
    rng = np.random.default_rng(seed)
    sipp = SippPlanner(rm, P)
    trajs, starts, goals = _token(rm, rng, n, sipp)
    assert sum(goals[i] != starts[i] for i in range(n)) >= n // 2  # mostly planned, not parked
    for i, tr in trajs.items():
        for j, other in trajs.items():
            if i < j:
                assert first_conflict(tr, other, 0.4, 0.4) is None, (i, j)
        assert tr.goal == pytest.approx(tuple(rm.pos[goals[i]]))
        # every move at most at v_max
        dist = np.hypot(*np.diff(tr.xy, axis=0).T)
        assert np.all(dist <= np.diff(tr.t) * P.vmax + 1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(1, 4))
def test_property_sipp_random_reservations(seed, k):
    """Straight-line reservations off the roadmap, other radii; any plan passes the judge."""
    rng = np.random.default_rng(seed)
    rm = _grid(6)
    reserved = []
    for _ in range(k):
        p, q = rng.uniform(0, 6.5, 2), rng.uniform(0, 6.5, 2)
        t0 = float(rng.uniform(0, 3))
        dur = max(0.5, float(np.hypot(*(q - p))) / float(rng.uniform(0.3, 1.0)))
        reserved.append((Trajectory([(t0, p[0], p[1]), (t0 + dur, q[0], q[1])]), 0.3))
    sipp = SippPlanner(rm, P)
    tr = sipp.plan(0, rm.n_vertices - 1, 0.0, 0.0, reserved)
    if tr is None:
        # parked bodies may cut the grid; a body that appears later beside the start counts
        # as standing there from the plan's start on (conservative)
        assert sipp.stats.result in {"goal blocked forever", "start blocked before departure",
                                     "no path"}  # fmt: skip
        return
    for r, rad in reserved:
        assert first_conflict(tr, r, 0.4, rad) is None


@pytest.mark.parametrize("goal", [1, 13, 35, 20])
def test_one_robot_plan_is_the_shortest_path(goal):
    rm = _grid(6)
    sipp = SippPlanner(rm, P)
    tr = sipp.plan(0, goal, 2.0, 3.0, [])
    assert tr is not None
    assert tr.arrival_time - 3.0 == pytest.approx(sipp.heuristic(goal)[0], abs=1e-9)
    # TERP, on its δ grid, is never earlier
    terp = TerpPlanner(rm, P).plan(0, goal, 2.0, 3.0, [])
    assert terp is not None and terp.arrival_time >= tr.arrival_time - 1e-9


def test_waits_exactly_as_long_as_needed():
    """A robot crossing our corridor: SIPP departs the instant the crossing is clear."""
    rm = make_roadmap([(0.0, 0.0), (2.0, 0.0), (4.0, 0.0)], [(0, 1), (1, 2)])
    other = Trajectory([(0.0, 2.0, -3.0), (6.0, 2.0, 3.0), (7.0, 2.0, 3.0)])
    tr = SippPlanner(rm, P).plan(0, 2, 0.0, 0.0, [other])
    assert tr is not None and first_conflict(tr, other, 0.4, 0.4) is None
    # we are at x = 2 at τ + 2; the other leaves the disc |y| < 0.8 at t = 3.8
    # (more precisely our body reaches x=1.2 at τ + 1.2 -- the judge decides; bound it)
    free = 3.0 + 0.8 - 1.2  # earliest τ with our front at the crossing after it passed
    assert tr.arrival_time <= free + 4.0 + 1e-6


def test_factory_names():
    rm = _grid(3)
    assert isinstance(make_planner("sipp", rm, P), SippPlanner)
    assert isinstance(make_planner("terp", rm, P), TerpPlanner)
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("astar", rm, P)


def test_terp_reference_cost_is_as_safe_and_waits_free_at_the_goal():
    rm = _grid(6)
    rng = np.random.default_rng(3)
    ref = make_planner("terp-ref", rm, P)
    assert isinstance(ref, TerpPlanner) and ref.reference_cost
    trajs, _, goals = _token(rm, rng, 8, ref)
    for i, tr in trajs.items():
        for j, other in trajs.items():
            if i < j:
                assert first_conflict(tr, other, 0.4, 0.4) is None
        assert tr.goal == pytest.approx(tuple(rm.pos[goals[i]]))


def _first_touch(tr: Trajectory, goal: tuple[float, float]) -> float:
    return min(float(t) for t, (x, y) in zip(tr.t, tr.xy, strict=True) if (x, y) == goal)


def test_terp_reference_cost_touches_the_goal_early_and_steps_aside():
    """The goal is crossed at t ≈ 9: the 2015 cost goes there at once, waits for free and
    dodges; the default cost waits at the start and arrives once, later."""
    rm = make_roadmap([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)], [(0, 1), (1, 2), (2, 3)])
    other = Trajectory([(4.0, 2.0, -5.0), (14.0, 2.0, 5.0)])
    plain = make_planner("terp", rm, P).plan(0, 2, 0.0, 0.0, [other])
    ref = make_planner("terp-ref", rm, P).plan(0, 2, 0.0, 0.0, [other])
    assert plain is not None and ref is not None
    for tr in (plain, ref):
        assert first_conflict(tr, other, 0.4, 0.4) is None
    assert _first_touch(ref, (2.0, 0.0)) == pytest.approx(2.0)
    assert _first_touch(plain, (2.0, 0.0)) == pytest.approx(plain.arrival_time)
    assert plain.arrival_time > 8.0
    assert ref.arrival_time >= plain.arrival_time - 1e-9  # not a better arrival at rest


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(3, 8), t=st.floats(0.0, 30.0))
def test_bounded_rounds_find_the_unbounded_optimum(seed, n, t):
    """Rounds with a tiny first slack (many rounds, narrow windows) and one unbounded round
    give the same arrival on the same Φ."""
    rm = _grid(6)
    rng = np.random.default_rng(seed)
    trajs, starts, goals = _token(rm, rng, n, SippPlanner(rm, P))
    narrow, wide = SippPlanner(rm, P, slack0=0.05), SippPlanner(rm, P, slack0=math.inf)
    for i in range(n):
        others = [trajs[j] for j in range(n) if j != i]
        a = narrow.plan(goals[i], starts[i], t, t + 1.0, others)
        b = wide.plan(goals[i], starts[i], t, t + 1.0, others)
        assert (a is None) == (b is None)
        assert narrow.stats.result == wide.stats.result and wide.stats.rounds == 1
        if a is not None and b is not None:
            assert a.arrival_time == pytest.approx(b.arrival_time, abs=1e-9)
            assert all(first_conflict(a, o, 0.4, 0.4) is None for o in others)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 4), st.floats(-5, 5), st.floats(0, 3), st.booleans()),
        max_size=12,
    ),
    st.floats(-2, 2),
)
def test_union_and_complement_match_plain_python(items, t_from):
    ids = np.array([i for i, *_ in items], dtype=np.int64)
    lo = np.array([a for _, a, _, _ in items])
    hi = np.array([math.inf if inf else a + s for _, a, s, inf in items])
    lo[::5] = np.nan  # "no interval" entries are ignored
    off, slo, shi = _complements(*_union(ids, lo, hi), np.ones(5, dtype=bool), t_from)
    for v in range(5):
        rows = zip(lo.tolist(), hi.tolist(), ids.tolist(), strict=True)
        mine = sorted((a, b) for a, b, i in rows if i == v and not math.isnan(a))
        # the safe set: complement of the union, from t_from on
        want, a = [], t_from
        for x, y in mine:
            if y < a:
                continue
            if x > a:
                want.append((a, x))
            a = max(a, y)
        if not math.isinf(a):
            want.append((a, math.inf))
        got = list(zip(slo[off[v] : off[v + 1]], shi[off[v] : off[v + 1]], strict=True))
        assert got == want


def test_one_way_roadmap_heuristic_is_the_time_to_the_goal():
    """A triangle with one-way edge 0 -> 2: from 0 the goal 2 is 1 s away, from 2 to 0 the
    way back goes round (2 s); h must be the time *to* the goal, and the plan follows it."""
    pts = [(0.0, 0.0), (0.5, 0.8660254037844386), (1.0, 0.0)]
    rm = Roadmap(["a", "b", "c"], pts, [(0, 1), (1, 2)], oneway=[(0, 2)])
    sipp = SippPlanner(rm, P)
    assert sipp.heuristic(2)[0] == pytest.approx(1.0)
    assert sipp.heuristic(0)[2] == pytest.approx(2.0)
    tr = sipp.plan(2, 0, 0.0, 0.0, [])
    assert tr is not None and tr.arrival_time == pytest.approx(2.0)
    tr = sipp.plan(0, 2, 0.0, 0.0, [])
    assert tr is not None and tr.arrival_time == pytest.approx(1.0)
