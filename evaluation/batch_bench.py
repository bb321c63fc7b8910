"""Batch problems and their runs: PP, kPM (batch/methods.py) and ORCA on the same pairs.

A problem: N robots, seeded; starts are distinct random endpoints, goals distinct random
endpoints that are nobody's start while there are enough (N ≤ half the endpoints), else
any. Every method gets the same pairs; all robots start at t = 0. ORCA drives every robot
to its goal once (one task each, no delay); its cost is the first time within the goal
tolerance, and its trajectories are not judged (near-collisions are counted instead); it
fails when some robot is not at its goal after ORCA_MAX_TIME (300 s).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from batch.methods import BatchError, KpmParams, shortest_duration, solve_kpm, solve_pp
from planner.environment import Environment
from planner.terp import DELTA, TerpParams, planner_for

METHODS = ("pp", "kpm", "orca")
ORCA_MAX_TIME = 300.0  # s of simulated time before an ORCA batch run counts as failed


@dataclass(frozen=True)
class BatchSpec:
    """One batch run."""

    robots: int
    seed: int = 1
    method: str = "kpm"
    delta: float = DELTA
    kpm: KpmParams = KpmParams()
    starts: tuple[str, ...] | None = None
    goals: tuple[str, ...] | None = None


def make_pairs(env: Environment, spec: BatchSpec) -> tuple[list[str], list[str]]:
    """Start and goal endpoint names (given ones checked, else drawn with the seed)."""
    names = env.endpoint_names
    n = spec.robots
    if n < 1:
        raise BatchError("need at least one robot")
    if n > len(names):
        raise BatchError(f"{n} robots need {n} endpoints; {env.name} has {len(names)}")
    rng = np.random.default_rng(spec.seed)
    starts = list(spec.starts) if spec.starts else None
    goals = list(spec.goals) if spec.goals else None
    for what, given in (("start", starts), ("goal", goals)):
        if given is None:
            continue
        if len(given) != n:
            raise BatchError(f"{len(given)} {what}s given for {n} robots")
        bad = [g for g in given if g not in env.endpoints]
        if bad:
            raise BatchError(f"unknown endpoint {bad[0]!r} (a {what})")
        dup = sorted({g for g in given if given.count(g) > 1})
        if dup:
            raise BatchError(f"duplicate {what} endpoint {dup[0]!r}")
    if starts is None:
        starts = [names[int(i)] for i in rng.choice(len(names), n, replace=False)]
    if goals is None:
        pool = [x for x in names if x not in set(starts)] if 2 * n <= len(names) else names
        goals = [pool[int(i)] for i in rng.choice(len(pool), n, replace=False)]
    return starts, goals


def run_batch(env: Environment, spec: BatchSpec) -> dict[str, Any]:
    """Run one method on one problem; a JSON-able summary (and the trajectories)."""
    if spec.method not in METHODS:
        raise BatchError(f"unknown method {spec.method!r}; choose from {', '.join(METHODS)}")
    starts, goals = make_pairs(env, spec)
    params = TerpParams(spec.delta, env.robot.radius, env.robot.vmax)
    tp = planner_for(env.roadmap, params, clock=time.monotonic)
    pairs = [
        (env.endpoint_vertex(s), env.endpoint_vertex(g)) for s, g in zip(starts, goals, strict=True)
    ]
    head = {
        "env": env.name,
        "seed": spec.seed,
        "delta": spec.delta,
        "starts": starts,
        "goals": goals,
    }
    if spec.method == "orca":
        return head | _orca(env, spec, starts, goals, tp, pairs)
    if spec.method == "pp":
        res = solve_pp(tp, pairs)
    else:
        res = solve_kpm(tp, pairs, spec.kpm)
        head |= {"k": spec.kpm.k, "w0": spec.kpm.w0, "growth": spec.kpm.growth}
    trajs = {n: (t.to_wire() if t is not None else None) for n, t in res.trajectories.items()}
    return head | res.summary() | {"order": res.order, "trajectories": trajs}


def _orca(
    env: Environment,
    spec: BatchSpec,
    starts: list[str],
    goals: list[str],
    tp: Any,
    pairs: list[tuple[int, int]],
) -> dict[str, Any]:
    from evaluation.orca import OrcaConfig, run_orca

    t0 = time.perf_counter()
    cfg = OrcaConfig(
        robots=spec.robots,
        seed=spec.seed,
        first_task_max_delay=0.0,
        starts=starts,
        script={f"r{i}": [g] for i, g in enumerate(goals)},
        max_time=ORCA_MAX_TIME,
    )
    res = run_orca(env, cfg)
    lb = sum(shortest_duration(tp, s, g) for s, g in pairs)
    arrivals = [t["arrival"] for t in res.tasks]
    ok = res.success and all(a is not None for a in arrivals)
    soc = sum(float(a) for a in arrivals) if ok else None
    return {
        "method": "orca",
        "robots": spec.robots,
        "success": ok,
        "sum_of_costs_s": soc,
        "lower_bound_s": lb,
        "excess": None if soc is None else soc / lb - 1.0,
        "runtime_s": time.perf_counter() - t0,
        "conflicts": None,
        "near_collisions": res.near_collisions,
    }
