"""SIPP: safe-interval path planning on the roadmap in continuous time (no time grid).

Phillips & Likhachev (ICRA 2011) on a roadmap, as in CCBS (Andreychuk et al., IJCAI 2019),
but every collision interval comes in closed form from :mod:`planner.intervals`.

Notation: Φ = the reserved trajectories (pieces ``(t0, t1, p0, w)`` with contact distance
R = r + r'); for a vertex v its *safe intervals* are the maximal time intervals in which a
robot standing at v touches nobody (complement of the merged wait intervals); for a directed
edge u→w of length l the robot moves at full speed v_max for D = l / v_max, and the
*unsafe departures* are the merged move intervals. A state is (vertex, safe interval),
with g = the earliest arrival time in it. A successor through edge u→w into safe interval
[a, b) of w departs at the earliest τ ≥ max(g, a - D), τ ≤ end of the current interval,
τ + D ≤ b, outside every unsafe departure interval. A* with h = shortest-path time to the
goal (consistent), goal = the goal vertex in its last safe interval, which never ends
(free forever). Optimal and complete in the same sense as TERP: earliest arrival at rest.

Bounded rounds. With d_s(v) = t_dep + shortest-path time from the start and h(v) = to the
goal, a state at v in a search bounded by F (states with f = g + h > F are pruned) only
ever needs v's safe intervals on [d_s(v), F - h(v)] and the unsafe departures of an edge
u→w on [d_s(u), F - D - h(w)] (consistency of h: a successor with f ≤ F departs by then).
Only pieces of Φ overlapping those windows in time can matter there, so one numpy batch per
round computes the intervals of exactly the vertices with d_s + h ≤ F and the edges on such
paths, against the pieces near them in space (a uniform grid) and time. The first round's
F is the shortest-path arrival plus ``SLACK0``; a round that pruned a state and found no
goal is repeated with the slack times ``GROW``, the last round unbounded. A* within bound
F finds the optimum whenever the optimum's f ≤ F, so the result is the same as one
unbounded search. The start's windows begin at t_min, the goal's end never (free forever);
windows are widened by ``PAD_S`` so that floating-point sums can only enlarge them. Windows
only grow from round to round, so a later round keeps the earlier rounds' (element, piece)
pairs and intervals and computes only the new ones. In the search, intervals are flat float
lists with offsets and a state is the integer index of its safe interval.

Tables per host (no state between plans but these): shortest-path times from and to each
vertex asked for (Dijkstra, kept per vertex; one table on two-way roadmaps), the directed
edges with their boxes, and the vertices as point boxes.

Extra obstacles (the planning view of late robots, :mod:`execution.planning_view`) are
:class:`Hold`s: a disc standing at a point during a closed time interval, one more
linear piece (velocity 0, finite end) for the interval computations. They only add
constraints; the judge's check below is against Φ alone.

Every returned plan is checked with the independent judge
(:func:`planner.collision.first_conflicting`); a plan that fails it (a defect) is refused
(``stats.result = "judge"``).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from planner.collision import first_conflicting
from planner.drivenclock import DrivenClock
from planner.environment import Roadmap
from planner.intervals import F, move_intervals, wait_intervals
from planner.reservations import Occupancy
from planner.terp import PlanStats, Reserved, TerpParams
from planner.trajectory import Trajectory

_INF = math.inf
SLACK0: Final[float] = 2.0
"""Seconds above the shortest-path arrival that the first round allows."""
GROW: Final[float] = 4.0
"""Factor of the slack from one round to the next."""
ROUNDS: Final[int] = 4
"""Bounded rounds before the unbounded one."""
EXEC_SUB: Final[int] = 3
"""Pieces per δ step of execution by precedence (``execution.precedence.SUB``). Bodies
wait at the ends of pieces up to v_max·δ/3 long, and two pieces conflict when their swept
sets come within 2r: a plan only 2r clear of another at every instant (what continuous
time alone gives) can pass so close that two robots' simultaneous pieces conflict both
ways, a wait cycle whichever is ordered first (issue 28: deadlocks in most 50-robot runs
with delays). Half a piece of extra clearance per robot keeps simultaneous pieces apart,
as TERP's step-grid conflict table does by construction."""
PAD_S: Final[float] = 1e-6
"""Seconds by which every window is widened (selection ⊇ what the search touches)."""

