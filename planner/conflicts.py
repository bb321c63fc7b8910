"""The roadmap conflict notion, in one place.

A robot on the roadmap occupies, during one time step, an *element*: either a vertex
(it waits there) or a *piece* of an edge (it traverses 1/k of the edge, where an edge of
length l spans k = ceil(l / (v_max·δ)) steps). Element ``x`` *conflicts* with element ``y``
when two bodies of radii r_a and r_b, anywhere on the two elements, could touch: the
distance between the two segments is below r_a + r_b (plus a small safety margin ``EPS``).

The well-formedness check uses this with one piece per edge (a body parked at an endpoint
blocks the vertices and edges whose geometry is within 2r of it). TERP uses it with the
δ pieces, through a :class:`ConflictTable` cached on disk per (roadmap, radius, step).

Notation: δ = time step (s), k = steps per edge, r = body radius (m).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely import STRtree

from planner.environment import Roadmap

#: Safety margin (m) added to the contact distance: conflicts are conservative.
EPS = 1e-6


@dataclass(frozen=True)
class Elements:
    """Geometry of roadmap elements for a given step length ``step`` = v_max·δ (m).

    Element ids ``0 … n_vertices-1`` are the vertices; then edge ``j`` has pieces
    ``offset[j] … offset[j]+k[j]-1``, piece ``i`` running from ``u + i/k (v-u)`` to
    ``u + (i+1)/k (v-u)`` where ``(u, v) = roadmap.edges[j]``, ``u < v``.
    """

    a: np.ndarray  # (N, 2) segment starts
    b: np.ndarray  # (N, 2) segment ends
    k: np.ndarray  # (m,) steps per edge
    offset: np.ndarray  # (m,) first element id of each edge's pieces
    n_vertices: int

    @property
    def n(self) -> int:
        """Number of elements."""
        return int(len(self.a))

    def piece(self, edge: int, i: int, forward: bool) -> int:
        """Element id of the ``i``-th step along ``edge``, walked from u (``forward``) or v."""
        kk = int(self.k[edge])
        return int(self.offset[edge]) + (i if forward else kk - 1 - i)


def steps_for(length: np.ndarray | float, step: float) -> np.ndarray:
    """k = ceil(l / step), at least 1; ``step`` = v_max·δ (``inf``: one piece per edge)."""
    arr = np.atleast_1d(np.asarray(length, dtype=float))
    if math.isinf(step):
        return np.ones(len(arr), dtype=np.int64)
    return np.maximum(1, np.ceil(arr / step - 1e-9)).astype(np.int64)


def build_elements(roadmap: Roadmap, step: float) -> Elements:
    """Vertices and edge pieces of ``roadmap`` for a step length ``step`` (m)."""
    k = steps_for(roadmap.lengths, step)
    nv = roadmap.n_vertices
    offset = nv + np.concatenate([[0], np.cumsum(k)[:-1]]).astype(np.int64)
    total = nv + int(k.sum())
    a = np.empty((total, 2))
    b = np.empty((total, 2))
    a[:nv] = roadmap.pos
    b[:nv] = roadmap.pos
    if roadmap.n_edges:
        edge_of = np.repeat(np.arange(roadmap.n_edges), k)
        idx = np.arange(int(k.sum())) - np.repeat(offset - nv, k)
        kk = k[edge_of].astype(float)
        pu = roadmap.pos[roadmap.edges[edge_of, 0]]
        pv = roadmap.pos[roadmap.edges[edge_of, 1]]
        a[nv:] = pu + (pv - pu) * (idx / kk)[:, None]
        b[nv:] = pu + (pv - pu) * ((idx + 1) / kk)[:, None]
    return Elements(a=a, b=b, k=k, offset=offset, n_vertices=nv)


def _geoms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shapely geometries: points where a == b, two-point line strings otherwise."""
    same = np.all(a == b, axis=1)
    out = np.empty(len(a), dtype=object)
    if same.any():
        out[same] = shapely.points(a[same])
    if (~same).any():
        coords = np.stack([a[~same], b[~same]], axis=1)
        out[~same] = shapely.linestrings(coords)
    return out


