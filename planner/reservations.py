"""TERP's own occupancy bookkeeping: reserved trajectories as per-step blocked elements.

Time is discretised by δ on one global grid: step ``s`` is the interval [sδ, (s+1)δ].
During step s a reserved robot occupies either one roadmap element (a vertex or an edge
piece, see :mod:`planner.conflicts`) when it moves on the roadmap in step with the grid, or
an arbitrary swept polyline otherwise. The elements *we* may not use during step s are
then the conflict-table row of that element, or, for the general case, the elements within
r + r' of the polyline (a geometric query). Both are conservative, never optimistic.

The per-plan result is a dense table ``blocked[s - s0, x]`` (uint8) for steps
s0 … H-1 plus a ``static`` row for every step ≥ H, when all reserved robots are parked.

This module is the planner's bookkeeping; the independent judge is :mod:`planner.collision`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.conflicts import ConflictTable, ElementIndex
from planner.trajectory import Trajectory

_Q = 1e-4  # coordinate quantum (m) for matching positions to roadmap elements


@dataclass(frozen=True)
class Occupancy:
    """A reserved trajectory mapped to the step grid.

    ``steps[i]`` is blocked by the table row of element ``elems[i]``; ``extra`` holds
    (step, blocked element ids) pairs from geometric queries; from ``end_step`` on the robot
    is parked, blocking the row of ``park_elem`` or, if that is -1, ``park_block``.
    """

    steps: np.ndarray
    elems: np.ndarray
    extra: tuple[tuple[int, np.ndarray], ...]
    end_step: int
    park_elem: int
    park_block: np.ndarray


_M = 1 << 32  # quantised coordinates are far below 2**31 (214 km at _Q)


def _qkey(ax: float, ay: float, bx: float, by: float) -> int:
    """The quantised directed segment a -> b as one int (one object: the table of every
    element's key is ~1 MB smaller than with 4-tuples)."""
    return ((round(ax / _Q) * _M + round(ay / _Q)) * _M + round(bx / _Q)) * _M + round(by / _Q)


class StepMapper:
    """Maps reserved trajectories to :class:`Occupancy`, with a per-trajectory cache."""

    def __init__(self, table: ConflictTable, delta: float, radius: float) -> None:
        self.table = table
        self.delta = delta
        self.radius = radius
        el = table.elements
        self.keys: dict[int, int] = {}
        for x in range(el.n):  # row by row: no transient lists of every coordinate
            (ax, ay), (bx, by) = el.a[x].tolist(), el.b[x].tolist()
            self.keys.setdefault(_qkey(ax, ay, bx, by), x)  # directed: a -> b
        self._index: ElementIndex | None = None
        self._cache: dict[tuple[int, float], tuple[Trajectory, Occupancy]] = {}

    @property
    def index(self) -> ElementIndex:
        """Spatial index over elements, built on first use."""
        if self._index is None:
            self._index = ElementIndex(self.table.elements)
        return self._index

    def occupancy(self, traj: Trajectory, radius: float) -> Occupancy:
        """The (cached) occupancy of ``traj`` for a reserved body of ``radius``."""
        key = (id(traj), radius)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is traj:
            return hit[1]
        occ = self._map(traj, radius)
        if len(self._cache) > 20000:
            self._cache.clear()
        self._cache[key] = (traj, occ)
        return occ

    def retain(self, live: list[tuple[Trajectory, float]]) -> None:
        """Forget every cached occupancy but those of ``live`` (trajectory, radius)."""
        keep = {(id(t), r) for t, r in live}
        self._cache = {k: v for k, v in self._cache.items() if k in keep}

    def _map(self, traj: Trajectory, radius: float) -> Occupancy:
        d = self.delta
        same_body = abs(radius - self.radius) < 1e-9
        contact = self.radius + radius
        s_first = math.floor(traj.start_time / d + 1e-9)
        end_step = max(s_first, math.ceil(traj.arrival_time / d - 1e-9))
        ss = np.arange(s_first, end_step + 1)
        pts = traj.positions(ss * d)
        knot_t = np.asarray(traj.t)
        steps: list[int] = []
        elems: list[int] = []
        extra: list[tuple[int, np.ndarray]] = []
        for i in range(len(ss) - 1):
            s = int(ss[i])
            p, q = pts[i], pts[i + 1]
            lo, hi = s * d, (s + 1) * d
            inner = knot_t[(knot_t > lo + 1e-9) & (knot_t < hi - 1e-9)]
            x = -1
            if same_body and len(inner) == 0:
                x = self.keys.get(_qkey(p[0], p[1], q[0], q[1]), -1)
            elif same_body and np.all(traj.positions(inner) == p) and np.all(q == p):
                x = self.keys.get(_qkey(p[0], p[1], p[0], p[1]), -1)  # waiting the whole step
            if x >= 0:
                steps.append(s)
                elems.append(x)
                continue
            poly = np.vstack([p[None, :], traj.positions(inner), q[None, :]])
            pairs = self.index.near_segments(poly[:-1], poly[1:], contact)
            extra.append((s, np.unique(pairs[1])))
        g = pts[-1]
        park = self.keys.get(_qkey(g[0], g[1], g[0], g[1]), -1) if same_body else -1
        block = np.zeros(0, dtype=np.int64)
        if park < 0:
            block = np.unique(self.index.near_segments(g, g, contact)[1])
        return Occupancy(
            steps=np.asarray(steps, dtype=np.int64),
            elems=np.asarray(elems, dtype=np.int64),
            extra=tuple(extra),
            end_step=int(end_step),
            park_elem=int(park),
            park_block=block,
        )


def _expand_rows(table: ConflictTable, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each element, the indices of its table row: (repeat index, column ids)."""
    indptr = table.indptr
    starts = np.asarray(indptr[elems], dtype=np.int64)
    counts = np.asarray(indptr[elems + 1], dtype=np.int64) - starts
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    which = np.repeat(np.arange(len(elems)), counts)
    offs = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    cols = np.asarray(table.indices)[starts[which] + offs]
    return which, cols


@dataclass
class StepTable:
    """Blocked elements per step: ``dense[s - s0]`` for s0 ≤ s < horizon, ``static`` after."""

    s0: int
    horizon: int
    dense: np.ndarray  # (horizon - s0, N) uint8
    static: np.ndarray  # (N,) uint8

    def blocked(self, s: int, x: int) -> bool:
        """Is element ``x`` blocked during step ``s``?"""
        if s >= self.horizon:
            return bool(self.static[x])
        return bool(self.dense[s - self.s0, x])

    def free_from(self, x: int) -> int | None:
        """First step from which element ``x`` stays free forever (None: never)."""
        if self.static[x]:
            return None
        col = np.flatnonzero(self.dense[:, x])
        return self.s0 if len(col) == 0 else self.s0 + int(col[-1]) + 1


def build_step_table(table: ConflictTable, occs: list[Occupancy], s0: int) -> StepTable:
    """The dense step table from step ``s0`` on for the given occupancies."""
    n = table.elements.n
    horizon = max([s0 + 1] + [o.end_step for o in occs])
    dense = np.zeros((horizon - s0, n), dtype=np.uint8)
    static = np.zeros(n, dtype=np.uint8)
    row_steps: list[np.ndarray] = []
    row_elems: list[np.ndarray] = []
    park_elems: list[int] = []
    park_from: list[int] = []
    for o in occs:
        if len(o.steps):
            keep = o.steps >= s0
            row_steps.append(o.steps[keep] - s0)
            row_elems.append(o.elems[keep])
        for s, cols in o.extra:
            if s >= s0:
                dense[s - s0, cols] = 1
        start = max(o.end_step, s0) - s0
        if o.park_elem >= 0:
            park_elems.append(o.park_elem)
            park_from.append(start)
        else:
            dense[start:, o.park_block] = 1
            static[o.park_block] = 1
    if row_steps:
        st = np.concatenate(row_steps)
        el = np.concatenate(row_elems)
        which, cols = _expand_rows(table, el)
        dense[st[which], cols] = 1
    if park_elems:
        pe = np.asarray(park_elems, dtype=np.int64)
        which, cols = _expand_rows(table, pe)
        static[cols] = 1
        pf = np.asarray(park_from, dtype=np.int64)[which]
        # a parked body blocks its row from its end step to the horizon
        for start in np.unique(pf).tolist():
            sel = cols[pf == start]
            dense[start:, sel] = 1
    return StepTable(s0=s0, horizon=horizon, dense=dense, static=static)
