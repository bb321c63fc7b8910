"""``cobra sim``: one fast-simulation run, optionally recorded and summarised in a picture."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from cobra_cli.bench_cmd import check_network, network_args
from cobra_cli.common import UserError
from planner.environment import MARGIN, EnvError
from planner.envjson import load_environment
from planner.planners import DEFAULT_PLANNER, PLANNERS, PLANNING_WINDOW
from planner.terp import DELTA
from planner.wellformed import with_checked_margin


def register(sub: Any) -> None:
    """Register ``sim``."""
    p = sub.add_parser("sim", help="one fast simulated COBRA run (record it, summarise it)")
    p.add_argument(
        "--env",
        required=True,
        help="built-in name, .xml/.json path or site file (FILE#key=value,...: ENVIRONMENTS.md)",
    )
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--tasks", type=int, default=4, help="tasks per robot")
    p.add_argument("--adaptive", action="store_true", help="adaptive planning window")
    p.add_argument("--window", type=float, default=PLANNING_WINDOW, help="planning window w (s)")
    p.add_argument("--delta", type=float, default=None, help=f"time step δ (default {DELTA} s)")
    p.add_argument("--planning-cost", choices=["measured", "zero"], default="measured")
    p.add_argument(
        "--planner",
        choices=list(PLANNERS),
        default=DEFAULT_PLANNER,
        help="best response: continuous-time SIPP (default), TERP, or TERP with the 2015 "
        "study's cost",
    )
    p.add_argument("--max-time", type=float, default=600.0, help="stop at this virtual time")
    p.add_argument(
        "--margin",
        type=float,
        default=MARGIN,
        help=f"safety margin (m) added to the robot radius in planning and in the judge "
        f"(default {MARGIN:g})",
    )
    network_args(p)
    p.add_argument(
        "--speculative",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="--network memnet: robots plan their next task while they wait for the token "
        "(default off: they plan once they hold it). The local network's "
        "FIFO token always plans on grant",
    )
    from execution.delays import add_delay_args

    add_delay_args(p, "plan", "the simulation moves bodies (the judge checks what they did)")
    p.add_argument("--record", default=None, help="write a recording here (.cobra)")
    p.add_argument("--summary-png", default=None, help="per-task summary picture (PNG)")
    p.set_defaults(func=cmd_sim)


def cmd_sim(args: argparse.Namespace) -> int:
    """Run, record, summarise; exit 1 on collisions or unfinished tasks."""
    from evaluation.fastsim import run_cobra
    from execution.motion import executed_motion
    from fleet.messages import Alert
    from fleet.recording import Recorder, write_recording
    from planner.collision import check_all
    from planner.trajectory import Trajectory
    from simulator.runs import SimConfig

    try:
        env = with_checked_margin(load_environment(args.env), args.margin)
    except EnvError as exc:
        raise UserError(f"--margin: {exc}") from None
    if not 1 <= args.robots < len(env.endpoints):  # a task needs a free endpoint
        raise UserError(f"--robots must be 1..{len(env.endpoints) - 1} for {env.name}")
    if args.tasks < 0 or args.window < 0 or args.max_time <= 0:
        raise UserError("--tasks and --window must be >= 0 and --max-time positive")
    delta = args.delta if args.delta is not None else DELTA
    if delta <= 0:
        raise UserError("--delta must be positive")
    check_network(args)
    from execution.delays import DelayConfig

    try:
        delays = DelayConfig.parse(args.delay_stops, args.delay_slow, args.delay_stop, args.seed)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if delays.any and args.execution == "plan":
        raise UserError("delays need --execution precedence or timed (plan: bodies on time)")
    if args.speculative and args.network != "memnet":
        raise UserError("--speculative needs --network memnet (the local token plans on grant)")
    if args.execution != "plan" and args.network == "memnet":
        raise UserError("--execution applies to the fast simulation (--network local)")
    meta = {
        "robots": args.robots, "seed": args.seed, "tasks_per_robot": args.tasks,
        "adaptive": args.adaptive, "window": args.window, "delta": delta,
        "planning_cost": args.planning_cost,
    }  # fmt: skip
    if args.margin:
        meta["margin"] = args.margin
    source = "memnet" if args.network == "memnet" else "fastsim"
    recorder = Recorder(args.env, env.name, source, meta)
    cfg = SimConfig(
        robots=args.robots,
        seed=args.seed,
        tasks_per_robot=args.tasks,
        delta=delta,
        window=args.window,
        adaptive=args.adaptive,
        planning_cost=args.planning_cost,
        max_time=args.max_time,
        check_collisions=False,
        record=recorder,
        execution=args.execution,
        delays=delays,
        fail_on_collision=False,
    )
    from planner.planners import make_planner
    from planner.terp import TerpParams

    params = TerpParams(delta=delta, radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner(args.planner, env.roadmap, params, clock=time.monotonic)
    report = None
    if args.network == "memnet":
        from memnet.netsim import Faults, NetSimConfig, run_netsim

        ncfg = NetSimConfig.from_sim(cfg, Faults.parse(args.faults))
        if args.speculative is not None:
            ncfg.speculative = args.speculative
        print(
            f"{args.robots} robots over the in-memory network; faults: {args.faults or 'none'}; "
            f"speculative planning {'on' if ncfg.speculative else 'off'}"
        )
        res, report = run_netsim(env, ncfg, planner)  # type: ignore[arg-type]
    else:
        res = run_cobra(env, cfg, planner)
    # the exact judge, as run_cobra would, but kept as alerts in the recording (its
    # commits begin with every robot's parked start)
    rec = recorder.rec
    executed = res.executed or {
        r: executed_motion(Trajectory(c.knots) for c in rec.commits_of(r)) for r in rec.radii
    }
    collisions = check_all(executed, env.robot.radius)
    for a, b, t, d in collisions:
        recorder.add(Alert(kind="collision", t=t, robots=[a, b], detail=f"distance {d:.3f} m"))
    done = sum(1 for t in res.tasks if t["arrival"] is not None)
    cancelled = sum(1 for t in res.tasks if t.get("cancelled") is not None)
    print(
        f"{res.method} on {env.name}: {args.robots} robots, seed {args.seed}: "
        f"{done}/{len(res.tasks) - cancelled} tasks"
        + (f" ({cancelled} more cancelled)" if cancelled else "")
        + f", makespan {res.makespan:.1f} s, "
        f"{res.handovers} handovers, {len(collisions)} collisions, wall {res.wall_s:.2f} s"
    )
    summ = res.summary()
    travel, total = summ["mean_travel_prolongation_s"], summ["mean_total_prolongation_s"]
    if travel is not None and total is not None:
        print(
            f"mean prolongation: travel {travel:.2f} s, total {total:.2f} s"
            + (
                f" (safety margin {args.margin:g} m, radius {env.robot.radius:g} m)"
                if args.margin
                else ""
            )
        )
    if args.execution != "plan":
        print(
            f"execution by {args.execution}: {res.injected_delay_s:.1f} s of delay injected, "
            f"{res.deadlocks} deadlocks, {res.overlap_edges} overlapping pairs ordered"
        )
    if report is not None:
        print(
            f"faults: {report.kills} kills, {report.freezes} freezes, {report.blips} blips, "
            f"{report.splits} splits; "
            f"{report.elections} elections ({report.regenerations} won), {report.rejected} "
            f"tasks refused and replaced, {report.messages} messages delivered"
            + (
                f"; {report.cancels} cancels sent, {report.cancelled} granted"
                if report.cancels
                else ""
            )
        )
        bad = len(report.stale) + len(report.overlaps)
        print(
            f"checker: {len(report.stale)} departures planned against a Φ that lacked a "
            f"followed trajectory, {len(report.overlaps)} lineages used twice at once, "
            f"{len(report.jumps)} jumps" + ("" if bad or report.jumps else " (all safe)")
        )
        if report.jumps:
            r, t, d = report.jumps[0]
            print(
                f"{len(report.jumps)} trajectories did not start where their robot stood "
                f"(first {r} at t={t:.1f} s, {d:.2f} m off: a stale Φ after a fault)"
            )
    if args.record:
        rec.meta["method"] = res.method
        write_recording(args.record, recorder.finish(0.0))
        size = Path(args.record).stat().st_size
        print(f"wrote {args.record} ({size / 1024:.0f} KiB, {len(rec.commits)} trajectories)")
    if args.summary_png:
        from viz.plots import plot_run_summary

        title = f"{env.name}: {res.method}, {args.robots} robots, seed {args.seed}"
        plot_run_summary(res.tasks, args.summary_png, title=title)
        print(f"wrote {args.summary_png}")
    return 0 if res.success and not collisions else 1