class ElementIndex:
    """Spatial index over elements: which elements come within a distance of a shape."""

    def __init__(self, elements: Elements) -> None:
        self.elements = elements
        self.geoms = _geoms(elements.a, elements.b)
        self.tree = STRtree(self.geoms)

    def near_segments(self, a: np.ndarray, b: np.ndarray, contact: float) -> np.ndarray:
        """Pairs (query index, element id) whose distance is below ``contact`` (+EPS)."""
        q = _geoms(np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2))
        pairs = self.tree.query(q, predicate="dwithin", distance=contact + EPS)
        return np.asarray(pairs, dtype=np.int64)

    def near_points(self, pts: np.ndarray, contact: float) -> list[np.ndarray]:
        """For each point, the sorted element ids within ``contact`` of it."""
        pts = np.asarray(pts, float).reshape(-1, 2)
        pairs = self.near_segments(pts, pts, contact)
        return _split(pairs, len(pts))


def _split(pairs: np.ndarray, n: int) -> list[np.ndarray]:
    """Group (row, col) pairs by row into ``n`` sorted column arrays."""
    order = np.lexsort((pairs[1], pairs[0]))
    rows, cols = pairs[0][order], pairs[1][order]
    bounds = np.searchsorted(rows, np.arange(n + 1))
    return [cols[bounds[i] : bounds[i + 1]] for i in range(n)]


@dataclass(frozen=True)
class ConflictTable:
    """CSR conflict relation between elements: row ``x`` lists every ``y`` conflicting with x."""

    elements: Elements
    indptr: np.ndarray  # (N+1,) int64
    indices: np.ndarray  # (nnz,) int32
    contact: float

    def row(self, x: int) -> np.ndarray:
        """Element ids conflicting with element ``x``."""
        return self.indices[self.indptr[x] : self.indptr[x + 1]]

    @property
    def nnz(self) -> int:
        """Number of (ordered) conflicting pairs."""
        return int(len(self.indices))


def cache_dir() -> Path:
    """Per-host cache folder (``$COBRA_CACHE_DIR`` or ``~/.cache/cobra-fleet``)."""
    base = os.environ.get("COBRA_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "cobra-fleet"
    )
    return Path(base)


def conflict_table(
    roadmap: Roadmap, radius: float, step: float, use_cache: bool = True
) -> ConflictTable:
    """The conflict table for bodies of ``radius`` and step length ``step`` = v_max·δ.

    Computed once per host and cached on disk as numpy arrays (memory-mapped on load).
    """
    elements = build_elements(roadmap, step)
    contact = 2.0 * radius
    key = f"{roadmap.fingerprint()}-r{radius:.6f}-s{step:.6f}"
    folder = cache_dir() / "conflicts" / key
    if use_cache and (folder / "indices.npy").exists():
        try:
            indptr = np.load(folder / "indptr.npy", mmap_mode="r")
            indices = np.load(folder / "indices.npy", mmap_mode="r")
            if len(indptr) == elements.n + 1:
                return ConflictTable(elements, indptr, indices, contact)
        except (OSError, ValueError):
            pass
    index = ElementIndex(elements)
    pairs = index.tree.query(index.geoms, predicate="dwithin", distance=contact + EPS)
    pairs = np.asarray(pairs, dtype=np.int64)
    order = np.lexsort((pairs[1], pairs[0]))
    rows, cols = pairs[0][order], pairs[1][order]
    indptr = np.searchsorted(rows, np.arange(elements.n + 1)).astype(np.int64)
    indices = cols.astype(np.int32)
    if use_cache:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f"tmp-{os.getpid()}"
            tmp.mkdir(exist_ok=True)
            np.save(tmp / "indptr.npy", indptr)
            np.save(tmp / "indices.npy", indices)
            os.replace(tmp / "indptr.npy", folder / "indptr.npy")
            os.replace(tmp / "indices.npy", folder / "indices.npy")
            tmp.rmdir()
        except OSError:
            pass
    return ConflictTable(elements, indptr, indices, contact)


def blocked_by_points(
    roadmap: Roadmap, points: np.ndarray, radius: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Which vertices and whole edges a body of ``radius`` parked at each point blocks.

    Returns (vertex ids per point, edge ids per point). A vertex or edge is blocked when a
    second body of the same radius on it could touch the parked one (distance < 2r).
    """
    elements = build_elements(roadmap, math.inf)
    index = ElementIndex(elements)
    rows = index.near_points(points, 2.0 * radius)
    nv = roadmap.n_vertices
    verts = [r[r < nv] for r in rows]
    edges = [r[r >= nv] - nv for r in rows]
    return verts, edges
