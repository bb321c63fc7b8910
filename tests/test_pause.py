"""Pause and resume, tasks of several stops, wait timeouts (issue 29): whole robots
over the in-memory network (memnet), the bodies replayed by precedence with the holds
the robots ordered, judged by the exact judge (planner.collision)."""

from __future__ import annotations

import dataclasses
import functools
import json
import random
import time
from functools import partial
from typing import Any

import pytest

from agents.robot import Hold
from execution.executor import Executor
from fleet.messages import Event
from memnet.netsim import Fleet, NetSimConfig, run_netsim
from planner.collision import check_all
from planner.envjson import load_environment
from planner.terp import DELTA, TerpParams, TerpPlanner
from planner.trajectory import Trajectory

ENV = load_environment("hall")


def manual(robots: int = 3, seed: int = 1, tasks: int = 0) -> Fleet:
    """A fleet whose task stream is not started: the test gives every task (``tasks``:
    stream tasks per robot, issued only after an arrival; a restart needs one)."""
    cfg = NetSimConfig(robots=robots, seed=seed, tasks_per_robot=tasks, planning_cost="zero",
                       max_time=300.0)  # fmt: skip
    params = TerpParams(delta=cfg.delta, radius=ENV.robot.radius, vmax=ENV.robot.vmax)
    fleet = Fleet(ENV, cfg, TerpPlanner(ENV.roadmap, params, clock=time.monotonic))
    for r in fleet.robots:
        fleet.step(r, fleet.nodes[r].start(0.0))
    return fleet


def send(fleet: Fleet, t: float, robot: str, payload: dict[str, Any]) -> None:
    """The operator puts ``payload`` on ``robot``'s task key at virtual time ``t``."""
    data = json.dumps(payload).encode()
    fleet.net.at(t, robot, partial(fleet._task_message, robot, data), prio=0)


def events(fleet: Fleet, robot: str, task_id: str | None = None) -> list[Event]:
    return [
        e for e in fleet.events if e.robot == robot and (task_id is None or e.task_id == task_id)
    ]


def record_holds(fleet: Fleet) -> list[tuple[float, str, bool]]:
    """Every :class:`Hold` a robot orders, with the virtual time (the netsim carries
    none: bodies are replayed afterwards)."""
    holds: list[tuple[float, str, bool]] = []
    step = fleet.step

    def spy(robot: str, actions: list[Any]) -> None:
        holds.extend((fleet.net.now, robot, a.hold) for a in actions if isinstance(a, Hold))
        step(robot, actions)

    fleet.step = spy  # type: ignore[method-assign]
    return holds


def far_goal(fleet: Fleet, robot: str, k: int = 0) -> str:
    """An endpoint far from ``robot``'s start that no robot stands on."""
    taken = {fleet.nodes[r].start_endpoint for r in fleet.robots}
    x, y = ENV.endpoint_position(fleet.nodes[robot].start_endpoint)
    free = [e for e in ENV.endpoint_names if e not in taken]
    free.sort(key=lambda e: -((ENV.endpoint_position(e)[0] - x) ** 2
                              + (ENV.endpoint_position(e)[1] - y) ** 2))  # fmt: skip
    return free[k]


def test_a_paused_robot_queues_tasks_departs_on_none_and_goes_on_when_resumed() -> None:
    fleet = manual()
    holds = record_holds(fleet)
    commits: list[tuple[float, str]] = []
    fleet.on_commit = lambda r, t, traj: commits.append((t, r))
    send(fleet, 1.0, "r1", {"command": "pause"})
    send(fleet, 2.0, "r1", {"goal": far_goal(fleet, "r1"), "task_id": "a"})
    send(fleet, 2.5, "r1", {"goal": far_goal(fleet, "r1", 1), "task_id": "b"})
    send(fleet, 3.0, "r2", {"goal": far_goal(fleet, "r2", 2), "task_id": "c"})
    fleet.net.run_until(60.0)
    assert fleet.answers[0].answer["paused"] and fleet.answers[0].answer["holds"] == ["robot"]
    assert fleet.nodes["r1"].status()["queue"] == ["a", "b"]
    assert not [t for t, r in commits if r == "r1"]  # no departure while paused
    assert fleet.status("c")["r2"].state == "arrived"  # the others go on (the token does)
    assert fleet.status("a")["r1"].state == "accepted"
    send(fleet, 60.0, "r1", {"command": "resume"})
    fleet.net.run_until(200.0)
    assert fleet.status("a")["r1"].state == "arrived" and fleet.status("b")["r1"].state == "arrived"
    assert [e.kind for e in events(fleet, "r1") if e.kind in ("paused", "unpaused")] == [
        "paused", "unpaused"]  # fmt: skip
    assert holds == []  # it stood still: its body had nothing to hold


