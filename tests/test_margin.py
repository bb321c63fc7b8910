"""The safety margin (issue 26, item 5): ``planner.environment.with_margin`` widens the
robots for the planners and the judge; ``cobra sim``, the agents and ``deploy/local.py``
take ``--margin`` (default ``MARGIN``, 0)."""

from __future__ import annotations

import pytest

from agents.process import AgentProcessConfig
from cobra_cli.main import main
from deploy.local import parse
from evaluation.fastsim import run_cobra
from execution.motion import executed_motion
from fleet.recording import Recorder
from planner.collision import check_all
from planner.environment import MARGIN, EnvError, Environment, with_margin
from planner.envjson import load_environment
from planner.trajectory import Trajectory
from planner.wellformed import largest_margin, with_checked_margin
from simulator.runs import SimConfig


def test_with_margin_widens_the_robot_only() -> None:
    env = load_environment("warehouse")
    assert MARGIN == 0.0 and with_margin(env, 0.0) is env
    wide = with_margin(env, 0.25)
    assert wide.robot.radius == env.robot.radius + 0.25 and wide.robot.vmax == env.robot.vmax
    assert wide.roadmap is env.roadmap and env.robot.radius == 0.5  # the original is unchanged
    for bad in (-0.1, float("inf"), float("nan")):
        with pytest.raises(EnvError, match="margin"):
            with_margin(env, bad)


def _motion(env: Environment, margin: float) -> tuple[dict[str, Trajectory], float]:
    """Every robot's executed motion in a fast run with ``margin``, and the radius used."""
    env = with_margin(env, margin)
    rec = Recorder("warehouse", env.name, "fastsim", {})
    cfg = SimConfig(robots=12, seed=3, tasks_per_robot=3, planning_cost="zero", record=rec)
    res = run_cobra(env, cfg)
    assert res.success and rec.rec.commits
    motion = {
        r: executed_motion(Trajectory(c.knots) for c in rec.rec.commits_of(r))
        for r in rec.rec.radii
    }
    assert set(rec.rec.radii.values()) == {env.robot.radius}  # what the judge is told
    return motion, env.robot.radius


def test_plans_with_a_margin_keep_it_and_plans_without_do_not() -> None:
    env = load_environment("warehouse")
    wide, r_wide = _motion(env, 0.14)
    assert r_wide == 0.64 and check_all(wide, r_wide) == []
    # the same stream planned without the margin comes closer than 2 (r + 0.14) somewhere
    tight, r = _motion(env, 0.0)
    assert check_all(tight, r) == [] and check_all(tight, r_wide) != []


def test_a_margin_the_site_cannot_take_is_refused() -> None:
    """Built-in sites have endpoints 1.3 m apart on their grid: bodies wider than 0.65 m
    parked there would touch, so a margin above 0.15 m is refused, with the largest one."""
    env = load_environment("office")
    assert with_checked_margin(env, 0.1).robot.radius == 0.6
    with pytest.raises(EnvError, match=r"largest margin it allows is 0\.1[45] m"):
        with_checked_margin(env, 0.2)
    assert largest_margin(env, 0.5) == pytest.approx(0.15, abs=0.01)


def test_cobra_sim_takes_a_margin(capsys) -> None:
    argv = ["sim", "--env", "hall", "--robots", "4", "--tasks", "1", "--planning-cost", "zero"]
    assert main([*argv, "--margin", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "(safety margin 0.1 m, radius 0.6 m)" in out and "0 collisions" in out
    assert main([*argv, "--margin", "0.3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--margin: hall is not well-formed" in err


def test_the_flags() -> None:
    cfg = AgentProcessConfig(id="r1", start="E1")
    assert cfg.margin == MARGIN
    assert AgentProcessConfig(id="r1", start="E1", margin=0.2).margin == 0.2
    with pytest.raises(ValueError):
        AgentProcessConfig(id="r1", start="E1", margin=-1.0)
    assert parse(["--margin", "0.15"]).margin == 0.15 and parse([]).margin == MARGIN
    with pytest.raises(SystemExit):
        parse(["--margin", "-0.1"])