Grid = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""Uniform grid as CSR: sorted cell keys, start offsets, ids of the boxes per cell, and
each box's lower-left cell (x, y)."""

Flat = tuple[list[int], list[float], list[float]]
"""Intervals per id as flat lists: id i owns ``lo[off[i]:off[i + 1]]``, ``hi[...]``."""
Runs = tuple[dict[int, tuple[int, int]], list[float], list[float]]
"""Intervals of the ids that have some: id i owns ``lo[a:b]`` with ``(a, b) = off[i]``."""
_NO_RUNS: Final[tuple[int, int]] = (0, 0)


@dataclass(frozen=True)
class Hold:
    """An extra obstacle in continuous time: a disc of ``radius`` at (``x``, ``y``) at
    every instant of [``t0``, ``t1``] (e.g. a late robot somewhere on a short piece of its
    path until it is predicted to have left it)."""

    x: float
    y: float
    radius: float
    t0: float
    t1: float


def _hold_pieces(holds: Sequence[Hold], radius: float, t_from: float) -> _Pieces:
    """Holds ending at or after ``t_from`` as standing pieces."""
    keep = [h for h in holds if h.t1 >= t_from and h.t1 >= h.t0]
    n = len(keep)
    t0 = np.array([h.t0 for h in keep], dtype=np.float64)
    t1 = np.array([h.t1 for h in keep], dtype=np.float64)
    p0 = np.array([(h.x, h.y) for h in keep], dtype=np.float64).reshape(n, 2)
    rr = radius + np.array([h.radius for h in keep], dtype=np.float64)
    box = np.vstack(((p0 - rr[:, None]).T, (p0 + rr[:, None]).T)).reshape(4, n)
    return _Pieces(t0, t1, p0, np.zeros((n, 2)), rr, box)


def _concat(a: _Pieces, b: _Pieces) -> _Pieces:
    """Φ's pieces and the holds' in one batch."""
    return _Pieces(
        np.concatenate((a.t0, b.t0)),
        np.concatenate((a.t1, b.t1)),
        np.concatenate((a.p0, b.p0)),
        np.concatenate((a.w, b.w)),
        np.concatenate((a.rr, b.rr)),
        np.hstack((a.box, b.box)),
    )


@dataclass
class _Pieces:
    """Φ as flat arrays of linear pieces, with inflated bounding boxes."""

    t0: F
    t1: F
    p0: F
    w: F
    rr: F
    box: F  # (4, n): xmin, ymin, xmax, ymax, inflated by rr


def _pieces(trajs: list[Trajectory], rads: F, radius: float, t_from: float) -> _Pieces:
    """Every trajectory as pieces: before its start at its first point (from ``t_from``),
    its moves and waits, and after its end at its last point forever."""
    m = len(trajs)
    if m == 0:
        z = np.zeros(0)
        return _Pieces(z, z, np.zeros((0, 2)), np.zeros((0, 2)), z, np.zeros((4, 0)))
    n = np.array([len(tr.t) for tr in trajs])
    t = np.concatenate([tr.t for tr in trajs])
    xy = np.concatenate([tr.xy for tr in trajs])
    end = np.cumsum(n)
    beg = end - n
    inner = np.ones(len(t), dtype=bool)
    inner[end - 1] = False
    k = np.flatnonzero(inner)
    v = (xy[k + 1] - xy[k]) / (t[k + 1] - t[k])[:, None]
    zero = np.zeros((m, 2))
    t0 = np.concatenate((np.minimum(t_from, t[beg]), t[k], t[end - 1]))
    t1 = np.concatenate((t[beg], t[k + 1], np.full(m, _INF)))
    p0 = np.concatenate((xy[beg], xy[k], xy[end - 1]))
    w = np.concatenate((zero, v, zero))
    owner = np.concatenate((np.arange(m), np.repeat(np.arange(m), n - 1), np.arange(m)))
    keep = t1 >= t_from
    keep[:m] &= t1[:m] > t0[:m]
    t0, t1, p0, w = t0[keep], t1[keep], p0[keep], w[keep]
    rr = radius + rads[owner[keep]]
    p1 = p0 + np.where(np.isinf(t1), 0.0, t1 - t0)[:, None] * w
    box = np.vstack(((np.minimum(p0, p1) - rr[:, None]).T, (np.maximum(p0, p1) + rr[:, None]).T))
    return _Pieces(t0, t1, p0, w, rr, box)


