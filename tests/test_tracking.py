"""Real bodies: progress from poses, the allowed part, holds (execution/tracking.py)."""

from __future__ import annotations

import math
import random

import pytest

from execution.tracking import BodyTracker, TrackingConfig
from planner.trajectory import Trajectory
from ros2_edge.drive import DiffDrive, Limits, Tracker, noisy

DELTA = 0.65


def _line(t0: float, x0: float, y0: float, x1: float, y1: float, v: float = 1.0) -> Trajectory:
    d = math.hypot(x1 - x0, y1 - y0)
    return Trajectory([(t0, x0, y0), (t0 + d / v, x1, y1)])


def test_a_body_driven_by_its_allowed_part_reaches_its_goal_without_a_hold() -> None:
    """The test robot's model, noise 2 cm, around two corners: the tracker follows it to the
    park, never holds it, and the body never leaves the allowed part by the tolerance."""
    traj = Trajectory([(1.0, 0, 0), (4.0, 3, 0), (5.0, 3, 0), (8.0, 3, 3), (11.0, 0, 3)])
    bt = BodyTracker("r0", 0.5, DELTA, TrackingConfig(horizon=1.5))
    bt.commit("r0", traj)
    body, tr, rng = DiffDrive(0, 0, 0, Limits(1.0, 0.75, 0.6, 2.0)), Tracker(), random.Random(1)
    t, last, holds = 0.0, None, 0
    for n in range(3000):
        if n % 5 == 0:
            bt.pose(t, *noisy(body.x, body.y, 0.02, rng))
            holds += bt.hold(t) is not None
            allowed = bt.allowed(t)
            if allowed != last:
                tr.follow(allowed, body.x, body.y)
                last = allowed
        body.step(*tr.command(body, t), 0.02)
        t += 0.02
    seq = bt.graph.seq["r0"]
    assert holds == 0
    assert bt.left() == len(seq) - 2  # in the park
    assert math.dist((body.x, body.y), (0, 3)) < 0.05 and bt.late(t) == 0.0


def test_progress_never_runs_into_an_occurrence_that_must_wait() -> None:
    """r1 crosses r0's path later than r0: r1's allowed part stops before the crossing
    until r0 reports it left the conflicting occurrences; a pose beyond does not count."""
    bt = BodyTracker("r1", 0.5, DELTA, TrackingConfig(horizon=100.0))
    bt.commit("r0", _line(0.0, -5, 0, 5, 0))  # passes (0, 0) at t = 5
    bt.commit("r1", _line(0.0, 0, -8, 0, 8))  # passes (0, 0) at t = 8
    assert bt.allowed(0.0) == [] and len(bt.pending) == 1  # r0 must acknowledge it
    bt.reported("r0", -1, (0.0, 0))  # r0 has it, and was in its first occurrence
    assert not bt.pending
    bt.pose(0.0, 0, -8)
    end = bt.allowed(0.0)[-1]
    assert end[2] < -1.0 + 1e-9  # waits at least 2r before the crossing
    assert bt.waiting_for(0.0) == ["r0"]
    for k in range(1, 60):  # the body drives on regardless, beyond the wait point
        bt.pose(0.1 * k, 0, -8 + 0.2 * k)
    g = bt.graph
    assert g.seq["r1"][g.cur["r1"]].b[1] <= end[2] + 1e-9
    assert bt.hold(6.0) is not None  # off its allowed path: held
    bt.reported("r0", len(g.seq["r0"]) - 2)  # r0 is in its park
    assert bt.waiting_for(6.0) == [] and bt.allowed_end(6.0) == len(g.seq["r1"]) - 1
    bt.pose(6.1, 0, end[2])  # back on its path: no longer held, free to the goal
    assert bt.hold(6.1) is None and bt.allowed(6.1)[-1][2] == pytest.approx(8.0)


def test_a_silent_body_is_held_where_it_was() -> None:
    bt = BodyTracker("r0", 0.5, DELTA, TrackingConfig(silence=1.0, horizon=1.5))
    bt.commit("r0", _line(0.0, 0, 0, 10, 0))
    assert bt.hold(0.0) is not None  # never heard of
    bt.pose(0.0, 0, 0)
    bt.pose(2.0, 1.0, 0)
    assert bt.hold(2.5) is None
    whole = bt.allowed(2.5)
    held = bt.allowed(3.5)
    assert "silent" in (bt.hold(3.5) or "")
    assert len(held) < len(whole) and held[0] == whole[0]
    left = bt.left()
    bt.pose(3.6, 1.1, 0)
    assert bt.hold(3.6) is None and bt.left() >= left


