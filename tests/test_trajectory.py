"""Tests for planner.trajectory: construction, evaluation, wire format, helpers."""

from __future__ import annotations

import copy
import math
import pickle

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.trajectory import Trajectory

L_SHAPE = [(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (4.0, 2.0, 2.0)]


# --- strategies --------------------------------------------------------------------------

coord = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def trajectories(draw: st.DrawFn, max_knots: int = 8) -> Trajectory:
    n = draw(st.integers(1, max_knots))
    t = draw(st.floats(-10.0, 10.0))
    x, y = draw(coord), draw(coord)
    knots = [(t, x, y)]
    for _ in range(n - 1):
        kind = draw(st.sampled_from(["move", "wait", "dup"]))
        if kind == "dup":
            knots.append((t, x, y))
            continue
        t += draw(st.floats(0.01, 5.0))
        if kind == "move":
            x, y = draw(coord), draw(coord)
        knots.append((t, x, y))
    return Trajectory(knots)


# --- construction ------------------------------------------------------------------------


def test_basic_properties() -> None:
    tr = Trajectory(L_SHAPE)
    assert tr.start_time == 0.0
    assert tr.end_time == 4.0
    assert tr.duration == 4.0
    assert tr.start == (0.0, 0.0)
    assert tr.goal == (2.0, 2.0)
    assert tr.arrival_time == 4.0
    assert len(tr) == 3
    assert tr.t.dtype == np.float64 and tr.t.shape == (3,)
    assert tr.xy.dtype == np.float64 and tr.xy.shape == (3, 2)
    assert Trajectory.from_knots(L_SHAPE) == tr


def test_accepts_numpy_array() -> None:
    assert Trajectory(np.array(L_SHAPE)) == Trajectory(L_SHAPE)


def test_arrays_are_read_only_and_object_immutable() -> None:
    tr = Trajectory(L_SHAPE)
    with pytest.raises(ValueError):
        tr.t[0] = 5.0
    with pytest.raises(ValueError):
        tr.xy[0, 0] = 5.0
    with pytest.raises(AttributeError):
        tr.foo = 1
    with pytest.raises(AttributeError):
        tr._t = np.zeros(3)
    assert tr.t[0] == 0.0


def test_input_list_is_copied() -> None:
    knots = np.array(L_SHAPE)
    tr = Trajectory(knots)
    knots[1, 1] = 99.0
    assert tr.position(2.0) == (2.0, 0.0)


def test_arrival_time_final_stationary_run() -> None:
    # moves, waits at the goal, leaves, comes back and waits twice: arrival = return time
    tr = Trajectory([(0, 0, 0), (1, 1, 0), (2, 1, 0), (3, 2, 0), (4, 1, 0), (6, 1, 0), (9, 1, 0)])
    assert tr.goal == (1.0, 0.0)
    assert tr.arrival_time == 4.0
    assert tr.end_time == 9.0
    assert Trajectory.stationary(3.0, 4.0, 7.0).arrival_time == 7.0
    assert Trajectory([(1, 5, 5), (8, 5, 5)]).arrival_time == 1.0


def test_stationary() -> None:
    tr = Trajectory.stationary(3.0, -1.0, t0=5.0)
    assert len(tr) == 1
    assert tr.start_time == tr.end_time == 5.0
    assert tr.duration == 0.0
    assert tr.start == tr.goal == (3.0, -1.0)
    for t in (-1e9, 0.0, 5.0, 6.0, 1e9):
        assert tr.position(t) == (3.0, -1.0)
    assert np.array_equal(tr.positions(np.array([-1.0, 5.0, 100.0])), [[3, -1]] * 3)
    assert Trajectory.stationary(1.0, 2.0).start_time == 0.0


def test_duplicate_knots_are_collapsed() -> None:
    tr = Trajectory([(0, 0, 0), (0, 0, 0), (1, 1, 0), (1, 1, 0), (2, 1, 1)])
    assert len(tr) == 3
    assert tr.t.tolist() == [0.0, 1.0, 2.0]
    assert tr == Trajectory([(0, 0, 0), (1, 1, 0), (2, 1, 1)])


@pytest.mark.parametrize(
    ("knots", "match"),
    [
        ([], "empty"),
        (np.zeros((0, 3)), "empty"),
        ([(0, 0)], "shape"),
        ([(0, 0, 0, 0)], "shape"),
        ([1.0, 2.0, 3.0], "shape"),
        ([(0, 0, 0), (1, 2)], "knots"),
        ([(0, 0, 0), (1, math.nan, 0)], "not finite"),
        ([(0, 0, 0), (math.inf, 1, 0)], "not finite"),
        ([(0, 0, -math.inf)], "not finite"),
        ([(0, 0, 0), (2, 1, 0), (1, 2, 0)], "decrease"),
        ([(0, 0, 0), (1, 1, 0), (1, 1, 0.5)], "share time"),
        ([("a", 0, 0)], "knots"),
    ],
)
def test_rejects_bad_knots(knots: object, match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        Trajectory(knots)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


# --- evaluation --------------------------------------------------------------------------


def test_position_interpolates_and_clamps() -> None:
    tr = Trajectory([(1.0, 0.0, 0.0), (3.0, 2.0, 0.0), (5.0, 2.0, 4.0)])
    assert tr.position(1.0) == (0.0, 0.0)
    assert tr.position(2.0) == (1.0, 0.0)
    assert tr.position(2.5) == (1.5, 0.0)
    assert tr.position(3.0) == (2.0, 0.0)
    assert tr.position(4.5) == (2.0, 3.0)
    assert tr.position(5.0) == (2.0, 4.0)
    # clamping: before the start the robot is at its first point, after the end at its last
    assert tr.position(-100.0) == (0.0, 0.0)
    assert tr.position(0.999) == (0.0, 0.0)
    assert tr.position(5.001) == (2.0, 4.0)
    assert tr.position(1e12) == (2.0, 4.0)
    assert tr.position(math.inf) == (2.0, 4.0)
    assert tr.position(-math.inf) == (0.0, 0.0)
    assert all(isinstance(v, float) for v in tr.position(2.0))
    with pytest.raises(ValueError):
        tr.position(math.nan)


def test_positions_vectorised_and_clamped() -> None:
    tr = Trajectory([(1.0, 0.0, 0.0), (3.0, 2.0, 0.0), (5.0, 2.0, 4.0)])
    ts = np.array([-5.0, 1.0, 2.0, 4.5, 5.0, 50.0])
    got = tr.positions(ts)
    assert got.shape == (6, 2)
    assert got.tolist() == [[0, 0], [0, 0], [1, 0], [2, 3], [2, 4], [2, 4]]
    assert tr.positions(np.zeros((2, 3))).shape == (2, 3, 2)
    assert tr.positions([2.0]).tolist() == [[1.0, 0.0]]


@settings(max_examples=100, deadline=None)
@given(trajectories(), st.lists(st.floats(-30.0, 60.0), min_size=1, max_size=20))
def test_positions_matches_position(tr: Trajectory, ts: list[float]) -> None:
    got = tr.positions(np.array(ts))
    for t, row in zip(ts, got, strict=True):
        px, py = tr.position(t)
        assert row[0] == pytest.approx(px, abs=1e-9)
        assert row[1] == pytest.approx(py, abs=1e-9)
    # knots are hit exactly
    assert np.array_equal(tr.positions(tr.t), tr.xy)


# --- equality, hashing, repr, pickling ---------------------------------------------------


def test_eq_hash() -> None:
    a = Trajectory(L_SHAPE)
    b = Trajectory([list(k) for k in L_SHAPE])
    c = Trajectory([(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (4.0, 2.0, 2.5)])
    assert a == b and hash(a) == hash(b)
    assert a != c
    assert a != "not a trajectory"
    assert len({a, b, c}) == 2
    # -0.0 and 0.0 compare equal, so they must hash equally
    z = Trajectory([(-0.0, -0.0, 0.0), (1.0, 1.0, -0.0)])
    p = Trajectory([(0.0, 0.0, 0.0), (1.0, 1.0, 0.0)])
    assert z == p and hash(z) == hash(p)


def test_repr_short() -> None:
    r = repr(Trajectory(L_SHAPE))
    assert r.startswith("Trajectory(")
    assert "n=3" in r
    assert len(r) < 120
    assert len(repr(Trajectory([(float(i), float(i), 0.0) for i in range(1000)]))) < 120


def test_pickle_and_copy() -> None:
    tr = Trajectory(L_SHAPE)
    assert pickle.loads(pickle.dumps(tr)) == tr
    assert copy.deepcopy(tr) == tr
    assert copy.copy(tr) == tr


# --- wire format -------------------------------------------------------------------------


def test_to_wire_plain_lists() -> None:
    w = Trajectory(L_SHAPE).to_wire()
    assert w == [[0.0, 0.0, 0.0], [2.0, 2.0, 0.0], [4.0, 2.0, 2.0]]
    assert type(w) is list and all(type(r) is list for r in w)
    assert all(type(v) is float for r in w for v in r)


@settings(max_examples=100, deadline=None)
@given(trajectories())
def test_msgpack_round_trip(tr: Trajectory) -> None:
    packed = msgpack.packb(tr.to_wire())
    back = Trajectory.from_wire(msgpack.unpackb(packed))
    assert back == tr
    assert np.array_equal(back.t, tr.t) and np.array_equal(back.xy, tr.xy)
    # tuples (msgpack use_list=False) and ints are fine too
    assert Trajectory.from_wire(msgpack.unpackb(packed, use_list=False)) == tr


def test_from_wire_accepts_ints() -> None:
    assert Trajectory.from_wire([[0, 1, 2], [3, 4, 5]]) == Trajectory([(0, 1, 2), (3, 4, 5)])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (None, "expected a list"),
        ("[[0,0,0]]", "expected a list"),
        ({"t": 0}, "expected a list"),
        ([], "empty"),
        ([[0.0, 0.0]], "knot 0"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], "knot 1"),
        ([[0.0, 0.0, 0.0], 5.0], "knot 1"),
        ([[0.0, "1", 0.0]], "non-number"),
        ([[0.0, True, 0.0]], "non-number"),
        ([[0.0, None, 0.0]], "non-number"),
        ([[0.0, math.nan, 0.0]], "not finite"),
        ([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], "decrease"),
    ],
)
def test_from_wire_rejects_bad_data(data: object, match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        Trajectory.from_wire(data)
    assert "\n" not in str(info.value)


# --- shifted, simplified, pieces ---------------------------------------------------------


def test_shifted() -> None:
    tr = Trajectory(L_SHAPE)
    s = tr.shifted(10.0)
    assert s.t.tolist() == [10.0, 12.0, 14.0]
    assert np.array_equal(s.xy, tr.xy)
    assert s.position(11.0) == tr.position(1.0)
    assert s.arrival_time == 14.0
    assert tr.shifted(-1.5).start_time == -1.5
    assert tr.shifted(0.0) == tr
    with pytest.raises(ValueError):
        tr.shifted(math.nan)


def test_simplified_drops_only_constant_velocity_knots() -> None:
    tr = Trajectory(
        [
            (0, 0, 0),
            (1, 1, 0),  # redundant: same velocity (1, 0)
            (2, 2, 0),  # corner
            (3, 2, 1),  # redundant
            (4, 2, 2),
            (6, 2, 3),  # same direction but slower: kept
            (7, 2, 3),  # wait: kept
            (8, 2, 3),  # redundant (still waiting)
            (9, 2, 3),
        ]
    )
    s = tr.simplified()
    assert s.t.tolist() == [0, 2, 4, 6, 9]
    assert s.start_time == tr.start_time and s.end_time == tr.end_time
    ts = np.linspace(-1, 10, 1001)
    assert np.allclose(s.positions(ts), tr.positions(ts), atol=1e-12)
    assert s.simplified() == s
    assert Trajectory.stationary(1, 2).simplified() == Trajectory.stationary(1, 2)


def test_simplified_keeps_speed_changes_on_a_line() -> None:
    tr = Trajectory([(0, 0, 0), (1, 1, 0), (3, 2, 0)])
    assert tr.simplified() == tr


@settings(max_examples=100, deadline=None)
@given(trajectories(max_knots=10))
def test_simplified_preserves_motion(tr: Trajectory) -> None:
    s = tr.simplified()
    assert len(s) <= len(tr)
    assert s.start_time == tr.start_time and s.end_time == tr.end_time
    ts = np.concatenate((tr.t, np.linspace(tr.start_time - 1, tr.end_time + 1, 200)))
    assert np.max(np.abs(s.positions(ts) - tr.positions(ts))) <= 1e-8


def test_pieces_cover_span_with_implicit_stationary_parts() -> None:
    tr = Trajectory([(1.0, 0.0, 0.0), (3.0, 2.0, 0.0), (5.0, 2.0, 4.0)])
    got = list(tr.pieces(0.0, 6.0))
    assert got == [
        (0.0, 1.0, (0.0, 0.0), (0.0, 0.0)),
        (1.0, 3.0, (0.0, 0.0), (2.0, 0.0)),
        (3.0, 5.0, (2.0, 0.0), (2.0, 4.0)),
        (5.0, 6.0, (2.0, 4.0), (2.0, 4.0)),
    ]
    # clipped inside a segment
    assert list(tr.pieces(2.0, 4.0)) == [
        (2.0, 3.0, (1.0, 0.0), (2.0, 0.0)),
        (3.0, 4.0, (2.0, 0.0), (2.0, 2.0)),
    ]
    # span boundaries on knots: no zero-length pieces
    assert list(tr.pieces(1.0, 3.0)) == [(1.0, 3.0, (0.0, 0.0), (2.0, 0.0))]
    # infinite tail
    tail = list(tr.pieces(4.0, math.inf))
    assert tail[-1] == (5.0, math.inf, (2.0, 4.0), (2.0, 4.0))
    assert tail[0] == (4.0, 5.0, (2.0, 2.0), (2.0, 4.0))
    assert list(tr.pieces(7.0, math.inf)) == [(7.0, math.inf, (2.0, 4.0), (2.0, 4.0))]
    # zero-length
    assert list(tr.pieces(2.0, 2.0)) == [(2.0, 2.0, (1.0, 0.0), (1.0, 0.0))]


def test_pieces_rejects_bad_span() -> None:
    tr = Trajectory(L_SHAPE)
    with pytest.raises(ValueError):
        list(tr.pieces(2.0, 1.0))
    with pytest.raises(ValueError):
        list(tr.pieces(-math.inf, 1.0))
    with pytest.raises(ValueError):
        list(tr.pieces(0.0, math.nan))


@settings(max_examples=100, deadline=None)
@given(trajectories(), st.floats(-20.0, 40.0), st.floats(0.0, 30.0))
def test_pieces_are_contiguous_and_linear(tr: Trajectory, t_from: float, span: float) -> None:
    t_to = t_from + span
    ps = list(tr.pieces(t_from, t_to))
    assert ps[0][0] == t_from and ps[-1][1] == t_to
    for (_, t1, _, p1), (t0, _, p0, _) in zip(ps[:-1], ps[1:], strict=True):
        assert t1 == t0 and p1 == p0
    for t0, t1, p0, p1 in ps:
        assert t0 <= t1
        assert p0 == tr.position(t0) and p1 == tr.position(t1)
        if t1 > t0:  # the trajectory is linear on each piece: check the midpoint
            mid = tr.position(0.5 * (t0 + t1))
            assert mid[0] == pytest.approx(0.5 * (p0[0] + p1[0]), abs=1e-9)
            assert mid[1] == pytest.approx(0.5 * (p0[1] + p1[1]), abs=1e-9)
