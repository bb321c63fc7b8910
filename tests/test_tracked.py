"""Per-robot graphs under late, lost and reordered messages (memnet/tracked.py)."""

from __future__ import annotations

import math

import pytest

import execution.precedence as precedence
from execution.tracking import TrackingConfig
from memnet.netsim import NetSimConfig
from memnet.tracked import LagFaults, replay, tracked_search
from planner.collision import check_all
from planner.envjson import load_environment
from planner.trajectory import Trajectory

DELTA = 0.65


def _line(t0: float, x0: float, y0: float, x1: float, y1: float) -> Trajectory:
    return Trajectory([(t0, x0, y0), (t0 + math.hypot(x1 - x0, y1 - y0), x1, y1)])


def _crossing() -> dict[str, Trajectory]:
    """r0 crosses (0, 0) at t = 5.5, r1 at t = 10; r0's body runs at about half its speed
    (it would be there at t = 10 too); progress copies are lost and late."""
    starts = {"r0": (-5.0, 0.0), "r1": (0.0, -9.5)}
    commits = [(0.0, r, Trajectory.stationary(x, y, 0.0)) for r, (x, y) in starts.items()]
    commits += [(0.2, "r0", _line(0.5, -5, 0, 5, 0)), (0.2, "r1", _line(0.5, 0, -9.5, 0, 8))]
    f = LagFaults(loss=0.5, late_p=0.3, late_max=3.0, commit_delay=1.0, slow_p=1.0,
                  slow=0.05, slow_robots=("r0",), stop_rate=0.0, noise=0.02)  # fmt: skip
    bodies, stuck, sent, lost = replay(starts, commits, 0.6, DELTA, f, seed=3)
    assert not stuck and sent > lost > 0
    return bodies


def test_a_late_body_on_its_own_graph_is_waited_for() -> None:
    assert check_all(_crossing(), 0.5) == []


def test_the_judge_sees_bodies_that_ignore_precedence(monkeypatch: pytest.MonkeyPatch) -> None:
    """The search's control: trackers that wait for nobody let r1 into the slow r0."""
    monkeypatch.setattr(precedence.PrecedenceGraph, "waiting_for", lambda self, n: [])
    assert check_all(_crossing(), 0.5) != []


def test_a_short_search_finds_no_unsafe_schedule() -> None:
    """Commits up to 3 s late to the other robots, the faults drawn per seed."""
    env = load_environment("warehouse")
    base = NetSimConfig(robots=3, seed=1, tasks_per_robot=1, planning_cost="zero",
                        max_time=60.0)  # fmt: skip
    tally = tracked_search(env, base, [1], margin=0.1, commit_delay=3.0)
    assert tally.runs == 1 and tally.messages > 0
    assert [r.describe() for r in tally.unsafe] == []


def test_a_leader_named_after_its_follower_is_not_a_deadlock_on_own_graphs() -> None:
    """b leads, a follows 1.05 m behind on one line, no fault at all: on per-robot graphs
    their overlapping pieces went "a" first by name while a waited for b's point (stuck);
    the pair's own planned times and geometry now put the leader first on both graphs."""
    starts = {"b": (0.0, 0.0), "a": (-1.05, 0.0)}
    commits = [(0.0, r, Trajectory.stationary(x, y, 0.0)) for r, (x, y) in starts.items()]
    commits += [(0.2, "b", _line(1.0, 0, 0, 6, 0)), (0.2, "a", _line(1.0, -1.05, 0, 4.95, 0))]
    f = LagFaults(loss=0.0, late_p=0.0, commit_delay=0.02, slow_p=0.0, stop_rate=0.0,
                  noise=0.0, stall=10.0)  # fmt: skip
    bodies, stuck, _, _ = replay(starts, commits, 0.5, DELTA, f, seed=1)
    assert stuck == [] and check_all(bodies, 0.5) == []


def _stopped_crossing(
    stop: float, switching: str
) -> tuple[dict[str, Trajectory], dict[str, float], dict[str, int]]:
    """r0 (first at the crossing by plan) stops at t = 2 for ``stop`` s; r1 comes later."""
    starts = {"r0": (-5.0, 0.0), "r1": (0.0, -9.5)}
    commits = [(0.0, r, Trajectory.stationary(x, y, 0.0)) for r, (x, y) in starts.items()]
    commits += [(0.2, "r0", _line(0.5, -5, 0, 5, 0)), (0.2, "r1", _line(0.5, 0, -9.5, 0, 8))]
    f = LagFaults(loss=0.3, late_p=0.0, commit_delay=0.02, slow_p=0.0, stop_rate=0.0,
                  noise=0.0, stops=(("r0", 2.0, stop),))  # fmt: skip
    arrivals: dict[str, float] = {}
    counts: dict[str, int] = {}
    bodies, stuck, _, _ = replay(starts, commits, 0.6, DELTA, f, seed=1,
                                 tracking=TrackingConfig(switching=switching),
                                 arrivals=arrivals, counts=counts)  # fmt: skip
    assert stuck == []
    return bodies, arrivals, counts


def test_a_stopped_robot_yields_the_crossing_and_the_other_passes_first() -> None:
    """Per-robot graphs, switchable order: the stopped r0 gives its precedence away and
    says so; r1 hears it and crosses first, r0 is not later for it, nobody meets."""
    _, before, _ = _stopped_crossing(9.0, "off")
    bodies, after, counts = _stopped_crossing(9.0, "yield")
    assert counts["switches"] == 1 and counts["heard"] >= 1
    assert after["r1"] < before["r1"] - 4.0 and after["r0"] <= before["r0"] + 0.5
    assert check_all(bodies, 0.5) == []


def test_the_judge_sees_a_swap_taken_without_a_yield() -> None:
    """The control: r1 turns the crossing round in its own graph, unheard by r0, which
    resumes into it while r1 passes. With yields r0 keeps it (it was no longer stopped
    long enough to give it away) and nobody meets."""
    bodies, _, counts = _stopped_crossing(7.0, "take")
    assert counts["switches"] == 1 and check_all(bodies, 0.5) != []
    bodies, _, counts = _stopped_crossing(7.0, "yield")
    assert check_all(bodies, 0.5) == []
