"""Grid roadmaps clipped to the free space, with extra vertices in narrow passages.

As in the COBRA evaluation, a roadmap is an 8-connected grid (``spacing`` 1.3 m, diagonals
1.83 m) clipped to the free space (the boundary polygon minus the obstacles) inflated by the
robot radius r. A plain grid loses the passages whose width is not a multiple of the spacing
(1.3-2 m doors, odd aisles), so :func:`build_grid_roadmap` also

* puts vertices on the medial line of every passage too narrow to hold a grid row: the
  chords of a constrained Delaunay triangulation of the free space that span a passage
  (their midpoint is about half a chord from the walls) give the passage centres, and a few
  points along the passage axis on either side bridge them to the grid;
* adds the caller's ``extra_points`` (endpoints) as vertices ``V0 … V(k-1)``, in order;
* joins every two vertices closer than ``connect_radius`` (1.5 x spacing) whose straight edge
  a disc of radius r traverses without touching a wall or an obstacle.

Clearance is checked exactly (not against a polygonal buffer): a vertex or edge is kept when
its distance to every wall and obstacle edge is more than r (+1e-9 m), found with an STRtree
over the boundary segments of the free space. Units: metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from shapely import STRtree
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from planner.environment import EnvError, Point, Roadmap

#: Clearance margin (m): a body must stay more than ``r + CLEAR_TOL`` from every wall.
CLEAR_TOL = 1e-9
#: A chord spans a passage when the clearance at its midpoint is at least this x its length.
SPAN_RATIO = 0.45
#: A passage is narrow when its inflated width is below this x the grid's cross-section.
NARROW_FACTOR = 1.05


def free_polygon(boundary: Sequence[Point], obstacles: Sequence[Sequence[Point]]) -> BaseGeometry:
    """The free space: the ``boundary`` polygon minus the ``obstacles`` (Polygon/MultiPolygon)."""
    outer = Polygon(boundary)
    if not outer.is_valid or outer.area <= 0:
        raise EnvError("roadmap build: the boundary is not a valid simple polygon")
    free: BaseGeometry = outer
    if obstacles:
        polys = [Polygon(ob) for ob in obstacles]
        bad = [i for i, p in enumerate(polys) if not p.is_valid]
        if bad:
            raise EnvError(f"roadmap build: obstacle {bad[0]} is not a valid simple polygon")
        free = outer.difference(shapely.union_all(polys))
    if free.is_empty:
        raise EnvError("roadmap build: the obstacles cover the whole workspace")
    return free


class FreeSpace:
    """The free space with an index over its boundary segments, for exact clearance tests."""

    def __init__(self, free: BaseGeometry) -> None:
        self.geom = free
        shapely.prepare(free)
        rings = shapely.get_rings(shapely.get_parts(free))
        coords, ring = shapely.get_coordinates(rings, return_index=True)
        same = ring[1:] == ring[:-1]
        seg = np.stack([coords[:-1][same], coords[1:][same]], axis=1)
        self.segments: np.ndarray = seg  # (k, 2, 2) wall and obstacle edges
        self.tree = STRtree(shapely.linestrings(seg))

    def inside(self, pts: np.ndarray) -> np.ndarray:
        """Which points lie in the interior of the free space."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        return np.asarray(shapely.contains_xy(self.geom, pts[:, 0], pts[:, 1]), dtype=bool)

    def clearance(self, pts: np.ndarray) -> np.ndarray:
        """Distance (m) from each point to the nearest wall; negative outside the free space."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros(0)
        idx, dist = self.tree.query_nearest(
            shapely.points(pts), return_distance=True, all_matches=False
        )
        out = np.empty(len(pts))
        out[idx[0]] = dist
        return np.where(self.inside(pts), out, -out)

    def clearance_normal(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clearance of points inside the free space and the unit normal away from the wall."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros(0), np.zeros((0, 2))
        idx = self.tree.query_nearest(shapely.points(pts), all_matches=False)
        seg = np.empty((len(pts), 2, 2))
        seg[idx[0]] = self.segments[idx[1]]
        a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
        dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
        u = np.clip(np.einsum("ij,ij->i", pts - a, d) / dd, 0.0, 1.0)
        away = pts - (a + u[:, None] * d)
        c = np.hypot(away[:, 0], away[:, 1])
        normal = away / np.maximum(c, 1e-300)[:, None]
        return np.where(self.inside(pts), c, -c), normal

    def _near(self, geoms: np.ndarray, dist: float) -> np.ndarray:
        """Which geometries come within ``dist`` (+CLEAR_TOL) of a wall."""
        hit = np.zeros(len(geoms), dtype=bool)
        if len(geoms):
            pairs = self.tree.query(geoms, predicate="dwithin", distance=dist + CLEAR_TOL)
            hit[pairs[0]] = True
        return hit

    def points_clear(self, pts: np.ndarray, margin: float) -> np.ndarray:
        """Which points are inside the free space more than ``margin`` from every wall."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        ok = self.inside(pts)
        ok[ok] = ~self._near(shapely.points(pts[ok]), margin)
        return ok

    def segments_clear(self, a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
        """Which segments a-b a disc of ``radius`` traverses without touching a wall."""
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        ok = self.inside(a)
        if ok.any():
            lines = shapely.linestrings(np.stack([a[ok], b[ok]], axis=1))
            ok[ok] = ~self._near(lines, radius)
        return ok


def grid_points(
    bounds: tuple[float, float, float, float],
    spacing: float,
    origin: Point | None = None,
    margin: float = 0.0,
) -> np.ndarray:
    """Points of the square grid through ``origin`` covering ``bounds``, row by row.

    Without ``origin`` the grid is centred in the bounds shrunk by ``margin``.
    """
    minx, miny, maxx, maxy = bounds
    if origin is None:
        ox = minx + margin + max(0.0, maxx - minx - 2 * margin) % spacing / 2
        oy = miny + margin + max(0.0, maxy - miny - 2 * margin) % spacing / 2
    else:
        ox, oy = float(origin[0]), float(origin[1])
    i = np.arange(math.ceil((minx - ox) / spacing), math.floor((maxx - ox) / spacing) + 1)
    j = np.arange(math.ceil((miny - oy) / spacing), math.floor((maxy - oy) / spacing) + 1)
    xx, yy = np.meshgrid(ox + i * spacing, oy + j * spacing)
    return np.column_stack([xx.ravel(), yy.ravel()])


def passage_points(fs: FreeSpace, radius: float, spacing: float, margin: float) -> np.ndarray:
    """Vertices on the medial lines of passages too narrow for the grid (doors, aisles).

    Each chord of a constrained Delaunay triangulation of the (densified) free space that
    spans a passage (its midpoint is about half a chord from the walls) whose inflated width
    2 (clearance - margin) is below the grid's cross-section across the passage gives its
    midpoint and points at k x spacing/2 (k = 1, 2, 3) along the passage axis (normal to the
    nearest wall); narrowest first, thinned to spacing/2.
    """
    dense = shapely.segmentize(fs.geom, min(0.4, spacing / 3))
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(dense))
    if len(tris) == 0:
        return np.zeros((0, 2))
    tri = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
    p = tri.reshape(-1, 2)
    q = np.roll(tri, -1, axis=1).reshape(-1, 2)
    length = np.hypot(*(q - p).T)
    # a spanning chord has clearance >= SPAN_RATIO * length at its midpoint, and a narrow
    # passage has clearance below margin + NARROW_FACTOR * spacing * sqrt(2) / 2
    longest = (margin + NARROW_FACTOR * spacing * math.sqrt(0.5)) / SPAN_RATIO
    cand = (length > 2 * margin) & (length < longest)
    mid, length = (p[cand] + q[cand]) / 2, length[cand]
    c, normal = fs.clearance_normal(mid)
    cross = spacing * (np.abs(normal[:, 0]) + np.abs(normal[:, 1]))  # grid cross-section
    keep = (c > margin + CLEAR_TOL) & (c >= SPAN_RATIO * length)
    keep &= 2 * (c - margin) < NARROW_FACTOR * cross
    mid, length, normal = mid[keep], length[keep], normal[keep]
    if len(mid) == 0:
        return np.zeros((0, 2))
    order = np.argsort(length, kind="stable")
    mid, normal = mid[order], normal[order]
    axis = np.column_stack([-normal[:, 1], normal[:, 0]])
    cands = [mid]
    for k in (1, 2, 3):
        step = k * spacing / 2
        cands.append(np.concatenate([mid + step * axis, mid - step * axis]))
    pts = np.concatenate(cands)
    pts = pts[fs.points_clear(pts, margin)]
    out: np.ndarray = pts[thin(pts, spacing / 2)]
    return out