def test_pausing_a_robot_on_its_way_holds_its_body_and_freezes_its_arrival() -> None:
    fleet = manual()
    holds = record_holds(fleet)
    send(fleet, 0.5, "r1", {"goal": far_goal(fleet, "r1"), "task_id": "a"})
    t = 0.5
    while not [e for e in events(fleet, "r1", "a") if e.kind == "planned"]:
        t += 0.1
        fleet.net.run_until(t)
    dep = next(e for e in events(fleet, "r1", "a") if e.kind == "planned").departure
    assert dep is not None
    send(fleet, dep + 1.0, "r1", {"command": "pause"})
    fleet.net.run_until(dep + 30.0)
    assert holds == [(pytest.approx(dep + 1.0, abs=0.1), "r1", True)]
    assert fleet.status("a")["r1"].state == "departed"  # not arrived: the body holds
    assert fleet.nodes["r1"].status()["paused"]
    send(fleet, dep + 30.0, "r1", {"command": "resume"})
    fleet.net.run_until(dep + 90.0)
    assert holds[-1][1:] == ("r1", False) and fleet.status("a")["r1"].state == "arrived"


def test_pausing_while_planning_drops_the_plan_and_requeues_the_task() -> None:
    fleet = manual(robots=2)
    node = fleet.nodes["r1"]
    fleet.net.run_until(3.0)
    send(fleet, 3.0, "r1", {"goal": far_goal(fleet, "r1"), "task_id": "a"})
    seen: list[str] = []

    def pause_when_planning() -> None:
        if node.core.phase == "planning" and not seen:
            seen.append("planning")
            fleet._task_message("r1", b'{"command": "pause"}')
        elif not seen:
            fleet.net.at(fleet.net.now + 0.001, None, pause_when_planning)

    fleet.net.at(3.0, None, pause_when_planning)
    fleet.net.run_until(20.0)
    assert seen and node.core.phase in ("waiting", "idle") and node.status()["queue"] == ["a"]
    kinds = [e.kind for e in events(fleet, "r1", "a")]
    assert "replanned" in kinds and "planned" not in kinds
    send(fleet, 20.0, "r1", {"command": "resume"})
    fleet.net.run_until(90.0)
    assert fleet.status("a")["r1"].state == "arrived"


def test_pausing_while_the_grant_is_held_for_thinking_passes_it_on_unplanned() -> None:
    fleet = manual(robots=2)
    node = fleet.nodes["r1"]
    node.config = dataclasses.replace(node.config, think=2.0)  # a slow planner
    fleet.net.run_until(3.0)
    send(fleet, 3.0, "r1", {"goal": far_goal(fleet, "r1"), "task_id": "a"})
    seen: list[float] = []

    def pause_when_thinking() -> None:
        if node._think is not None and not seen:
            seen.append(fleet.net.now)
            fleet._task_message("r1", b'{"command": "pause"}')
        elif not seen:
            fleet.net.at(fleet.net.now + 0.01, None, pause_when_thinking)

    fleet.net.at(3.0, None, pause_when_thinking)
    fleet.net.run_until(30.0)
    assert seen and node.core.phase == "waiting" and node.token.state.value != "using"
    assert "planned" not in [e.kind for e in events(fleet, "r1", "a")]
    send(fleet, 30.0, "r1", {"command": "resume"})
    fleet.net.run_until(120.0)
    assert fleet.status("a")["r1"].state == "arrived"


def test_a_fleet_stop_pauses_everyone_and_a_fleet_resume_lifts_only_its_own_hold() -> None:
    fleet = manual()
    send(fleet, 1.0, "r1", {"command": "pause"})
    for r in fleet.robots:
        send(fleet, 2.0, r, {"command": "pause", "scope": "fleet"})
    for r in fleet.robots:
        send(fleet, 5.0, r, {"command": "resume", "scope": "fleet"})
    fleet.net.run_until(10.0)
    assert fleet.nodes["r1"].holds == {"robot"} and not fleet.nodes["r2"].holds
    send(fleet, 10.0, "r1", {"command": "resume"})
    send(fleet, 10.0, "r1", {"command": "jump"})
    fleet.net.run_until(12.0)
    assert not fleet.nodes["r1"].holds
    assert (
        not fleet.answers[-1].answer["ok"] and "bad command" in fleet.answers[-1].answer["reason"]
    )