def _union(ids: np.ndarray, lo: F, hi: F) -> tuple[np.ndarray, F, F]:
    """Union of closed intervals (NaN = none) per id: disjoint runs sorted by (id, lo)."""
    ok = ~np.isnan(lo)
    ids, lo, hi = ids[ok], lo[ok], hi[ok]
    order = np.lexsort((lo, ids))
    ids, lo, hi = ids[order], lo[order], hi[order]
    n = len(lo)
    if n == 0:
        return ids, lo, hi
    first = np.ones(n, dtype=bool)
    first[1:] = ids[1:] != ids[:-1]
    grp = np.cumsum(first) - 1
    # running maximum of hi within each id: the maximum of (group, rank of hi) keys
    srt = np.sort(hi)
    key = grp * n + np.searchsorted(srt, hi)
    run_hi = srt[np.maximum.accumulate(key) - grp * n]
    new = first.copy()
    new[1:] |= lo[1:] > run_hi[:-1]
    starts = np.flatnonzero(new)
    return ids[starts], lo[starts], np.maximum.reduceat(hi, starts)


def _complements(ids: np.ndarray, lo: F, hi: F, needed: np.ndarray, t_from: float) -> Flat:
    """Safe intervals from ``t_from`` on of every id with ``needed[id]`` (a mask over all
    ids; the others get none), given their unsafe runs from :func:`_union` (boundaries
    touch the unsafe ones, never overlap them)."""
    keep = hi >= t_from
    ids, lo, hi = ids[keep], lo[keep], hi[keep]
    n = len(ids)
    first = np.ones(n, dtype=bool)
    first[1:] = ids[1:] != ids[:-1]
    last = np.ones(n, dtype=bool)
    last[:-1] = first[1:]
    prev = np.empty(n)
    prev[1:] = hi[:-1]
    prev[first] = t_from
    gap = lo > prev  # the safe interval before each unsafe run
    tail = last & ~np.isinf(hi)  # and after the last one
    free = needed.copy()
    free[ids] = False  # ids with no unsafe run: safe from t_from forever
    fid = np.flatnonzero(free)
    sid = np.concatenate((ids[gap], ids[tail], fid))
    slo = np.concatenate((prev[gap], hi[tail], np.full(len(fid), t_from)))
    shi = np.concatenate((lo[gap], np.full(int(tail.sum()) + len(fid), _INF)))
    order = np.lexsort((slo, sid))
    off = np.zeros(len(needed) + 1, dtype=np.int64)
    np.cumsum(np.bincount(sid, minlength=len(needed)), out=off[1:])
    return off.tolist(), slo[order].tolist(), shi[order].tolist()


def _runs(ids: np.ndarray, lo: F, hi: F) -> Runs:
    """Per-id intervals sorted by (id, lo) as a dict of slices and flat lists."""
    if len(ids) == 0:
        return {}, [], []
    cut = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    a = np.concatenate(([0], cut))
    b = np.append(cut, len(ids))
    off = dict(zip(ids[a].tolist(), zip(a.tolist(), b.tolist(), strict=True), strict=True))
    return off, lo.tolist(), hi.tolist()


