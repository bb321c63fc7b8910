"""Where delays cost (issue 28): who waits on whom, for how long, in one delayed run.

Runs one configuration of the delay sweep (:mod:`evaluation.delay_sweep`: same modes,
planner, stops) with the executor's wait log (:attr:`execution.executor.Executor.wait_log`)
and breaks the seconds robots stood waiting by precedence down by what the robot they
waited for (the *blocker*) was doing when the wait began, whether it was already inside
the occurrence waited for or still before it (and how much planned time before), the
chain of waits behind it, and how the two paths meet. The totals set the waits against
the injected delay and the extra travel prolongation (prolongation × tasks, less the same
seeds' ``plan`` run when ``--baseline`` is given).

    python -m evaluation.delay_waits --env warehouse --robots 50 --seed 1 --mode precedence
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence

from evaluation.delay_sweep import MODES, SWITCH_EXTEND, setup
from execution.executor import Wait
from planner.planners import DEFAULT_PLANNER


def breakdown(waits: Sequence[Wait], key: Callable[[Wait], str]) -> list[tuple[str, float, int]]:
    """(category, seconds waited, waits) per ``key``, most seconds first."""
    sec: dict[str, float] = defaultdict(float)
    cnt: dict[str, int] = defaultdict(int)
    for w in waits:
        sec[key(w)] += w.t1 - w.t0
        cnt[key(w)] += 1
    return sorted(((k, sec[k], cnt[k]) for k in sec), key=lambda r: -r[1])


def _ahead(w: Wait) -> str:
    if w.inside:
        return "inside it"
    return "before it, " + ("< 3 s" if w.ahead < 3 else "3-10 s" if w.ahead < 10 else ">= 10 s")


KEYS: dict[str, Callable[[Wait], str]] = {
    "blocker was": lambda w: w.state,
    "blocker vs the occurrence waited for (planned time ahead)": _ahead,
    "chain of waits (1: blocker not waiting)": lambda w: str(min(w.depth, 5)),
    "paths": lambda w: w.kind,
    "blocker late when the wait began": lambda w: (
        "< 1 s" if w.late < 1 else "1-5 s" if w.late < 5 else "5-20 s" if w.late < 20 else ">= 20 s"
    ),
}


def report(waits: Sequence[Wait], tasks: int, injected: float, extra: float | None) -> str:
    """Markdown: the totals, then one table per breakdown."""
    total = sum(w.t1 - w.t0 for w in waits)
    lines = [
        f"tasks {tasks}; injected delay {injected:.0f} s; waits by precedence {len(waits)}, "
        f"{total:.0f} s ({total / max(injected, 1e-9):.2f} per injected s)"
        + (f"; extra travel prolongation {extra:.0f} s" if extra is not None else ""),
        "",
    ]
    for title, key in KEYS.items():
        lines += [f"| {title} | seconds | share | waits |", "|---|---|---|---|"]
        for k, sec, n in breakdown(waits, key):
            lines.append(f"| {k} | {sec:.0f} | {sec / max(total, 1e-9):.0%} | {n} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    p = argparse.ArgumentParser(prog="evaluation.delay_waits", description=__doc__.split("\n")[0])
    p.add_argument("--env", default="warehouse")
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", default="precedence", help="a delayed mode of the delay sweep")
    p.add_argument("--stops", default="1:2-10")
    p.add_argument("--max-time", type=float, default=1500.0)
    p.add_argument("--planner", default=DEFAULT_PLANNER)
    p.add_argument("--baseline", action="store_true", help="also run `plan` for the extra")
    a = p.parse_args(argv)
    if a.mode not in MODES or a.mode in ("plan", "precedence-0", "timed"):
        print(f"delay_waits: --mode {a.mode!r}: a mode with delays by precedence", file=sys.stderr)
        return 2
    try:
        job = (a.env, a.robots, a.seed, a.mode, a.stops, a.max_time, a.planner)
        env, cfg, planner = setup(job)
    except (ValueError, KeyError) as exc:
        print(f"delay_waits: {exc}", file=sys.stderr)
        return 2
    from evaluation.fastsim import run_cobra

    waits: list[Wait] = []
    ext = SWITCH_EXTEND if a.mode == "switch-long" else 0.0
    r = run_cobra(env, cfg, planner, wait_log=waits, switch_extend=ext)
    s = r.summary()
    done, prol = s["tasks_completed"], s["mean_travel_prolongation_s"] or 0.0
    extra = None
    if a.baseline:
        env0, cfg0, planner0 = setup((*job[:3], "plan", *job[4:]))
        s0 = run_cobra(env0, cfg0, planner0).summary()
        extra = (prol - (s0["mean_travel_prolongation_s"] or 0.0)) * done
    print(
        f"{a.env}, {a.robots} robots, seed {a.seed}, {a.mode}: {done}/{s['tasks']} tasks, "
        f"{r.collisions} collisions, {r.deadlocks} deadlocks, travel prolongation {prol:.2f} s"
    )
    print(report(waits, done, r.injected_delay_s, extra))
    return 0


if __name__ == "__main__":
    sys.exit(main())
