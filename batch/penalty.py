"""Penalised best response on TERP's step grid (the kPM rounds of the thesis, chapter 7).

Notation: δ = time step; a trajectory's cost is its duration in steps plus a weight w times
its overlap with the others' current trajectories, also in steps: every step at which its
element conflicts with one other robot's occupancy counts once per such robot. Optional
hard constraints (a :class:`StepTable`, as TERP uses) forbid elements outright; the final
kPM round plans with hard constraints against the robots already fixed and the penalty
against the rest.

The search reuses a :class:`planner.terp.TerpPlanner`'s conflict table, step mapper,
neighbour lists and heuristic (steps to the goal, admissible because penalties are ≥ 0),
so TERP itself is untouched. States (vertex, step); from the horizon H on (everyone parked)
costs no longer change and all steps ≥ H share one layer. Reaching the goal at step s
costs the penalty of staying there for ever: w × the conflicts of the goal's element from
s on (infinite if a parked body covers it for ever).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from planner.reservations import StepTable, build_step_table
from planner.terp import TerpPlanner, edge_blocked
from planner.trajectory import Trajectory


@dataclass
class Mark:
    """One robot's occupancy on the step grid: blocked (step, element) pairs before its
    horizon ``end`` and the elements it blocks for ever from ``end`` on."""

    steps: np.ndarray
    cols: np.ndarray
    end: int
    static: np.ndarray


def mark_of(tp: TerpPlanner, traj: Trajectory) -> Mark:
    """The step-grid occupancy of ``traj`` (a body of the planner's radius)."""
    tab = build_step_table(tp.table, [tp.mapper.occupancy(traj, tp.params.radius)], 0)
    steps, cols = np.nonzero(tab.dense)
    return Mark(steps, cols, tab.horizon, np.flatnonzero(tab.static))


@dataclass
class CountTable:
    """How many robots' occupancies block each (step, element); rows ≥ horizon = static."""

    n: int
    counts: np.ndarray = field(init=False)
    static: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.counts = np.zeros((1, self.n), dtype=np.int32)
        self.static = np.zeros(self.n, dtype=np.int32)

    @property
    def horizon(self) -> int:
        """Rows held explicitly; later steps count :attr:`static`."""
        return int(self.counts.shape[0])

    def ensure(self, horizon: int) -> None:
        """Hold at least ``horizon`` rows (new rows are the static counts)."""
        if horizon > self.horizon:
            extra = np.tile(self.static, (horizon - self.horizon, 1))
            self.counts = np.vstack([self.counts, extra])

    def add(self, m: Mark, sign: int = 1) -> None:
        """Add (sign=1) or remove (sign=-1) one robot's occupancy."""
        self.ensure(m.end + 1)
        self.counts[m.steps, m.cols] += sign
        self.counts[m.end :, m.static] += sign
        self.static[m.static] += sign


@dataclass
class PenaltyResult:
    """A penalised best response: the trajectory, its overlap (steps) and duration (steps)."""

    trajectory: Trajectory
    overlap: int
    steps: int


def plan_penalized(
    tp: TerpPlanner,
    start: int,
    goal: int,
    soft: CountTable,
    weight: float,
    hard: StepTable | None = None,
) -> PenaltyResult | None:
    """Cheapest trajectory from ``start`` (at t = 0) to ``goal``: steps + weight × overlap
    with ``soft``, never entering an element ``hard`` blocks. None if there is none."""
    h = tp.heuristic(goal)
    if h[start] < 0:
        return None
    n = tp.table.elements.n
    nv = tp.roadmap.n_vertices
    H = max(soft.horizon, hard.horizon if hard is not None else 1)
    soft.ensure(H)
    C = np.ascontiguousarray(soft.counts[:H]).reshape(-1).data
    S = soft.static.tolist()
    if hard is not None:
        pad = np.zeros((H - hard.horizon, n), dtype=np.uint8) + hard.static[None, :]
        B = np.vstack([hard.dense, pad]).tobytes() if H > hard.horizon else hard.dense.tobytes()
        BS = hard.static.tobytes()
        goal_free = hard.free_from(goal)
        if goal_free is None:
            return None
    else:
        B = bytes(H * n)
        BS = bytes(n)
        goal_free = 0
    if S[goal] > 0:
        return None  # a parked body covers the goal for ever
    col = np.asarray(soft.counts[:H, goal], dtype=np.float64)
    suffix = (np.cumsum(col[::-1])[::-1]).tolist() + [0.0]  # conflicts at goal from s on
    nbrs = tp.neighbours
    w = float(weight)

    def key(v: int, s: int) -> int:
        return min(s, H) * nv + v

    # heap: (f, -s, g, overlap, vertex (-1: finished), step, parent key)
    heap: list[tuple[float, int, float, int, int, int, int]] = [
        (float(h[start]), 0, 0.0, 0, start, 0, -1)
    ]
    best: dict[int, float] = {key(start, 0): 0.0}
    parent: dict[int, tuple[int, int, int]] = {}
    while heap:
        _, _, g, ov, v, s, pk = heapq.heappop(heap)
        if v < 0:
            steps = tp.unwind(parent, pk)
            traj = tp.trajectory_of(steps, 0.0)
            return PenaltyResult(traj, ov, steps[-1][1])
        kv = key(v, s)
        if kv in parent:
            continue
        parent[kv] = (pk, v, s)
        if v == goal and s >= goal_free:
            rest = suffix[min(s, H)]
            heapq.heappush(heap, (g + w * rest, -s, g + w * rest, ov + int(rest), -1, s, kv))
        if s < H and not B[s * n + v]:
            c = C[s * n + v]
            _push(heap, best, key(v, s + 1), g + 1 + w * c, h[v], ov + c, v, s + 1, kv)
        for wv, k, pieces in nbrs[v]:
            hw = h[wv]
            if hw < 0 or edge_blocked(B, BS, n, 0, H, s, pieces):
                continue
            extra = sum(S[x] if s + i >= H else C[(s + i) * n + x] for i, x in enumerate(pieces))
            _push(heap, best, key(wv, s + k), g + k + w * extra, hw, ov + extra, wv, s + k, kv)
    return None


def _push(
    heap: list[tuple[float, int, float, int, int, int, int]],
    best: dict[int, float],
    k1: int,
    g1: float,
    h1: int,
    ov: int,
    v: int,
    s1: int,
    kv: int,
) -> None:
    if g1 < best.get(k1, float("inf")) - 1e-12:
        best[k1] = g1
        heapq.heappush(heap, (g1 + h1, -s1, g1, ov, v, s1, kv))
