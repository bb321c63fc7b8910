"""``cobra bench``: the planners on realistic tokens (``planner``), one token handover
over Zenoh (``handover``), the token's throughput with and without speculative planning
(``throughput``), the fault-schedule search (``schedules``), the COBRA-vs-ORCA
sweep with its ``table`` and ``plot``; ``cobra bench batch`` is in :mod:`cobra_cli.batch_cmd`.
The benches themselves live in :mod:`evaluation` and :mod:`memnet.schedules`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

from cobra_cli.common import UserError
from planner.envjson import default_delta, load_environment
from planner.planners import DEFAULT_PLANNER


def register(sub: Any) -> None:
    """Register the ``bench`` subcommands."""
    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench_command", required=True)
    p = bsub.add_parser("planner", help="time best responses (SIPP, TERP) on realistic tokens")
    p.add_argument(
        "--env",
        required=True,
        help="built-in name, .xml/.json path or site file (FILE#key=value,...: ENVIRONMENTS.md)",
    )
    p.add_argument("--robots", default="10,30,50", help="comma-separated robot counts")
    p.add_argument("--samples", type=int, default=100, help="timed plans per robot count")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--delta",
        type=float,
        default=None,
        help="time step δ in s (default: the site's, see planner.envjson.default_delta)",
    )
    p.add_argument("--radius", type=float, default=None, help="body radius in m")
    p.add_argument("--planner", default="terp,sipp", help="comma-separated: terp, terp-ref, sipp")
    p.add_argument("--json", dest="json_out", default=None, help="write results as JSON here")
    p.set_defaults(func=cmd_planner)

    register_throughput(bsub)

    h = bsub.add_parser("handover", help="token handover between two processes over Zenoh")
    h.add_argument("--robots", type=int, default=50, help="trajectories in Φ")
    h.add_argument("--knots", type=int, default=60, help="knots per trajectory")
    h.add_argument("--samples", type=int, default=300)
    h.add_argument(
        "--port", type=int, default=0, help="port of the router it starts (0: any free port)"
    )
    h.add_argument(
        "--gap-ms",
        type=float,
        default=0.0,
        help="idle time between handovers (in a fleet a plan lies between two: try 50)",
    )
    h.add_argument(
        "--secure",
        action="store_true",
        help="over mutual TLS with access control (a fresh fleet CA in a temporary folder)",
    )
    h.add_argument(
        "--acceptors",
        type=int,
        default=5,
        help="also time bare commit rounds to this many acceptor processes (0: none)",
    )
    h.add_argument("--quorum", type=int, default=3, help="acceptors asked per round")
    h.set_defaults(func=cmd_handover)

    sc = bsub.add_parser(
        "schedules", help="fault-schedule search over whole robots on the in-memory network"
    )
    sc.add_argument("--random", type=int, default=1000, help="random schedules to run")
    sc.add_argument("--seed", type=int, default=0, help="seed of the random schedules")
    sc.add_argument(
        "--exhaustive", action="store_true", help="also every step fault of the small run"
    )
    sc.add_argument(
        "--storage",
        default=None,
        help="instead of the random schedules: --random schedules of each storage case "
        "(powercut, lostdisk, sitecut, torn, or all; comma-separated)",
    )
    sc.add_argument(
        "--nosync",
        action="store_true",
        help="with --storage: the storage as before issue 25 (unsynced, nothing detected)",
    )
    sc.add_argument("--workers", type=int, default=1, help="processes")
    sc.add_argument(
        "--edge",
        action="append",
        default=None,
        metavar="KIND",
        help="also N schedules of a membership or slow-member fault (repeatable; 'all'): "
        "slow-acceptor, late-answers, slow-link, dying-link, remove-running, die-in-verdict, "
        "holder-roster-kill, lost-handover-restart; stalls are counted and fail the run too",
    )
    sc.add_argument("--edge-runs", type=int, default=40, help="schedules per --edge kind")
    sc.add_argument("--json", dest="json_out", default=None, help="write the summary here")
    sc.set_defaults(func=cmd_schedules)

    w = bsub.add_parser("sweep", help="the COBRA-vs-ORCA evaluation over robot counts and seeds")
    w.add_argument(
        "--env",
        required=True,
        help="built-in name, .xml/.json path or site file (FILE#key=value,...: ENVIRONMENTS.md)",
    )
    w.add_argument(
        "--instances",
        default=None,
        help="ICAPS instance JSON: robots start where the original instances put them",
    )
    w.add_argument("--robots", default="1,5,10,15,20,30,40,50")
    w.add_argument("--seeds", type=int, default=10, help="seeds 1..N per robot count")
    w.add_argument("--methods", default="cobra,orca", help="cobra, cobra-adaptive, orca")
    w.add_argument(
        "--planner",
        default=DEFAULT_PLANNER,
        help=f"COBRA's planner(s), comma-separated: terp, terp-ref, sipp ({DEFAULT_PLANNER})",
    )
    w.add_argument(
        "--delta",
        type=float,
        default=None,
        help="time step δ in s (default: the instance file's, else the site's)",
    )
    w.add_argument(
        "--planning-cost",
        choices=["measured", "zero"],
        default="measured",
        help="charge measured planning time to the virtual clock, or none",
    )
    network_args(w)
    from evaluation.sweep import RunSpec

    w.add_argument(
        "--orca-async",
        action=argparse.BooleanOptionalAction,
        default=RunSpec.orca_async,
        help="ORCA: emulate the original's one thread per robot (jittered dt, stale "
        "neighbours; the default); --no-orca-async: all robots step together every 100 ms",
    )
    w.add_argument(
        "--orca-visibility",
        choices=["rvo", "java"],
        default="rvo",
        help="ORCA guidance visibility: RVO2's exact capsule, or the Java's buffered polygons",
    )
    w.add_argument("--reference", default=None, help="reference results CSV to overlay")
    w.add_argument("--out", required=True, help="output folder")
    w.add_argument("--jobs", type=int, default=2)
    w.set_defaults(func=cmd_sweep)

    from cobra_cli import batch_cmd

    batch_cmd.register_bench(bsub)

    t = bsub.add_parser("table", help="markdown table from sweep summaries (+ the reference)")
    t.add_argument("summaries", nargs="+", help="summary.json files of sweeps")
    t.add_argument("--reference", default=None, help="reference results CSV")
    t.set_defaults(func=cmd_table)

    g = bsub.add_parser("plot", help="the evaluation figure from sweep summaries")
    g.add_argument("summaries", nargs="+", help="summary.json files of sweeps")
    g.add_argument("--reference", default=None, help="reference results CSV to overlay")
    g.add_argument("--title", default="")
    g.add_argument("--out", required=True, help="output PNG")
    g.set_defaults(func=cmd_plot)


def network_args(p: argparse.ArgumentParser) -> None:
    """``--network`` and ``--faults`` (shared by ``cobra sim`` and ``cobra bench sweep``)."""
    p.add_argument(
        "--network",
        choices=["local", "memnet"],
        default="local",
        help="local: one in-process FIFO token (fastest); memnet: every robot runs its own "
        "token protocol (the deployed RobotNode) over an in-memory network",
    )
    p.add_argument(
        "--faults",
        default="",
        help="with --network memnet, what goes wrong, per robot and minute: kill:R[/RESTART_S], "
        "freeze:R[/S], blip:S[@R], split:S[@R], loss:P, dup:P, reorder:P, delay:A-Bms; "
        "cancel:P[/S] (the operator cancels each task with probability P, within S s); "
        "powercut:R[/S], lostdisk:R[/S], torn:R[/S], sitecut:R[/S] (power cuts: the body "
        "halts; a lost disk, a torn write, every robot at once), nosync (storage as before "
        "issue 25) (e.g. kill:0.05,blip:1.5s)",
    )


def check_network(args: argparse.Namespace) -> None:
    """One-line errors for ``--network``/``--faults``."""
    from memnet.netsim import FaultError, Faults

    if args.faults and args.network != "memnet":
        raise UserError("--faults needs --network memnet")
    try:
        Faults.parse(args.faults)
    except FaultError as exc:
        raise UserError(f"--faults: {exc}") from None


def _counts(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--robots takes comma-separated whole numbers, got {text!r}") from None
    if not out or min(out) < 1:
        raise UserError(f"--robots needs positive counts, got {text!r}")
    return out


def _planners(text: str) -> list[str]:
    from planner.planners import PLANNERS

    out = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in out if x not in PLANNERS]
    if bad or not out:
        raise UserError(f"--planner: choose from {', '.join(PLANNERS)}, got {text!r}")
    return out


def _bar(done: int, total: int, label: str) -> None:
    if not sys.stderr.isatty() and done != total and done % 25:
        return
    width = 30
    fill = int(width * done / total)
    end = "\n" if done == total else ""
    sys.stderr.write(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {done}/{total}{end}")
    sys.stderr.flush()


def cmd_schedules(args: argparse.Namespace) -> int:
    """Search fault schedules; exit 1 if any is unsafe."""
    from itertools import chain

    from memnet import schedules as sch

    if args.random < 0 or args.workers < 1:
        raise UserError("need --random >= 0 and --workers >= 1")
    parts = [sch.random_schedules(args.random, args.seed)]
    if args.storage:
        cases = sch.STORAGE_CASES if args.storage == "all" else args.storage.split(",")
        bad = [c for c in cases if c not in sch.STORAGE_CASES]
        if bad:
            raise UserError(
                f"--storage {bad[0]!r}: choose from {', '.join(sch.STORAGE_CASES)}, all"
            )
        parts = [sch.storage_schedules(args.random, c, args.seed, args.nosync) for c in cases]
    if args.exhaustive:
        parts.insert(0, sch.exhaustive_schedules())
    kinds = [k for e in args.edge or () for k in (sch.EDGES if e == "all" else (e,))]
    for kind in kinds:
        if kind not in sch.EDGES:
            raise UserError(f"--edge {kind!r}: one of {', '.join(sch.EDGES)} or all")
        parts.append(sch.edge_schedules(kind, args.edge_runs, args.seed or 25))
    t0 = time.perf_counter()

    def progress(t: sch.Tally) -> None:
        print(f"  {t.runs} schedules, {len(t.findings)} unsafe, "
              f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)  # fmt: skip

    tally = sch.search(chain(*parts), progress, every=500, workers=args.workers)
    out: dict[str, Any] = {**sch.summary(tally), "wall_s": round(time.perf_counter() - t0, 1)}
    print(
        f"{out['schedules']} schedules, {out['unsafe']} unsafe; faults: {out['kills']} kills, "
        f"{out['freezes']} freezes, {out['blips']} blips, {out['splits']} splits, "
        f"{out['roster_changes']} roster changes, {out['powercuts']} power cuts "
        f"({out['interlocks']} interlocks, {out['halt_contact_runs']} runs with a contact "
        f"against a halted body); {out['elections']} elections; tasks "
        f"{out['tasks_done']}/{out['tasks']} done; {out['wall_s']} s"
    )
    for line in out["first_findings"]:
        print(f"  unsafe: {line}")
    if kinds:
        print(
            f"edge schedules: {out['stalls']} stalled, {out['removed_grants']} served a "
            f"removed robot ({out['removed_departures']} it departed)"
        )
        for line in out["first_stuck"]:
            print(f"  stuck: {line}")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(out, indent=2))
    return 1 if out["unsafe"] or (kinds and out["first_stuck"]) else 0


def cmd_handover(args: argparse.Namespace) -> int:
    """Time token handovers between two idle processes (the floor under the fleet's)."""
    import asyncio

    from evaluation.handover_bench import bench

    if args.robots < 1 or args.knots < 1 or args.samples < 10 or not 0 <= args.gap_ms <= 10000:
        raise UserError("need --robots >= 1, --knots >= 1, --samples >= 10, 0 <= --gap-ms <= 10000")
    if not 0 <= args.acceptors <= 15 or (args.acceptors and not 1 <= args.quorum <= args.acceptors):
        raise UserError("need 0 <= --acceptors <= 15 and 1 <= --quorum <= --acceptors")
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="cobra-bench-") as tmp:
        certs = Path(tmp) / "certs" if args.secure else None
        out = asyncio.run(
            bench(
                args.robots,
                args.knots,
                args.samples,
                args.port,
                args.gap_ms / 1000,
                certs,
                args.acceptors,
                args.quorum,
            )
        )
    r = out["handover"]
    print(
        ("over TLS: " if args.secure else "")
        + f"handover, Φ of {args.robots} x {args.knots} knots ({r['bytes'] / 1024:.0f} KiB): "
        f"send -> ack p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms; "
        f"encode {r['encode_ms']:.3f} ms, decode {r['decode_ms']:.3f} ms "
        f"({args.samples} handovers, {args.gap_ms:g} ms apart)"
    )
    if "round" in out:
        c = out["round"]
        print(
            f"bare commit round: one Accept ({c['bytes'] / 1024:.0f} KiB) to {args.quorum} of "
            f"{args.acceptors} acceptors that do nothing, until all answer: "
            f"p50 {c['p50_ms']:.2f} ms, p99 {c['p99_ms']:.2f} ms ({args.samples} rounds)"
        )
    return 0


