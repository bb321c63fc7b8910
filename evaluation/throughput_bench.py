"""The token's throughput (issue 27): ``cobra bench throughput``.

Each row is one run of the deployed fleet over the in-memory network
(:func:`memnet.netsim.Fleet`: every robot a real :class:`agents.robot.RobotNode`, its own
token protocol), with measured planning: every plan's CPU time (``time.process_time``:
what it cost, not how long it waited for a core of a shared machine) is charged to the
virtual clock of *the robot that made it* (its own modelled computer, one plan at a time; robots
plan in parallel, as on real robots), so the token's critical section costs what it
really costs. ``speculative`` turns speculative planning on (robots plan while they wait:
:mod:`agents.speculation`) or off (plan on grant).

The task stream: the robots join first (``settle`` s), then every robot gets its first
task within ``first_delay`` s (a burst of one task per robot saturates the token: every
robot waits in its queue) and its next one as soon as it arrives (``tasks`` per robot;
a longer ``first_delay`` gives a steady stream instead). Rates are sustained ones:
counted between the planned task number ``warmup`` x total and number (1 - ``tail``) x
total (the queue building up before, draining after).
A row (:func:`run_row`): ``robots``, ``speculative``, ``tasks_per_s`` (tasks planned per
virtual second in that window), ``token_busy`` (the fraction of the window in which a
robot held the token or its commit was being chosen), ``token_wait_p50_s`` / ``_p95_s``,
``plan_p95_ms`` (every plan, speculative or not), ``commit_p50_ms``, ``replans``
(speculative plans that failed their check at the grant), ``collisions`` (the exact judge
over all executed motion), and more: tasks issued and done, the speculative counts, how
often a valid speculative plan arrives later than a fresh plan on the same Φ with the
same departure (``spec_worse``, sampled every ``measure_every`` valid one), the run's
peak memory (``peak_rss_mb``: each row runs in its own process) and wall time.
"""

from __future__ import annotations

import math
import random
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from agents.speculation import Speculated
from fleet.messages import Event, TokenLog
from fleet.recording import Recorder
from memnet.netsim import Fleet, NetSimConfig
from planner.collision import check_all
from planner.environment import Environment
from planner.planners import DEFAULT_PLANNER, make_planner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from simulator.metrics import executed_trajectories
from token_protocol.actions import TokenConfig


@dataclass(frozen=True)
class RowConfig:
    """One row's run (see the module docstring)."""

    robots: int
    speculative: bool
    seed: int = 1
    tasks: int = 1
    first_delay: float = 5.0
    settle: float | None = None
    """No task before this (virtual s): the robots join first (None: 1 s plus 0.05 s per
    robot; a join takes about 0.02 s of the token)."""
    warmup: float = 0.1
    tail: float = 0.1
    planner: str = DEFAULT_PLANNER
    wire: bool = False
    max_time: float = 3600.0
    measure_every: int = 2
    request_repeat: float = 10.0
    """How often a waiting robot broadcasts its request again (s; the protocol's default is
    1 s, against lost messages; the in-memory network loses none here, and N waiting
    robots repeating to N robots every second cost the simulation hours, not the fleet
    virtual time)."""


class _Logs(Recorder):
    """Keeps the token logs and events a run emits (nothing else)."""

    def __init__(self) -> None:
        super().__init__("", "", "memnet", {})
        self.tokens: list[TokenLog] = []
        self.events: list[Event] = []

    def add(self, msg: Any) -> None:
        if isinstance(msg, TokenLog):
            self.tokens.append(msg)
        elif isinstance(msg, Event):
            self.events.append(msg)

    def commit(self, *args: Any, **kwargs: Any) -> None:
        return None


