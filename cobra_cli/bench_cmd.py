"""``cobra bench planner``: time TERP on realistic tokens."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from cobra_cli.main import UserError
from planner.envjson import load_environment


def register(sub: Any) -> None:
    """Register the ``bench`` subcommands."""
    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench_command", required=True)
    p = bsub.add_parser("planner", help="time TERP best responses on realistic tokens")
    p.add_argument("--env", required=True, help="built-in name or .xml/.json path")
    p.add_argument("--robots", default="10,30,50", help="comma-separated robot counts")
    p.add_argument("--samples", type=int, default=100, help="timed plans per robot count")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--delta",
        type=float,
        default=None,
        help="time step δ in s (default 0.65; 0.54 for the ICAPS files)",
    )
    p.add_argument("--radius", type=float, default=None, help="body radius in m")
    p.add_argument("--json", dest="json_out", default=None, help="write results as JSON here")
    p.set_defaults(func=cmd_planner)


def _counts(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--robots takes comma-separated whole numbers, got {text!r}") from None
    if not out or min(out) < 1:
        raise UserError(f"--robots needs positive counts, got {text!r}")
    return out


def _bar(done: int, total: int, label: str) -> None:
    if not sys.stderr.isatty() and done != total and done % 25:
        return
    width = 30
    fill = int(width * done / total)
    end = "\n" if done == total else ""
    sys.stderr.write(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {done}/{total}{end}")
    sys.stderr.flush()


def cmd_planner(args: argparse.Namespace) -> int:
    """Run the planner benchmark and print/write the figures."""
    from planner.bench import bench_planner

    counts = _counts(args.robots)
    if args.samples < 1:
        raise UserError("--samples must be at least 1")
    env = load_environment(args.env, radius=args.radius)
    delta = (
        args.delta
        if args.delta is not None
        else (0.54 if args.env.lower().endswith(".xml") else 0.65)
    )
    for n in counts:
        if n > len(env.endpoints):
            raise UserError(f"{n} robots need {n} endpoints; {env.name} has {len(env.endpoints)}")
    results = []
    print(
        f"env {env.name}: {env.roadmap.n_vertices} vertices, {env.roadmap.n_edges} edges, "
        f"{len(env.endpoints)} endpoints, r={env.robot.radius:g} m, δ={delta:g} s"
    )
    print(
        f"{'robots':>6} {'plans':>6} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8} "
        f"{'mean ms':>8} {'expanded':>9} {'fail':>5} {'coll':>5}"
    )
    t_all = time.perf_counter()
    for n in counts:
        r = bench_planner(
            env,
            n,
            samples=args.samples,
            seed=args.seed,
            delta=delta,
            progress=lambda d, t, n=n: _bar(d, t, f"{n} robots"),
        )
        results.append(r)
        print(
            f"{r.robots:>6} {r.plans:>6} {r.p50_ms:>8.1f} {r.p95_ms:>8.1f} {r.max_ms:>8.1f} "
            f"{r.mean_ms:>8.1f} {r.expanded_p50:>9.0f} {r.failures:>5} {r.collisions:>5}"
        )
    out = {
        "env": env.name,
        "source": env.source,
        "delta": delta,
        "radius": env.robot.radius,
        "seed": args.seed,
        "wall_s": round(time.perf_counter() - t_all, 2),
        "results": [r.to_dict() for r in results],
    }
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json_out}")
    bad = sum(r.collisions for r in results)
    if bad:
        print(
            f"cobra: error: {bad} planned trajectories collide under the exact check",
            file=sys.stderr,
        )
        return 1
    return 0
