"""Speculative planning (issue 27): a robot plans while it waits for the token; a plan made
against a stale view of Φ is caught at the grant by the exact judge and planned again."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from agents.agent_core import Plan
from agents.speculation import PhiView, Speculated, changed_since, still_valid
from agents.view import plan_with_view
from memnet.netsim import Faults, NetSimConfig, run_netsim
from planner.collision import check_all
from planner.envjson import load_environment
from planner.planners import make_planner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from simulator.metrics import executed_trajectories

R = 0.5


def _line(t0: float, x0: float, x1: float, y: float = 0.0, v: float = 1.0) -> Trajectory:
    return Trajectory([(t0, x0, y), (t0 + abs(x1 - x0) / v, x1, y)])


def test_a_candidate_that_meets_a_newer_commit_is_not_valid() -> None:
    cand = _line(0.0, 0.0, 10.0)
    crossing = Trajectory([(0.0, 5.0, -5.0), (10.0, 5.0, 5.0)])  # through (5, 0) at t = 5
    elsewhere = _line(0.0, 0.0, 10.0, y=5.0)
    view = [elsewhere]
    changed = changed_since([elsewhere, crossing], view)
    assert changed == (crossing,)  # only what the view lacked is judged
    p = Speculated("a", "b", 0.0, 1.0, (elsewhere, crossing), 1, candidate=cand,
                   changed=changed, departs=0.0)  # fmt: skip
    assert not still_valid(p, R)
    ok = Speculated("a", "b", 0.0, 1.0, (elsewhere,), 1, candidate=cand, changed=(), departs=0.0)
    assert still_valid(ok, R)
    assert not still_valid(Speculated("a", "b", 0.0, 1.0, (), 1), R)  # no candidate


def test_the_view_follows_commits_and_drops_ghosts() -> None:
    v = PhiView()
    a0, a1 = Trajectory.stationary(0, 0), _line(1.0, 0.0, 3.0)
    v.token({"a": a0, "a@start": a0, "b": Trajectory.stationary(5, 5)})
    v.commit("a", a1)
    assert v.entries["a"] == a1 and "a@start" not in v.entries
    assert v.others("b") == (a1,)


def test_the_driver_plans_afresh_when_the_candidate_is_stale() -> None:
    env = load_environment("warehouse")
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner("sipp", env.roadmap, params)
    names = env.endpoint_names
    s, g = env.endpoint_vertex(names[0]), env.endpoint_vertex(names[5])
    cand = planner.plan(s, g, 0.0, 1.0, ())
    assert cand is not None
    # another robot, committed after the view: it stands on the candidate's path
    x, y = cand.position((cand.start_time + cand.arrival_time) / 2)
    blocker = Trajectory.stationary(x, y, 0.0)
    p = Speculated(names[0], names[5], 0.0, 1.0, (blocker,), 1, candidate=cand,
                   changed=(blocker,), departs=1.0)  # fmt: skip
    fresh = plan_with_view(planner, s, g, p, None)
    assert fresh is not cand and (
        fresh is None or check_all({"a": fresh, "b": blocker}, params.radius) == []
    )
    same = Speculated(names[0], names[5], 0.0, 1.0, (), 1, candidate=cand, changed=(), departs=1.0)
    assert plan_with_view(planner, s, g, same, None) is cand
    assert plan_with_view(planner, s, g, Plan(names[0], names[5], 0.0, 1.0, ()), None) is not cand


FAULTY = dict(robots=10, seed=2, tasks_per_robot=2, planning_cost="zero", max_time=400.0,
              speculative=True,
              first_issue_at={f"r{i}": 1.5 + 0.1 * i for i in range(10)})  # fmt: skip
"""A busy small warehouse: every robot gets its first task within a second of joining,
and holds each grant 0.4 s before it plans (a slow computer), so robots wait in the
token's queue while others commit."""


