"""The roadmap conflict notion, in one place.

A robot on the roadmap occupies, during one time step, an *element*: either a vertex
(it waits there) or a *directed piece* of an edge (it traverses 1/k of the edge in one
direction at constant speed, where an edge of length l spans k = ceil(l / (v_max·δ)) steps).
Element ``x`` *conflicts* with element ``y`` when two bodies of radii r_a and r_b occupying
them during the same step could touch. Both move linearly over the same interval, so their
difference runs along the segment [a_x - a_y, b_x - b_y]; they conflict when that segment
comes within r_a + r_b of the origin (plus a small safety margin ``EPS``). For a vertex
(a stationary body) this is the plain point-to-segment distance.

The well-formedness check uses this with one piece per edge and direction (a body parked at
an endpoint blocks the vertices and edges within 2r of it). TERP uses it with the δ pieces,
through a :class:`ConflictTable` cached on disk per (roadmap, radius, step).

Notation: δ = time step (s), k = steps per edge, r = body radius (m).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.environment import Roadmap

#: Safety margin (m) added to the contact distance: conflicts are conservative.
EPS = 1e-6


@dataclass(frozen=True)
class Elements:
    """Geometry of roadmap elements for a given step length ``step`` = v_max·δ (m).

    Element ids ``0 … n_vertices-1`` are the vertices; then edge ``j`` with
    ``(u, v) = roadmap.edges[j]``, ``u < v``, has forward pieces ``offset[j] + i`` running
    from ``u + i/k (v-u)`` to ``u + (i+1)/k (v-u)`` and backward pieces
    ``offset[j] + k + i`` running from ``v + i/k (u-v)`` to ``v + (i+1)/k (u-v)``.
    """

    a: np.ndarray  # (N, 2) where the body is at the start of the step
    b: np.ndarray  # (N, 2) where it is at the end of the step
    k: np.ndarray  # (m,) steps per edge
    offset: np.ndarray  # (m,) first element id of each edge's pieces
    edge_of: np.ndarray  # (N,) edge id of each element, -1 for vertices
    n_vertices: int

    @property
    def n(self) -> int:
        """Number of elements."""
        return int(len(self.a))

    def piece(self, edge: int, i: int, forward: bool) -> int:
        """Element id of the ``i``-th step along ``edge``, walked from u (``forward``) or v."""
        return int(self.offset[edge]) + (i if forward else int(self.k[edge]) + i)


def steps_for(length: np.ndarray | float, step: float) -> np.ndarray:
    """k = ceil(l / step), at least 1; ``step`` = v_max·δ (``inf``: one piece per edge)."""
    arr = np.atleast_1d(np.asarray(length, dtype=float))
    if math.isinf(step):
        return np.ones(len(arr), dtype=np.int64)
    out: np.ndarray = np.maximum(1, np.ceil(arr / step - 1e-9)).astype(np.int64)
    return out


def build_elements(roadmap: Roadmap, step: float) -> Elements:
    """Vertices and directed edge pieces of ``roadmap`` for a step length ``step`` (m)."""
    k = steps_for(roadmap.lengths, step)
    nv = roadmap.n_vertices
    m = roadmap.n_edges
    offset = nv + np.concatenate([[0], np.cumsum(2 * k)[:-1]]).astype(np.int64)
    total = nv + int(2 * k.sum())
    a = np.empty((total, 2))
    b = np.empty((total, 2))
    edge_of = np.full(total, -1, dtype=np.int64)
    a[:nv] = roadmap.pos
    b[:nv] = roadmap.pos
    if m:
        e = np.repeat(np.arange(m), 2 * k)
        local = np.arange(total - nv) - np.repeat(offset - nv, 2 * k)
        kk = k[e]
        back = local >= kk
        i = np.where(back, local - kk, local).astype(float)
        pu = roadmap.pos[roadmap.edges[e, 0]]
        pv = roadmap.pos[roadmap.edges[e, 1]]
        src = np.where(back[:, None], pv, pu)
        dst = np.where(back[:, None], pu, pv)
        f = kk.astype(float)
        a[nv:] = src + (dst - src) * (i / f)[:, None]
        b[nv:] = src + (dst - src) * ((i + 1) / f)[:, None]
        edge_of[nv:] = e
    return Elements(a=a, b=b, k=k, offset=offset, edge_of=edge_of, n_vertices=nv)


def sync_distance(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Minimum distance of two bodies moving a1→b1 and a2→b2 over the same interval."""
    p = a1 - a2
    w = (b1 - b2) - p
    ww = np.einsum("ij,ij->i", w, w)
    tau = np.where(ww > 0, np.clip(-np.einsum("ij,ij->i", p, w) / np.where(ww > 0, ww, 1), 0, 1), 0)
    q = p + w * tau[:, None]
    out: np.ndarray = np.hypot(q[:, 0], q[:, 1])
    return out