@dataclass
class _Round:
    """The intervals one bounded round may touch: safe intervals per vertex, unsafe
    departures per directed edge."""

    bound: float
    safe: Flat
    moves: Runs
    sel: bytes
    """Per directed edge: 1 if this round computed its unsafe departures."""


class _Batch:
    """One plan's (element, piece) pairs found so far: element ids are directed edges,
    then vertices (offset by the number of directed edges); ``lo``/``hi`` their collision
    interval (NaN: none), valid where ``have``."""

    def __init__(self, n_elements: int) -> None:
        self.queried = np.zeros(n_elements, dtype=bool)
        z = np.zeros(0, dtype=np.int64)
        self.q, self.p = z, z
        self.lo, self.hi = np.zeros(0), np.zeros(0)
        self.have = np.zeros(0, dtype=bool)

    def add(self, q: np.ndarray, p: np.ndarray) -> None:
        """New candidate pairs (no interval yet)."""
        self.q = np.concatenate((self.q, q))
        self.p = np.concatenate((self.p, p))
        self.lo = np.concatenate((self.lo, np.full(len(q), np.nan)))
        self.hi = np.concatenate((self.hi, np.full(len(q), np.nan)))
        self.have = np.concatenate((self.have, np.zeros(len(q), dtype=bool)))


