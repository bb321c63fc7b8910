"""The world with late bodies (no Zenoh): progress, delayed/resumed, the monitor's body judge."""

from __future__ import annotations

from typing import Any

import pytest
from test_precedence import corridor

from evaluation.fastsim import run_cobra
from fleet.messages import Progress
from fleet.recording import Recorder
from planner.trajectory import Trajectory
from simulator.monitor_bodies import BodyJudge
from simulator.monitor_core import MonitorCore
from simulator.runs import SimConfig
from simulator.world import World, WorldConfig, make_world


def corridor_commits() -> list[tuple[float, str, Trajectory]]:
    """The corridor scenario's commits as the fast simulation made them (on plan)."""
    rec = Recorder("corridor", "corridor", "fastsim", {})
    cfg = SimConfig(
        robots=3, seed=1, delta=0.5, planning_cost="zero", first_task_max_delay=0.0,
        starts=["W", "D1", "S"], script={"r0": ["E"], "r1": ["D2"], "r2": ["N"]}, record=rec,
    )  # fmt: skip
    run_cobra(corridor(), cfg)
    out = [(c.t_commit, c.robot, Trajectory(c.knots)) for c in rec.rec.commits]
    return sorted(out, key=lambda c: c[0])


def drive(world: World, until: float = 60.0) -> tuple[MonitorCore, list[Any]]:
    """Tick the world at 10 Hz like its process; feed the monitor its progress (2 Hz)."""
    mon = MonitorCore(robots=3, longest_path_s=20.0, window=3.0)
    mon.radius = {"r0": 0.4, "r1": 0.4, "r2": 0.4}
    commits = corridor_commits()
    events, i, k = [], 0, 0
    while k * 0.1 <= until:
        t = k * 0.1
        while i < len(commits) and commits[i][0] <= t + 1e-9:
            world.commit(commits[i][1], commits[i][2], t)
            i += 1
        world.poses(t)
        events += world.events()
        if k % 5 == 0:
            for p in world.progress(t):
                mon.on_progress(Progress.model_validate(p.model_dump()))
        k += 1
    return mon, events


def world(execution: str, stop: str) -> World:
    cfg = WorldConfig(epoch=0, execution=execution, delay_stop=[stop], delta=0.5, radius=0.4)
    return make_world(cfg)


def test_world_by_precedence_late_robot_no_body_collision_events_reported() -> None:
    mon, events = drive(world("precedence", "r0@6+20"))
    assert not [a for a in mon.alerts if a.kind == "body-collision"]
    assert mon.bodies.checked > 55.0  # the judge really covered the run
    kinds = [(e.robot, e.kind) for e in events]
    assert ("r0", "delayed") in kinds and ("r0", "resumed") in kinds
    assert ("r1", "delayed") in kinds  # the follower waited for it
    stop = next(e for e in events if e.robot == "r0" and e.kind == "delayed")
    assert stop.delay_s == pytest.approx(20.0)
    late = next(e for e in events if e.robot == "r1" and e.kind == "delayed")
    assert late.reason == "waiting for r0"


def test_world_by_the_clock_late_robot_is_hit_and_the_monitor_sees_it() -> None:
    mon, _ = drive(world("timed", "r0@6+20"))
    hits = [a for a in mon.alerts if a.kind == "body-collision"]
    assert hits and hits[0].robots == ["r0", "r1"]


def test_world_control_stop_freezes_a_body() -> None:
    w = world("precedence", "r2@1000+1")
    w.commit("r0", Trajectory([(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)]), 0.0)
    assert w.poses(2.0).poses["r0"] == pytest.approx((2.0, 0.0))
    assert w.executor is not None
    w.executor.stop("r0", float("inf"), 2.0)
    assert w.poses(9.0).poses["r0"] == pytest.approx((2.0, 0.0))
    assert w.progress(9.0)[0].stopped


def test_body_judge_is_exact_between_samples() -> None:
    # two bodies cross at t = 0.55 s, between any 10 Hz pose samples at 0.5 and 0.6 s
    j = BodyJudge(min_span=0.0)
    j.add("a", [(0.0, -5.5, 0.0), (1.0, 4.5, 0.0)], 0.05)
    j.add("b", [(0.0, 0.0, -5.5), (1.0, 0.0, 4.5)], 0.05)
    hit = j.check()
    assert hit and hit[0][:2] == ("a", "b") and 0.5 < hit[0][2] < 0.6
    for t in (0.5, 0.6):  # what 10 Hz poses would have seen: far apart
        pa, pb = (-5.5 + 10 * t, 0.0), (0.0, -5.5 + 10 * t)
        assert abs(pa[0] - pb[0]) + abs(pa[1] - pb[1]) > 0.5


def test_body_judge_takes_a_body_that_reports_later() -> None:
    j = BodyJudge(min_span=0.0)
    j.add("a", [(0.0, 0.0, 0.0), (5.0, 5.0, 0.0)], 0.4)
    j.add("b", [(0.0, 0.0, 3.0), (4.0, 0.0, 3.0)], 0.4)
    assert j.check() == [] and j.checked == 4.0
    j.add("c", [(6.0, 5.0, 0.5), (7.0, 5.0, 0.5)], 0.4)  # joins after the span judged
    # each message starts where the previous one ended (else it tells of a hole)
    j.add("b", [(4.0, 0.0, 3.0), (8.0, 0.0, 3.0)], 0.4)
    assert j.check() == []  # a and c are apart from 6 s on; c was not there before
    j.add("a", [(5.0, 5.0, 0.0), (9.0, 5.0, 0.0)], 0.4)
    j.add("c", [(7.0, 5.0, 0.5), (9.0, 5.0, 0.5)], 0.4)
    hit = j.check()
    assert hit and hit[0][:2] == ("a", "c")


def test_world_refuses_delays_with_exact_execution() -> None:
    with pytest.raises(ValueError, match="no delays"):
        make_world(WorldConfig(epoch=0, execution="plan", delay_stops="1:2-10"))
    with pytest.raises(ValueError, match="delay-stops"):
        make_world(WorldConfig(epoch=0, delay_stops="lots"))


def test_world_switching_late_robot_no_body_collision_and_allowed_moves_on() -> None:
    """``--execution switch``: the world's executor switches order; r0 stopped in the
    corridor, r2 crossing behind it: the monitor sees no collision of bodies, and once
    everybody is through, every robot's allowed segment (what a body controller asks)
    waits for nobody."""
    w = world("switch", "r0@6+15")
    assert w.executor is not None and w.executor.switching
    mon, _ = drive(w, until=60.0)
    assert not [a for a in mon.alerts if a.kind == "collision"]
    ex = w.executor
    for r in ("r0", "r1", "r2"):
        a = ex.allowed(r)
        assert a.index >= ex.graph.cur[r] and a.waiting_for == ()  # all done by t = 60
