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

Bookkeeping: Φ is flattened into pieces (a reserved robot stands at its first point before
its start and at its last forever after its end). Wait intervals of every vertex near Φ come
in one numpy batch per plan (uniform grid over the roadmap's vertices); move intervals are
computed when a vertex is expanded, for all its out-edges and those of the vertices near the
top of the heap in one batch (a grid over Φ's pieces finds the nearby ones). The planner
keeps no state between plans but the heuristics (per goal).

Every returned plan is checked with the independent judge (:mod:`planner.collision`); a
plan that fails it (a defect) is refused (``stats.result = "judge"``).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from planner.collision import first_conflict
from planner.drivenclock import DrivenClock
from planner.environment import Roadmap
from planner.intervals import F, move_intervals, wait_intervals
from planner.terp import PlanStats, Reserved, TerpParams
from planner.trajectory import Trajectory

_INF = math.inf
_PREFETCH = 24  # heap entries whose vertices get their out-edges in the same batch


@dataclass
class _Pieces:
    """Φ as flat arrays of linear pieces, with inflated bounding boxes."""

    t0: F
    t1: F
    p0: F
    w: F
    rr: F
    box: F  # (n, 4) xmin, ymin, xmax, ymax, inflated by rr


def _pieces(reserved: Iterable[Reserved], radius: float, t_from: float) -> _Pieces:
    t0s, t1s, p0s, ws, rrs = [], [], [], [], []
    for r in reserved:
        traj, rad = r if isinstance(r, tuple) else (r, radius)
        t, xy = np.asarray(traj.t), np.asarray(traj.xy)
        n = len(t)
        a0 = np.concatenate(([min(t_from, t[0])], t))  # before its start: at its first point
        a1 = np.concatenate((t, [_INF]))
        p = np.vstack((xy[:1], xy))
        dt = np.diff(t)
        v = np.zeros((n + 1, 2))
        if n > 1:
            v[1:n] = np.diff(xy, axis=0) / dt[:, None]
        keep = a1 >= t_from
        keep[0] &= a1[0] > a0[0]
        t0s.append(a0[keep])
        t1s.append(a1[keep])
        p0s.append(p[keep])
        ws.append(v[keep])
        rrs.append(np.full(int(keep.sum()), radius + rad))
    if not t0s:
        z = np.zeros(0)
        return _Pieces(z, z, np.zeros((0, 2)), np.zeros((0, 2)), z, np.zeros((0, 4)))
    t0, t1 = np.concatenate(t0s), np.concatenate(t1s)
    p0, w, rr = np.vstack(p0s), np.vstack(ws), np.concatenate(rrs)
    p1 = p0 + np.where(np.isinf(t1), 0.0, t1 - t0)[:, None] * w
    box = np.hstack((np.minimum(p0, p1) - rr[:, None], np.maximum(p0, p1) + rr[:, None]))
    return _Pieces(t0, t1, p0, w, rr, box)


class _Grouped:
    """Closed intervals (NaN = none) grouped by an integer id, sorted by start."""

    def __init__(self, ids: np.ndarray, lo: F, hi: F) -> None:
        ok = ~np.isnan(lo)
        ids, lo, hi = ids[ok], lo[ok], hi[ok]
        order = np.lexsort((lo, ids))
        self._by: dict[int, list[tuple[float, float]]] = {}
        for i, a, b in zip(
            ids[order].tolist(), lo[order].tolist(), hi[order].tolist(), strict=True
        ):
            self._by.setdefault(i, []).append((a, b))
        self._merged: dict[int, list[tuple[float, float]]] = {}

    def merged(self, i: int) -> list[tuple[float, float]]:
        """The union of the intervals of id ``i``, as sorted disjoint closed intervals."""
        m = self._merged.get(i)
        if m is None:
            m = self._merged[i] = _merge(self._by.get(i, ()))
        return m


def _merge(pairs: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    """Union of closed intervals given sorted by start."""
    out: list[list[float]] = []
    for a, b in pairs:
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _complement(unsafe: list[tuple[float, float]], t_from: float) -> list[tuple[float, float]]:
    """Safe intervals [a, b] from ``t_from`` on (boundaries touch, never overlap, a collision)."""
    out = []
    a = t_from
    for lo, hi in unsafe:
        if hi < a:
            continue
        if lo > a:
            out.append((a, lo))
        a = max(a, hi)
        if math.isinf(a):
            return out
    out.append((a, _INF))
    return out


@dataclass
class SippPlanner(DrivenClock):
    """SIPP for one roadmap; ``params.delta`` is unused (there is no time grid)."""

    roadmap: Roadmap
    params: TerpParams
    clock: Callable[[], float] | None = None
    """The driver's clock (as for :class:`~planner.terp.TerpPlanner`): none, no deadlines."""
    stats: PlanStats = field(default_factory=PlanStats)

    def __post_init__(self) -> None:
        rm = self.roadmap
        vmax = self.params.vmax
        self._nbrs: list[list[tuple[int, float]]] = [
            [(w, float(rm.lengths[j]) / vmax) for w, j in sorted(rm.adj[v])]
            for v in range(rm.n_vertices)
        ]
        self._h: dict[int, list[float]] = {}
        # directed edges 2j (u -> v) and 2j + 1 (v -> u) of undirected edge j = (u, v)
        e = rm.edges
        src = np.column_stack((e[:, 0], e[:, 1])).ravel()
        dst = np.column_stack((e[:, 1], e[:, 0])).ravel()
        self._eid = {(int(x), int(y)): i for i, (x, y) in enumerate(zip(src, dst, strict=True))}
        self._eu = rm.pos[src]
        self._edur = np.repeat(rm.lengths, 2) / vmax
        with np.errstate(divide="ignore", invalid="ignore"):
            self._ec = (rm.pos[dst] - rm.pos[src]) / self._edur[:, None]
        lo = np.minimum(rm.pos[e[:, 0]], rm.pos[e[:, 1]])
        hi = np.maximum(rm.pos[e[:, 0]], rm.pos[e[:, 1]])
        self._cell = max(1.0, float(np.median(rm.lengths)) if len(e) else 1.0)
        self._vgrid = self._grid(rm.pos, rm.pos)
        self._ebox = np.hstack((lo, hi))
        self._out = [
            np.asarray(sorted(self._eid[(v, w)] for w, _ in self._nbrs[v]), dtype=np.int64)
            for v in range(rm.n_vertices)
        ]

    def _grid(self, lo: F, hi: F) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Uniform grid as CSR: sorted cell keys, start offsets, ids of the boxes per cell."""
        keys, ids = self._cells(lo, hi)
        order = np.argsort(keys, kind="stable")
        keys, ids = keys[order], ids[order]
        uk, starts = np.unique(keys, return_index=True)
        return uk, np.append(starts, len(keys)), ids

    def _cells(self, lo: F, hi: F) -> tuple[np.ndarray, np.ndarray]:
        """(cell key, box id) for every grid cell each box [lo, hi] touches."""
        cs = self._cell
        ilo = np.floor(lo / cs).astype(np.int64)
        ihi = np.floor(hi / cs).astype(np.int64)
        nx, ny = ihi[:, 0] - ilo[:, 0] + 1, ihi[:, 1] - ilo[:, 1] + 1
        cnt = nx * ny
        box = np.repeat(np.arange(len(lo)), cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        cx = ilo[box, 0] + k // ny[box]
        cy = ilo[box, 1] + k % ny[box]
        return (cx << 32) + cy, box

    def _pairs(
        self, grid: tuple[np.ndarray, np.ndarray, np.ndarray], box: F
    ) -> tuple[np.ndarray, np.ndarray]:
        """(piece, item) pairs sharing a grid cell (unique): candidates for exact tests."""
        uk, starts, ids = grid
        if len(uk) == 0 or len(box) == 0:
            z = np.zeros(0, dtype=np.int64)
            return z, z
        keys, piece = self._cells(box[:, :2], box[:, 2:])
        j = np.searchsorted(uk, keys)
        j = np.minimum(j, len(uk) - 1)
        hit = uk[j] == keys
        j, piece = j[hit], piece[hit]
        cnt = starts[j + 1] - starts[j]
        rep = np.repeat(np.arange(len(j)), cnt)
        off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        items = ids[starts[j][rep] + off]
        pair = np.unique(piece[rep] * (len(ids) + 1) + items)
        return pair // (len(ids) + 1), pair % (len(ids) + 1)

    def heuristic(self, goal: int) -> list[float]:
        """Shortest-path time (s) from every vertex to ``goal`` (inf: unreachable)."""
        h = self._h.get(goal)
        if h is not None:
            return h
        dist = [_INF] * self.roadmap.n_vertices
        dist[goal] = 0.0
        heap = [(0.0, goal)]
        while heap:
            d, v = heapq.heappop(heap)
            if d > dist[v]:
                continue
            for w, dur in self._nbrs[v]:
                nd = d + dur
                if nd < dist[w]:
                    dist[w] = nd
                    heapq.heappush(heap, (nd, w))
        self._h[goal] = dist
        return dist

    def plan(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_depart: float,
        reserved: Iterable[Reserved],
        deadline: float | None = None,
    ) -> Trajectory | None:
        """Earliest-arrival trajectory (same contract as :meth:`TerpPlanner.plan`)."""
        self._check_deadline(deadline)
        t_start = self.now()
        reserved = list(reserved)
        ph = _pieces(reserved, self.params.radius, t_min)
        self.stats = PlanStats(table_s=self.now() - t_start)
        path = self._search(start, goal, t_min, max(t_min, t_depart), ph, deadline)
        self.stats.search_s = self.now() - t_start - self.stats.table_s
        if path is None:
            return None
        traj = self._trajectory(path, t_min)
        r = self.params.radius
        for res in reserved:
            other, rad = res if isinstance(res, tuple) else (res, r)
            if first_conflict(traj, other, r, rad) is not None:
                self.stats.result = "judge"
                return None
        return traj

    # ------------------------------------------------------------------ intervals
    def _vertex_table(self, ph: _Pieces) -> _Grouped:
        """Wait intervals of Φ at every vertex near it."""
        pos = self.roadmap.pos
        pi, vi = self._pairs(self._vgrid, ph.box)
        b = ph.box[pi]
        p = pos[vi]
        m = (p[:, 0] > b[:, 0]) & (p[:, 0] < b[:, 2]) & (p[:, 1] > b[:, 1]) & (p[:, 1] < b[:, 3])
        pi, vi = pi[m], vi[m]
        lo, hi = wait_intervals(pos[vi], ph.t0[pi], ph.t1[pi], ph.p0[pi], ph.w[pi], ph.rr[pi])
        return _Grouped(vi, lo, hi)

    def _out_edges(
        self, ph: _Pieces, pgrid: tuple[np.ndarray, np.ndarray, np.ndarray], vs: list[int]
    ) -> _Grouped:
        """Unsafe departures of every edge out of the vertices ``vs`` (by directed edge id);
        one numpy batch for several vertices: its fixed cost dominates for one."""
        d_all = np.concatenate([self._out[v] for v in vs])
        eb_all = self._ebox[d_all // 2]
        qi, pi = self._pairs(pgrid, eb_all)
        b, eb = ph.box[pi], eb_all[qi]
        m = (eb[:, 0] < b[:, 2]) & (eb[:, 2] > b[:, 0])
        m &= (eb[:, 1] < b[:, 3]) & (eb[:, 3] > b[:, 1])
        pi, d = pi[m], d_all[qi[m]]
        if len(d) == 0:
            return _Grouped(d, np.zeros(0), np.zeros(0))
        lo, hi = move_intervals(
            self._eu[d], self._ec[d], self._edur[d],
            ph.t0[pi], ph.t1[pi], ph.p0[pi], ph.w[pi], ph.rr[pi],
        )  # fmt: skip
        return _Grouped(d, lo, hi)

    # ------------------------------------------------------------------ search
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
        h = self.heuristic(goal)
        if math.isinf(h[start]):
            st.result = "unreachable"
            return None
        verts = self._vertex_table(ph)
        pgrid = self._grid(ph.box[:, :2], ph.box[:, 2:])
        safe: dict[int, list[tuple[float, float]]] = {}
        out: dict[int, _Grouped] = {}
        eid = self._eid

        def vsafe(v: int) -> list[tuple[float, float]]:
            s = safe.get(v)
            if s is None:
                s = safe[v] = _complement(verts.merged(v), t_min)
            return s

        s0 = vsafe(start)
        if not s0 or s0[0][0] > t_min or s0[0][1] < t_dep:
            st.result = "start blocked before departure"
            return None
        if not math.isinf(vsafe(goal)[-1][1]):
            st.result = "goal blocked forever"
            return None
        # heap: (f rounded to 1 ns, -g: deeper first on ties, vertex, interval index,
        # parent key, departure from the parent); key = (vertex, interval index)
        heap: list[tuple[float, float, int, int, tuple[int, int] | None, float]] = [
            (round(t_dep + h[start], 9), -t_dep, start, 0, None, t_dep)
        ]
        parent: dict[tuple[int, int], tuple[tuple[int, int] | None, float, float]] = {}
        best: dict[tuple[int, int], float] = {(start, 0): t_dep}
        expanded = 0
        while heap:
            _f, ng, v, i, pk, tau = heapq.heappop(heap)
            g = -ng
            key = (v, i)
            if key in parent:
                continue
            parent[key] = (pk, tau, g)  # departed the parent at τ, arrived here at g
            expanded += 1
            ints = vsafe(v)
            if v == goal and math.isinf(ints[i][1]):
                st.expanded, st.result = expanded, "ok"
                return self._unwind(parent, key)
            if deadline is not None and expanded & 63 == 0 and self.now() > deadline:
                st.expanded, st.result = expanded, "deadline"
                return None
            end_i = ints[i][1]
            edges = out.get(v)
            if edges is None:
                # prefetch: vertices near the top of the heap are likely expanded next
                batch = [v] + list({e[2] for e in heap[:_PREFETCH] if e[2] not in out} - {v})
                edges = self._out_edges(ph, pgrid, batch)
                for x in batch:
                    out[x] = edges
            for w, dur in self._nbrs[v]:
                hw = h[w]
                if math.isinf(hw):
                    continue
                eu = edges.merged(eid[(v, w)])
                for j, (a, b) in enumerate(vsafe(w)):
                    if a > end_i + dur:
                        break
                    lo = max(g, a - dur)
                    hi = min(end_i, b - dur)
                    if lo > hi or (w, j) in parent:
                        continue
                    dep = _earliest(eu, lo, hi)
                    if dep is None:
                        continue
                    arr = dep + dur
                    if arr < best.get((w, j), _INF):
                        best[(w, j)] = arr
                        heapq.heappush(heap, (round(arr + hw, 9), -arr, w, j, key, dep))
        st.expanded, st.result = expanded, "no path"
        return None

    @staticmethod
    def _unwind(
        parent: dict[tuple[int, int], tuple[tuple[int, int] | None, float, float]],
        key: tuple[int, int],
    ) -> list[tuple[int, float, float]]:
        """(vertex, departure from the previous vertex, arrival) along the path."""
        out = []
        k: tuple[int, int] | None = key
        while k is not None:
            pk, tau, g = parent[k]
            out.append((k[0], tau, g))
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


def _earliest(unsafe: list[tuple[float, float]], lo: float, hi: float) -> float | None:
    """Earliest τ in [lo, hi] outside every (closed, sorted, disjoint) unsafe interval."""
    t = lo
    for a, b in unsafe:
        if b < t:
            continue
        if a > t:
            break
        t = b  # a ≤ t ≤ b: leave at the end of this unsafe interval
    return t if t <= hi else None