def _pct(xs: list[float], q: float) -> float | None:
    """The ``q``-quantile of ``xs`` (nearest rank; None: empty)."""
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def busy_fraction(logs: list[TokenLog], t0: float, t1: float) -> float:
    """The fraction of ``[t0, t1]`` in which some robot held the token (grant to release)
    or its released plan was being chosen (release to the commit it logged)."""
    spans: list[tuple[float, float]] = []
    open_: dict[str, float] = {}
    last: dict[str, int] = {}
    for log in sorted(logs, key=lambda x: x.t):
        if log.kind == "grant":
            open_[log.robot] = log.t
        elif log.kind == "release" and log.robot in open_:
            g = open_.pop(log.robot)
            spans.append((g, log.t))
            last[log.robot] = len(spans) - 1
        elif log.kind == "commit" and log.robot in last:
            i = last.pop(log.robot)
            spans[i] = (spans[i][0], max(spans[i][1], log.t))
    busy, end = 0.0, t0
    for a, b in sorted(spans):
        a, b = max(a, end), min(b, t1)
        if b > a:
            busy += b - a
            end = b
    return busy / (t1 - t0) if t1 > t0 else 0.0


def run_row(
    env: Environment, cfg: RowConfig, progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """One row (see the module docstring)."""
    wall0 = time.perf_counter()
    params = TerpParams(radius=env.robot.radius, vmax=env.robot.vmax)
    planner = make_planner(cfg.planner, env.roadmap, params, clock=time.process_time)
    logs = _Logs()
    rng = random.Random(cfg.seed)
    settle = cfg.settle if cfg.settle is not None else 1.0 + 0.05 * cfg.robots
    first = {f"r{i}": settle + rng.uniform(0.0, cfg.first_delay) for i in range(cfg.robots)}
    ncfg = NetSimConfig(
        robots=cfg.robots, seed=cfg.seed, tasks_per_robot=cfg.tasks,
        first_task_max_delay=cfg.first_delay, max_time=cfg.max_time, wire=cfg.wire,
        speculative=cfg.speculative, record=logs, check_collisions=True,
        first_issue_at=first,
        token=TokenConfig(regen_delay=0.3, request_repeat=cfg.request_repeat),
    )  # fmt: skip
    fleet = Fleet(env, ncfg, planner)  # type: ignore[arg-type]
    total = cfg.robots * cfg.tasks
    planned = [0]
    worse: list[float] = []
    valid = [0]

    def on_commit(robot: str, t: float, traj: Trajectory) -> None:
        planned[0] += 1  # joins too: the bar counts commits
        if progress is not None:
            progress(min(planned[0], total + cfg.robots - 1), total + cfg.robots)

    def on_speculated(robot: str, p: Speculated, cand: Trajectory) -> None:
        valid[0] += 1
        if cfg.measure_every <= 0 or valid[0] % cfg.measure_every:
            return
        s, g = env.endpoint_vertex(p.start), env.endpoint_vertex(p.goal)
        fresh = planner.plan(s, g, p.t_min, p.departs, p.reserved)
        if fresh is not None:
            worse.append(cand.arrival_time - fresh.arrival_time)

    fleet.plan_clock = time.process_time  # a plan costs the CPU it took (the machine is shared)
    fleet.on_commit = on_commit
    fleet.on_speculated = on_speculated
    fleet.run()
    if progress is not None:
        progress(total + cfg.robots, total + cfg.robots)
    executed = executed_trajectories(
        {r: Trajectory.stationary(0, 0) for r in fleet.robots},
        fleet.committed,
        fleet.tasks.start_positions(),
    )
    collisions = check_all(executed, env.robot.radius)
    plans = sorted((e for e in logs.events if e.kind == "planned"), key=lambda e: e.t)
    n = len(plans)
    ia = min(n - 1, int(cfg.warmup * n)) if n else 0
    ib = max(ia, min(n - 1, int((1.0 - cfg.tail) * n))) if n else 0
    t0, t1 = (plans[ia].t, plans[ib].t) if n else (0.0, 0.0)
    window = plans[ia : ib + 1]
    waits = [e.token_wait for e in window if e.token_wait is not None]
    plan_ms = [ms for t, _, _, ms in fleet.plan_log if t0 <= t <= t1]
    commits = [
        x.commit_ms for x in logs.tokens
        if x.kind == "commit" and x.commit_ms is not None and t0 <= x.t <= t1
    ]  # fmt: skip
    counts = dict.fromkeys(("asked", "used", "replans", "unfit", "dropped"), 0)
    for node in fleet.nodes.values():
        if node.spec is not None:
            for k, v in node.spec.counts.items():
                counts[k] = counts.get(k, 0) + v
    issued = sum(1 for e in logs.events if e.kind == "accepted")
    rejected = sum(1 for e in logs.events if e.kind == "rejected")
    done = len(fleet.arrived)
    w = [d for d in worse if d > 1e-6]
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "robots": cfg.robots,
        "speculative": cfg.speculative,
        "env": env.name,
        "seed": cfg.seed,
        "planner": cfg.planner,
        "request_repeat_s": cfg.request_repeat,
        "tasks_per_s": round((ib - ia) / (t1 - t0), 3) if t1 > t0 else None,
        "token_busy": round(busy_fraction(logs.tokens, t0, t1), 3),
        "token_wait_p50_s": _r(_pct(waits, 0.5), 3),
        "token_wait_p95_s": _r(_pct(waits, 0.95), 3),
        "plan_p95_ms": _r(_pct(plan_ms, 0.95), 1),
        "commit_p50_ms": _r(_pct(commits, 0.5), 2),
        "replans": counts["replans"],
        "collisions": len(collisions),
        "tasks_issued": issued,
        "tasks_done": done,
        "tasks_rejected": rejected,
        "window_s": [round(t0, 2), round(t1, 2)],
        "spec_asked": counts["asked"],
        "spec_used": counts["used"],
        "spec_unfit": counts["unfit"],
        "spec_dropped": counts["dropped"],
        "spec_checked": len(worse),
        "spec_worse": len(w),
        "spec_worse_mean_s": _r(sum(w) / len(w), 3) if w else 0.0,
        "spec_worse_max_s": _r(max(w), 3) if w else 0.0,
        "stale": len(fleet.report.stale),
        "virtual_s": round(fleet.net.now, 1),
        "peak_rss_mb": round(rss_kb / 1024.0, 1),
        "wall_s": round(time.perf_counter() - wall0, 1),
    }