def thin(pts: np.ndarray, dmin: float) -> np.ndarray:
    """Indices of a greedy subset of ``pts`` (taken in order) with pairwise distance >= dmin."""
    cells: dict[tuple[int, int], list[int]] = {}
    keep: list[int] = []
    xy = np.asarray(pts, float).reshape(-1, 2).tolist()
    d2 = dmin * dmin
    for i, (x, y) in enumerate(xy):
        cx, cy = math.floor(x / dmin), math.floor(y / dmin)
        clash = False
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for j in cells.get((gx, gy), ()):
                    if (x - xy[j][0]) ** 2 + (y - xy[j][1]) ** 2 < d2:
                        clash = True
                        break
        if not clash:
            keep.append(i)
            cells.setdefault((cx, cy), []).append(i)
    return np.asarray(keep, dtype=np.int64)


def _near_any(pts: np.ndarray, others: np.ndarray, dist: float) -> np.ndarray:
    """Which of ``pts`` lie within ``dist`` of any of ``others``."""
    hit = np.zeros(len(pts), dtype=bool)
    if len(pts) and len(others):
        pairs = STRtree(shapely.points(others)).query(
            shapely.points(pts), predicate="dwithin", distance=dist
        )
        hit[pairs[0]] = True
    return hit


def _fmt(p: np.ndarray) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f})"


