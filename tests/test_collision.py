"""Tests for planner.collision, the exact disc-trajectory collision judge."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.collision import (
    TOUCH_TOL,
    _first_conflict_scalar,
    _min_distance_scalar,
    check_all,
    first_conflict,
    first_conflicting,
    min_distance,
)
from planner.trajectory import Trajectory

SQ2 = math.sqrt(2.0)


def T(*knots: tuple[float, float, float]) -> Trajectory:
    return Trajectory(list(knots))


# straight lines at 1 m/s
A_EAST = T((0, -10, 0), (20, 10, 0))  # passes the origin at t = 10
B_WEST = T((0, 10, 0), (20, -10, 0))  # head-on with A_EAST


def both(a: Trajectory, b: Trajectory, ra: float, rb: float) -> tuple[float, float] | None:
    """first_conflict, asserted equal to the scalar reference and symmetric."""
    got = first_conflict(a, b, ra, rb)
    ref = _first_conflict_scalar(a, b, ra, rb)
    sym = first_conflict(b, a, rb, ra)
    if got is None:
        assert ref is None and sym is None
    else:
        assert ref is not None and sym is not None
        assert got[0] == pytest.approx(ref[0], abs=1e-9)
        assert got[1] == pytest.approx(ref[1], abs=1e-9)
        assert got[0] == pytest.approx(sym[0], abs=1e-9)
        assert got[1] == pytest.approx(sym[1], abs=1e-9)
    return got


# --- hand-computable cases ---------------------------------------------------------------


def test_head_on_entry_time() -> None:
    # centre distance 20 - 2t reaches 2 at t = 9; they pass through each other at t = 10
    c = both(A_EAST, B_WEST, 1.0, 1.0)
    assert c is not None
    assert c[0] == pytest.approx(9.0, abs=1e-12)
    assert c[1] == pytest.approx(0.0, abs=1e-12)
    assert min_distance(A_EAST, B_WEST) == pytest.approx((10.0, 0.0), abs=1e-12)


def test_head_on_unequal_radii() -> None:
    c = both(A_EAST, B_WEST, 0.5, 2.0)  # 20 - 2t = 2.5
    assert c is not None and c[0] == pytest.approx(8.75, abs=1e-12)


def test_parallel_passing_at_2_5_is_not_a_conflict() -> None:
    b = T((0, 10, 2.5), (20, -10, 2.5))
    assert both(A_EAST, b, 1.0, 1.0) is None
    t, d = min_distance(A_EAST, b)
    assert t == pytest.approx(10.0, abs=1e-12)
    assert d == pytest.approx(2.5, abs=1e-12)
    # exactly touching is not a conflict, a 1 cm overlap is
    assert both(A_EAST, b, 1.25, 1.25) is None
    c = both(A_EAST, b, 1.26, 1.25)
    assert c is not None
    # entry: (20 - 2t)^2 + 2.5^2 = 2.51^2
    assert c[0] == pytest.approx(10.0 - math.sqrt(2.51**2 - 2.5**2) / 2.0, abs=1e-9)
    assert c[1] == pytest.approx(2.5, abs=1e-12)


def test_touch_tolerance() -> None:
    a = Trajectory.stationary(0.0, 0.0)
    assert both(a, Trajectory.stationary(2.0, 0.0), 1.0, 1.0) is None
    assert both(a, Trajectory.stationary(2.0 - 0.5 * TOUCH_TOL, 0.0), 1.0, 1.0) is None
    c = both(a, Trajectory.stationary(2.0 - 3 * TOUCH_TOL, 0.0), 1.0, 1.0)
    assert c is not None and c[0] == 0.0


def test_crossing_at_different_times_is_no_conflict() -> None:
    b = T((0, 0, -20), (40, 0, 20))  # passes the origin at t = 20, A_EAST at t = 10
    assert both(A_EAST, b, 1.0, 1.0) is None
    # dist^2 = (t - 10)^2 + (t - 20)^2 is minimal at t = 15
    t, d = min_distance(A_EAST, b)
    assert t == pytest.approx(15.0, abs=1e-12)
    assert d == pytest.approx(math.sqrt(50.0), abs=1e-12)


def test_crossing_at_the_same_time_is_a_conflict() -> None:
    b = T((0, 0, -10), (20, 0, 10))  # both at the origin at t = 10
    c = both(A_EAST, b, 1.0, 1.0)
    assert c is not None
    # dist = sqrt(2) |t - 10| = 2
    assert c[0] == pytest.approx(10.0 - SQ2, abs=1e-12)
    assert c[1] == pytest.approx(0.0, abs=1e-12)
    assert min_distance(A_EAST, b) == pytest.approx((10.0, 0.0), abs=1e-12)


def test_parked_robot_after_its_end_is_hit() -> None:
    # b ends at t = 5 and stays at (15, 0) forever, right on A_EAST's path
    a = T((0, 0, 0), (20, 20, 0))
    b = T((0, 20, 5), (5, 15, 0))
    c = both(a, b, 1.0, 1.0)
    assert c is not None
    assert c[0] > b.end_time
    assert c[0] == pytest.approx(13.0, abs=1e-12)
    assert c[1] == pytest.approx(0.0, abs=1e-12)


def test_conflict_after_both_ended() -> None:
    # the only common span is the final stationary pair
    a = T((0, 0, 0), (5, 1, 0))  # ends at (1, 0) at t = 5
    b = Trajectory.stationary(2.5, 0.0, t0=8.0)
    c = both(a, b, 1.0, 1.0)
    assert c == pytest.approx((8.0, 1.5), abs=1e-12)
    assert min_distance(a, b) == pytest.approx((8.0, 1.5), abs=1e-12)
    # a moves only before b exists: no conflict with small discs
    assert both(a.shifted(-100.0), b, 0.2, 0.2) is None
    assert min_distance(a.shifted(-100.0), b) == pytest.approx((8.0, 1.5), abs=1e-12)
    # b comes down onto parked a and stays in conflict after both ended
    a2 = T((0, 0, 0), (10, 10, 0))
    b2 = T((0, 11.5, 30), (12, 11.5, 0))
    c2 = both(a2, b2, 1.0, 1.0)
    assert c2 is not None
    assert c2[0] == pytest.approx((30.0 - math.sqrt(1.75)) / 2.5, abs=1e-12)
    assert min_distance(a2, b2) == pytest.approx((12.0, 1.5), abs=1e-12)


def test_conflict_before_span_start_is_ignored() -> None:
    # a sweeps through b's start position at t = 5, but b only exists from t = 10
    a = T((0, -10, 0), (10, 10, 0))
    b = T((10, 0, 0), (20, 0, 10))
    assert both(a, b, 1.0, 1.0) is None
    assert min_distance(a, b) == pytest.approx((10.0, 10.0), abs=1e-12)
    # when asked for an explicit earlier span, min_distance sees it
    assert min_distance(a, b, t_from=0.0) == pytest.approx((5.0, 0.0), abs=1e-12)


def test_overlap_at_span_start_is_clamped() -> None:
    a = Trajectory.stationary(0.0, 0.0, t0=0.0)
    b = T((10, 0.5, 0), (20, 10, 0))
    c = both(a, b, 1.0, 1.0)
    assert c == pytest.approx((10.0, 0.5), abs=1e-12)


def test_first_conflict_is_the_earliest() -> None:
    # b meets a twice: around t = 2 and around t = 8; the earlier one is reported
    a = T((0, 0, 0), (10, 10, 0))
    b = T((0, 2, 5), (2, 2, 0.5), (4, 4, 5), (6, 6, 5), (8, 8, 0.5), (10, 10, 5))
    c = both(a, b, 0.5, 0.5)
    assert c is not None and c[0] < 2.0
    assert c[1] == pytest.approx(0.5, abs=1e-12)


def test_min_distance_spans() -> None:
    assert min_distance(A_EAST, B_WEST, 0.0, 5.0) == pytest.approx((5.0, 10.0), abs=1e-12)
    assert min_distance(A_EAST, B_WEST, 12.0, math.inf) == pytest.approx((12.0, 4.0))
    # after both ended: infinite stationary piece, reported at its start
    assert min_distance(A_EAST, B_WEST, 25.0) == pytest.approx((25.0, 20.0), abs=1e-12)
    assert min_distance(A_EAST, B_WEST, 3.0, 3.0) == pytest.approx((3.0, 14.0), abs=1e-12)
    st_a, st_b = Trajectory.stationary(0, 0, 1.0), Trajectory.stationary(3, 4, 2.0)
    assert min_distance(st_a, st_b) == (2.0, 5.0)
    with pytest.raises(ValueError):
        min_distance(A_EAST, B_WEST, 5.0, 4.0)
    with pytest.raises(ValueError):
        min_distance(A_EAST, B_WEST, math.nan)


@pytest.mark.parametrize(("ra", "rb"), [(-1.0, 1.0), (1.0, math.nan), (math.inf, 1.0)])
def test_bad_radii(ra: float, rb: float) -> None:
    with pytest.raises(ValueError):
        first_conflict(A_EAST, B_WEST, ra, rb)


def test_zero_radii_never_conflict() -> None:
    assert first_conflict(A_EAST, B_WEST, 0.0, 0.0) is None


# --- check_all ---------------------------------------------------------------------------


def scenario() -> dict[str, Trajectory]:
    return {
        "a": A_EAST,
        "b": B_WEST,
        "c": Trajectory.stationary(100.0, 100.0),  # far away: pruned by the boxes
        "d": T((0, 0, -20), (40, 0, 20)),  # crosses a's path 10 s after a
        "e": Trajectory.stationary(5.0, 0.0),  # parked on the line of a and b
    }


def test_check_all_scenario() -> None:
    got = check_all(scenario(), 1.0)
    assert [(i, j) for i, j, _, _ in got] == [("b", "e"), ("a", "b"), ("a", "e")]
    assert [t for _, _, t, _ in got] == pytest.approx([3.0, 9.0, 13.0], abs=1e-12)
    assert [d for _, _, _, d in got] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


def test_check_all_radius_mapping() -> None:
    radii = {"a": 1.0, "b": 1.0, "c": 1.0, "d": 1.0, "e": 0.1}
    got = check_all(scenario(), radii)
    assert [(i, j) for i, j, _, _ in got] == [("b", "e"), ("a", "b"), ("a", "e")]
    assert [t for _, _, t, _ in got] == pytest.approx([3.9, 9.0, 13.9], abs=1e-12)
    with pytest.raises(ValueError, match="'e'"):
        check_all(scenario(), {"a": 1.0, "b": 1.0, "c": 1.0, "d": 1.0})
    with pytest.raises(ValueError):
        check_all(scenario(), -1.0)
    assert check_all({}, 1.0) == []
    assert check_all({"x": A_EAST}, 1.0) == []


def random_trajs(
    rng: np.random.Generator, n: int, knots: int, side: float, step: float
) -> dict[str, Trajectory]:
    out: dict[str, Trajectory] = {}
    for i in range(n):
        p = rng.uniform(0.0, side, 2) + np.cumsum(rng.normal(0.0, step, (knots, 2)), axis=0)
        t = rng.uniform(0.0, 5.0) + np.cumsum(rng.uniform(0.1, 2.0, knots))
        wait = rng.random(knots) < 0.2  # some waits
        for k in np.flatnonzero(wait[1:]) + 1:
            p[k] = p[k - 1]
        out[f"r{i:02d}"] = Trajectory(np.column_stack((t, p)))
    return out


@pytest.mark.parametrize(("side", "step"), [(10.0, 1.0), (40.0, 0.5)])
def test_check_all_matches_brute_force_scalar(side: float, step: float) -> None:
    rng = np.random.default_rng(int(side))
    trajs = random_trajs(rng, 30, 12, side, step)
    radii = {k: float(rng.uniform(0.2, 0.6)) for k in trajs}
    got = check_all(trajs, radii)
    ids = sorted(trajs)
    ref = []
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            c = _first_conflict_scalar(trajs[a], trajs[b], radii[a], radii[b])
            if c is not None:
                ref.append((a, b, c[0], c[1]))
    ref.sort(key=lambda r: (r[2], r[0], r[1]))
    assert 0 < len(ref) < 435  # the data set has both conflicting and free pairs
    assert [r[:2] for r in got] == [r[:2] for r in ref]
    for g, r in zip(got, ref, strict=True):
        assert g[2] == pytest.approx(r[2], abs=1e-9)
        assert g[3] == pytest.approx(r[3], abs=1e-9)
    assert all(i < j for i, j, _, _ in got)
    assert [g[2] for g in got] == sorted(g[2] for g in got)


# --- property tests against dense sampling -----------------------------------------------


@st.composite
def trajectories(
    draw: st.DrawFn,
    t_start: tuple[float, float] = (0.0, 5.0),
    dt: tuple[float, float] = (0.05, 3.0),
    box: float = 4.0,
    vmax: float | None = None,
) -> Trajectory:
    """Random piecewise-linear trajectories; with ``vmax`` moves are velocity-bounded."""
    n = draw(st.integers(1, 6))
    t = draw(st.floats(*t_start))
    x, y = draw(st.floats(-box, box)), draw(st.floats(-box, box))
    knots = [(t, x, y)]
    for _ in range(n - 1):
        h = draw(st.floats(*dt))
        t += h
        if draw(st.booleans()) or draw(st.booleans()):  # 3 of 4 knots move
            if vmax is None:
                x, y = draw(st.floats(-box, box)), draw(st.floats(-box, box))
            else:
                x += h * draw(st.floats(-vmax, vmax))
                y += h * draw(st.floats(-vmax, vmax))
        knots.append((t, x, y))
    return Trajectory(knots)


def max_speed(tr: Trajectory) -> float:
    if len(tr) < 2:
        return 0.0
    return float(np.max(np.hypot(*np.diff(tr.xy, axis=0).T) / np.diff(tr.t)))


def sampled(a: Trajectory, b: Trajectory, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Sample times over the common span (its infinite tail is constant) and distances.

    Returns (times, distances, h) with h the largest gap between consecutive samples.
    """
    t0 = max(a.start_time, b.start_time)
    t1 = max(t0, a.end_time, b.end_time)
    ts = np.linspace(t0, t1, n)
    h = (t1 - t0) / (n - 1)
    d = np.hypot(*(a.positions(ts) - b.positions(ts)).T)
    return ts, d, h


