"""The COBRA-vs-ORCA evaluation sweep: many seeded runs, CSV/JSON outputs, progress.

One run = (environment, method, planner, robot count, seed). Methods: ``cobra`` (fixed 3 s
planning window), ``cobra-adaptive`` and ``orca``; COBRA's planner is ``terp`` or ``sipp``.
Runs go to a process pool (``jobs``); every worker loads the environment and the planner
tables once (tables come from the on-disk cache).

Outputs in ``out``: ``runs.csv`` (one row per run; the reference CSV's columns, in ms, then
ours), ``tasks.csv`` (one row per task), ``summary.json`` (one group per env/method/robots).
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import statistics
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from planner.environment import Environment
from planner.envjson import load_environment
from planner.icaps import find_instance, load_instances, start_endpoints
from simulator.taskstream import docks_without_starts

REF_COLUMNS = [
    "env", "instance", "nagents", "radius", "seed", "timestep", "maxtime", "alg", "status",
    "avgBase", "varBase", "avgWait", "varWait", "avgPlan", "varPlan", "avgPWindow",
    "varPWindow", "avgProlongT", "varProlongT", "avgProlongR", "varProlongR", "makespan",
]  # fmt: skip
OUR_COLUMNS = [
    "method", "planner", "success", "tasks", "tasks_completed", "collisions", "near_collisions",
    "mean_total_prolongation_s", "handovers", "wall_s", "error",
]  # fmt: skip
TASK_COLUMNS = [
    "env", "method", "planner", "robots", "seed", "robot", "task_id", "start", "goal", "issued",
    "token_wait", "plan_ms", "replans", "window", "departure", "arrival", "t0",
    "travel_prolongation", "touch_prolongation", "total_prolongation", "rejected", "cancelled",
]  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    """One run of the sweep."""

    env: str
    method: str
    robots: int
    seed: int
    delta: float
    instances: str | None = None
    planning_cost: str = "measured"
    max_time: float = 600.0
    network: str = "local"
    """``local``: the in-process FIFO token (fast); ``memnet``: the robots' own token
    protocol over the in-memory network (:mod:`memnet.netsim`)."""
    faults: str = ""
    """With ``memnet``: what goes wrong (:class:`memnet.netsim.Faults`)."""
    planner: str = "terp"
    orca_async: bool = True
    """ORCA: emulate the 2015 study's one thread per robot (``OrcaConfig.async_steps``); the
    sweep's default, as it is the study's stepping and matches its results better
    (docs/EVALUATION.md, "Synchronous vs emulated threads"). False: lockstep every 0.1 s."""
    orca_visibility: str = "rvo"


@cache
def _env(spec: str) -> Environment:
    return load_environment(spec)


@cache
def _planner(spec: str, delta: float, name: str = "terp") -> Any:
    from planner.planners import make_planner
    from planner.terp import TerpParams

    env = _env(spec)
    params = TerpParams(delta, env.robot.radius, env.robot.vmax)
    return make_planner(name, env.roadmap, params, clock=time.monotonic)


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Run one simulation; returns its summary, task rows and any error (never raises)."""
    from evaluation.fastsim import run_cobra
    from evaluation.orca import OrcaConfig, run_orca
    from simulator.runs import CollisionError, SimConfig

    env = _env(spec.env)
    starts = destinations = None
    instance = spec.seed
    if spec.instances:
        inst = find_instance(load_instances(spec.instances), spec.robots, spec.seed)
        starts = start_endpoints(env, inst)
        destinations = docks_without_starts(env, starts)  # the instance files' docks
        instance = inst.instance
    error = ""
    t0 = time.perf_counter()
    try:
        if spec.method == "orca":
            res = run_orca(
                env,
                OrcaConfig(
                    robots=spec.robots,
                    seed=spec.seed,
                    starts=starts,
                    destinations=destinations,
                    max_time=spec.max_time,
                    async_steps=spec.orca_async,
                    visibility=spec.orca_visibility,
                ),
            )
        else:
            cfg = SimConfig(
                robots=spec.robots,
                seed=spec.seed,
                delta=spec.delta,
                adaptive=spec.method == "cobra-adaptive",
                starts=starts,
                destinations=destinations,
                planning_cost=spec.planning_cost,  # type: ignore[arg-type]
                max_time=spec.max_time,
            )
            if spec.network == "memnet":
                res = _run_memnet(env, cfg, spec)
            else:
                res = run_cobra(env, cfg, _planner(spec.env, spec.delta, spec.planner))
    except CollisionError as exc:
        error = str(exc)
        summary = {
            "method": spec.method,
            "env": env.name,
            "robots": spec.robots,
            "seed": spec.seed,
            "success": False,
            "collisions": int(error.split()[0]),
            "wall_s": time.perf_counter() - t0,
        }
        return {
            "spec": asdict(spec),
            "summary": summary,
            "tasks": [],
            "error": error,
            "instance": instance,
            "radius": env.robot.radius,
        }
    return {
        "spec": asdict(spec),
        "summary": res.summary() | {"handovers": res.handovers},
        "tasks": res.tasks,
        "error": error,
        "instance": instance,
        "radius": env.robot.radius,
    }


