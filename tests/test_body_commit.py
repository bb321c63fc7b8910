"""A ROS 2 body gets its own robot's commits in process (ros2_edge/body.py, agents/process.py).

No ROS 2 and no Zenoh here: the body's outputs go to recorders (:meth:`Ros2Body.attach`),
its clock is a stand-in, and the router is whatever the test delivers (or not).
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest

from agents.process import AgentProcess, AgentProcessConfig
from agents.robot import Publish
from execution.tracking import TrackingConfig
from fleet.clock import SharedClock
from fleet.keys import Keys
from fleet.messages import Event, Progress, TrajectoryMsg
from fleet.wire import from_json, pack, unpack
from planner.envjson import load_environment
from planner.trajectory import Trajectory
from ros2_edge import body as body_mod
from ros2_edge import ros
from ros2_edge.body import BodySettings, Ros2Body

DELTA = 0.65
KEYS = Keys("t")


class Clock:
    """Fleet time set by the test."""

    speed, epoch = 1.0, 1000.0

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class Bus:
    """Records the events put; everything else goes through :meth:`Ros2Body.attach`."""

    def __init__(self) -> None:
        self.events: list[Event] = []

    def put(self, key: str, payload: bytes) -> None:
        self.events.append(from_json(payload, Event))


class Pub:
    def __init__(self) -> None:
        self.sent: list[list[tuple[float, float, float]]] = []

    def publish(self, knots: list[tuple[float, float, float]]) -> None:
        self.sent.append(knots)


def _body(monkeypatch: pytest.MonkeyPatch) -> tuple[Ros2Body, Clock, Bus, Pub, Pub, list[Progress]]:
    monkeypatch.setattr(ros, "path_msg", lambda knots, now: list(knots))
    monkeypatch.setattr(body_mod, "START_GRACE", 0.0)
    clock, bus, path, allowed, progress = Clock(), Bus(), Pub(), Pub(), []
    s = BodySettings("r0", 0.5, DELTA, TrackingConfig(horizon=1.5, silence=5.0))
    b = Ros2Body(s, bus, clock, KEYS)  # type: ignore[arg-type]
    b.attach(path, allowed, lambda data: progress.append(unpack(data, Progress)))
    return b, clock, bus, path, allowed, progress


def _msg(robot: str, knots: list[tuple[float, float, float]], t: float) -> TrajectoryMsg:
    traj = Trajectory(knots)
    return TrajectoryMsg(robot=robot, t_commit=t, departure=traj.start_time, radius=0.5,
                         knots=knots)  # fmt: skip


def _pose(b: Ros2Body, clock: Clock, t: float, x: float, y: float) -> None:
    clock.t = t
    b._on_pose(x, y, 0.0, 0.0)


def test_the_own_commit_in_process_departs_the_body_without_the_router(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The router never brings the own commit back: the body still gets its path, departs
    and reports progress; the router's copy, when it comes after all, changes nothing, and
    an older own copy (its history) is ignored."""
    b, clock, _bus, path, allowed, progress = _body(monkeypatch)
    join = _msg("r0", [(0.0, 0.0, 0.0)], 0.0)
    b.own_commit(join)
    other = _msg("r1", [(0.0, 20.0, 20.0)], 0.0)  # far away: no acknowledgement needed
    b._on_trajectory(KEYS.trajectory("r1"), pack(other))
    _pose(b, clock, 0.5, 0.0, 0.0)
    # moves from 5 δ to 8 δ (occurrences end on the δ grid: none shorter than the reach)
    task = _msg("r0", [(1.0, 0.0, 0.0), (3.25, 0.0, 0.0), (5.2, 1.95, 0.0)], 1.02)
    clock.t = 1.02  # committed after its start (a plan starts at t_min), before departure
    b.own_commit(task)
    assert path.sent[-1] == [(1000.0 + t, x, y) for t, x, y in task.knots]
    assert b.tracker.trajectory is not None and b.tracker.trajectory.start_time == 1.0
    for k in range(0, 60):  # drives its allowed part, never ahead of its stamps
        t = 1.1 + 0.1 * k
        x = min(1.95, max(0.0, t - 3.25))
        if allowed.sent and x > allowed.sent[-1][-1][1]:
            x = allowed.sent[-1][-1][1]
        _pose(b, clock, t, x, 0.0)
    assert allowed.sent[-1][-1][1:] == (1.95, 0.0)  # allowed to its goal
    assert b.tracker.left() == len(b.tracker.graph.seq["r0"]) - 2  # in the park there
    assert max(p.left for p in progress) == b.tracker.left()
    seq, sent = list(b.tracker.graph.seq["r0"]), len(path.sent)
    b._on_trajectory(KEYS.trajectory("r0"), pack(task))  # the router's copy, late
    b._on_trajectory(KEYS.trajectory("r0"), pack(join))  # and an older one
    assert b.tracker.graph.seq["r0"] == seq and len(path.sent) == sent
    assert b.refused is None and b.held is None