def _r(x: float | None, nd: int) -> float | None:
    return None if x is None else round(x, nd)


def run_isolated(
    env: Environment,
    cfgs: list[RowConfig],
    progress: Callable[[RowConfig], Callable[[int, int], None] | None] | None = None,
    jobs: int = 1,
    done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """:func:`run_row` for each of ``cfgs``, each in a child process of its own (so that
    its peak memory is its own), ``jobs`` at a time; rows in the order of ``cfgs``
    (``done`` is told of each as it comes; a failed run's row is ``{"error": ...}``)."""
    import multiprocessing as mp
    from multiprocessing.connection import Connection, wait

    ctx = mp.get_context("fork")
    rows: dict[int, dict[str, Any]] = {}
    running: dict[Connection, tuple[int, Any]] = {}
    todo = list(enumerate(cfgs))

    def start(i: int, cfg: RowConfig) -> None:
        recv, send = ctx.Pipe(duplex=False)
        bar = progress(cfg) if progress is not None else None

        def child() -> None:
            try:
                send.send(run_row(env, cfg, bar))
            except BaseException as exc:  # the parent reports it
                send.send({"error": f"{type(exc).__name__}: {exc}"})

        proc = ctx.Process(target=child)
        proc.start()
        send.close()
        running[recv] = (i, proc)

    while todo or running:
        while todo and len(running) < max(1, jobs):
            start(*todo.pop(0))
        for ready in wait(list(running)):
            recv = cast("Connection", ready)
            i, proc = running.pop(recv)
            try:
                row: dict[str, Any] = recv.recv()
            except EOFError:
                row = {"error": f"the run's process ended with code {proc.exitcode}"}
            proc.join()
            rows[i] = row
            if done is not None:
                done(row)
    return [rows[i] for i in range(len(cfgs))]