def test_a_task_of_several_stops_reaches_each_dwells_and_arrives_at_the_last() -> None:
    fleet = manual(robots=2)
    stops = [far_goal(fleet, "r1", k) for k in (0, 3, 6)]
    send(fleet, 1.0, "r1", {"goals": stops, "dwell_s": [4.0, 2.0, 0.0], "task_id": "m"})
    send(fleet, 1.5, "r1", {"goal": far_goal(fleet, "r1", 9), "task_id": "after"})
    fleet.net.run_until(200.0)
    evs = events(fleet, "r1", "m")
    kinds = [(e.kind, e.stop) for e in evs if e.kind in ("accepted", "reached", "arrived")]
    assert kinds == [("accepted", 0), ("reached", 0), ("reached", 1), ("arrived", 2)]
    assert evs[0].goals == stops and all(e.stops == 3 for e in evs)
    reached = [e for e in evs if e.kind == "reached"]
    departs = [e.departure for e in evs if e.kind == "planned"]
    assert len(departs) == 3
    assert departs[1] >= reached[0].t + 4.0 and departs[2] >= reached[1].t + 2.0  # dwells
    rec = fleet.status("m")["r1"]
    assert rec.state == "arrived" and rec.goals == stops and rec.stop == 2 and rec.goal == stops[2]
    assert rec.times["reached 0"] == reached[0].t and rec.times["reached 1"] == reached[1].t
    after = fleet.status("after")["r1"]  # queued behind it: it went after the last stop
    assert after.state == "arrived" and after.times["departed"] > rec.times["arrived"]
    assert not [e for e in fleet.events if e.task_id and "#" in e.task_id]  # legs stay inside


def test_a_task_of_several_stops_is_cancelled_while_it_dwells() -> None:
    fleet = manual(robots=2)
    stops = [far_goal(fleet, "r1", k) for k in (0, 3)]
    send(fleet, 1.0, "r1", {"goals": stops, "dwell_s": 60.0, "task_id": "m"})
    fleet.net.run_until(100.0)
    assert fleet.status("m")["r1"].state == "departed"  # standing at its first stop
    send(fleet, 100.0, "r1", {"cancel": "m"})
    fleet.net.run_until(140.0)
    assert fleet.answers[-1].answer == {"cancelled": True, "task_id": "m"}
    assert fleet.status("m")["r1"].state == "cancelled"
    assert fleet.nodes["r1"].journal is not None and not fleet.nodes["r1"].journal.pending()


def test_a_wait_for_a_busy_goal_ends_after_its_timeout_with_a_reason() -> None:
    fleet = manual(robots=2)
    taken = fleet.nodes["r0"].start_endpoint  # r0 stands there for good
    send(fleet, 1.0, "r1", {"goal": taken, "task_id": "w", "wait_timeout_s": 8.0})
    send(fleet, 1.0, "r1", {"goal": taken, "task_id": "forever"})
    fleet.net.run_until(40.0)
    w = fleet.status("w")["r1"]
    assert w.state == "rejected" and "wait_timeout_s" in (w.reason or "")
    assert 8.0 - 1e-6 <= w.times["rejected"] - w.times["queued"] <= 9.0
    assert fleet.status("forever")["r1"].state == "queued"  # without a timeout: it waits


def replay(
    starts: dict[str, tuple[float, float]],
    commits: list[tuple[float, str, Trajectory]],
    holds: list[tuple[float, str, bool]],
    precedence: bool = True,
) -> tuple[dict[str, Trajectory], bool]:
    """The bodies by precedence from the commits, each held from a hold order to the
    next go-on (the world's behaviour); whether they got stuck."""
    ex = Executor(ENV.robot.radius, DELTA, precedence=precedence)
    for r, (x, y) in starts.items():
        ex.start(r, Trajectory.stationary(x, y, 0.0))
    spans: list[tuple[float, str, float]] = []
    on: dict[str, float] = {}
    for t, r, hold in holds:
        if hold:
            on.setdefault(r, t)
        elif r in on:
            spans.append((on.pop(r), r, t))
    assert not on  # every hold was lifted
    feed: list[tuple[float, int, Any]] = [(t, 0, (r, tr)) for t, r, tr in commits]
    feed += [(t0, 1, (r, t1 - t0)) for t0, r, t1 in spans]
    end = 0.0
    for t, kind, item in sorted(feed, key=lambda f: (f[0], f[1])):
        if kind == 0:
            ex.commit(item[0], item[1], t)
            end = max(end, item[1].end_time)
        else:
            ex.stop(item[0], item[1], t)
            end = max(end, t + item[1])
    ex.run_until(end + 600.0)
    stuck = ex.deadlock() is not None or not all(ex.arrived(r) for r in starts)
    return {r: ex.executed(r) for r in starts}, stuck