def test_without_the_hand_off_the_body_waits_for_the_router(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The control: the same commit through the router only, which does not deliver it:
    the body stays at its start (what every robot's departure hung on before)."""
    b, clock, _bus, _path, allowed, _progress = _body(monkeypatch)
    b._on_trajectory(KEYS.trajectory("r0"), pack(_msg("r0", [(0.0, 0.0, 0.0)], 0.0)))
    for k in range(50):
        _pose(b, clock, 0.1 * k, 0.0, 0.0)
    assert {k[1:] for a in allowed.sent for k in a} == {(0.0, 0.0)}


def _moving(monkeypatch: pytest.MonkeyPatch) -> tuple[Ros2Body, Clock, Bus, Pub, list[Progress]]:
    """r0 on its way along y = 0 at 1 m/s from t = 0, its body at x = 3 at t = 3."""
    b, clock, bus, _path, allowed, progress = _body(monkeypatch)
    b.own_commit(_msg("r0", [(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)], 0.0))
    for k in range(31):
        _pose(b, clock, 0.1 * k, 0.1 * k, 0.0)
    return b, clock, bus, allowed, progress


def test_a_body_already_past_the_new_start_is_held_not_cut_otherwise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A new own trajectory starting at t = 2 (as a restarted agent continues one still
    moving) reaches a body already in an occurrence planned after t = 2: its graph would
    keep what the others' graphs replace. It is held for good instead: allowed no further
    than the occurrence it is in, its progress frozen, a ``delayed`` event raised."""
    b, clock, bus, allowed, progress = _moving(monkeypatch)
    c = b.tracker.graph.cur["r0"]
    here = b.tracker.graph.seq["r0"][c]
    assert here.t0 > 2.0
    seq = list(b.tracker.graph.seq["r0"])
    clock.t = 9.05  # silent for 6 s: held already, and the refusal is said all the same
    b._refresh(clock.t)
    assert b.held is not None and "silent" in b.held
    clock.t = 9.1
    b.own_commit(_msg("r0", [(2.0, 2.0, 0.0), (12.0, 2.0, 10.0)], 9.1))
    assert b.refused is not None and "past the start" in b.refused
    assert b.tracker.graph.seq["r0"] == seq  # not cut at all
    assert bus.events[-1].kind == "delayed" and bus.events[-1].reason == b.refused
    assert allowed.sent[-1][-1][0] == pytest.approx(Clock.epoch + here.t1)  # no further
    left = b.tracker.left()
    for k in range(1, 20):  # the body goes on regardless: no progress is read from it
        _pose(b, clock, 9.1 + 0.1 * k, 3.0 + 0.1 * k, 0.0)
    b._publish_progress(clock.t)
    assert progress[-1].left == left and progress[-1].stopped
    t, x, y = b.tracker.knots[-1]  # still measured
    assert (t, round(x, 6), y) == (clock.t, 4.9, 0.0)
    assert b.held == b.refused
    assert math.isfinite(allowed.sent[-1][-1][0])


def test_a_new_start_after_the_bodys_occurrence_is_taken(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The same body, a new trajectory starting later than the occurrence it is in: taken
    (pending until acknowledged: here nobody needs to), no hold."""
    b, clock, _bus, _allowed, _progress = _moving(monkeypatch)
    c = b.tracker.graph.cur["r0"]
    ts = b.tracker.graph.seq["r0"][c].t0 + 0.01
    clock.t = 3.05
    b.own_commit(_msg("r0", [(ts, ts, 0.0), (ts + 8.0, ts, 8.0)], 3.05))
    assert b.refused is None and b.tracker.trajectory is not None
    assert b.tracker.trajectory.start_time == ts


def test_the_agent_hands_its_commit_to_its_body_before_publishing_it() -> None:
    """agents/process.py: a committed trajectory goes to the own body first, then out."""
    start = load_environment("hall").endpoint_names[0]
    cfg = AgentProcessConfig(id="r1", env="hall", start=start, fleet="t")
    ap = AgentProcess(cfg, Bus(), SharedClock(time.time(), 1.0))  # type: ignore[arg-type]
    order: list[Any] = []
    ap.own_commit = lambda msg: order.append(("body", msg.knots))
    ap._put_trajectory = lambda data: order.append(("zenoh", unpack(data, TrajectoryMsg).knots))
    msg = _msg("r1", [(0.0, 1.0, 2.0)], 0.0)
    ap._do([Publish("trajectory", msg)])
    assert order == [("body", msg.knots), ("zenoh", msg.knots)]


def test_own_commits_late_on_per_robot_graphs_never_find_a_body_past_the_cut(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """memnet/tracked.py with every robot's own commits up to 3 s late to its own graph
    (``LagFaults.own_delay``): plans made from rest never start at or before the occurrence
    their body is in (``past_cut`` is checked at every own commit), and the bodies meet no
    one."""
    import memnet.tracked as tracked
    from execution.tracking import BodyTracker
    from memnet.netsim import NetSimConfig
    from ros2_edge.body import past_cut

    own: list[str | None] = []

    class Checked(BodyTracker):
        def commit(self, robot: str, traj: Trajectory) -> None:
            if robot == self.robot:
                own.append(past_cut(self, traj))
            super().commit(robot, traj)

    monkeypatch.setattr(tracked, "BodyTracker", Checked)
    base = NetSimConfig(robots=4, seed=1, tasks_per_robot=2, planning_cost="zero",
                        max_time=120.0)  # fmt: skip
    faults = tracked.LagFaults(own_delay=3.0, commit_delay=1.0)
    res = tracked.tracked_run(load_environment("warehouse"), base, faults, 0.1)
    assert res.safe and not res.stuck
    assert len(own) >= 4 * 3 and own == [None] * len(own)  # joins and tasks, none refused


def test_the_latency_samples_are_bounded() -> None:
    """A robot runs for days: the body keeps the latest samples only."""
    from ros2_edge.body import LATENCY_SAMPLES, Latency

    lat = Latency()
    for i in range(LATENCY_SAMPLES + 100):
        lat.ros_ms.append(float(i))
    assert len(lat.ros_ms) == LATENCY_SAMPLES and lat.ros_ms[0] == 100.0
    assert f"n={LATENCY_SAMPLES}" in lat.summary()
