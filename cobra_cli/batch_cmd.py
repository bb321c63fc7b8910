"""``cobra batch`` (one batch problem) and ``cobra bench batch`` (a sweep, with a figure)."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from batch.methods import BatchError, KpmParams
from cobra_cli.common import UserError
from planner.envjson import load_environment
from planner.terp import DELTA

_DEFAULT = KpmParams()


def _kpm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--k", type=int, default=_DEFAULT.k, help="kPM penalty rounds")
    p.add_argument("--w0", type=float, default=_DEFAULT.w0, help="kPM first penalty weight")
    p.add_argument("--growth", type=float, default=_DEFAULT.growth, help="weight factor a round")
    p.add_argument("--delta", type=float, default=DELTA, help="time step δ (s)")


def register(sub: Any) -> None:
    """Register ``batch``."""
    p = sub.add_parser("batch", help="coordinate N start-goal pairs at once (PP, kPM, ORCA)")
    p.add_argument("--env", required=True, help="built-in name or .xml/.json path")
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--method", choices=["pp", "kpm", "orca"], default="kpm")
    p.add_argument("--starts", default=None, help="comma-separated start endpoints")
    p.add_argument("--goals", default=None, help="comma-separated goal endpoints")
    _kpm_args(p)
    p.add_argument("--out", required=True, help="result JSON")
    p.set_defaults(func=cmd_batch)


def register_bench(bsub: Any) -> None:
    """Register ``bench batch``."""
    b = bsub.add_parser("batch", help="PP vs kPM vs ORCA over sites and robot counts")
    b.add_argument("--envs", default="warehouse,office", help="comma-separated sites")
    b.add_argument("--robots", default="10,20,30,40")
    b.add_argument("--seeds", type=int, default=5)
    b.add_argument("--methods", default="pp,kpm,orca")
    _kpm_args(b)
    b.add_argument("--out", required=True, help="output folder (runs.json, batch.png)")
    b.set_defaults(func=cmd_bench_batch)


def _names(s: str | None) -> tuple[str, ...] | None:
    return tuple(x.strip() for x in s.split(",") if x.strip()) if s else None


def cmd_batch(args: argparse.Namespace) -> int:
    """Solve one batch problem and write its result."""
    from evaluation.batch_bench import BatchSpec, run_batch

    env = load_environment(args.env)
    spec = BatchSpec(
        args.robots,
        args.seed,
        args.method,
        args.delta,
        KpmParams(args.k, args.w0, args.growth),
        _names(args.starts),
        _names(args.goals),
    )
    try:
        res = run_batch(env, spec)
    except BatchError as exc:
        raise UserError(str(exc)) from None
    Path(args.out).write_text(json.dumps(res))
    exc_ = res["excess"]
    print(
        f"{res['method']}: {'ok' if res['success'] else 'FAILED'}; sum of costs "
        f"{_f(res['sum_of_costs_s'])} s, lower bound {res['lower_bound_s']:.1f} s, excess "
        f"{'-' if exc_ is None else f'{100 * exc_:.1f}%'}; {res['runtime_s']:.2f} s -> {args.out}"
    )
    return 0 if res["success"] else 1


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def cmd_bench_batch(args: argparse.Namespace) -> int:
    """Sweep sites × robot counts × seeds × methods; write runs.json and batch.png."""
    from evaluation.batch_bench import METHODS, BatchSpec, run_batch

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UserError(f"unknown method {bad[0] if bad else args.methods!r}")
    try:
        counts = [int(x) for x in args.robots.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--robots: not a list of integers: {args.robots!r}") from None
    envs = [load_environment(e.strip()) for e in args.envs.split(",") if e.strip()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kpm = KpmParams(args.k, args.w0, args.growth)
    jobs = [
        (e, n, s, m)
        for e in envs
        for n in counts
        for s in range(1, args.seeds + 1)
        for m in methods
    ]
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for i, (env, n, seed, m) in enumerate(jobs, 1):
        try:
            r = run_batch(env, BatchSpec(n, seed, m, args.delta, kpm))
        except BatchError as exc:
            raise UserError(str(exc)) from None
        r.pop("trajectories", None)
        rows.append(r)
        sys.stderr.write(
            f"\r{i}/{len(jobs)} {env.name} n={n} seed={seed} {m}: "
            f"{'ok' if r['success'] else 'FAIL'} {r['runtime_s']:.1f} s "
            f"(elapsed {time.perf_counter() - t0:.0f} s)   "
        )
        sys.stderr.flush()
    sys.stderr.write("\n")
    groups = group_batch(rows)
    (out / "runs.json").write_text(
        json.dumps({"params": vars(args) | {"func": None}, "runs": rows})
    )
    (out / "summary.json").write_text(json.dumps(groups, indent=1))
    plot_batch(groups, out / "batch.png")
    print("| site | robots | method | success | excess over LB (mean) | runtime s (median) |")
    print("|---|---|---|---|---|---|")
    for g in groups:
        ex = g["mean_excess"]
        print(
            f"| {g['env']} | {g['robots']} | {g['method']} | {g['successes']}/{g['runs']} "
            f"| {'-' if ex is None else f'{100 * ex:.1f}%'} | {g['median_runtime_s']:.2f} |"
        )
    return 0


def group_batch(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One group per (site, robots, method). The mean excess is over the seeds where every
    method in the sweep succeeded (like for like); ``mean_excess_own`` over its own."""
    by: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["env"], r["robots"], r["method"]), []).append(r)
    all_ok: dict[tuple[str, int, int], bool] = {}
    for r in rows:
        k = (r["env"], r["robots"], r["seed"])
        all_ok[k] = all_ok.get(k, True) and bool(r["success"])
    out = []
    for (env, n, m), rs in sorted(by.items()):
        common = [r["excess"] for r in rs if all_ok[(env, n, r["seed"])]]
        own = [r["excess"] for r in rs if r["success"]]
        out.append(
            {
                "env": env,
                "robots": n,
                "method": m,
                "runs": len(rs),
                "successes": sum(1 for r in rs if r["success"]),
                "mean_excess": statistics.fmean(common) if common else None,
                "mean_excess_own": statistics.fmean(own) if own else None,
                "median_runtime_s": statistics.median(r["runtime_s"] for r in rs),
            }
        )
    return out


def plot_batch(groups: list[dict[str, Any]], path: Path) -> None:
    """Success rate, excess over the lower bound and runtime per method and robot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({g["env"] for g in groups})
    fig, axes = plt.subplots(len(envs), 3, figsize=(13, 3.4 * len(envs)), squeeze=False)
    for row, env in zip(axes, envs, strict=True):
        for m in sorted({g["method"] for g in groups}):
            gs = sorted(
                (g for g in groups if g["env"] == env and g["method"] == m),
                key=lambda g: g["robots"],
            )
            xs = [g["robots"] for g in gs]
            row[0].plot(xs, [100 * g["successes"] / g["runs"] for g in gs], "o-", label=m)
            ex = [(g["robots"], 100 * g["mean_excess"]) for g in gs if g["mean_excess"] is not None]
            if ex:
                row[1].plot(*zip(*ex, strict=True), "o-", label=m)
            row[2].plot(xs, [g["median_runtime_s"] for g in gs], "o-", label=m)
        row[0].set_ylabel(f"{env}\nsuccess %")
        row[0].set_ylim(-5, 105)
        row[1].set_ylabel("sum of costs over lower bound, %")
        row[2].set_ylabel("runtime s (median)")
        row[2].set_yscale("log")
        for ax in row:
            ax.set_xlabel("robots")
            ax.grid(alpha=0.3)
        row[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