def _ms(xs: list[float]) -> tuple[int, int]:
    if not xs:
        return 0, 0
    return round(statistics.fmean(xs) * 1000), round(statistics.pstdev(xs) * 1000)


def ref_row(run: dict[str, Any]) -> dict[str, Any]:
    """A runs.csv row: the reference columns (ms, like the original) then ours."""
    s, spec, tasks = run["summary"], run["spec"], run["tasks"]

    def col(k: str) -> list[float]:
        return [float(t[k]) for t in tasks if t.get(k) is not None]

    base, wait = _ms(col("t0")), _ms(col("token_wait"))
    plan = [x / 1000 for x in col("plan_ms")]
    row = {
        "env": s["env"], "instance": run["instance"], "nagents": spec["robots"],
        "radius": round(run["radius"] / 0.02), "seed": spec["seed"],
        "timestep": round(spec["delta"] * 1000), "maxtime": round(spec["max_time"] * 1000),
        "alg": spec["method"].upper(), "status": "SUCCESS" if s["success"] else "FAIL",
        "avgBase": base[0], "varBase": base[1], "avgWait": wait[0], "varWait": wait[1],
        "avgPlan": _ms(plan)[0], "varPlan": _ms(plan)[1],
        "avgPWindow": _ms(col("window"))[0], "varPWindow": _ms(col("window"))[1],
        "avgProlongT": _ms(col("touch_prolongation"))[0],
        "varProlongT": _ms(col("touch_prolongation"))[1],
        "avgProlongR": _ms(col("travel_prolongation"))[0],
        "varProlongR": _ms(col("travel_prolongation"))[1],
        "makespan": round(float(s.get("makespan") or 0) * 1000),
    }  # fmt: skip
    for k in OUR_COLUMNS:
        row[k] = run["error"] if k == "error" else s.get(k, spec.get(k, ""))
    row["planner"] = _planner_of(run)
    return row


def _run_order(r: dict[str, Any]) -> tuple[str, str, int, int]:
    return (r["spec"]["method"], _planner_of(r), r["spec"]["robots"], r["spec"]["seed"])


def _planner_of(run: dict[str, Any]) -> str:
    """The planner of a run; ORCA plans nothing: its stepping (``sync``/``async``, ``+java``)."""
    spec = run["spec"]
    if spec["method"] != "orca":
        return str(spec.get("planner", "terp"))
    stepping = "async" if spec.get("orca_async") else "sync"
    return stepping + ("+java" if spec.get("orca_visibility") == "java" else "")


def _mean(xs: list[float]) -> float | None:
    return statistics.fmean(xs) if xs else None