def _run(
    faults: str, deaf: bool, monkeypatch: pytest.MonkeyPatch
) -> tuple[Any, Any, list[bool], int]:
    """One run; ``deaf``: the robots' views never learn a commit (as if every trajectory
    message to them were lost: a view is then only the Φ of the robot's last grant), so
    their speculative plans go stale."""
    env = load_environment("warehouse")
    fleets: list[Any] = []
    if deaf:
        monkeypatch.setattr(PhiView, "commit", lambda self, robot, traj: None)

    def setup(fleet: Any) -> None:
        fleet.rcfg = replace(fleet.rcfg, think=0.4)  # restarted robots too
        for node in fleet.nodes.values():
            node.config = fleet.rcfg
        fleets.append(fleet)

    cfg = NetSimConfig(**FAULTY, faults=Faults.parse(faults))  # type: ignore[arg-type]
    res, rep = run_netsim(env, cfg, setup=setup)
    fleet = fleets[0]
    executed = executed_trajectories(
        {r: Trajectory.stationary(0, 0) for r in fleet.robots},
        fleet.committed,
        fleet.tasks.start_positions(),
    )
    checks = [ok for _, _, ok in fleet.spec_checks]
    return res, rep, checks, len(check_all(executed, env.robot.radius))


FAULTS = "kill:0.2/3,blip:1.0s@0.3,loss:0.02"


def test_stale_speculative_plans_are_caught_under_faults_and_nothing_collides(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    res, rep, checks, judged = _run(FAULTS, True, monkeypatch)
    assert rep.kills > 0 and rep.blips > 0
    assert True in checks  # speculative plans were committed after their check
    assert checks.count(False) >= 3  # stale ones were caught, and planned again while holding
    assert judged == 0 and rep.collisions == [] and rep.stale == [] and rep.overlaps == []
    assert not rep.stalled and res.success


def test_views_that_hear_commits_pass_their_check(monkeypatch: pytest.MonkeyPatch) -> None:
    res, rep, checks, judged = _run(FAULTS, False, monkeypatch)
    assert checks.count(True) > 0.8 * len(checks) and judged == 0 and res.success


def test_without_the_check_the_stale_plans_collide(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first test can fail: commit every candidate unchecked and the judge finds
    collisions."""
    import memnet.netsim

    monkeypatch.setattr(memnet.netsim, "still_valid", lambda p, r: p.candidate is not None)
    _, rep, checks, judged = _run("", True, monkeypatch)
    assert checks and all(checks)
    assert judged > 0 or rep.collisions


def test_speculation_has_one_default_and_every_launcher_turns_it_on_and_off(capsys) -> None:
    """One default (``RobotConfig.speculative``, off for now); ``--speculative`` and
    ``--no-speculative`` on the agent, the launcher and ``cobra sim --network memnet``; the
    local token plans on grant only."""
    import argparse

    from agents.process import AgentProcessConfig
    from agents.robot import RobotConfig
    from cobra_cli.main import main
    from deploy.local import parse
    from fleet.cli import add_model_args, model_from_args

    assert RobotConfig().speculative is False
    assert NetSimConfig(robots=2).speculative is RobotConfig.speculative  # defined once
    p = argparse.ArgumentParser()
    add_model_args(p, AgentProcessConfig)
    for argv, want in (([], False), (["--speculative"], True), (["--no-speculative"], False)):
        cfg = model_from_args(AgentProcessConfig, p.parse_args(["--id=r1", "--start=E1", *argv]))
        assert cfg.robot_config(0.5).speculative is want
    assert not parse([]).speculative and parse(["--speculative"]).speculative
    sim = ["sim", "--env", "hall", "--robots", "2", "--tasks", "1", "--planning-cost", "zero"]
    assert main([*sim, "--speculative"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--speculative needs --network memnet" in err
    assert main([*sim, "--network", "memnet", "--speculative"]) == 0
    assert "speculative planning on" in capsys.readouterr().out
    assert main([*sim, "--network", "memnet"]) == 0
    assert "speculative planning off" in capsys.readouterr().out
