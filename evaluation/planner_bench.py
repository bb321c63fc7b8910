"""Planner benchmark: realistic tokens, then timed best responses for fresh tasks.

Tokens are built as in live operation (the thesis task model): n robots start at distinct
random endpoints; each gets its first task after a random delay in [0, 30 s] and a new one
shortly after reaching its destination, always to a random endpoint that is nobody's
destination; every plan departs one planning window after the task is issued and avoids
all other robots' trajectories. After a warm-up of n plans, ``samples`` plans are timed.
Every plan is verified against every other trajectory with the exact collision check.
"""

from __future__ import annotations

import heapq
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.collision import first_conflict
from planner.environment import Environment
from planner.planners import PLANNING_WINDOW, make_planner
from planner.terp import DELTA, TerpParams
from planner.trajectory import Trajectory


@dataclass
class BenchResult:
    """Figures for one robot count."""

    robots: int
    plans: int
    p50_ms: float
    p95_ms: float
    max_ms: float
    mean_ms: float
    expanded_p50: float
    table_p50_ms: float
    failures: int
    collisions: int
    compared: int = 0
    """Plans also made by the ``compare`` planner on the same Φ."""
    no_later: int = 0
    """Of those, how many arrive (at rest) no later than the compare planner's."""
    mean_gain_s: float = float("nan")
    """Mean of (compare planner's arrival - ours) over the compared plans."""

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready dictionary (keys kept stable for tools)."""
        return dict(self.__dict__)


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    return float(np.percentile(np.asarray(xs), q))


def bench_planner(
    env: Environment,
    robots: int,
    samples: int = 100,
    seed: int = 1,
    delta: float = DELTA,
    window: float = PLANNING_WINDOW,
    progress: Callable[[int, int], None] | None = None,
    planner: str = "terp",
    compare: str | None = None,
) -> BenchResult:
    """Run the benchmark for ``robots`` robots; returns the timing figures.

    With ``compare``, every timed plan is made again by that planner on the same Φ (not
    timed, not committed) and the arrivals are compared.
    """
    names = env.endpoint_names
    if robots > len(names):
        raise ValueError(f"{robots} robots need {robots} endpoints; {env.name} has {len(names)}")
    rng = np.random.default_rng(seed)
    params = TerpParams(delta=delta, radius=env.robot.radius, vmax=env.robot.vmax)
    pl = make_planner(planner, env.roadmap, params, clock=time.monotonic)
    other = make_planner(compare, env.roadmap, params, clock=time.monotonic) if compare else None
    gains: list[float] = []
    ep = [env.endpoints[n] for n in names]
    at = [int(x) for x in rng.choice(len(ep), size=robots, replace=False)]
    trajs = {
        i: Trajectory.stationary(
            float(env.roadmap.pos[ep[at[i]], 0]), float(env.roadmap.pos[ep[at[i]], 1]), 0.0
        )
        for i in range(robots)
    }
    dest = list(at)
    events = [(float(rng.uniform(0, 30)), i) for i in range(robots)]
    heapq.heapify(events)
    times: list[float] = []
    expanded: list[float] = []
    tables: list[float] = []
    failures = collisions = 0
    total = robots + samples
    for n_plan in range(total):
        now, i = heapq.heappop(events)
        taken = set(dest)
        free = [e for e in range(len(ep)) if e not in taken]
        goal = free[int(rng.integers(len(free)))]
        others = [trajs[j] for j in range(robots) if j != i]
        start = ep[dest[i]]
        t0 = time.perf_counter()
        tr = pl.plan(start, ep[goal], now, now + window, others, deadline=time.monotonic() + 30.0)
        dt = time.perf_counter() - t0
        if tr is None:
            failures += 1
            heapq.heappush(events, (now + 1.0, i))
            continue
        for j in range(robots):
            if j != i and first_conflict(tr, trajs[j], params.radius, params.radius):
                collisions += 1
        trajs[i] = tr
        dest[i] = goal
        heapq.heappush(events, (tr.arrival_time + float(rng.uniform(0, 2)), i))
        if n_plan >= robots and other is not None:
            ref = other.plan(start, ep[goal], now, now + window, others)
            if ref is not None:
                gains.append(ref.arrival_time - tr.arrival_time)
        if n_plan >= robots:
            times.append(dt * 1000)
            expanded.append(pl.stats.expanded)
            tables.append(pl.stats.table_s * 1000)
        if progress:
            progress(n_plan + 1, total)
    return BenchResult(
        robots=robots,
        plans=len(times),
        p50_ms=_pct(times, 50),
        p95_ms=_pct(times, 95),
        max_ms=max(times) if times else float("nan"),
        mean_ms=statistics.fmean(times) if times else float("nan"),
        expanded_p50=_pct(expanded, 50),
        table_p50_ms=_pct(tables, 50),
        failures=failures,
        collisions=collisions,
        compared=len(gains),
        no_later=sum(1 for g in gains if g >= -1e-9),
        mean_gain_s=statistics.fmean(gains) if gains else float("nan"),
    )