def group(runs: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """summary.json groups: one per (env, method, robots)."""
    by: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {}
    for r in runs:
        key = (r["summary"]["env"], r["spec"]["method"], _planner_of(r), r["spec"]["robots"])
        by.setdefault(key, []).append(r)
    out = []
    for (env, method, planner, robots), rs in sorted(by.items()):
        tasks = [t for r in rs for t in r["tasks"]]

        def col(k: str, ts: list[dict[str, Any]] = tasks) -> list[float]:
            return [float(t[k]) for t in ts if t.get(k) is not None]

        plan, travel, touch = col("plan_ms"), col("travel_prolongation"), col("touch_prolongation")
        out.append({
            "env": env, "method": method, "planner": planner, "robots": robots, "runs": len(rs),
            "success_rate": sum(1 for r in rs if r["summary"]["success"]) / len(rs),
            "collisions": sum(int(r["summary"].get("collisions") or 0) for r in rs),
            "near_collisions": sum(int(r["summary"].get("near_collisions") or 0) for r in rs),
            "mean_plan_ms": _mean(plan),
            "p50_plan_ms": float(np.percentile(plan, 50)) if plan else None,
            "p95_plan_ms": float(np.percentile(plan, 95)) if plan else None,
            "max_plan_ms": max(plan) if plan else None,
            "mean_token_wait_ms": (_mean(col("token_wait")) or 0.0) * 1000,
            "mean_travel_prolongation_s": _mean(travel),
            "sd_travel_prolongation_s": statistics.pstdev(travel) if len(travel) > 1 else None,
            "mean_touch_prolongation_s": _mean(touch),
            "sd_touch_prolongation_s": statistics.pstdev(touch) if len(touch) > 1 else None,
            "mean_total_prolongation_s": _mean(col("total_prolongation")),
            "wall_s": sum(float(r["summary"].get("wall_s") or 0) for r in rs),
        })  # fmt: skip
    return out


def _run_memnet(env: Environment, cfg: Any, spec: RunSpec) -> Any:
    """One COBRA run over the in-memory network; collisions raise as in the fast one."""
    from memnet.netsim import Faults, NetSimConfig, run_netsim
    from simulator.runs import collision_error

    ncfg = NetSimConfig.from_sim(cfg, Faults.parse(spec.faults))
    res, report = run_netsim(env, ncfg, _planner(spec.env, spec.delta, spec.planner))
    if report.collisions:
        raise collision_error(env, cfg, report.collisions, " over memnet")
    return res


def sweep(
    specs: list[RunSpec],
    out: Path,
    jobs: int = 2,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every spec (``jobs`` processes) and write runs.csv, tasks.csv, summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    runs: list[dict[str, Any]] = []
    # larger runs first so the pool stays busy to the end
    order = sorted(specs, key=lambda s: (-s.robots, s.method, s.seed))
    t0 = time.perf_counter()
    if jobs <= 1:
        it: Iterable[dict[str, Any]] = map(run_one, order)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(jobs)
        it = pool.imap_unordered(run_one, order)
    try:
        for i, r in enumerate(it, 1):
            runs.append(r)
            if r["error"]:
                print(f"\nCOLLISION: {r['error']}", file=sys.stderr)
            if progress:
                progress(i, len(order), r)
    finally:
        if pool is not None:
            pool.terminate()
    runs.sort(key=_run_order)
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=REF_COLUMNS + OUR_COLUMNS, delimiter=";")
        w.writeheader()
        for r in runs:
            w.writerow(ref_row(r))
    with open(out / "tasks.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TASK_COLUMNS, delimiter=";")
        w.writeheader()
        for r in runs:
            for t in r["tasks"]:
                w.writerow(
                    {
                        "env": r["summary"]["env"],
                        "method": r["spec"]["method"],
                        "planner": _planner_of(r),
                        "robots": r["spec"]["robots"],
                        "seed": r["spec"]["seed"],
                    }
                    | t
                )
    summary = {"wall_s": round(time.perf_counter() - t0, 1), "jobs": jobs, "groups": group(runs)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
