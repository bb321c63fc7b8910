"""The executor's event loop: time advances on every event, for any trajectories and stops."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaluation.fastsim import run_cobra
from execution.delays import DelayConfig, Delays, ScriptedStop
from execution.executor import Event, Executor, Wait
from planner.builtin import builtin
from planner.collision import check_all
from planner.planners import make_planner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from simulator.runs import SimConfig


@contextmanager
def deadline(seconds: int) -> Iterator[None]:
    """Fail (not hang) if the block runs longer than ``seconds`` of wall time."""

    def fire(signum: int, frame: object) -> None:
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def stalls(trace: list[Event]) -> list[tuple[Event, Event]]:
    """Events a robot scheduled for itself that found it at the instant, and in the state,
    of its previous event: nothing happened in between, so its time did not advance."""
    last: dict[str, Event] = {}
    out = []
    for e in trace:
        p = last.get(e.robot)
        if p is not None and e.by == "" and e.t == p.t and e.state == p.state:
            out.append((p, e))
        last[e.robot] = e
    return out


def test_short_piece_after_a_stop_no_longer_hangs_sipp_with_delays() -> None:
    """Issue 28: `cobra sim --env warehouse --robots 20 --tasks 2 --seed 3 --execution
    precedence --delay-stops 1:2-10` ran forever (a piece of SIPP's continuous-time plan
    0.013 s long, resumed after a stop at 0.999999999998886 of its way: the next wake
    rounded to the same instant)."""
    env = builtin("warehouse")
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner("sipp", env.roadmap, params, clock=time.monotonic)
    cfg = SimConfig(
        robots=20,
        seed=3,
        tasks_per_robot=2,
        planning_cost="zero",
        execution="precedence",
        delays=DelayConfig.parse("1:2-10", seed=3),
        fail_on_collision=False,
    )
    with deadline(60):
        r = run_cobra(env, cfg, planner)
    assert r.success and r.collisions == 0 and r.deadlocks == 0
    assert sum(1 for t in r.tasks if t["arrival"] is not None) == 40


def test_stop_one_ulp_before_a_short_piece_ends_then_resume_in_the_next_binade() -> None:
    """The hang of issue 28 reduced: a 0.013 s piece stopped one ulp before its end (at
    0.999999999998886 of its way) and resumed after t = 128, where one ulp is twice as
    long: the rest of the piece, 1.4e-14 s, rounded to nothing, and the body woke itself
    at the same instant forever."""
    t0, t1 = 117.20391052434003, 117.21666666666667
    x1 = 31.587243857673364
    tr = Trajectory([(t0, 31.6, 8.4), (t1, x1, 8.4), (t1 + 1.0, x1, 8.4)])
    for d in (11.0, 15.021):
        stop = ScriptedStop("r0", t1 - math.ulp(t1), d)
        ex = Executor(0.5, 0.65, Delays(DelayConfig(script=(stop,))), trace=[])
        ex.start("r0", Trajectory.stationary(31.6, 8.4, 0.0))
        ex.commit("r0", tr, 0.0)
        with deadline(10):
            ex.run_until(400.0)
        assert ex.trace is not None and stalls(ex.trace) == [] and len(ex.trace) < 20
        assert ex.arrived("r0") and ex.position("r0", 400.0) == (x1, 8.4)


_coord = st.floats(0.0, 6.0, allow_nan=False)


@st.composite
def trajectory(draw: st.DrawFn, grid: bool) -> Trajectory:
    """A trajectory of up to 8 knots: TERP's (times on the δ = 0.5 grid) or SIPP's (any
    float times, some pieces a few milliseconds or a few ulps long)."""
    n = draw(st.integers(2, 8))
    t = draw(st.sampled_from([117.2, 61.0]) | st.floats(0.0, 3.0))  # (128, 64: binades end)
    x, y = draw(_coord), draw(_coord)
    knots = [(t, x, y)]
    for _ in range(n - 1):
        if grid:
            dt = 0.5 * draw(st.integers(1, 4))
            t = (round(t / 0.5) + round(dt / 0.5)) * 0.5
        else:
            dt = draw(st.sampled_from([0.013, 0.001, 1e-6, 1e-12, 0.1]) | st.floats(1e-9, 3.0))
            nt = t + dt
            if nt <= t:
                continue
            t = nt
        stay = draw(st.booleans())
        if not stay:  # at most v_max = 1 m/s
            step = min(1.0, dt)
            x = min(6.0, max(0.0, x + draw(st.floats(-step, step)) * 0.7))
            y = min(6.0, max(0.0, y + draw(st.floats(-step, step)) * 0.7))
        knots.append((t, x, y))
    return Trajectory(knots)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    grid=st.booleans(),
    data=st.data(),
    rate=st.sampled_from([0.0, 6.0, 60.0]),
    lo=st.sampled_from([0.0, 1e-9, 0.5]),
    precedence=st.booleans(),
)
def test_time_advances_on_every_event_for_any_trajectories_and_stops(
    grid: bool, data: st.DataObject, rate: float, lo: float, precedence: bool
) -> None:
    """SIPP-like and TERP-like trajectories of three robots, random and scripted stops
    (some a nanosecond long, some just before a piece ends), by precedence or by the
    clock: the loop ends, its clock never runs back, and no robot is ever woken by
    itself at the same instant in the same state (the hang of issue 28)."""
    trajs = [data.draw(trajectory(grid)) for _ in range(3)]

    def when(r: int) -> float:
        """A stop time: anywhere, or a few ulps before the end of a planned piece (a
        knot, or a cut of the δ/3 grid; short pieces first), where a body on time is
        about to finish it."""
        ts = trajs[r].t.tolist()
        h = 0.5 / 3
        ends = sorted(
            ts[1:], key=lambda t: min(b - a for a, b in zip(ts, ts[1:], strict=False) if b == t)
        )
        ends += [k * h for k in range(math.ceil(ts[0] / h), math.ceil(ts[-1] / h))]
        end = data.draw(st.sampled_from(ends) | st.floats(0.0, 12.0))
        return max(0.0, end - data.draw(st.sampled_from([1, 2, 0, 3, 50])) * math.ulp(end))

    stops = tuple(
        ScriptedStop(f"r{r}", when(r), d)
        for r, d in data.draw(
            st.lists(
                st.tuples(st.integers(0, 2), st.sampled_from([11.0, 1e-12, 1e-6, 0.3, 2.0, 70.0])),
                max_size=5,
            )
        )
    )
    cfg = DelayConfig(stop_rate_per_min=rate, stop_min_s=lo, stop_max_s=lo + 1.0, script=stops)
    ex = Executor(0.3, 0.5, Delays(cfg), precedence=precedence, trace=[])
    for i, tr in enumerate(trajs):
        ex.start(f"r{i}", Trajectory.stationary(*tr.start, 0.0))
    for i, tr in enumerate(trajs):
        ex.commit(f"r{i}", tr, 0.0)
    with deadline(20):
        for t in (1.0, 5.0, 400.0):
            ex.run_until(t)
    assert ex.trace is not None and ex.trace
    times = [e.t for e in ex.trace]
    assert times == sorted(times)
    assert stalls(ex.trace) == []
    for i in range(3):  # what was executed is a trajectory, and it ends where it stands
        tr = ex.executed(f"r{i}")
        assert math.dist(tr.position(400.0), ex.position(f"r{i}", 400.0)) < 1e-6


# ---------------------------------------------------------------- switchable order
def lattice_traj(draw: st.DrawFn, start: tuple[int, int], t0: float) -> Trajectory:
    """A walk on the unit lattice of [0, 4]², one step per second, with waits."""
    x, y = start
    knots = [(t0, float(x), float(y))]
    t = t0
    for _ in range(draw(st.integers(1, 16))):
        dx, dy = draw(st.sampled_from([(1, 0), (-1, 0), (0, 1), (0, -1), (0, 0)]))
        x, y = min(4, max(0, x + dx)), min(4, max(0, y + dy))
        t += draw(st.sampled_from([1.0, 1.0, 1.5, 0.013]))
        knots.append((t, float(x), float(y)))
    return Trajectory(knots)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.data(),
    rate=st.sampled_from([3.0, 12.0]),
    seed=st.integers(0, 2**16),
    horizon=st.sampled_from([1.0, 2.0, 3.0]),
    extend=st.sampled_from([0.0, 0.0, 4.0]),
)
def test_switchable_order_never_collides_under_random_delays(
    data: st.DataObject, rate: float, seed: int, horizon: float, extend: float
) -> None:
    """Safety rests on the ordering alone: four robots on random lattice walks (which
    may cross, follow and meet head on), random and scripted stops, meetings switched
    whenever the executor likes: the exact judge finds no collision in what the bodies
    executed (random walks may meet head on, so a wait cycle is possible here even
    without switching: only safety is asserted); also with stretches extended over whole
    passages (``switch_extend``)."""
    starts = data.draw(st.lists(st.sampled_from([(0, 0), (4, 0), (0, 4), (4, 4), (2, 2)]),
                                min_size=4, max_size=4, unique=True))  # fmt: skip
    trajs = [
        lattice_traj(data.draw, s, data.draw(st.sampled_from([0.0, 0.5, 2.0]))) for s in starts
    ]
    stops = tuple(
        ScriptedStop(f"r{r}", t, d)
        for r, t, d in data.draw(
            st.lists(
                st.tuples(
                    st.integers(0, 3), st.floats(0, 10), st.sampled_from([2.0, 8.0, math.inf])
                ),
                max_size=3,
            )
        )
    )
    cfg = DelayConfig(
        stop_rate_per_min=rate, stop_min_s=1.0, stop_max_s=6.0, script=stops, seed=seed
    )
    ex = Executor(0.3, 0.5, Delays(cfg), switching=True, horizon=horizon, switch_extend=extend)
    for i, tr in enumerate(trajs):
        ex.start(f"r{i}", Trajectory.stationary(*tr.start, 0.0))
    for i, tr in enumerate(trajs):
        ex.commit(f"r{i}", tr, 0.0)
    with deadline(20):
        for t in range(1, 120):
            ex.run_until(float(t))
    executed = {f"r{i}": ex.executed(f"r{i}") for i in range(4)}
    assert check_all(executed, 0.3) == []


def test_switch_lets_an_on_time_robot_cross_before_a_stopped_one_and_moves_allowed() -> None:
    """r0 drives W→E along y = 0 and stops 2 m before the crossing at x = 6 for 30 s; r1
    was planned to cross x = 6 (S→N) after r0. By precedence r1 waits for r0; switched,
    r1 crosses first, its allowed segment reaches past the crossing at once, r0's
    stops short of it until r1 is through, and nobody collides."""
    r0 = Trajectory([(0.0, 0.0, 0.0), (12.0, 12.0, 0.0)])
    r1 = Trajectory([(0.0, 6.0, -5.0), (8.0, 6.0, -5.0), (18.0, 6.0, 5.0)])
    out = {}
    for switching in (False, True):
        stop = ScriptedStop("r0", 4.0, 30.0)
        ex = Executor(0.4, 0.5, Delays(DelayConfig(script=(stop,))), switching=switching)
        ex.start("r0", Trajectory.stationary(0.0, 0.0, 0.0))
        ex.start("r1", Trajectory.stationary(6.0, -5.0, 0.0))
        ex.commit("r0", r0, 0.0)
        ex.commit("r1", r1, 0.0)
        ex.run_until(12.6)  # r1 has reached the crossing's edge (y = -0.8 at 12.2)
        a0, a1 = ex.allowed("r0"), ex.allowed("r1")
        ex.run_until(200.0)
        arr = dict(ex.arrivals)
        assert check_all({r: ex.executed(r) for r in ("r0", "r1")}, 0.4) == []
        out[switching] = (a0, a1, arr, ex.graph.switches)
    (_b0, b1, arr_p, n_p), (s0, s1, arr_s, n_s) = out[False], out[True]
    assert n_p == 0 and n_s == 1
    assert b1.point[1] < -0.7 and b1.waiting_for and b1.waiting_for[0][0] == "r0"
    assert s1.point[1] > 0.7 and not any(n[0] == "r0" for n in s1.waiting_for)
    assert s0.point[0] < 6.0 - 0.7 and any(n[0] == "r1" for n in s0.waiting_for)
    assert arr_s["r1"] < 18.5 < arr_p["r1"]  # r1 on time instead of behind r0
    assert arr_s["r0"] <= arr_p["r0"] + 1e-9  # and r0 no later for it


def test_fleet_switching_with_random_delays_is_safe_deadlock_free_and_complete() -> None:
    """The fast simulation, SIPP, heavy random stops, several seeds: the exact judge over
    executed motion finds nothing, no deadlock, every task done, and meetings were
    switched (the test exercises what it claims)."""
    env = builtin("warehouse")
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner("sipp", env.roadmap, params, clock=time.monotonic)
    switched = 0
    for seed in range(1, 6):
        cfg = SimConfig(
            robots=14,
            seed=seed,
            tasks_per_robot=2,
            planning_cost="zero",
            execution="switch",
            delays=DelayConfig.parse("3:2-10", seed=seed),
            fail_on_collision=False,
        )
        r = run_cobra(env, cfg, planner)
        assert check_all(r.executed, env.robot.radius) == []
        assert r.collisions == 0 and r.deadlocks == 0 and r.success
        switched += r.switches
    assert switched > 0


def crossing(horizon: float, extend: float, log: list[Wait] | None = None) -> Executor:
    """r0 drives W→E along y = 0 and stops at t = 4 for 30 s, 2 m before the crossing at
    x = 6; r1 was planned to cross it (S→N) after r0; run to the end."""
    r0 = Trajectory([(0.0, 0.0, 0.0), (12.0, 12.0, 0.0)])
    r1 = Trajectory([(0.0, 6.0, -5.0), (8.0, 6.0, -5.0), (18.0, 6.0, 5.0)])
    stop = ScriptedStop("r0", 4.0, 30.0)
    ex = Executor(
        0.4,
        0.5,
        Delays(DelayConfig(script=(stop,))),
        switching=horizon > 0,
        horizon=max(horizon, 0.1),
        switch_extend=extend,
        wait_log=log,
    )
    ex.start("r0", Trajectory.stationary(0.0, 0.0, 0.0))
    ex.start("r1", Trajectory.stationary(6.0, -5.0, 0.0))
    ex.commit("r0", r0, 0.0)
    ex.commit("r1", r1, 0.0)
    ex.run_until(200.0)
    assert check_all({r: ex.executed(r) for r in ("r0", "r1")}, 0.4) == []
    return ex


def test_a_stretch_cut_mid_passage_is_refused_and_extended_over_it_is_switched() -> None:
    """With a 1 s horizon r1's stretch ends inside its passage through r0's path: the
    occurrence after it would wait for r0, which would wait for the stretch, so today's
    switch refuses; extended over the whole passage it is switched, and r1 is on time."""
    cut, whole = crossing(1.0, 0.0), crossing(1.0, 5.0)
    assert cut.graph.switches == 0 and cut.graph.refused > 0
    assert whole.graph.switches == 1
    arr_cut, arr_whole = dict(cut.arrivals), dict(whole.arrivals)
    assert arr_whole["r1"] < 18.5 < arr_cut["r1"]
    assert arr_whole["r0"] <= arr_cut["r0"] + 1e-9


def test_the_wait_log_says_who_waited_for_whom_how_long_and_in_what_state() -> None:
    """Without switching r1 waits at the crossing for the stopped r0 (which has not
    reached it): one wait, by a stopped blocker before the occurrence, paths crossing,
    no chain, lasting until r0 has passed."""
    log: list[Wait] = []
    ex = crossing(0.0, 0.0, log)
    assert len(log) == 1
    w = log[0]
    assert (w.robot, w.blocker, w.state, w.kind, w.depth, w.inside) == (
        "r1", "r0", "stopped", "cross", 1, False
    )  # fmt: skip
    assert w.ahead > 0 and w.late > 5.0
    assert 12.0 < w.t0 < 12.6 and w.t1 > 34.0
    assert 5.0 < dict(ex.arrivals)["r1"] - w.t1 < 6.5  # then ~5.8 m to its goal at 1 m/s


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    t_stop=st.floats(1.0, 5.0),
    d_stop=st.floats(0.5, 14.0),
    depart=st.floats(6.0, 10.0),
    cross_s=st.floats(5.0, 14.0),
    horizon=st.sampled_from([0.5, 1.0, 1.5]),
    x_stop=st.floats(0.4, 0.65),  # (its passage: y in [-0.8, 0.8] of [-5, 5])
    x_d=st.floats(0.5, 12.0),
)
def test_extended_stretches_never_collide_whenever_the_late_robot_resumes(
    t_stop: float,
    d_stop: float,
    depart: float,
    cross_s: float,
    horizon: float,
    x_stop: float,
    x_d: float,
) -> None:
    """A crossing switched with a short horizon and the stretch extended over the whole
    passage, the late robot resuming at any moment, the one passing first stopping
    somewhere in its passage (slower than predicted): the exact judge finds no collision
    (every pair of the extended part must be ordered too)."""
    r0 = Trajectory([(0.0, 0.0, 0.0), (12.0, 12.0, 0.0)])
    r1 = Trajectory([(0.0, 6.0, -5.0), (depart, 6.0, -5.0), (depart + cross_s, 6.0, 5.0)])
    stops = (ScriptedStop("r0", t_stop, d_stop), ScriptedStop("r1", depart + x_stop * cross_s, x_d))
    ex = Executor(
        0.4, 0.5, Delays(DelayConfig(script=stops)), switching=True, horizon=horizon,
        switch_extend=6.0,
    )  # fmt: skip
    ex.start("r0", Trajectory.stationary(0.0, 0.0, 0.0))
    ex.start("r1", Trajectory.stationary(6.0, -5.0, 0.0))
    ex.commit("r0", r0, 0.0)
    ex.commit("r1", r1, 0.0)
    ex.run_until(200.0)
    assert check_all({r: ex.executed(r) for r in ("r0", "r1")}, 0.4) == []
    assert len(ex.arrivals) == 2
