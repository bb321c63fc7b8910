"""Well-formedness check of an infrastructure.

An infrastructure is *well-formed* when any two endpoints a, b can be joined by a roadmap
path on which a robot never comes into conflict with a body parked at any other endpoint.
"Conflict" is the one notion of :mod:`planner.conflicts`: a vertex or edge is blocked by an
endpoint e when a body on it could touch a body of the same radius parked at e.

Method: every vertex and edge gets its set of blocking endpoints. Elements blocked by
nobody form the free graph F, contracted into its connected components. For a pair (a, b)
the usable graph is F plus the elements whose blockers are a subset of {a, b}; a search on
that small graph decides the pair. Failing pairs are explained by the endpoints blocking a
least-blocked path between them. With one-way edges the pair is decided by two searches
(a to b and b to a) along the permitted directions on the usable graph.
"""

from __future__ import annotations

import heapq
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from planner.conflicts import blocked_by_points
from planner.environment import EnvError, Environment, with_margin


@dataclass
class PairFailure:
    """Endpoints ``a`` and ``b`` cannot be joined; ``blockers`` are in the way."""

    a: str
    b: str
    blockers: list[str]


@dataclass
class WellFormedReport:
    """Result of :func:`check_well_formed`."""

    environment: str
    radius: float
    vertices: int
    edges: int
    endpoints: int
    connected: bool
    failing_pairs: int
    failures: list[PairFailure] = field(default_factory=list)

    @property
    def well_formed(self) -> bool:
        """True when the roadmap is connected and every endpoint pair can be joined."""
        return self.connected and self.failing_pairs == 0

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dictionary."""
        return {
            "environment": self.environment,
            "radius": self.radius,
            "vertices": self.vertices,
            "edges": self.edges,
            "endpoints": self.endpoints,
            "connected": self.connected,
            "well_formed": self.well_formed,
            "failing_pairs": self.failing_pairs,
            "failures": [{"a": f.a, "b": f.b, "blockers": f.blockers} for f in self.failures],
        }


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.p = list(range(n))

    def find(self, x: int) -> int:
        p = self.p
        while p[x] != x:
            p[x] = p[p[x]]
            x = p[x]
        return x

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.p[max(ra, rb)] = min(ra, rb)


def check_well_formed(
    env: Environment, radius: float | None = None, max_reported: int = 50
) -> WellFormedReport:
    """Decide whether ``env`` is a well-formed infrastructure for bodies of ``radius``."""
    r = env.robot.radius if radius is None else radius
    rm = env.roadmap
    names = env.endpoint_names
    ev = np.array([env.endpoints[n] for n in names], dtype=np.int64)
    vblk, eblk = blocked_by_points(rm, rm.pos[ev], r)
    vb: list[set[int]] = [set() for _ in range(rm.n_vertices)]
    ebl: list[set[int]] = [set() for _ in range(rm.n_edges)]
    for i in range(len(ev)):
        for v in vblk[i].tolist():
            vb[v].add(i)
        for e in eblk[i].tolist():
            ebl[e].add(i)
    edges = rm.edges.tolist()

    whole = _UnionFind(rm.n_vertices)
    free = _UnionFind(rm.n_vertices)
    by_blockers: dict[frozenset[int], list[int]] = defaultdict(list)
    for j, (u, v) in enumerate(edges):
        whole.union(u, v)
        if not ebl[j]:
            free.union(u, v)
        elif len(ebl[j]) <= 2:
            by_blockers[frozenset(ebl[j])].append(j)
    connected = len({whole.find(v) for v in range(rm.n_vertices)}) == 1

    def node(v: int) -> int:
        # free vertices stand for their component (ids >= 0), others for themselves (< 0)
        return free.find(v) if not vb[v] else -1 - v

    failing: list[tuple[int, int]] = []
    for ia in range(len(ev)):
        for ib in range(ia + 1, len(ev)):
            if rm.oneway_from:
                ok = _reaches(ia, ib, ev, vb, ebl, rm.adj) and _reaches(ib, ia, ev, vb, ebl, rm.adj)
            else:
                ok = _joinable(ia, ib, ev, vb, edges, by_blockers, node)
            if not ok:
                failing.append((ia, ib))
    failures = [
        PairFailure(
            names[ia], names[ib], [names[x] for x in _blockers(rm.adj, ev, ia, ib, vb, ebl)]
        )
        for ia, ib in failing[:max_reported]
    ]
    return WellFormedReport(
        environment=env.source or env.name,
        radius=r,
        vertices=rm.n_vertices,
        edges=rm.n_edges,
        endpoints=len(ev),
        connected=connected,
        failing_pairs=len(failing),
        failures=failures,
    )


def _joinable(
    ia: int,
    ib: int,
    ev: np.ndarray,
    vb: list[set[int]],
    edges: list[list[int]],
    by_blockers: dict[frozenset[int], list[int]],
    node: Callable[[int], int],
) -> bool:
    """Can endpoints ``ia`` and ``ib`` be joined using elements blocked only by them?"""
    allowed = {ia, ib}
    a, b = int(ev[ia]), int(ev[ib])
    if not (vb[a] <= allowed and vb[b] <= allowed):
        return False
    adj: dict[int, list[int]] = defaultdict(list)
    for key in (frozenset((ia,)), frozenset((ib,)), frozenset((ia, ib))):
        for j in by_blockers.get(key, ()):
            u, v = edges[j]
            if vb[u] <= allowed and vb[v] <= allowed:
                nu, nv = node(u), node(v)
                adj[nu].append(nv)
                adj[nv].append(nu)
    src, dst = node(a), node(b)
    if src == dst:
        return True
    seen = {src}
    queue = deque([src])
    while queue:
        x = queue.popleft()
        for y in adj.get(x, ()):
            if y == dst:
                return True
            if y not in seen:
                seen.add(y)
                queue.append(y)
    return False


def _reaches(
    ia: int,
    ib: int,
    ev: np.ndarray,
    vb: list[set[int]],
    ebl: list[set[int]],
    adj: list[list[tuple[int, int]]],
) -> bool:
    """On a roadmap with one-way edges: can endpoint ``ia`` drive to ``ib`` unblocked?"""
    allowed = {ia, ib}
    a, b = int(ev[ia]), int(ev[ib])
    if not (vb[a] <= allowed and vb[b] <= allowed):
        return False
    seen = {a}
    queue = deque([a])
    while queue:
        x = queue.popleft()
        if x == b:
            return True
        for y, j in adj[x]:
            if y not in seen and ebl[j] <= allowed and vb[y] <= allowed:
                seen.add(y)
                queue.append(y)
    return False


def _blockers(
    adj: list[list[tuple[int, int]]],
    ev: np.ndarray,
    ia: int,
    ib: int,
    vb: list[set[int]],
    ebl: list[set[int]],
) -> list[int]:
    """Endpoints (indices) that block a least-blocked path from endpoint ia to ib."""
    allowed = {ia, ib}
    src, dst = int(ev[ia]), int(ev[ib])
    big = 1_000_000
    dist = {src: len(vb[src] - allowed) * big}
    prev: dict[int, tuple[int, int]] = {}
    heap = [(dist[src], src)]
    while heap:
        d, x = heapq.heappop(heap)
        if d > dist.get(x, 1 << 62):
            continue
        if x == dst:
            break
        for y, j in adj[x]:
            nd = d + 1 + big * (len(ebl[j] - allowed) + len(vb[y] - allowed))
            if nd < dist.get(y, 1 << 62):
                dist[y] = nd
                prev[y] = (x, j)
                heapq.heappush(heap, (nd, y))
    if dst not in dist:
        return []
    out: set[int] = set(vb[dst] - allowed)
    x = dst
    while x != src:
        px, j = prev[x]
        out |= ebl[j] - allowed
        out |= vb[px] - allowed
        x = px
    return sorted(out)


def largest_margin(env: Environment, upto: float, tol: float = 0.01) -> float:
    """The largest safety margin (m, within ``tol``, at most ``upto``) for which ``env``
    stays well-formed (every pair of endpoints joinable past parked robots)."""
    lo, hi = 0.0, upto
    while hi - lo > tol:
        mid = (lo + hi) / 2
        rep = check_well_formed(env, env.robot.radius + mid, max_reported=0)
        if rep.connected and rep.failing_pairs == 0:
            lo = mid
        else:
            hi = mid
    return lo


def with_checked_margin(env: Environment, margin: float) -> Environment:
    """``env`` with robots ``margin`` m wider (:func:`planner.environment.with_margin`),
    if it stays well-formed for them; else EnvError naming the largest margin that does.
    (Robots parked closer than the wider bodies allow would touch before anyone moves.)"""
    wide = with_margin(env, margin)
    if margin == 0.0:
        return wide
    rep = check_well_formed(wide, max_reported=0)
    if rep.connected and rep.failing_pairs == 0:
        return wide
    best = largest_margin(env, margin)
    raise EnvError(
        f"{env.name} is not well-formed for robots of radius {wide.robot.radius:g} m "
        f"({env.robot.radius:g} + margin {margin:g}): {rep.failing_pairs} endpoint pairs "
        f"cannot be joined past parked robots; the largest margin it allows is {best:.2f} m"
    )