def test_reported_progress_waits_for_its_trajectory() -> None:
    """Progress of a trajectory not received yet is applied when it comes."""
    bt = BodyTracker("r1", 0.5, DELTA)
    bt.reported("r0", 5)
    bt.commit("r0", _line(0.0, -5, 0, 5, 0))
    assert bt.graph.cur["r0"] == 6


@pytest.mark.parametrize(
    "kw", [{"tolerance": 0.0}, {"reach": 0.5, "tolerance": 0.3}, {"horizon": -1.0}]
)
def test_bad_settings_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        TrackingConfig(**kw)


def _two(acks: bool) -> tuple[BodyTracker, BodyTracker]:
    """r0 and r1 on their own graphs: r0's body is in its pass of (0, 0) when r1's new
    trajectory through (0, 0), planned before r0's pass, reaches r0's graph, while r1's
    graph still has r0 at its start (r0's progress is late)."""
    cfg = TrackingConfig(horizon=100.0, acks=acks)
    a, b = BodyTracker("r0", 0.5, DELTA, cfg), BodyTracker("r1", 0.5, DELTA, cfg)
    r0 = _line(0.0, -5, 0, 5, 0)  # passes (0, 0) at t = 5
    for t in (a, b):
        t.commit("r0", r0)
        t.commit("r1", Trajectory.stationary(0, -8, 0.0))
    for t, other in ((a, "r1"), (b, "r0")):  # the starts acknowledged
        t.reported(other, -1, (0.0, 0))
    for k in range(46):  # r0 drives to (-0.5, 0): into occurrences near (0, 0)
        a.pose(0.1 * k, -5 + 0.1 * k, 0)
    r1 = _line(0.5, 0, -8, 0, 4, v=3.0)  # r1's new plan: through (0, 0) at t = 3.17
    b.commit("r1", r1)  # r1's own graph: r0 still at its start, as far as it knows
    a.commit("r1", r1)  # r0's graph, late: r0 is in the crossing, so r0 goes first
    b.reported("r0", -1, a.seen.get("r1"))  # r0's late progress: only its acknowledgement
    return a, b


def _crossing(t: BodyTracker, robot: str) -> int:
    """The first occurrence of ``robot`` within 2r of (0, 0)."""
    seq = t.graph.seq[robot]
    return next(i for i, o in enumerate(seq) if min(math.dist(o.a, (0, 0)),
                                                     math.dist(o.b, (0, 0))) < 1.0)  # fmt: skip


def test_an_acknowledged_trajectory_is_ordered_alike_on_both_graphs() -> None:
    """With acknowledgements r1 adds its trajectory only as far as r0 was when r0 got it:
    r1 waits before the crossing for r0, as r0's graph says; without them (the old rule)
    r1's graph lets r1 in while r0 is in it: the two graphs order one pair both ways."""
    a, b = _two(acks=True)
    assert a.left() > 10 and not b.pending
    assert b.allowed_end(3.0) < _crossing(b, "r1")  # r1 stops before the crossing
    assert "r0" in b.waiting_for(3.0)
    a, b = _two(acks=False)  # the search's control: what the acknowledgements prevent
    assert b.allowed_end(3.0) >= _crossing(b, "r1")


def test_a_pending_trajectory_keeps_the_body_before_its_start() -> None:
    """Until acknowledged, the own body drives none of the old trajectory's occurrences
    planned from the new one's start on (every graph cuts the old one there)."""
    bt = BodyTracker("r1", 0.5, DELTA, TrackingConfig(horizon=100.0))
    bt.commit("r0", Trajectory.stationary(-1.9, -3, 0.0))  # beside r1's next pass
    bt.commit("r1", _line(0.0, -5, 0, 5, 0))
    bt.reported("r0", -1, (0.0, -1))
    assert not bt.pending
    bt.commit("r1", _line(4.0, -1, 0, -1, -5))  # from (-1, 0) at t = 4 on: r0 is near
    assert bt.pending
    seq = bt.graph.seq["r1"]
    assert seq[bt.allowed_end(3.0)].t0 < 4.0 - 1e-9
    bt.reported("r0", -1, (4.0, 0))
    assert not bt.pending and bt.trajectory is not None and bt.trajectory.start_time == 4.0