def cmd_planner(args: argparse.Namespace) -> int:
    """Run the planner benchmark and print/write the figures."""
    from evaluation.planner_bench import bench_planner

    counts = _counts(args.robots)
    planners = _planners(args.planner)
    if args.samples < 1:
        raise UserError("--samples must be at least 1")
    env = load_environment(args.env, radius=args.radius)
    delta = args.delta if args.delta is not None else default_delta(args.env)
    for n in counts:
        if n > len(env.endpoints):
            raise UserError(f"{n} robots need {n} endpoints; {env.name} has {len(env.endpoints)}")
    results = []
    print(
        f"env {env.name}: {env.roadmap.n_vertices} vertices, {env.roadmap.n_edges} edges, "
        f"{len(env.endpoints)} endpoints, r={env.robot.radius:g} m, δ={delta:g} s"
    )
    print(
        f"{'planner':>7} {'robots':>6} {'plans':>6} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8} "
        f"{'mean ms':>8} {'expanded':>9} {'fail':>5} {'coll':>5}"
    )
    t_all = time.perf_counter()
    for n in counts:
        for name in planners:
            r = bench_planner(
                env,
                n,
                samples=args.samples,
                seed=args.seed,
                delta=delta,
                progress=partial(_bar, label=f"{name} {n} robots"),
                planner=name,
                compare="terp" if name == "sipp" and "terp" in planners else None,
            )
            results.append((name, r))
            print(
                f"{name:>7} {r.robots:>6} {r.plans:>6} {r.p50_ms:>8.1f} {r.p95_ms:>8.1f} "
                f"{r.max_ms:>8.1f} {r.mean_ms:>8.1f} {r.expanded_p50:>9.0f} {r.failures:>5} "
                f"{r.collisions:>5}"
            )
            if r.compared:
                print(
                    f"{'':>7} sipp arrives no later than terp on the same Φ in {r.no_later}/"
                    f"{r.compared} plans ({100 * r.no_later / r.compared:.1f}%), "
                    f"mean {r.mean_gain_s:.2f} s earlier"
                )
    out = {
        "env": env.name,
        "source": env.source,
        "delta": delta,
        "radius": env.robot.radius,
        "seed": args.seed,
        "wall_s": round(time.perf_counter() - t_all, 2),
        "results": [{"planner": name} | r.to_dict() for name, r in results],
    }
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json_out}")
    bad = sum(r.collisions for _, r in results)
    if bad:
        print(
            f"cobra: error: {bad} planned trajectories collide under the exact check",
            file=sys.stderr,
        )
        return 1
    return 0