def build_grid_roadmap(
    boundary: Sequence[Point],
    obstacles: Sequence[Sequence[Point]],
    radius: float,
    spacing: float = 1.3,
    extra_points: Sequence[Point] = (),
    wall_margin: float | None = None,
    *,
    origin: Point | None = None,
    connect_radius: float | None = None,
    passages: bool = True,
) -> Roadmap:
    """An 8-connected grid roadmap for discs of ``radius`` (m), plus passage and extra vertices.

    ``extra_points`` become vertices ``V0 … V(k-1)`` in the given order, at exactly the given
    coordinates; grid and passage vertices follow. Grid and passage vertices keep more than
    ``wall_margin`` (default ``radius``) from the walls; a passage vertex within spacing/4 of
    an extra one, and a grid vertex within spacing/4 of either, is dropped. Every edge joins
    two vertices at most ``connect_radius`` (default 1.5 x spacing) apart and is traversable
    by the disc. Of the connected components the one holding the most extra points (then
    the largest) is kept; :class:`EnvError` names an extra point that is too close to a wall
    or not in it.
    """
    margin = radius if wall_margin is None else float(wall_margin)
    reach = 1.5 * spacing if connect_radius is None else float(connect_radius)
    if not (radius > 0 and spacing > 0 and reach > 0):
        raise EnvError("roadmap build: radius, spacing and connect radius must be positive")
    if margin < radius:
        raise EnvError(f"roadmap build: wall margin {margin} is below the radius {radius}")
    fs = FreeSpace(free_polygon(boundary, obstacles))

    extra = np.asarray(extra_points, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(extra)):
        raise EnvError("roadmap build: an extra point has a non-finite coordinate")
    clear = fs.points_clear(extra, radius)
    if not clear.all():
        i = int(np.flatnonzero(~clear)[0])
        c = float(fs.clearance(extra[i : i + 1])[0])
        where = "outside the free space" if c <= 0 else f"only {c:.3f} m from a wall"
        raise EnvError(
            f"roadmap build: extra point {i} {_fmt(extra[i])} is {where} "
            f"(needs more than {radius} m)"
        )
    if len(extra) > 1:
        tree = STRtree(shapely.points(extra))
        pairs = tree.query(shapely.points(extra), predicate="dwithin", distance=1e-9)
        dup = pairs[:, pairs[0] < pairs[1]]
        if dup.shape[1]:
            i, j = int(dup[0, 0]), int(dup[1, 0])
            raise EnvError(f"roadmap build: extra points {i} and {j} coincide at {_fmt(extra[i])}")

    grid = grid_points(fs.geom.bounds, spacing, origin, margin)
    grid = grid[fs.points_clear(grid, margin)]
    med = passage_points(fs, radius, spacing, margin) if passages else np.zeros((0, 2))
    med = med[~_near_any(med, extra, spacing / 4)]
    grid = grid[~_near_any(grid, np.concatenate([extra, med]), spacing / 4)]
    pts = np.concatenate([extra, med, grid])
    if len(pts) == 0:
        raise EnvError(f"roadmap build: no vertex fits the free space for radius {radius}")

    pairs = STRtree(shapely.points(pts)).query(
        shapely.points(pts), predicate="dwithin", distance=reach
    )
    pairs = pairs[:, pairs[0] < pairs[1]]
    ok = fs.segments_clear(pts[pairs[0]], pts[pairs[1]], radius)
    edges = pairs[:, ok].T

    n_extra = len(extra)
    comps = sorted(
        _components(len(pts), edges),
        key=lambda comp: (sum(1 for v in comp if v < n_extra), len(comp)),
        reverse=True,
    )
    main = comps[0]
    missing = [i for i in range(n_extra) if i not in main]
    if missing:
        i = missing[0]
        raise EnvError(
            f"roadmap build: extra point {i} {_fmt(extra[i])} is not reachable from the main "
            f"roadmap component ({len(missing)} of {n_extra} extra points are cut off)"
        )
    keep = np.zeros(len(pts), dtype=bool)
    keep[list(main)] = True
    new_id = np.cumsum(keep) - 1
    sel = keep[edges[:, 0]] & keep[edges[:, 1]] if len(edges) else np.zeros(0, dtype=bool)
    kept_edges = new_id[edges[sel]] if len(edges) else np.zeros((0, 2), dtype=np.int64)
    names = [f"V{i}" for i in range(int(keep.sum()))]
    return Roadmap(names, pts[keep], [(int(u), int(v)) for u, v in kept_edges.tolist()])


def _components(n: int, edges: np.ndarray) -> list[set[int]]:
    """Connected components of the graph on ``n`` vertices (union-find)."""
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for u, v in edges.tolist():
        ru, rv = find(int(u)), find(int(v))
        if ru != rv:
            parent[max(ru, rv)] = min(ru, rv)
    comps: dict[int, set[int]] = {}
    for v in range(n):
        comps.setdefault(find(v), set()).add(v)
    return list(comps.values())
