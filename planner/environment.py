"""Environment model: workspace polygons, roadmap graph, endpoints and robot body.

All quantities are SI: metres, seconds, metres per second.

* workspace = a simple ``boundary`` polygon and ``obstacles`` polygons inside it;
* roadmap = an undirected graph of named vertices with 2-D coordinates and edges
  with lengths (:class:`Roadmap`, integer vertex ids inside, names at the edges);
* endpoints = a subset of roadmap vertices with stable names (``E0``, ``E1``, …);
* robots are discs of radius ``r`` moving at most ``v_max`` (:class:`RobotSpec`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Final

import numpy as np

if TYPE_CHECKING:
    import networkx as nx
    from shapely.geometry import Polygon

Point = tuple[float, float]


class EnvError(ValueError):
    """A user-facing problem with an environment: one line, names what is wrong."""


RADIUS: Final[float] = 0.5
"""The default body radius (m) of a robot (the built-in sites' robots, the planners)."""
VMAX: Final[float] = 1.0
"""The default top speed (m/s) of a robot."""
MARGIN: Final[float] = 0.0
"""The default safety margin (m): added to the body radius in planning and in the judge
(:func:`with_margin`) for bodies that lag or track their paths with an error."""


@dataclass(frozen=True)
class RobotSpec:
    """The robot body: a disc of ``radius`` metres moving at most ``vmax`` m/s."""

    radius: float = RADIUS
    vmax: float = VMAX


class Roadmap:
    """Roadmap graph with integer vertex ids, names and coordinates.

    ``pos[i]`` is the position of vertex ``i`` in metres; ``edges[j] = (u, v)`` with
    ``u < v``; ``lengths[j]`` is the Euclidean edge length. Edges are two-way unless
    listed in ``oneway`` as ``(from, to)``: ``oneway_from[j]`` is then the only vertex edge
    ``j`` may be entered from. ``adj[v]`` lists the (neighbour, edge) pairs one can move
    to from ``v``; ``radj[v]`` those one can arrive from (the same lists without one-way
    edges).
    """

    def __init__(
        self,
        names: Sequence[str],
        positions: Sequence[Point] | np.ndarray,
        edges: Iterable[tuple[int, int]],
        oneway: Iterable[tuple[int, int]] = (),
    ) -> None:
        self.names: list[str] = list(names)
        self.pos: np.ndarray = np.asarray(positions, dtype=float).reshape(-1, 2)
        if len(self.names) != len(self.pos):
            raise EnvError("roadmap: number of names and positions differ")
        if len(set(self.names)) != len(self.names):
            raise EnvError("roadmap: vertex names are not unique")
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        seen: set[tuple[int, int]] = set()
        directed: dict[tuple[int, int], set[int]] = {}
        for u, v in oneway:
            if u != v:
                directed.setdefault((min(u, v), max(u, v)), set()).add(u)
        for u, v in list(edges) + list(directed):
            if u == v:
                continue
            if not (0 <= u < len(self.names) and 0 <= v < len(self.names)):
                raise EnvError(f"roadmap: edge ({u}, {v}) names a vertex that does not exist")
            seen.add((min(u, v), max(u, v)))
        self.edges: np.ndarray = np.array(sorted(seen), dtype=np.int64).reshape(-1, 2)
        d = self.pos[self.edges[:, 1]] - self.pos[self.edges[:, 0]]
        self.lengths: np.ndarray = np.hypot(d[:, 0], d[:, 1])
        #: edge id -> the vertex a one-way edge starts at (two-way edges are absent)
        self.oneway_from: dict[int, int] = {}
        self.adj: list[list[tuple[int, int]]] = [[] for _ in self.names]
        self.radj: list[list[tuple[int, int]]] = self.adj
        if directed:
            self.radj = [[] for _ in self.names]
        for j, (u, v) in enumerate(self.edges.tolist()):
            src = directed.get((u, v), {u, v})
            if len(src) == 1:
                self.oneway_from[j] = next(iter(src))
            for a, b in ((u, v), (v, u)):
                if a in src:
                    self.adj[a].append((b, j))
                    if directed:
                        self.radj[b].append((a, j))

    def oneway_pairs(self) -> list[tuple[int, int]]:
        """The one-way edges as (from, to) vertex pairs."""
        out = []
        for j, a in sorted(self.oneway_from.items()):
            u, v = self.edges[j].tolist()
            out.append((a, v if a == u else u))
        return out

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return len(self.names)

    @property
    def n_edges(self) -> int:
        """Number of undirected edges."""
        return int(len(self.edges))

    def graph(self) -> nx.Graph:
        """A networkx view: nodes by id with ``name`` and ``pos``, edges with ``length``."""
        import networkx as nx  # imported here: agent processes never need it

        g = nx.Graph()
        for i, n in enumerate(self.names):
            g.add_node(i, name=n, pos=(float(self.pos[i, 0]), float(self.pos[i, 1])))
        for j, (u, v) in enumerate(self.edges.tolist()):
            g.add_edge(u, v, length=float(self.lengths[j]), id=j)
        return g

    def fingerprint(self) -> str:
        """A stable hash of the geometry (positions and edges), for on-disk caches."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(np.round(self.pos, 6)).tobytes())
        h.update(np.ascontiguousarray(self.edges).tobytes())
        if self.oneway_from:
            h.update(repr(sorted(self.oneway_from.items())).encode())
        return h.hexdigest()[:20]


@dataclass
class Environment:
    """A site: workspace polygons, roadmap, named endpoints and the robot body."""

    name: str
    boundary: list[Point]
    obstacles: list[list[Point]]
    roadmap: Roadmap
    endpoints: dict[str, int]
    robot: RobotSpec = field(default_factory=RobotSpec)
    source: str = ""

    @property
    def endpoint_names(self) -> list[str]:
        """Endpoint names in their stable order."""
        return list(self.endpoints)

    def endpoint_vertex(self, name: str) -> int:
        """The roadmap vertex id of endpoint ``name``; :class:`EnvError` if unknown."""
        try:
            return self.endpoints[name]
        except KeyError:
            raise EnvError(f"{self.name}: {name!r} is not an endpoint") from None

    def endpoint_position(self, name: str) -> Point:
        """Coordinates of endpoint ``name`` in metres."""
        p = self.roadmap.pos[self.endpoint_vertex(name)]
        return (float(p[0]), float(p[1]))

    def free_space(self, inflate: float = 0.0) -> Polygon:
        """The workspace minus obstacles; with ``inflate`` > 0, shrunk by that margin."""
        from shapely.geometry import Polygon  # (lazy: agents load cached sites without it)

        free = Polygon(self.boundary)
        for ob in self.obstacles:
            free = free.difference(Polygon(ob))
        if inflate > 0:
            free = free.buffer(-inflate)
        return free

    def validate(self) -> None:
        """Raise :class:`EnvError` with a one-line reason if the environment is malformed."""
        from shapely.geometry import Polygon
        from shapely.validation import explain_validity

        where = self.source or self.name
        if len(self.boundary) < 3:
            raise EnvError(f"{where}: boundary needs at least 3 points")
        for label, poly in [("boundary", self.boundary)] + [
            (f"obstacle {i}", ob) for i, ob in enumerate(self.obstacles)
        ]:
            if len(poly) < 3:
                raise EnvError(f"{where}: {label} needs at least 3 points")
            if not np.all(np.isfinite(np.asarray(poly, dtype=float))):
                raise EnvError(f"{where}: {label} has a non-finite coordinate")
            shp = Polygon(poly)
            if not shp.is_valid:
                raise EnvError(
                    f"{where}: {label} is not a simple polygon ({explain_validity(shp)})"
                )
        rm = self.roadmap
        if rm.n_vertices == 0:
            raise EnvError(f"{where}: the roadmap is empty")
        if not np.all(np.isfinite(rm.pos)):
            raise EnvError(f"{where}: a roadmap vertex has a non-finite coordinate")
        if not self.endpoints:
            raise EnvError(f"{where}: no endpoints")
        for name, v in self.endpoints.items():
            if not 0 <= v < rm.n_vertices:
                raise EnvError(f"{where}: endpoint {name} is not on the roadmap")
        if len(set(self.endpoints.values())) != len(self.endpoints):
            raise EnvError(f"{where}: two endpoints share one roadmap vertex")
        if not (self.robot.radius > 0 and self.robot.vmax > 0):
            raise EnvError(f"{where}: robot radius and speed must be positive")


def with_margin(env: Environment, margin: float) -> Environment:
    """``env`` with its robots ``margin`` metres wider: every planner, the judge and the
    trajectories' published radius then use ``radius + margin``. EnvError unless
    ``margin`` is a finite number >= 0."""
    if not (margin >= 0.0 and margin < float("inf")):
        raise EnvError(f"the safety margin must be a finite number of metres >= 0, not {margin}")
    if margin == 0.0:
        return env
    robot = RobotSpec(radius=env.robot.radius + margin, vmax=env.robot.vmax)
    return replace(env, robot=robot)


def make_roadmap(positions: Sequence[Point], edges: Iterable[tuple[int, int]]) -> Roadmap:
    """A roadmap whose vertices are named ``V0``, ``V1``, … in the given order."""
    return Roadmap([f"V{i}" for i in range(len(positions))], positions, edges)