METHODS = {"cobra", "cobra-adaptive", "orca"}


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run the evaluation sweep and write CSV, JSON and plots."""
    from evaluation.sweep import RunSpec, sweep
    from planner.icaps import load_instances
    from viz.plots import plot_evaluation, plot_run_summary

    counts = _counts(args.robots)
    planners = _planners(args.planner)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UserError(
            f"unknown method {bad[0] if bad else args.methods!r}; "
            f"choose from {', '.join(sorted(METHODS))}"
        )
    if args.seeds < 1 or args.jobs < 1:
        raise UserError("--seeds and --jobs must be at least 1")
    check_network(args)
    env = load_environment(args.env)
    for n in counts:
        if n >= len(env.endpoints):  # the task stream needs a free endpoint to send to
            raise UserError(
                f"{n} robots need {n + 1} endpoints; {env.name} has {len(env.endpoints)}"
            )
    delta = args.delta
    if args.instances:
        insts = load_instances(args.instances)
        if delta is None:
            delta = insts[0].timestep
    if delta is None:
        delta = default_delta(args.env)
    if args.reference and not Path(args.reference).is_file():
        raise UserError(f"{args.reference}: no such reference CSV")
    specs = [
        RunSpec(
            args.env,
            m,
            n,
            s,
            delta,
            args.instances,
            args.planning_cost,
            planner=pl,
            network=args.network,
            faults=args.faults,
            orca_async=args.orca_async,
            orca_visibility=args.orca_visibility,
        )  # fmt: skip
        for m in methods
        for pl in (planners if m != "orca" else ["terp"])
        for n in counts
        for s in range(1, args.seeds + 1)
    ]
    out = Path(args.out)
    print(f"{len(specs)} runs on {env.name} (δ={delta:g} s) with {args.jobs} jobs -> {out}/")
    t0 = time.perf_counter()

    def progress(i: int, total: int, run: dict[str, Any]) -> None:
        s = run["summary"]
        width = 30
        fill = int(width * i / total)
        eta = (time.perf_counter() - t0) / i * (total - i)
        sys.stderr.write(
            f"\r[{'#' * fill}{'.' * (width - fill)}] {i}/{total} "
            f"{s['method']:>14} n={s['robots']:<3} seed={s['seed']:<3} "
            f"{'ok ' if s['success'] else 'FAIL'} eta {eta:5.0f} s"
        )
        if i == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    summary = sweep(specs, out, jobs=args.jobs, progress=progress)
    plot_evaluation(
        summary["groups"],
        out / "evaluation.png",
        args.reference,
        title=f"{env.name}: {args.seeds} seeds per robot count",
    )
    tasks = []
    with open(out / "tasks.csv") as f:
        import csv

        for row in csv.DictReader(f, delimiter=";"):
            if row["method"].startswith("cobra"):
                tasks.append(
                    {
                        k: (None if v in ("", None) else float(v) if k in _NUM else v)
                        for k, v in row.items()
                    }
                )
    if tasks:
        plot_run_summary(tasks, out / "tasks.png", title=f"{env.name}: COBRA tasks")
    print(
        f"{'method':>14} {'planner':>7} {'robots':>6} {'success':>8} {'touch s':>8} "
        f"{'rest s':>7} {'total s':>8} {'plan ms':>8} {'p95 ms':>7} {'wait ms':>8} {'coll':>5}"
    )
    for g in summary["groups"]:
        print(
            f"{g['method']:>14} {g.get('planner', 'terp'):>7} {g['robots']:>6} "
            f"{100 * g['success_rate']:>7.0f}% {_f(g.get('mean_touch_prolongation_s')):>8} "
            f"{_f(g['mean_travel_prolongation_s']):>7} {_f(g['mean_total_prolongation_s']):>8} "
            f"{_f(g['mean_plan_ms']):>8} {_f(g['p95_plan_ms']):>7} "
            f"{_f(g['mean_token_wait_ms']):>8} {g['collisions']:>5}"
        )
    print(f"wall {summary['wall_s']} s; wrote runs.csv, tasks.csv, summary.json, evaluation.png")
    return 1 if any(g["collisions"] for g in summary["groups"]) else 0


_NUM = {
    "issued",
    "token_wait",
    "plan_ms",
    "window",
    "departure",
    "arrival",
    "t0",
    "travel_prolongation",
    "touch_prolongation",
    "total_prolongation",
}


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _groups(paths: list[str]) -> list[dict[str, Any]]:
    groups: list[dict[str, Any]] = []
    for p in paths:
        try:
            groups += json.loads(Path(p).read_text())["groups"]
        except (OSError, ValueError, KeyError) as exc:
            raise UserError(f"{p}: not a sweep summary ({exc})") from None
    return groups


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw the evaluation figure from one or more sweep summaries."""
    from viz.plots import plot_evaluation

    if args.reference and not Path(args.reference).is_file():
        raise UserError(f"{args.reference}: no such reference CSV")
    plot_evaluation(_groups(args.summaries), args.out, args.reference, title=args.title)
    print(f"wrote {args.out}")
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    """Print a markdown table: ours per method and robot count, beside the reference."""
    from viz.plots import read_reference

    groups = _groups(args.summaries)
    ref = read_reference(args.reference) if args.reference else {}
    head = (
        "| method | planner | robots | runs | success | first touch s (sd) | at rest s (sd) "
        "| total prolong. s | plan ms p50 / p95 / max | token wait ms |"
    )
    if ref:
        head += (
            " ref. success | ref. first touch s (avgProlongT) | ref. at rest s (avgProlongR) "
            "| ref. plan ms | ref. wait ms |"
        )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for g in sorted(groups, key=lambda g: (g["method"], g.get("planner", ""), g["robots"])):
        row = (
            f"| {g['method']} | {g.get('planner', 'terp')} | {g['robots']} | {g['runs']} "
            f"| {100 * g['success_rate']:.0f}% "
            f"| {_f(g.get('mean_touch_prolongation_s'))} ({_f(g.get('sd_touch_prolongation_s'))}) "
            f"| {_f(g['mean_travel_prolongation_s'])} ({_f(g['sd_travel_prolongation_s'])}) "
            f"| {_f(g['mean_total_prolongation_s'])} "
            f"| {_f(g.get('p50_plan_ms'))} / {_f(g['p95_plan_ms'])} / {_f(g.get('max_plan_ms'))} "
            f"| {_f(g['mean_token_wait_ms'])} |"
        )
        if ref:
            r = ref.get(g["method"], {}).get(g["robots"])
            if r is None:
                row += " - | - | - | - | - |"
            else:
                row += (
                    f" {100 * r['success_rate']:.0f}% | {r['prolong_s']:.2f} "
                    f"({r['prolong_sd_s']:.2f}) | {r['rest_s']:.2f} ({r['rest_sd_s']:.2f}) "
                    f"| {r['plan_ms']:.0f} | {r['wait_ms']:.0f} |"
                )
        print(row)
    return 0


