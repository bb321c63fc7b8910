"""Batch coordination: all start–goal pairs known at once (thesis, chapter 7).

- PP (prioritized planning): robots in a fixed priority order; each plans its best
  response (TERP, :mod:`planner.terp`) against the trajectories of those before it.
- kPM (k-step penalty method): round 0 gives every robot its individually optimal
  trajectory (weight 0). In each of the k penalty rounds j = 1…k every robot in turn
  re-plans a best response that pays its duration plus w_j × its overlap with the others'
  current trajectories (:mod:`batch.penalty`), w_j = w0 · growth^(j−1). The last round
  uses hard constraints: PP in the order the rounds produced (robots whose trajectory still
  overlaps others go last, the least overlapping first), each robot also paying w_k × its
  overlap with the robots not yet re-planned. Its result is collision-free whenever every
  plan exists; it is compared with plain PP in the same order and the cheaper of the two
  is kept, so kPM is never worse than PP on its order (``BatchResult.fallback`` says when
  PP's won).

Every result is checked by the exact judge (:func:`planner.collision.check_all`).
Costs: a robot's cost is its arrival time (all start at t = 0); the lower bound is the sum
of shortest-path durations, every robot alone, at v_max on the continuous roadmap.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import dataclass, field

from batch.penalty import CountTable, Mark, mark_of, plan_penalized
from planner.collision import check_all
from planner.reservations import build_step_table
from planner.terp import TerpPlanner
from planner.trajectory import Trajectory


class BatchError(ValueError):
    """Bad batch input (one line, for the command line)."""


@dataclass(frozen=True)
class KpmParams:
    """kPM's schedule: k penalty rounds with weights w0 · growth^(j−1)."""

    k: int = 3
    w0: float = 0.5
    growth: float = 2.0

    def weights(self) -> list[float]:
        """w_1 … w_k."""
        return [self.w0 * self.growth**j for j in range(self.k)]


@dataclass
class BatchResult:
    """Trajectories of all robots (None where a plan failed) and what they cost."""

    method: str
    trajectories: dict[str, Trajectory | None]
    order: list[str]
    runtime_s: float
    lower_bound: float
    conflicts: int = 0
    rounds: list[dict[str, float]] = field(default_factory=list)
    fallback: bool = False

    @property
    def success(self) -> bool:
        """Every robot has a trajectory and the judge found no conflict."""
        return all(t is not None for t in self.trajectories.values()) and self.conflicts == 0

    @property
    def sum_of_costs(self) -> float | None:
        """Σ arrival times (s), None unless successful."""
        if not self.success:
            return None
        return sum(t.arrival_time for t in self.trajectories.values() if t is not None)

    def summary(self) -> dict[str, object]:
        """JSON-able figures of the result."""
        soc = self.sum_of_costs
        return {
            "method": self.method,
            "robots": len(self.trajectories),
            "success": self.success,
            "sum_of_costs_s": soc,
            "lower_bound_s": self.lower_bound,
            "excess": None if soc is None else soc / self.lower_bound - 1.0,
            "runtime_s": self.runtime_s,
            "conflicts": self.conflicts,
            "fallback_to_pp": self.fallback,
            "rounds": self.rounds,
        }


def validate_pairs(n_vertices: int, pairs: Sequence[tuple[int, int]]) -> None:
    """Raise :class:`BatchError` unless starts and goals are distinct existing vertices."""
    for what, col in (("start", 0), ("goal", 1)):
        seen: set[int] = set()
        for p in pairs:
            v = p[col]
            if not 0 <= v < n_vertices:
                raise BatchError(f"{what} vertex {v} does not exist")
            if v in seen:
                raise BatchError(f"two robots share the {what} vertex {v}")
            seen.add(v)


def shortest_duration(tp: TerpPlanner, a: int, b: int) -> float:
    """Shortest roadmap path length from ``a`` to ``b`` at v_max (s); inf if unreachable."""
    rm = tp.roadmap
    dist = {a: 0.0}
    heap = [(0.0, a)]
    while heap:
        d, v = heapq.heappop(heap)
        if v == b:
            return d / tp.params.vmax
        if d > dist.get(v, float("inf")):
            continue
        for w, j in rm.adj[v]:
            nd = d + float(rm.lengths[j])
            if nd < dist.get(w, float("inf")):
                dist[w] = nd
                heapq.heappush(heap, (nd, w))
    return float("inf")


def _finish(
    tp: TerpPlanner,
    method: str,
    names: list[str],
    pairs: Sequence[tuple[int, int]],
    trajs: dict[str, Trajectory | None],
    order: list[str],
    t0: float,
) -> BatchResult:
    lb = sum(shortest_duration(tp, s, g) for s, g in pairs)
    done = {n: t for n, t in trajs.items() if t is not None}
    conflicts = len(check_all(done, tp.params.radius)) if len(done) > 1 else 0
    full = {n: trajs.get(n) for n in names}
    return BatchResult(method, full, order, tp.now() - t0, lb, conflicts)