@dataclass
class SippPlanner(DrivenClock):
    """SIPP for one roadmap; ``params.delta`` is unused (there is no time grid)."""

    roadmap: Roadmap
    params: TerpParams
    clock: Callable[[], float] | None = None
    """The driver's clock (as for :class:`~planner.terp.TerpPlanner`): none, no deadlines."""
    stats: PlanStats = field(default_factory=PlanStats)
    slack0: float = SLACK0
    """The first round's slack (s); ``inf``: one unbounded round."""
    grow: float = GROW
    """Factor of the slack from one round to the next."""
    margin: float | None = None
    """Extra clearance per robot (m) between our plan and Φ: contact 2r + 2·margin. None:
    half a piece of execution by precedence, v_max·δ/(2·EXEC_SUB) (see :data:`EXEC_SUB`)."""

    @property
    def clearance(self) -> float:
        """The margin in effect (m)."""
        if self.margin is not None:
            return self.margin
        return self.params.vmax * self.params.delta / (2 * EXEC_SUB)

    def __post_init__(self) -> None:
        rm = self.roadmap
        vmax = self.params.vmax
        src, dst, und = [], [], []
        for v in range(rm.n_vertices):
            for w, j in sorted(rm.adj[v]):
                src.append(v)
                dst.append(w)
                und.append(j)
        self._src, self._dst = np.array(src, dtype=np.int64), np.array(dst, dtype=np.int64)
        self._edur = rm.lengths[np.array(und, dtype=np.int64)] / vmax
        # out-edges: (neighbour, duration, directed edge id)
        self._nbrs: list[list[tuple[int, float, int]]] = [[] for _ in range(rm.n_vertices)]
        for d, (v, w, dur) in enumerate(zip(src, dst, self._edur.tolist(), strict=True)):
            self._nbrs[v].append((w, dur, d))
        # for shortest-path times from a vertex (successors) and to it (predecessors)
        self._succ = [[(w, dur) for w, dur, _d in out] for out in self._nbrs]
        self._preds: list[list[tuple[int, float]]] = [[] for _ in range(rm.n_vertices)]
        for v, out in enumerate(self._succ):
            for w, dur in out:
                self._preds[w].append((v, dur))
        self._eu = rm.pos[self._src]
        with np.errstate(divide="ignore", invalid="ignore"):
            self._ec = (rm.pos[self._dst] - rm.pos[self._src]) / self._edur[:, None]
        lo = np.minimum(rm.pos[self._src], rm.pos[self._dst])
        hi = np.maximum(rm.pos[self._src], rm.pos[self._dst])
        self._ebox = np.vstack((lo.T, hi.T))  # (4, directed edges)
        # grid cell: about a piece's inflated box (the fastest of 0.65-2.6 m in the warehouse)
        med = float(np.median(rm.lengths)) if rm.n_edges else 1.0
        self._cell = max(0.5, med + 2.0 * self.params.radius)
        self._vbox = np.vstack((rm.pos.T, rm.pos.T))  # vertices as point boxes
        self._qbox = np.hstack((self._ebox, self._vbox))  # elements: edges, then vertices
        self._to: dict[int, F] = {}
        self._from: dict[int, F] = {}

    # ------------------------------------------------------------------ tables
    def _grid(self, box: F) -> Grid:
        """The grid over boxes (4, n)."""
        keys, ids, _cx, _cy, lx, ly = self._cells(box)
        order = np.argsort(keys, kind="stable")
        keys, ids = keys[order], ids[order]
        uk, starts = np.unique(keys, return_index=True)
        return uk, np.append(starts, len(keys)), ids, lx, ly

    def _cells(self, box: F) -> tuple[np.ndarray, ...]:
        """(cell key, box id, cell x, cell y) for every grid cell each box (4, n) touches,
        and every box's lower-left cell (x, y)."""
        cs = self._cell
        lx, ly = np.floor(box[0] / cs).astype(np.int64), np.floor(box[1] / cs).astype(np.int64)
        nx = np.floor(box[2] / cs).astype(np.int64) - lx + 1
        ny = np.floor(box[3] / cs).astype(np.int64) - ly + 1
        cnt = nx * ny
        ids = np.repeat(np.arange(len(lx)), cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        nyb = ny[ids]
        cx = lx[ids] + k // nyb
        cy = ly[ids] + k % nyb
        return (cx << 32) + cy, ids, cx, cy, lx, ly

    def _pairs(self, grid: Grid, box: F) -> tuple[np.ndarray, np.ndarray]:
        """(box, grid item) pairs whose boxes may intersect, each once: a pair is reported
        by the cell holding the lower-left corner of the two boxes' intersection."""
        uk, starts, ids, ilx, ily = grid
        if len(uk) == 0 or box.shape[1] == 0:
            z = np.zeros(0, dtype=np.int64)
            return z, z
        keys, q, cx, cy, qlx, qly = self._cells(box)
        j = np.minimum(np.searchsorted(uk, keys), len(uk) - 1)
        hit = np.flatnonzero(uk[j] == keys)
        j, q, cx, cy = j[hit], q[hit], cx[hit], cy[hit]
        cnt = starts[j + 1] - starts[j]
        rep = np.repeat(np.arange(len(j)), cnt)
        off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        items = ids[starts[j][rep] + off]
        q = q[rep]
        once = (np.maximum(qlx[q], ilx[items]) == cx[rep]) & (
            np.maximum(qly[q], ily[items]) == cy[rep]
        )
        return q[once], items[once]

    def _dist_to(self, goal: int) -> tuple[F, list[float]]:
        """Shortest-path times to ``goal`` as an array and as a list (for the A*). Only
        the array is kept: a list of floats costs four times its memory (~340 KB per goal
        on warehouse-xxl, 0.5 GB for all 1466 goals), and making it again from the
        array gives the same floats."""
        got = self._to.get(goal)
        if got is None:
            got = self._to[goal] = np.asarray(_dijkstra(self._preds, goal))
        return got, got.tolist()

    def _dist_from(self, start: int) -> F:
        if not self.roadmap.oneway_from:  # two-way roadmap: from = to
            got = self._to.get(start)
            if got is None:
                got = self._to[start] = np.asarray(_dijkstra(self._preds, start))
            return got
        got = self._from.get(start)
        if got is None:
            got = self._from[start] = np.asarray(_dijkstra(self._succ, start))
        return got

    def heuristic(self, goal: int) -> list[float]:
        """Shortest-path time (s) from every vertex to ``goal`` (inf: unreachable)."""
        return self._dist_to(goal)[1]

    # ------------------------------------------------------------------ plan
    def occupancy(self, traj: Trajectory) -> None:
        """None: SIPP plans in continuous time; its ``extra`` obstacles are
        :class:`Hold`s, not step-grid occupancies."""
        return None

    def plan(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_depart: float,
        reserved: Iterable[Reserved],
        deadline: float | None = None,
        extra: Sequence[Occupancy | Hold] = (),
    ) -> Trajectory | None:
        """Earliest-arrival trajectory (same contract as :meth:`TerpPlanner.plan`);
        ``extra``: :class:`Hold`s to avoid as well (step-grid occupancies are refused
        with :class:`ValueError`: :meth:`occupancy` is None)."""
        holds = [h for h in extra if isinstance(h, Hold)]
        if len(holds) != len(extra):
            raise ValueError("sipp: extra obstacles must be holds (not TERP's step grid)")
        self._check_deadline(deadline)
        t_start = self.now()
        r = self.params.radius
        trajs: list[Trajectory] = []
        rads: list[float] = []
        for res in reserved:
            tr, rad = res if isinstance(res, tuple) else (res, r)
            trajs.append(tr)
            rads.append(rad)
        rad_arr = np.asarray(rads, dtype=np.float64)
        m2 = 2.0 * self.clearance
        ph = _pieces(trajs, rad_arr, r + m2, t_min)
        if holds:
            ph = _concat(ph, _hold_pieces(holds, r + m2, t_min))
        self.stats = PlanStats(table_s=self.now() - t_start)
        path = self._search(start, goal, t_min, max(t_min, t_depart), ph, deadline)
        self.stats.search_s = self.now() - t_start - self.stats.table_s
        if path is None:
            return None
        traj = self._trajectory(path, t_min)
        if first_conflicting(traj, trajs, r, rad_arr.tolist()) is not None:
            self.stats.result = "judge"
            return None
        return traj

    # ------------------------------------------------------------------ rounds
    def _round(self, ph: _Pieces, pgrid: Grid, win: _Windows, got: _Batch) -> _Round:
        """Safe intervals and unsafe departures of everything a search bounded by
        ``win.bound`` needs: the pieces near each selected element in space (one grid
        query for vertices and edges together) that overlap its window in time.

        Windows only grow from one round to the next, so ``got`` keeps what earlier
        rounds found: only elements selected for the first time are queried, and only
        pairs not computed before get their intervals."""
        pad = PAD_S
        ne = len(self._src)
        dur = self._edur
        elo = win.ds[self._src]
        with np.errstate(invalid="ignore"):  # inf - inf: a vertex cut off from the goal
            ehi = win.bound - dur - win.h[self._dst]
            esel = win.vsel[self._src] & (elo <= ehi + pad)
        need = np.concatenate((np.flatnonzero(esel), ne + np.flatnonzero(win.vsel)))
        new = need[~got.queried[need]]
        got.queried[new] = True
        qi, pi = self._pairs(pgrid, self._qbox[:, new])
        q, b, qb = new[qi], ph.box, self._qbox
        m = (qb[0][q] < b[2][pi]) & (qb[2][q] > b[0][pi]) & (qb[1][q] < b[3][pi])
        m &= qb[3][q] > b[1][pi]  # a vertex: strictly inside the piece's box
        got.add(q[m], pi[m])
        # the window of each element: departures (+ D) for edges, waits for vertices
        wlo = np.concatenate((elo, win.vlo)) - pad
        whi = np.concatenate((ehi + dur, win.vhi)) + pad
        cq, cp = got.q, got.p
        todo = ~got.have
        todo &= (ph.t1[cp] >= wlo[cq]) & (ph.t0[cp] <= whi[cq])
        k = np.flatnonzero(todo)
        ke, kv = k[cq[k] < ne], k[cq[k] >= ne]
        d, pe = cq[ke], cp[ke]
        got.lo[ke], got.hi[ke] = move_intervals(
            self._eu[d], self._ec[d], dur[d],
            ph.t0[pe], ph.t1[pe], ph.p0[pe], ph.w[pe], ph.rr[pe],
        )  # fmt: skip
        v, pv = cq[kv] - ne, cp[kv]
        got.lo[kv], got.hi[kv] = wait_intervals(
            self._vbox[:2, v].T, ph.t0[pv], ph.t1[pv], ph.p0[pv], ph.w[pv], ph.rr[pv]
        )
        got.have[k] = True
        isv = cq >= ne
        ie, iv = np.flatnonzero(~isv), np.flatnonzero(isv)
        safe = _complements(*_union(cq[iv] - ne, got.lo[iv], got.hi[iv]), win.vsel, win.t_min)
        moves = _runs(*_union(cq[ie], got.lo[ie], got.hi[ie]))
        return _Round(win.bound, safe, moves, esel.astype(np.uint8).tobytes())

    def _search(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_dep: float,
        ph: _Pieces,
        deadline: float | None,
    ) -> list[tuple[int, float, float]] | None:
        st = self.stats
        h, hl = self._dist_to(goal)
        if math.isinf(hl[start]):
            st.result = "unreachable"
            return None
        ds = t_dep + self._dist_from(start)
        pgrid = self._grid(ph.box)
        got = _Batch(len(self._src) + self.roadmap.n_vertices)
        f_lb = t_dep + hl[start]
        slack = self.slack0
        for k in range(ROUNDS + 1):
            bound = f_lb + slack if k < ROUNDS else _INF
            win = _Windows.make(ds, h, bound, start, goal, t_min)
            rnd = self._round(ph, pgrid, win, got)
            st.rounds = k + 1
            found = self._astar(start, goal, t_min, t_dep, hl, rnd, deadline)
            if st.result != "pruned":
                return found
            slack *= self.grow
        return None  # not reached: the unbounded round decides

    def _astar(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_dep: float,
        h: list[float],
        rnd: _Round,
        deadline: float | None,
    ) -> list[tuple[int, float, float]] | None:
        """A* over (vertex, safe interval) bounded by ``rnd.bound``; ``stats.result`` is
        "ok", a reason, or "pruned" (nothing within the bound: try a larger one).

        A state is the global index k of a safe interval ``[slo[k], shi[k]]`` (of the vertex
        whose slice holds k); ``best[k]`` its earliest arrival so far."""
        st = self.stats
        bound = rnd.bound
        voff, slo, shi = rnd.safe
        moff, mlo, mhi = rnd.moves
        esel = rnd.sel
        k0 = voff[start]
        if voff[start + 1] == k0 or slo[k0] > t_min or shi[k0] < t_dep:
            st.result = "start blocked before departure"
            return None
        if voff[goal + 1] == voff[goal] or not math.isinf(shi[voff[goal + 1] - 1]):
            st.result = "goal blocked forever"
            return None
        # heap: (f rounded to 1 ns, -g: deeper first on ties, state, vertex, parent state,
        # departure from the parent)
        heap: list[tuple[float, float, int, int, int, float]] = [
            (round(t_dep + h[start], 9), -t_dep, k0, start, -1, t_dep)
        ]
        parent: dict[int, tuple[int, float, float, int]] = {}
        best: dict[int, float] = {k0: t_dep}
        nbrs, pop, push = self._nbrs, heapq.heappop, heapq.heappush
        pruned = False
        expanded = st.expanded
        while heap:
            _f, ng, j, v, pj, tau = pop(heap)
            if j in parent:
                continue
            g = -ng
            parent[j] = (pj, tau, g, v)  # departed the parent at τ, arrived here at g
            expanded += 1
            end_j = shi[j]
            if v == goal and end_j == _INF:
                st.expanded, st.result = expanded, "ok"
                return self._unwind(parent, j)
            if deadline is not None and expanded & 63 == 0 and self.now() > deadline:
                st.expanded, st.result = expanded, "deadline"
                return None
            for w, dur, d in nbrs[v]:
                hw = h[w]
                if hw == _INF:
                    continue
                if g + dur + hw > bound:
                    pruned = True
                    continue
                if not esel[d]:  # beyond this round's batch (by rounding at the bound)
                    pruned = True
                    continue
                e0, e1 = moff.get(d, _NO_RUNS)
                for k in range(voff[w], voff[w + 1]):
                    a = slo[k] - dur
                    if a > end_j:
                        break
                    lo = g if g > a else a
                    b = shi[k] - dur
                    hi = end_j if end_j < b else b
                    if lo > hi or k in parent:
                        continue
                    t = lo  # the earliest departure outside every unsafe interval
                    for e in range(e0, e1):
                        if mhi[e] < t:
                            continue
                        if mlo[e] > t:
                            break
                        t = mhi[e]
                    if t > hi:
                        continue
                    arr = t + dur
                    f = arr + hw
                    if f > bound:
                        pruned = True
                        break  # later intervals of w only arrive later
                    if arr < best.get(k, _INF):
                        best[k] = arr
                        push(heap, (round(f, 9), -arr, k, w, j, t))
        st.expanded = expanded
        st.result = "pruned" if pruned else "no path"
        return None

    @staticmethod
    def _unwind(
        parent: dict[int, tuple[int, float, float, int]], key: int
    ) -> list[tuple[int, float, float]]:
        """(vertex, departure from the previous vertex, arrival) along the path."""
        out = []
        k = key
        while k >= 0:
            pk, tau, g, v = parent[k]
            out.append((v, tau, g))
            k = pk
        out.reverse()
        return out

    def _trajectory(self, path: list[tuple[int, float, float]], t_min: float) -> Trajectory:
        pos = self.roadmap.pos
        v0 = path[0][0]
        knots = [(t_min, float(pos[v0, 0]), float(pos[v0, 1]))]
        prev = v0
        for v, tau, arr in path[1:]:
            if tau > knots[-1][0]:
                knots.append((tau, float(pos[prev, 0]), float(pos[prev, 1])))
            knots.append((arr, float(pos[v, 0]), float(pos[v, 1])))
            prev = v
        return Trajectory(knots).simplified()


@dataclass
class _Windows:
    """Per vertex: selected (d_s + h ≤ bound) and the window [vlo, vhi] of its waits."""

    bound: float
    t_min: float
    ds: F
    h: F
    vsel: np.ndarray
    vlo: F
    vhi: F

    @staticmethod
    def make(ds: F, h: F, bound: float, start: int, goal: int, t_min: float) -> _Windows:
        """Windows of a round bounded by ``bound`` (the start's from ``t_min``, the goal's
        to infinity)."""
        with np.errstate(invalid="ignore"):  # inf - inf: a vertex cut off from the goal
            vsel = (ds + h <= bound + PAD_S) & np.isfinite(h)
            vhi = bound - h
        vsel[start] = vsel[goal] = True
        vlo = ds.copy()
        vlo[start] = t_min
        vhi[goal] = _INF
        return _Windows(bound, t_min, ds, h, vsel, vlo, vhi)


def _dijkstra(nbrs: list[list[tuple[int, float]]], source: int) -> list[float]:
    """Shortest-path times from ``source`` along ``nbrs`` (inf: unreachable). Plain Python:
    scipy's would cost every agent process ~30 MB for its import."""
    dist = [_INF] * len(nbrs)
    dist[source] = 0.0
    heap = [(0.0, source)]
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        d, v = pop(heap)
        if d > dist[v]:
            continue
        for w, dur in nbrs[v]:
            nd = d + dur
            if nd < dist[w]:
                dist[w] = nd
                push(heap, (nd, w))
    return dist
