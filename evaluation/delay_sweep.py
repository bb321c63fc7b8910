"""The delay benchmark: late robots executed by precedence vs by the clock (fast simulation).

For every site, fleet size and seed it runs the same task stream in several ways (``--modes``):
bodies exactly on their plans (``plan``, no delays), by precedence without delays
(``precedence-0``), and with the injected delays by precedence (``precedence``), by
precedence with the planning view (``view``: late robots' predicted motion as extra
obstacles, from their progress; ``view-stops``: also knowing when a stopped body goes on)
by precedence with switchable order (``switch``: an on-time robot passes a meeting
first when the late one has not reached it, :meth:`execution.precedence.PrecedenceGraph.switch`;
``switch-long``: a stretch goes on over a whole passage through the late robot's path),
both (``view+switch``), and by the clock (``timed``). Every run's executed motion is
judged with :func:`planner.collision.check_all`. Planning costs no virtual time
(``planning_cost="zero"``), so the runs are deterministic per seed. The planner is the
default best response (``--planner``, SIPP since issue 14; the sweep before issue 28 ran TERP).

    python -m evaluation.delay_sweep --envs warehouse,office --robots 10,30,50 --seeds 10 \\
        --stops 1:2-10 --csv delays.csv --table delays.md --png docs/img/delay_cost.png
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from planner.planners import DEFAULT_PLANNER, PLANNERS

MODES = (
    "plan", "precedence-0", "precedence", "view", "view-stops", "switch", "switch-long",
    "view+switch", "timed",
)  # fmt: skip
SWITCH_EXTEND = 10.0
"""``switch-long``: a switched stretch may go on this many s past the horizon, so that it
never ends in the middle of a passage (:meth:`execution.precedence.PrecedenceGraph.meeting`)."""


Job = tuple[str, int, int, str, str, float, str]
"""(env, robots, seed, mode, stops, max_time, planner)."""


def setup(job: Job) -> tuple[Any, Any, Any]:
    """The environment, :class:`simulator.runs.SimConfig` and planner of one run."""
    from execution.delays import DelayConfig
    from planner.envjson import load_environment
    from planner.planners import make_planner
    from planner.terp import TerpParams
    from simulator.runs import SimConfig

    env_name, n, seed, mode, stops, max_time, planner_name = job
    env = load_environment(env_name)
    late = mode not in ("plan", "precedence-0")
    delays = DelayConfig.parse(stops, seed=seed) if late else None
    execution = {"plan": "plan", "timed": "timed"}.get(mode, "precedence")
    if "switch" in mode:
        execution = "switch"
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner(planner_name, env.roadmap, params, clock=time.monotonic)
    cfg = SimConfig(
        robots=n,
        seed=seed,
        planning_cost="zero",
        max_time=max_time,
        execution=execution,  # type: ignore[arg-type]
        delays=delays or DelayConfig(),
        planning_view=mode.startswith("view"),
        view_stop_ends=mode == "view-stops",
        fail_on_collision=False,
    )
    return env, cfg, planner


def one(job: Job) -> dict[str, Any]:
    """One run: (env, robots, seed, mode, stops, max_time, planner) -> a row."""
    from evaluation.fastsim import run_cobra

    env_name, n, seed, mode, _stops, _max_time, planner_name = job
    env, cfg, planner = setup(job)
    t0 = time.perf_counter()
    r = run_cobra(env, cfg, planner, switch_extend=SWITCH_EXTEND if mode == "switch-long" else 0.0)
    s = r.summary()
    return {
        "env": env_name, "robots": n, "seed": seed, "mode": mode, "planner": planner_name,
        "tasks": s["tasks"], "done": s["tasks_completed"], "success": r.success,
        "collisions": r.collisions, "deadlocks": r.deadlocks,
        "travel_prolongation": s["mean_travel_prolongation_s"],
        "injected_s": r.injected_delay_s, "overlap_edges": r.overlap_edges,
        "view_plans": r.view_plans, "view_fallbacks": r.view_fallbacks,
        "switches": r.switches,
        "makespan": r.makespan, "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


def _typed(r: dict[str, str]) -> dict[str, Any]:
    """A CSV row back with numbers."""
    out: dict[str, Any] = dict(r)
    for k in ("robots", "seed", "tasks", "done", "collisions", "deadlocks", "overlap_edges"):
        out[k] = int(r[k])
    for k in ("injected_s", "makespan", "wall_s"):
        out[k] = float(r[k])
    out["travel_prolongation"] = (
        float(r["travel_prolongation"]) if r["travel_prolongation"] else None
    )
    out["success"] = r["success"] == "True"
    return out


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per site, size and mode the sums and means over seeds."""
    g: dict[tuple[str, int, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        g[(r["env"], r["robots"], r["mode"])].append(r)
    out = [
        "| site | robots | execution | runs | colliding pairs (runs with any) | deadlocks "
        "| tasks done | mean travel prolongation (s) | injected delay per task (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (e, n, m), rs in sorted(g.items(), key=lambda k: (k[0][0], k[0][1], MODES.index(k[0][2]))):
        coll = sum(r["collisions"] for r in rs)
        bad = sum(1 for r in rs if r["collisions"])
        done, tasks = sum(r["done"] for r in rs), sum(r["tasks"] for r in rs)
        prol = [r["travel_prolongation"] for r in rs if r["travel_prolongation"] is not None]
        inj = sum(r["injected_s"] for r in rs) / max(1, done)
        out.append(
            f"| {e} | {n} | {m} | {len(rs)} | {coll} ({bad}) | {sum(r['deadlocks'] for r in rs)} "
            f"| {done}/{tasks} | {statistics.fmean(prol):.2f} | {inj:.2f} |"
        )
    return "\n".join(out) + "\n"


DELAYED = ("precedence", "view", "view-stops", "switch", "switch-long", "view+switch")
"""The modes with delays executed by precedence (their cost of delays is compared)."""


def cost_table(rows: list[dict[str, Any]]) -> tuple[str, dict[str, dict[int, dict[str, float]]]]:
    """Cost of delays per site and size, over the seeds every mode ran (paired): travel
    prolongation with vs without delays, and per second of injected delay."""
    runs: dict[tuple[str, int, str], dict[int, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        if r["travel_prolongation"] is not None and r["done"]:
            runs[(r["env"], r["robots"], r["mode"])][r["seed"]] = r
    modes = [m for m in MODES if any(k[2] == m for k in runs)]
    delayed = [m for m in DELAYED if m in modes]
    head = ["plan, no delays (s)", "precedence, no delays (s)"]
    for m in delayed:
        head += [
            f"{m}: prolongation (s)",
            f"{m}: injected per task (s)",
            f"{m}: extra per injected s",
        ]
    out = [
        "| site | robots | seeds | " + " | ".join(head) + " |",
        "|---|---|---|" + "---|" * len(head),
    ]
    data: dict[str, dict[int, dict[str, float]]] = defaultdict(dict)
    nan = float("nan")
    for e, n in sorted({(k[0], k[1]) for k in runs}):
        here = [m for m in modes if runs[(e, n, m)] and m != "timed"]
        seeds = sorted(set.intersection(*(set(runs[(e, n, m)]) for m in here)))
        if not seeds:
            continue
        d: dict[str, float] = {"seeds": float(len(seeds))}
        if set(seeds) <= set(runs[(e, n, "timed")]):
            here.append("timed")  # (plotted only: its bodies pass through each other)
        for m in here:
            rs = [runs[(e, n, m)][s] for s in seeds]
            d[m] = statistics.fmean(r["travel_prolongation"] for r in rs)
            d[m + ":injected"] = statistics.fmean(r["injected_s"] / r["done"] for r in rs)
        cells = [_f2(d.get("plan", nan)), _f2(d.get("precedence-0", nan))]
        for m in delayed:
            i = d.get(m + ":injected", nan)
            d[m + ":extra"] = (d.get(m, nan) - d.get("plan", nan)) / i if i else nan
            cells += [_f2(d.get(m, nan)), _f2(i), _f2(d[m + ":extra"])]
        data[e][n] = d
        out.append(f"| {e} | {n} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n", data


def _f2(x: float) -> str:
    """Two decimals; "–" for a mode that did not run."""
    return "–" if x != x else f"{x:.2f}"


LABELS = {
    "plan": "on plan, no delays",
    "precedence-0": "precedence, no delays",
    "precedence": "precedence, with delays",
    "view": "precedence + planning view, with delays",
    "view-stops": "precedence + view knowing stop ends",
    "switch": "precedence, switchable order",
    "switch-long": "switchable order, stretches over whole passages",
    "view+switch": "switchable order + planning view",
    "timed": "timed, with delays (collides)",
}


def plot(data: dict[str, dict[int, dict[str, float]]], path: str, title: str) -> None:
    """Per site (columns): travel prolongation per fleet size (top) and the extra
    prolongation per injected second of delay (bottom), PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(data), figsize=(5.5 * len(data), 7.5), squeeze=False)
    for k, (e, per_n) in enumerate(sorted(data.items())):
        ns = sorted(per_n)
        top, bottom = axes[0][k], axes[1][k]
        for mode in MODES:
            ys = [per_n[n].get(mode, float("nan")) for n in ns]
            if all(y != y for y in ys):
                continue
            c = f"C{MODES.index(mode)}"
            ls = "--" if mode == "timed" else "-"
            top.plot(ns, ys, marker="o", label=LABELS[mode], ls=ls, color=c)
            if mode in DELAYED:
                ex = [per_n[n].get(mode + ":extra", float("nan")) for n in ns]
                bottom.plot(ns, ex, marker="o", label=LABELS[mode], color=c)
        top.set_title(e)
        top.set_ylabel("mean travel prolongation (s)")
        bottom.set_ylabel("extra prolongation per injected s")
        for ax in (top, bottom):
            ax.set_xlabel("robots")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    p = argparse.ArgumentParser(prog="evaluation.delay_sweep", description=__doc__.split("\n")[0])
    p.add_argument("--envs", default="warehouse,office")
    p.add_argument("--robots", default="10,30,50")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--stops", default="1:2-10", help="RATE_PER_MIN:MIN_S-MAX_S")
    p.add_argument("--modes", default=",".join(MODES), help="a subset of " + ",".join(MODES))
    p.add_argument("--max-time", type=float, default=1500.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--planner", default=DEFAULT_PLANNER, help="best response (default: SIPP)")
    p.add_argument("--csv", default=None)
    p.add_argument("--table", default=None, help="write the markdown tables here")
    p.add_argument("--png", default=None)
    p.add_argument("--from-csv", default=None, help="only tabulate/plot these CSVs (a,b,...)")
    a = p.parse_args(argv)
    try:
        from execution.delays import DelayConfig

        DelayConfig.parse(a.stops)
        if a.planner not in PLANNERS:
            raise ValueError(f"--planner {a.planner!r}: choose from {', '.join(PLANNERS)}")
        sizes = [int(x) for x in a.robots.split(",")]
        modes = a.modes.split(",")
        if not set(modes) <= set(MODES):
            raise ValueError(f"--modes: unknown {sorted(set(modes) - set(MODES))}")
    except ValueError as exc:
        print(f"delay_sweep: {exc}", file=sys.stderr)
        return 2
    jobs = [  # seed by seed: a sweep cut short still covers every site and size
        (e, n, s, m, a.stops, a.max_time, a.planner)
        for s in range(a.first_seed, a.first_seed + a.seeds)
        for e in a.envs.split(",")
        for n in sizes
        for m in modes
    ]
    rows: list[dict[str, Any]] = []
    if a.from_csv:
        for path in a.from_csv.split(","):
            with open(path) as f:
                for r in csv.DictReader(f):
                    rows.append(_typed(r))
        jobs = []
    out = open(a.csv, "w", newline="") if a.csv and not a.from_csv else None  # noqa: SIM115
    writer: csv.DictWriter[str] | None = None
    with ProcessPoolExecutor(a.workers) as pool:
        for i, row in enumerate(pool.map(one, jobs), 1):
            rows.append(row)
            if out is not None:  # row by row: a long sweep cut short keeps what it ran
                if writer is None:
                    writer = csv.DictWriter(out, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
                out.flush()
            print(
                f"[{i}/{len(jobs)}] {row['env']} {row['robots']} seed {row['seed']} "
                f"{row['mode']}: {row['done']}/{row['tasks']} tasks, {row['collisions']} "
                f"collisions, {row['deadlocks']} deadlocks, {row['wall_s']:.1f} s",
                flush=True,
            )
    if out is not None:
        out.close()
    cost, data = cost_table(rows)
    text = table(rows) + "\n" + cost
    print(text)
    if a.table:
        with open(a.table, "w") as f:
            f.write(text)
    if a.png:
        plot(data, a.png, f"Cost of delays (stops {a.stops} per robot-minute of motion)")
        print(f"wrote {a.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
