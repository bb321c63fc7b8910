"""Batch coordination: PP, kPM (batch/methods.py) and the penalised best response."""

from __future__ import annotations

import json

import numpy as np
import pytest

from batch.methods import KpmParams, solve_kpm, solve_pp
from batch.penalty import CountTable, mark_of, plan_penalized
from cobra_cli.main import main
from evaluation.batch_bench import BatchSpec, make_pairs
from planner.builtin import builtin
from planner.collision import check_all
from planner.reservations import build_step_table
from planner.terp import TerpParams, planner_for


@pytest.fixture(scope="module")
def site():
    env = builtin("warehouse")
    tp = planner_for(env.roadmap, TerpParams(0.65, env.robot.radius, env.robot.vmax))
    return env, tp


def pairs_of(env, n, seed):
    starts, goals = make_pairs(env, BatchSpec(n, seed))
    return [
        (env.endpoint_vertex(s), env.endpoint_vertex(g)) for s, g in zip(starts, goals, strict=True)
    ]


def test_penalised_plan_matches_terp_without_penalty(site):
    env, tp = site
    pairs = pairs_of(env, 6, 3)
    fixed = [tp.plan(s, g, 0.0, 0.0, []) for s, g in pairs[:5]]
    s, g = pairs[5]
    hard = build_step_table(tp.table, tp.occupancies(fixed), 0)
    soft = CountTable(tp.table.elements.n)
    res = plan_penalized(tp, s, g, soft, 1.0, hard)
    ref = tp.plan(s, g, 0.0, 0.0, fixed)
    assert res is not None and ref is not None
    assert res.trajectory.arrival_time == pytest.approx(ref.arrival_time)
    for t in fixed:  # the others were planned alone; the new one avoids each of them
        assert not check_all({"a": t, "x": res.trajectory}, env.robot.radius)


def test_penalty_steers_around_the_others(site):
    env, tp = site
    pairs = pairs_of(env, 20, 1)
    soft = CountTable(tp.table.elements.n)
    alone = [tp.plan(s, g, 0.0, 0.0, []) for s, g in pairs]
    for t in alone[1:]:
        soft.add(mark_of(tp, t))
    s, g = pairs[0]
    free = plan_penalized(tp, s, g, soft, 0.0)
    paid = plan_penalized(tp, s, g, soft, 100.0)
    assert free is not None and paid is not None
    assert free.trajectory.arrival_time == pytest.approx(alone[0].arrival_time)
    assert paid.overlap <= free.overlap
    assert paid.steps >= free.steps


def test_kpm_is_collision_free_and_never_worse_than_pp_on_its_order(site):
    env, tp = site
    for seed in (2,):
        pairs = pairs_of(env, 16, seed)
        kpm = solve_kpm(tp, pairs, KpmParams(k=2))
        assert kpm.success
        assert kpm.rounds[-1]["success"] == 1.0 and kpm.rounds[-1]["conflicts"] == 0  # last round
        trajs = {n: t for n, t in kpm.trajectories.items() if t is not None}
        assert check_all(trajs, env.robot.radius) == []  # the exact judge, independently
        order = [int(n[1:]) for n in kpm.order]
        pp = solve_pp(tp, pairs, order)
        assert pp.success
        assert kpm.sum_of_costs <= pp.sum_of_costs + 1e-9
        assert kpm.sum_of_costs >= kpm.lower_bound


def test_kpm_beats_fixed_order_pp_on_a_crowded_warehouse(site):
    env, tp = site
    pairs = pairs_of(env, 30, 1)
    pp, kpm = solve_pp(tp, pairs), solve_kpm(tp, pairs)
    assert pp.success and kpm.success
    assert kpm.sum_of_costs - kpm.lower_bound < 0.95 * (pp.sum_of_costs - pp.lower_bound)


@pytest.mark.parametrize(
    ("extra", "msg"),
    [
        (["--robots", "2", "--starts", "nowhere,E1"], "unknown endpoint 'nowhere'"),
        (["--robots", "500"], "500 robots need 500 endpoints"),
    ],
)
def test_batch_cli_bad_input_is_one_line(tmp_path, capsys, extra, msg):
    code = main(
        ["batch", "--env", "warehouse", "--method", "pp", "--out", str(tmp_path / "r.json"), *extra]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert msg in err and "\n" not in err


def test_batch_cli_duplicate_goal_and_a_good_run(tmp_path, capsys):
    env = builtin("warehouse")
    a, b, c = env.endpoint_names[:3]
    out = tmp_path / "r.json"
    base = ["batch", "--env", "warehouse", "--robots", "2", "--out", str(out)]
    assert main([*base, "--starts", f"{a},{b}", "--goals", f"{c},{c}"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"duplicate goal endpoint '{c}'" in err and "\n" not in err
    assert main([*base, "--starts", f"{a},{b}", "--goals", f"{c},{a}", "--method", "kpm"]) == 0
    res = json.loads(out.read_text())
    assert res["success"] and res["goals"] == [c, a]
    assert res["excess"] >= 0 and np.isfinite(res["lower_bound_s"])