@functools.cache
def paused_run(seed: int) -> tuple[Any, Any, Fleet, dict[str, tuple[float, float]], list, list]:
    """A task stream of 4 robots with random pauses: 3 spells, each of one random robot
    or (3 in 10) of the whole fleet, at 1-30 s for 2-15 s."""
    rng = random.Random(seed)
    commits: list[tuple[float, str, Trajectory]] = []
    starts: dict[str, tuple[float, float]] = {}
    seen: list[tuple[Fleet, list[tuple[float, str, bool]]]] = []

    def setup(fleet: Fleet) -> None:
        seen.append((fleet, record_holds(fleet)))
        starts.update(fleet.tasks.start_positions())
        fleet.on_commit = lambda r, t, traj: commits.append((t, r, traj))
        for _ in range(3):
            t0, d = rng.uniform(1.0, 30.0), rng.uniform(2.0, 15.0)
            whole = rng.random() < 0.3
            scope = "fleet" if whole else "robot"
            for r in fleet.robots if whole else [rng.choice(fleet.robots)]:
                send(fleet, t0, r, {"command": "pause", "scope": scope})
                send(fleet, t0 + d, r, {"command": "resume", "scope": scope})

    cfg = NetSimConfig(robots=4, seed=seed, tasks_per_robot=3, planning_cost="zero",
                       max_time=400.0)  # fmt: skip
    res, rep = run_netsim(ENV, cfg, setup=setup)
    ((fleet, holds),) = seen
    return res, rep, fleet, starts, commits, holds


SEEDS = range(1, 11)


@pytest.mark.parametrize("seed", SEEDS)
def test_random_pauses_keep_every_body_clear_by_the_exact_judge(seed: int) -> None:
    """Random pauses while the task stream runs; the bodies replayed by precedence with
    the holds the robots ordered: no two ever meet, none is stuck, every task is done."""
    res, rep, fleet, starts, commits, holds = paused_run(seed)
    assert res.success and rep.collisions == [] and rep.stale == []
    bodies, stuck = replay(starts, commits, holds)
    assert check_all(bodies, ENV.robot.radius) == [] and not stuck
    assert [e for e in fleet.events if e.kind == "paused"]
    assert all(not n.holds for n in fleet.nodes.values())


def test_the_judge_sees_held_bodies_meet_without_precedence() -> None:
    """The same runs, the bodies replayed by their plans' clock instead: held bodies are
    met by others (the check above can fail; precedence is what keeps them apart)."""
    met = 0
    for seed in SEEDS:
        _, _, _, starts, commits, holds = paused_run(seed)
        assert any(h for _, _, h in holds)
        bodies, _ = replay(starts, commits, holds, precedence=False)
        met += len(check_all(bodies, ENV.robot.radius)) > 0
    assert met >= 1


def test_a_task_of_several_stops_goes_on_after_its_robot_restarts() -> None:
    """Killed while it stands at its first stop, and again on its way to the second: the
    journal says which stop it heads for, and it finishes the task from there."""
    fleet = manual(robots=2, tasks=1)
    stops = [far_goal(fleet, "r1", k) for k in (0, 3, 6)]
    send(fleet, 1.0, "r1", {"goals": stops, "dwell_s": 6.0, "task_id": "m"})
    t = 1.0
    while not [e for e in events(fleet, "r1", "m") if e.kind == "reached"]:
        t += 0.5
        fleet.net.run_until(t)
    fleet.inject("kill", "r1", 2.0)  # during the dwell at stop 0
    while len([e for e in events(fleet, "r1", "m") if e.kind == "departed"]) < 2:
        t += 0.5
        fleet.net.run_until(t)
        assert t < 300
    fleet.inject("kill", "r1", 2.0)  # on its way to stop 1
    while not [e for e in events(fleet, "r1", "m") if e.kind == "arrived"] and t < 400:
        t += 2.0
        fleet.net.run_until(t)
    mine = [(e.kind, e.stop) for e in events(fleet, "r1", "m")
            if e.kind in ("reached", "arrived")]  # fmt: skip
    assert mine == [("reached", 0), ("reached", 1), ("arrived", 2)], mine
    rec = fleet.status("m")["r1"]
    assert rec.state == "arrived" and rec.stop == 2 and fleet.report.kills == 2
    journal = fleet.nodes["r1"].journal
    assert journal is not None and "m" not in [e["task_id"] for e in journal.pending()]