def segment_geoms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shapely geometries: points where a == b, two-point line strings otherwise."""
    import shapely  # (lazy: only building a table needs it, loading the cache does not)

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
        self.geoms = segment_geoms(elements.a, elements.b)
        from shapely import STRtree

        self.tree = STRtree(self.geoms)

    def near_segments(self, a: np.ndarray, b: np.ndarray, contact: float) -> np.ndarray:
        """Pairs (query index, element id) whose distance is below ``contact`` (+EPS)."""
        q = segment_geoms(np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2))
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
    key = f"v2-{roadmap.fingerprint()}-r{radius:.6f}-s{step:.6f}"
    folder = cache_dir() / "conflicts" / key
    if use_cache and (folder / "indices.npy").exists():
        try:
            indptr = np.load(folder / "indptr.npy", mmap_mode="r")
            indices = np.load(folder / "indices.npy", mmap_mode="r")
            if len(indptr) == elements.n + 1:
                return ConflictTable(elements, indptr, indices, contact)
        except (OSError, ValueError):
            pass
    indptr, indices = _sync_pairs(elements, contact)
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


#: Elements per batch of candidate queries while building a table (bounds the memory).
_BATCH = 1 << 13


def _sync_pairs(elements: Elements, contact: float) -> tuple[np.ndarray, np.ndarray]:
    """All element pairs that conflict when occupied during the same step, as CSR:
    ``(indptr, indices)``, row x listing its y in increasing order.

    Candidates are the pairs whose bounding boxes come within ``contact`` (+EPS) of each
    other, from the spatial index in batches of query elements: a superset, as the
    synchronous distance is never below the distance of the boxes. The exact synchronous
    distance then filters them (numpy, no per-pair geometry call).
    """
    import shapely

    index = ElementIndex(elements)
    reach = contact + EPS
    lo = np.minimum(elements.a, elements.b) - reach
    hi = np.maximum(elements.a, elements.b) + reach
    counts = np.zeros(elements.n, dtype=np.int64)
    cols: list[np.ndarray] = [np.zeros(0, dtype=np.int32)]
    for first in range(0, elements.n, _BATCH):
        last = min(elements.n, first + _BATCH)
        bl, tr = lo[first:last], hi[first:last]
        boxes = shapely.box(bl[:, 0], bl[:, 1], tr[:, 0], tr[:, 1])
        q, y = np.asarray(index.tree.query(boxes), dtype=np.int64)
        x = q + first
        d = sync_distance(elements.a[x], elements.b[x], elements.a[y], elements.b[y])
        keep = d < reach
        q, y = q[keep], y[keep]
        order = np.lexsort((y, q))
        cols.append(y[order].astype(np.int32))
        counts[first:last] = np.bincount(q, minlength=last - first)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return indptr, np.concatenate(cols)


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
    edges = [np.unique(elements.edge_of[r[r >= nv]]) for r in rows]
    return verts, edges
