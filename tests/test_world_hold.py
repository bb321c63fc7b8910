"""The world holds a paused robot's body (simulator/world.py, issue 29): it stands still
while held, in renewed stops, reported once, and goes on within a chunk of the go-on."""

from __future__ import annotations

import math

from execution.executor import Executor
from fleet.messages import BodyHold
from planner.terp import DELTA
from planner.trajectory import Trajectory
from simulator.world import World


def test_a_held_body_stands_still_until_its_robot_says_go_on() -> None:
    world = World(Executor(0.4, DELTA), hold_chunk=1.0)
    world.commit("a", Trajectory([(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)]), 0.0)
    world.poses(2.0)
    assert world.hold(BodyHold(robot="a", hold=True, t=2.0, seq=5), 2.0)
    xs, t = [], 2.0
    while t < 12.0:
        t = round(t + 0.1, 6)
        world.tick_holds(t)
        xs.append(world.poses(t).poses["a"][0])
    assert max(xs) - min(xs) < 1e-9 and 1.5 < xs[0] < 2.5  # held where it was
    (pr,) = world.progress(12.0)
    assert pr.stopped and pr.resume_at is None  # no end known while held
    evs = world.events()
    assert [(e.kind, e.reason, e.delay_s) for e in evs] == [
        ("delayed", "held: its robot is paused", None)]  # fmt: skip
    assert not world.hold(BodyHold(robot="a", hold=False, t=3.0, seq=4), 12.0)  # stale
    assert world.hold(BodyHold(robot="a", hold=False, t=12.0, seq=6), 12.0)
    while t < 30.0:
        t = round(t + 0.1, 6)
        world.tick_holds(t)
        pos = world.poses(t).poses["a"]
        if pos == (10.0, 0.0):
            break
    assert math.isclose(pos[0], 10.0) and t <= 12.0 + 1.0 + (10.0 - xs[0]) + 0.2
    assert [e.kind for e in world.events()] == ["resumed"]


def test_a_hold_of_a_standing_body_waits_for_its_departure() -> None:
    world = World(Executor(0.4, DELTA), hold_chunk=1.0)
    world.commit("a", Trajectory([(0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (10.0, 5.0, 0.0)]), 0.0)
    assert world.hold(BodyHold(robot="a", hold=True, t=1.0, seq=1), 1.0)
    for k in range(1, 120):
        world.tick_holds(1.0 + k * 0.1)
    assert world.poses(13.0).poses["a"] == (0.0, 0.0)  # planned to leave at 5: it stays
    assert not world.hold(BodyHold(robot="b", hold=True, t=1.0, seq=1), 1.0)  # no body
