"""TERP: the time-extended roadmap planner (best response to the reserved trajectories).

Notation (COBRA thesis): δ = time step; an edge of length l takes k = ceil(l / (v_max δ))
steps at constant speed; Φ = the reserved trajectories of the other robots. States are
(vertex, step) on the global grid t = s·δ. Moves: wait one step at a vertex, or traverse an
edge in k steps. The robot waits at ``start`` from ``t_min`` until it departs at step
ceil(t_depart / δ). Goal: be at ``goal`` at a step from which no reservation ever comes
near it again. A* with the exact spatial distance (reverse Dijkstra from the goal, in steps,
cached per goal) as heuristic, ties broken towards larger g, then lower vertex id.

From the horizon H (the step when every reserved robot is parked) on, blocking no longer
changes, so all steps ≥ H share one state layer and waiting there is pointless: the search
space is finite and the horizon comes from the reservations, not a constant.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from planner.conflicts import ConflictTable, conflict_table
from planner.drivenclock import DrivenClock
from planner.environment import RADIUS, VMAX, Roadmap
from planner.reservations import Occupancy, StepMapper, StepTable, build_step_table
from planner.trajectory import Trajectory

Reserved = Trajectory | tuple[Trajectory, float]

DELTA = 0.65
"""The default time step δ (s) of the built-in sites (the ICAPS files bring their own)."""


@dataclass(frozen=True)
class TerpParams:
    """Planner parameters: time step δ (s), body radius (m), top speed (m/s)."""

    delta: float = DELTA
    radius: float = RADIUS
    vmax: float = VMAX


@dataclass
class PlanStats:
    """What the last plan cost: expanded states, table build and search seconds."""

    expanded: int = 0
    table_s: float = 0.0
    search_s: float = 0.0
    horizon_steps: int = 0
    result: str = ""
    rounds: int = 0
    """SIPP: bounded searches run (1 when the first bound held the optimum)."""


def edge_blocked(
    dense: bytes, static: bytes, n: int, base: int, horizon: int, s: int, pieces: Sequence[int]
) -> bool:
    """Whether an edge walked through its step pieces ``pieces`` (element ids, one per
    step), entered at step ``s``, meets a blocked element: TERP's one edge check.

    ``dense`` holds one row of ``n`` elements per step from the step ``base / n`` to
    ``horizon`` (a :class:`StepTable`'s ``dense.tobytes()``), ``static`` the row every step
    from ``horizon`` on shares (``static.tobytes()``); a non-zero byte blocks."""
    for i, x in enumerate(pieces):
        si = s + i
        if si >= horizon:
            if static[x]:
                return True
        elif dense[si * n + x - base]:
            return True
    return False


@dataclass
class TerpPlanner(DrivenClock):
    """TERP for one roadmap and parameter set; keeps tables and heuristics between plans.

    ``clock`` (seconds, e.g. ``time.monotonic``) is the driver's: the planner reads no
    clock of its own; without one, plans take no ``deadline`` and time nothing.
    """

    roadmap: Roadmap
    params: TerpParams
    clock: Callable[[], float] | None = None
    table: ConflictTable = field(init=False)
    mapper: StepMapper = field(init=False)
    stats: PlanStats = field(default_factory=PlanStats)
    reference_cost: bool = False
    """The 2015 study's cost instead of the arrival step: waiting at the goal is free
    (``FreeOnTargetWaitExtension``) and every step of motion costs ``1 + motion_penalty``
    (``ControlEffortWrapper(0.01)``). Same blocking tables, so exactly as safe."""
    motion_penalty: float = 0.01

    def __post_init__(self) -> None:
        p = self.params
        self.table = conflict_table(self.roadmap, p.radius, p.vmax * p.delta)
        self.mapper = StepMapper(self.table, p.delta, p.radius)
        el = self.table.elements
        self._k = [int(k) for k in el.k.tolist()]
        # per vertex: (neighbour, k, element ids of the k pieces in walking order; public
        # for kPM's penalised search, batch.penalty); the
        # pieces of one direction are consecutive ids, so a range holds them (small)
        self.neighbours: list[list[tuple[int, int, range]]] = []
        for v in range(self.roadmap.n_vertices):
            out = []
            for w, j in sorted(self.roadmap.adj[v]):
                k = self._k[j]
                first = el.piece(j, 0, v < w)
                out.append((w, k, range(first, first + k)))
            self.neighbours.append(out)
        # per vertex: (predecessor, k) over the edges one can arrive by (one-way lanes)
        self._preds: list[list[tuple[int, int]]] = [
            [(w, self._k[j]) for w, j in sorted(self.roadmap.radj[v])]
            for v in range(self.roadmap.n_vertices)
        ]
        self._h: dict[int, list[int]] = {}

    def heuristic(self, goal: int) -> list[int]:
        """Steps from every vertex to ``goal`` on the spatial roadmap (-1: unreachable)."""
        h = self._h.get(goal)
        if h is not None:
            return h
        dist = [-1] * self.roadmap.n_vertices
        dist[goal] = 0
        heap = [(0, goal)]
        done = [False] * self.roadmap.n_vertices
        while heap:
            d, v = heapq.heappop(heap)
            if done[v]:
                continue
            done[v] = True
            for w, k in self._preds[v]:
                nd = d + k
                if dist[w] < 0 or nd < dist[w]:
                    dist[w] = nd
                    heapq.heappush(heap, (nd, w))
        self._h[goal] = dist
        return dist

    def occupancies(self, reserved: Iterable[Reserved]) -> list[Occupancy]:
        """Map reserved trajectories (with their radius, default ours) to the step grid."""
        out = []
        live = []
        for r in reserved:
            traj, rad = r if isinstance(r, tuple) else (r, self.params.radius)
            out.append(self.mapper.occupancy(traj, rad))
            live.append((traj, rad))
        self.mapper.retain(live)  # Φ of the last plan only: memory stays bounded by |Φ|
        return out

    def occupancy(self, traj: Trajectory) -> Occupancy:
        """``traj`` (a body of our radius) on the step grid: what ``extra`` obstacles of
        :meth:`plan` are made from (:mod:`execution.planning_view`)."""
        return self.mapper.occupancy(traj, self.params.radius)

    def plan(
        self,
        start: int,
        goal: int,
        t_min: float,
        t_depart: float,
        reserved: Iterable[Reserved],
        deadline: float | None = None,
        extra: Sequence[Occupancy] = (),
    ) -> Trajectory | None:
        """Optimal trajectory from ``start`` (at ``t_min``) to ``goal`` avoiding ``reserved``.

        ``deadline`` is an instant of :attr:`clock`; past it the plan returns None.
        ``extra``: more obstacles already on the step grid (:mod:`execution.planning_view`).
        """
        self._check_deadline(deadline)
        d = self.params.delta
        t0 = self.now()
        s0 = math.floor(t_min / d + 1e-9)
        s_dep = max(s0, math.ceil(max(t_depart, t_min) / d - 1e-9))
        tab = build_step_table(self.table, self.occupancies(reserved) + list(extra), s0)
        t1 = self.now()
        self.stats = PlanStats(table_s=t1 - t0, horizon_steps=tab.horizon - s0)
        if deadline is not None and t1 > deadline:
            self.stats.result = "deadline"
            return None
        steps = self._search(start, goal, s0, s_dep, tab, deadline)
        self.stats.search_s = self.now() - t1
        if steps is None:
            return None
        return self.trajectory_of(steps, t_min)

    def _search(
        self,
        start: int,
        goal: int,
        s0: int,
        s_dep: int,
        tab: StepTable,
        deadline: float | None,
    ) -> list[tuple[int, int]] | None:
        st = self.stats
        h = self.heuristic(goal)
        if h[start] < 0:
            st.result = "unreachable"
            return None
        goal_free = tab.free_from(goal)
        if goal_free is None:
            st.result = "goal blocked forever"
            return None
        for s in range(s0, s_dep):
            if tab.blocked(s, start):
                st.result = "start blocked before departure"
                return None
        n = self.table.elements.n
        H = tab.horizon
        dense = tab.dense.tobytes()
        static = tab.static.tobytes()
        nbrs = self.neighbours
        base = s0 * n
        nv = self.roadmap.n_vertices

        def key(v: int, s: int) -> int:
            return (min(s, H) - s0) * nv + v

        # cost g in steps: arrival step (default), or the reference cost (free waits at the
        # goal, motions cost 1 + penalty per step); f never below the goal's free step
        ref = self.reference_cost
        pen = 1.0 + self.motion_penalty if ref else 1.0
        f_min = 0 if ref else goal_free
        g0: float = s_dep
        f0 = max(g0 + pen * h[start], f_min)
        # heap entries: (f, -step, vertex, step, parent key, g); parents fixed when popped
        heap: list[tuple[float, int, int, int, int, float]] = [(f0, -s_dep, start, s_dep, -1, g0)]
        parent: dict[int, tuple[int, int, int]] = {}
        seen: set[int] = {key(start, s_dep)}
        expanded = 0
        while heap:
            _, _, v, s, pk, g = heapq.heappop(heap)
            kv = key(v, s)
            if kv in parent:
                continue
            parent[kv] = (pk, v, s)
            expanded += 1
            if v == goal and s >= goal_free:
                st.expanded, st.result = expanded, "ok"
                return self.unwind(parent, kv)
            if deadline is not None and expanded & 255 == 0 and self.now() > deadline:
                st.expanded, st.result = expanded, "deadline"
                return None
            # wait one step (only useful while blocking still changes)
            if s < H and not dense[(s * n + v) - base]:
                s1 = s + 1
                k1 = key(v, s1)
                if ref or k1 not in seen:
                    seen.add(k1)
                    g1 = g if ref and v == goal else g + 1
                    heapq.heappush(heap, (max(g1 + pen * h[v], f_min), -s1, v, s1, kv, g1))
            for w, k, pieces in nbrs[v]:
                hw = h[w]
                if hw < 0 or edge_blocked(dense, static, n, base, H, s, pieces):
                    continue
                s1 = s + k
                k1 = key(w, s1)
                if s1 < H and not ref:
                    if k1 in seen:
                        continue
                    seen.add(k1)
                elif k1 in parent:
                    continue
                g1 = g + pen * k
                heapq.heappush(heap, (max(g1 + pen * hw, f_min), -s1, w, s1, kv, g1))
        st.expanded, st.result = expanded, "no path"
        return None

    @staticmethod
    def unwind(parent: dict[int, tuple[int, int, int]], kv: int) -> list[tuple[int, int]]:
        """(vertex, arrival step) of every state on the path to ``kv`` in a search's
        ``parent`` map, first = (start, departure)."""
        out = []
        while kv != -1:
            pk, v, s = parent[kv]
            out.append((v, s))
            kv = pk
        out.reverse()
        return out

    def trajectory_of(self, steps: Sequence[tuple[int, int]], t_min: float) -> Trajectory:
        """The trajectory through ``steps`` ((vertex, arrival step) pairs), waiting at the
        first vertex from ``t_min``."""
        d = self.params.delta
        pos = self.roadmap.pos
        v0, s_dep = steps[0]
        knots = [(t_min, float(pos[v0, 0]), float(pos[v0, 1]))]
        for v, s in steps:
            t = s * d
            if t > knots[-1][0] + 1e-12:
                knots.append((t, float(pos[v, 0]), float(pos[v, 1])))
        # straight runs at constant speed become one piece: ~4x fewer knots on the wire
        return Trajectory(_drop_waits(knots)).simplified()


def _drop_waits(knots: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
    """Remove interior knots inside a run of equal positions (keeps first and last)."""
    out: list[tuple[float, float, float]] = []
    for i, k in enumerate(knots):
        if 0 < i < len(knots) - 1:
            prev, nxt = knots[i - 1], knots[i + 1]
            if prev[1:] == k[1:] == nxt[1:]:
                continue
        out.append(k)
    return out


_PLANNERS: dict[tuple[str, TerpParams], TerpPlanner] = {}


def planner_for(
    roadmap: Roadmap, params: TerpParams, clock: Callable[[], float] | None = None
) -> TerpPlanner:
    """A cached :class:`TerpPlanner` for this roadmap geometry and parameters."""
    key = (roadmap.fingerprint(), params)
    p = _PLANNERS.get(key)
    if p is None or p.roadmap is not roadmap:
        p = TerpPlanner(roadmap, params, clock)
        _PLANNERS[key] = p
    elif clock is not None:
        p.clock = clock
    return p


def plan_best_response(
    roadmap: Roadmap,
    start: int | str,
    goal: int | str,
    t_min: float,
    t_depart: float,
    reserved: Iterable[Reserved],
    params: TerpParams | None = None,
    deadline: float | None = None,
    clock: Callable[[], float] | None = None,
) -> Trajectory | None:
    """Best-response trajectory (see module docstring); None if none or past ``deadline``.

    ``start``/``goal`` are vertex ids or names; ``reserved`` are the other robots'
    trajectories (optionally paired with their radius); ``deadline`` is an instant of
    ``clock`` (needed with a deadline).
    """
    p = params or TerpParams()
    s = roadmap.index[start] if isinstance(start, str) else int(start)
    g = roadmap.index[goal] if isinstance(goal, str) else int(goal)
    return planner_for(roadmap, p, clock).plan(s, g, t_min, t_depart, reserved, deadline)