# ---------------------------------------------------------------- throughput (issue 27)
def register_throughput(bsub: Any) -> None:
    """Register ``bench throughput``."""
    t = bsub.add_parser(
        "throughput",
        help="the token's throughput over the in-memory network, plan-on-grant vs speculative",
    )
    t.add_argument(
        "--env",
        required=True,
        help="built-in name, .xml/.json path or site file (FILE#key=value,...: ENVIRONMENTS.md)",
    )
    t.add_argument("--robots", default="400,1000", help="comma-separated robot counts")
    t.add_argument("--speculative", default="off,on", help="comma-separated: off, on")
    t.add_argument("--seed", type=int, default=1)
    t.add_argument("--tasks", type=int, default=1, help="tasks per robot (the next on arrival)")
    t.add_argument(
        "--first-delay",
        type=float,
        default=5.0,
        help="first tasks within this many s after --settle (short: a burst that saturates "
        "the token; long: a steady stream)",
    )
    t.add_argument(
        "--settle",
        type=float,
        default=None,
        help="no task before this virtual time: the robots join first (default 1 s + 0.05 s/robot)",
    )
    t.add_argument(
        "--warmup", type=float, default=0.1, help="fraction of planned tasks before the window"
    )
    t.add_argument("--tail", type=float, default=0.1, help="fraction after the window")
    t.add_argument("--planner", default=DEFAULT_PLANNER, help="sipp, terp or terp-ref")
    t.add_argument("--max-time", type=float, default=3600.0, help="virtual time limit (s)")
    t.add_argument(
        "--measure-every",
        type=int,
        default=2,
        help="compare every Nth valid speculative plan with a fresh one (0: never)",
    )
    t.add_argument(
        "--request-repeat",
        type=float,
        default=10.0,
        help="a waiting robot's request period (s; the protocol's default 1 s costs the "
        "simulation N x N messages a second, no virtual time)",
    )
    t.add_argument("--wire", action="store_true", help="encode every message (msgpack)")
    t.add_argument("--jobs", type=int, default=1, help="rows run at once (one process each)")
    t.add_argument("--json", dest="json_out", default=None, help="write {results: [rows]} here")
    t.set_defaults(func=cmd_throughput)