radius = st.floats(0.05, 1.5)
SETTINGS = settings(max_examples=200, deadline=None)


@SETTINGS
@given(trajectories(), trajectories())
def test_min_distance_vs_sampling(a: Trajectory, b: Trajectory) -> None:
    t, d = min_distance(a, b)
    ts, ds, h = sampled(a, b, 4001)
    lip = max_speed(a) + max_speed(b)  # |d'(t)| <= |va| + |vb|
    assert d <= ds.min() + 1e-9
    assert d >= ds.min() - lip * h / 2 - 1e-9
    assert ts[0] <= t
    # the reported time really achieves the reported distance
    pa, pb = a.position(t), b.position(t)
    assert math.dist(pa, pb) == pytest.approx(d, abs=1e-9)
    # the scalar reference agrees
    t_ref, d_ref = _min_distance_scalar(a, b)
    assert d == pytest.approx(d_ref, abs=1e-9)
    assert math.dist(a.position(t_ref), b.position(t_ref)) == pytest.approx(d, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(
    trajectories(t_start=(0.0, 0.02), dt=(0.001, 0.01), box=0.05, vmax=1.0),
    trajectories(t_start=(0.0, 0.02), dt=(0.001, 0.01), box=0.05, vmax=1.0),
)
def test_min_distance_vs_very_dense_sampling_short_pieces(a: Trajectory, b: Trajectory) -> None:
    ts, ds, h = sampled(a, b, 200_001)
    lip = max_speed(a) + max_speed(b)
    assert lip * h / 2 < 1e-6  # the sampling really is dense enough for the claim below
    _, d = min_distance(a, b)
    assert d <= ds.min() + 1e-9
    assert abs(d - ds.min()) <= 1e-6


@SETTINGS
@given(trajectories(), trajectories(), radius, radius)
def test_first_conflict_vs_sampling(a: Trajectory, b: Trajectory, ra: float, rb: float) -> None:
    rr = ra + rb
    c = first_conflict(a, b, ra, rb)
    ts, ds, h = sampled(a, b, 4001)
    err = (max_speed(a) + max_speed(b)) * h / 2 + 1e-9
    smin = float(ds.min())
    if smin < rr - TOUCH_TOL - 1e-9:  # a sample is a witness of the overlap
        assert c is not None
    elif smin > rr + err:  # no overlap is possible between the samples either
        assert c is None
    if c is None:
        return
    t, d = c
    assert ts[0] <= t
    assert d < rr - TOUCH_TOL
    assert math.dist(a.position(t), b.position(t)) <= rr + 1e-7  # t is an entry time
    before = ds[ts < t - 1e-9]
    assert before.size == 0 or before.min() >= rr - TOUCH_TOL - 1e-9  # nothing earlier
    assert d >= min_distance(a, b)[1] - 1e-12


@SETTINGS
@given(trajectories(), trajectories(), radius, radius)
def test_vectorised_agrees_with_scalar(a: Trajectory, b: Trajectory, ra: float, rb: float) -> None:
    vec = first_conflict(a, b, ra, rb)
    ref = _first_conflict_scalar(a, b, ra, rb)
    thr = ra + rb - TOUCH_TOL
    if (vec is None) != (ref is None):  # only acceptable right at the threshold
        d = (vec or ref or (0.0, 0.0))[1]
        assert d == pytest.approx(thr, abs=1e-9)
        return
    if vec is None or ref is None:
        return
    assert vec[1] == pytest.approx(ref[1], abs=1e-9)
    assert vec[0] == pytest.approx(ref[0], abs=1e-6)


@settings(max_examples=50, deadline=None)
@given(st.lists(trajectories(), min_size=2, max_size=6), radius)
def test_check_all_vs_pairwise(trajs: list[Trajectory], r: float) -> None:
    named = {f"t{i}": tr for i, tr in enumerate(trajs)}
    got = {(i, j): (t, d) for i, j, t, d in check_all(named, r)}
    for i, ia in enumerate(sorted(named)):
        for ib in sorted(named)[i + 1 :]:
            ref = _first_conflict_scalar(named[ia], named[ib], r, r)
            assume(ref is None or abs(ref[1] - (2 * r - TOUCH_TOL)) > 1e-9)
            if ref is None:
                assert (ia, ib) not in got
            else:
                assert got[(ia, ib)] == pytest.approx(ref, abs=1e-6)


@settings(max_examples=150, deadline=None)
@given(trajectories(), st.lists(st.tuples(trajectories(), radius), min_size=0, max_size=6), radius)
def test_first_conflicting_vs_pairwise(
    a: Trajectory, others: list[tuple[Trajectory, float]], ra: float
) -> None:
    """The all-pairs pass names the first other that first_conflict finds in conflict."""
    trs, rbs = [b for b, _ in others], [r for _, r in others]
    ref = [first_conflict(a, b, ra, rb) for b, rb in others]
    for b, rb in others:  # no pair right at the touching threshold (rounding may differ)
        assume(abs(min_distance(a, b)[1] - (ra + rb - TOUCH_TOL)) > 1e-9)
    want = next((j for j, c in enumerate(ref) if c is not None), None)
    assert first_conflicting(a, trs, ra, rbs) == want
    if trs:
        one = first_conflicting(a, trs, ra, rbs[0])
        assert one == next((j for j, b in enumerate(trs) if first_conflict(a, b, ra, rbs[0])), None)


def test_first_conflicting_sees_a_late_starter_and_a_parked_robot() -> None:
    late = T((15, 0, 0.5), (16, 0, 0.5))  # appears beside the crossing after A passed it
    parked = T((0, 5, 0.0))  # on A's way, forever
    assert first_conflicting(A_EAST, [late], 0.2, 0.2) is None
    assert first_conflicting(A_EAST, [late, parked], 0.2, 0.2) == 1
    assert first_conflicting(A_EAST, [B_WEST, parked], 0.2, [0.2, 0.2]) == 0