def solve_pp(
    tp: TerpPlanner, pairs: Sequence[tuple[int, int]], order: Sequence[int] | None = None
) -> BatchResult:
    """Prioritized planning in ``order`` (default: robot index order)."""
    t0 = tp.now()
    validate_pairs(tp.roadmap.n_vertices, pairs)
    names = [f"r{i}" for i in range(len(pairs))]
    idx = list(range(len(pairs))) if order is None else list(order)
    trajs = _pp(tp, pairs, idx)
    return _finish(tp, "pp", names, pairs, trajs, [names[i] for i in idx], t0)


def _pp(
    tp: TerpPlanner, pairs: Sequence[tuple[int, int]], idx: Sequence[int]
) -> dict[str, Trajectory | None]:
    fixed: list[Trajectory] = []
    out: dict[str, Trajectory | None] = {}
    for i in idx:
        s, g = pairs[i]
        tr = tp.plan(s, g, 0.0, 0.0, fixed)
        out[f"r{i}"] = tr
        if tr is not None:
            fixed.append(tr)
    return out


def solve_kpm(
    tp: TerpPlanner, pairs: Sequence[tuple[int, int]], params: KpmParams | None = None
) -> BatchResult:
    """The k-step penalty method (see the module docstring)."""
    t0 = tp.now()
    p = params or KpmParams()
    if p.k < 0 or p.w0 <= 0 or p.growth < 1:
        raise BatchError("kPM needs k ≥ 0, w0 > 0 and growth ≥ 1")
    validate_pairs(tp.roadmap.n_vertices, pairs)
    n = len(pairs)
    names = [f"r{i}" for i in range(n)]
    soft = CountTable(tp.table.elements.n)
    cur: list[Trajectory | None] = []
    marks: list[Mark | None] = []
    over = [0] * n
    for s, g in pairs:  # round 0: every robot alone
        tr = tp.plan(s, g, 0.0, 0.0, [])
        cur.append(tr)
        m = mark_of(tp, tr) if tr is not None else None
        marks.append(m)
        if m is not None:
            soft.add(m)
    rounds: list[dict[str, float]] = [_round_info(0, 0.0, cur, over)]
    w = 0.0
    for j, w in enumerate(p.weights(), 1):
        for i, (s, g) in enumerate(pairs):
            mi = marks[i]
            if mi is not None:
                soft.add(mi, -1)
            res = plan_penalized(tp, s, g, soft, w)
            if res is not None:
                cur[i], over[i] = res.trajectory, res.overlap
                mi = mark_of(tp, res.trajectory)
                marks[i] = mi
            if mi is not None:
                soft.add(mi)
        rounds.append(_round_info(j, w, cur, over))
    # final round: hard constraints, least overlapping robots first
    idx = sorted(range(n), key=lambda i: (over[i], i))
    final: dict[str, Trajectory | None] = {}
    fixed: list[Trajectory] = []
    for i in idx:
        s, g = pairs[i]
        mi = marks[i]
        if mi is not None:
            soft.add(mi, -1)  # i and the robots fixed before it leave the soft table
        hard = build_step_table(tp.table, tp.occupancies(fixed), 0)
        res = plan_penalized(tp, s, g, soft, w, hard) if w > 0 else None
        tr = res.trajectory if res is not None else tp.plan(s, g, 0.0, 0.0, fixed)
        final[names[i]] = tr
        if tr is not None:
            fixed.append(tr)
    out = _finish(tp, "kpm", names, pairs, final, [names[i] for i in idx], t0)
    last = _round_info(len(rounds), float("inf"), [final[x] for x in names], [0] * n)
    last["conflicts"], last["success"] = out.conflicts, float(out.success)  # before fallback
    rounds.append(last)
    pp = _finish(tp, "pp", names, pairs, _pp(tp, pairs, idx), out.order, t0)
    if pp.success and (not out.success or (pp.sum_of_costs or 0) < (out.sum_of_costs or 0)):
        out.trajectories, out.conflicts, out.fallback = pp.trajectories, pp.conflicts, True
    out.rounds = rounds
    out.runtime_s = tp.now() - t0
    return out


def _round_info(
    j: int, w: float, trajs: Sequence[Trajectory | None], over: Sequence[int]
) -> dict[str, float]:
    costs = [t.arrival_time for t in trajs if t is not None]
    return {"round": j, "weight": w, "sum_of_costs_s": sum(costs), "overlap_steps": sum(over)}