def _switches(text: str) -> list[bool]:
    out = [x.strip() for x in text.split(",") if x.strip()]
    if not out or any(x not in ("off", "on") for x in out):
        raise UserError(f"--speculative takes off and/or on, comma-separated, got {text!r}")
    return [x == "on" for x in out]


def cmd_throughput(args: argparse.Namespace) -> int:
    """Rows of :func:`evaluation.throughput_bench.run_row`, each in its own process."""
    from evaluation.throughput_bench import RowConfig, run_isolated
    from planner.environment import EnvError

    robots = _counts(args.robots)
    specs = _switches(args.speculative)
    planner = _planners(args.planner)
    if len(planner) != 1:
        raise UserError("--planner takes one planner")
    if args.settle is not None and args.settle < 0:
        raise UserError("--settle must be >= 0")
    if args.jobs < 1:
        raise UserError("--jobs must be >= 1")
    if not 0 < args.request_repeat <= 600:
        raise UserError("--request-repeat must be in (0, 600] s")
    if args.tasks < 1 or args.first_delay < 0 or args.max_time <= 0 or args.measure_every < 0:
        raise UserError(
            "need --tasks >= 1, --first-delay >= 0, --max-time > 0, --measure-every >= 0"
        )
    if not (0 <= args.warmup < 1 and 0 <= args.tail < 1 and args.warmup + args.tail < 1):
        raise UserError("--warmup and --tail are fractions in [0, 1) that add up to less than 1")
    try:
        env = load_environment(args.env)
    except (EnvError, OSError, ValueError) as exc:
        raise UserError(f"--env: {exc}") from None
    too_many = [n for n in robots if n >= len(env.endpoints)]
    if too_many:
        raise UserError(f"--robots must be below {len(env.endpoints)} for {env.name}")
    cfgs = [
        RowConfig(
            robots=n,
            speculative=spec,
            seed=args.seed,
            tasks=args.tasks,
            first_delay=args.first_delay,
            settle=args.settle,
            warmup=args.warmup,
            tail=args.tail,
            planner=planner[0],
            wire=args.wire,
            max_time=args.max_time,
            measure_every=args.measure_every,
            request_repeat=args.request_repeat,
        )  # fmt: skip
        for n in robots
        for spec in specs
    ]
    rows: list[dict[str, Any]] = []

    def label(cfg: RowConfig) -> str:
        return f"{cfg.robots} robots, speculative {'on' if cfg.speculative else 'off'}"

    def done(row: dict[str, Any]) -> None:
        if "error" in row:
            print(f"a run failed: {row['error']}", file=sys.stderr, flush=True)
            return
        rows.append(row)
        name = f"{row['robots']} robots, speculative {'on' if row['speculative'] else 'off'}"
        print(
            f"{name}: {row['tasks_per_s']} tasks/s, busy {row['token_busy']}, wait p50 "
            f"{row['token_wait_p50_s']} s p95 {row['token_wait_p95_s']} s, plan p95 "
            f"{row['plan_p95_ms']} ms, commit p50 {row['commit_p50_ms']} ms, replans "
            f"{row['replans']}, collisions {row['collisions']}, done "
            f"{row['tasks_done']}/{row['tasks_issued']}, rss {row['peak_rss_mb']} MB, "
            f"wall {row['wall_s']} s",
            flush=True,
        )
        if args.json_out:  # after every row: a long run keeps what it has
            Path(args.json_out).write_text(json.dumps({"results": rows}, indent=1) + "\n")

    out = run_isolated(env, cfgs, lambda c: partial(_bar, label=label(c)), args.jobs, done)
    if args.json_out:  # with --jobs > 1 rows came as they finished: in the asked order now
        good = [r for r in out if "error" not in r]
        Path(args.json_out).write_text(json.dumps({"results": good}, indent=1) + "\n")
    bad = [r["error"] for r in out if "error" in r]
    if bad:
        raise UserError(f"{len(bad)} of {len(out)} runs failed: {bad[0]}")
    return 0
