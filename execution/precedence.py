"""Execution by precedence: the action dependency graph of committed trajectories.

After Hönig et al., "Persistent and Robust Execution of MAPF Schedules in Warehouses"
(RA-L 2019). A committed trajectory is cut into *occurrences*: the body waits at a point
during a planned interval, or moves along a short straight piece (at most 1/``sub`` of a
δ step) during one; the last occurrence is the park at the goal, until ∞ or until the
robot's next trajectory starts. Two occurrences of different robots *conflict* when their
swept sets come closer than 2r: the bodies could touch whatever the timing inside them. For
every conflicting pair the one planned earlier must have been left before the later one is
entered (robots wait at occurrence boundaries), so no two conflicting occurrences are ever
occupied at once: no collision under any delay.

Notation: P, Q occurrences; [t0, t1] their planned interval; P → Q "Q waits until P is left".
Direction: P → Q when P.t1 ≤ Q.t0 (the normal case: forward in planned time); when the
planned intervals overlap (possible only for two moving pieces whose synchronous distance
keeps the 2r but whose swept sets do not) the earlier start goes first, ties by robot name;
(unless that order contradicts the pair's own neighbours, :meth:`PrecedenceGraph.blocked`:
then the other way, by planned times and geometry alike on every graph);
such edges are counted (:attr:`PrecedenceGraph.overlaps`) since only they can point
backward in planned time, so a cycle of the event graph needs one of them (or a ring of
edges between equal instants, P.t1 = Q.t0): an overlap edge is turned round when it would
close a cycle and the other way would not (either way is safe). The reductions to one edge
per (occurrence, other robot) only apply to edges that are never turned round: an
occurrence its robot is already in always goes first. :func:`find_cycle` checks the
event graph.

Unlike the planner's synchronous conflict table (:mod:`planner.conflicts`, the same step on
both sides), conflicts here are static (any relative timing): a synchronous table is not
enough once bodies are late (a follower two pieces behind a stopped robot would hit it).

Switchable order (issue 28; after the switchable/bidirectional temporal plan graphs of
Berndt et al., SADG, T-RO 2024, and Su, Veerapaneni & Li, BTPG, AAAI 2024, written anew for
occurrences): :meth:`PrecedenceGraph.meeting` finds where robot X, about to enter its next
occurrence, meets robot L's path: X's occurrences from the next one to the last within a
planned horizon that conflict with any live occurrence of L, and L's occurrences they
conflict with. :meth:`PrecedenceGraph.switch` turns that meeting round (X first) when L has
not entered any of its occurrences in it: every edge L → X into the stretch is removed and
every conflicting L occurrence a waits for the last X occurrence of the stretch it conflicts
with, so every conflicting pair is still ordered (the only thing safety rests on); it is
kept only if the event graph stays acyclic (a bounded search from L's first occurrence in the
meeting; a search cut short refuses). :func:`allowed` says how far a robot may go now.

Pure computation: no clock, no I/O; progress comes in through :meth:`PrecedenceGraph.leave`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planner.conflicts import segment_geoms
from planner.trajectory import Trajectory

SUB = 3
"""Pieces per δ step: with δ·v_max = 0.65 m and r = 0.5 m, a follower two steps behind
(1.3 m) is then no conflict (1.3 − 0.217 > 1.0)."""

_TOL = 1e-9

Node = tuple[str, int]
"""An occurrence: (robot, index in that robot's sequence)."""


@dataclass
class Occurrence:
    """One element of a robot's executed sequence: from ``a`` at ``t0`` to ``b`` at ``t1``
    (planned; ``a == b`` for a wait or the park, ``t1 = inf`` for an open park)."""

    t0: float
    t1: float
    a: tuple[float, float]
    b: tuple[float, float]

    @property
    def moving(self) -> bool:
        """Does the body move in this occurrence?"""
        return self.a != self.b


def occurrences(traj: Trajectory, delta: float, sub: int = SUB) -> list[Occurrence]:
    """Cut ``traj`` into waits and moving pieces of at most δ/``sub`` each, then the park.

    Moving pieces are cut on the global grid of multiples of δ/``sub`` (TERP's knots lie on
    the δ grid, so two robots' pieces share their time slots); runs of waiting at one point
    are one occurrence. Between two moving pieces comes their shared point, as an instant
    (``t0 == t1``): a body that finished a piece is only there, and may wait there, so a
    robot behind it need not wait for the whole next piece (without these points two
    robots turning back close to each other can wait for each other: a cycle).
    """
    if delta <= 0 or sub < 1:
        raise ValueError("precedence: delta must be positive and sub >= 1")
    h = delta / sub
    t, xy = traj.t.tolist(), traj.xy.tolist()
    out: list[Occurrence] = []

    def add(t0: float, t1: float, a: tuple[float, float], b: tuple[float, float]) -> None:
        if out and not out[-1].moving and a == b and out[-1].a == a:
            out[-1].t1 = t1
            return
        if out and out[-1].moving and a != b:
            out.append(Occurrence(t0, t0, a, a))  # the point between two pieces
        out.append(Occurrence(t0, t1, a, b))

    for i in range(len(t) - 1):
        t0, t1 = t[i], t[i + 1]
        p0, p1 = (xy[i][0], xy[i][1]), (xy[i + 1][0], xy[i + 1][1])
        if p0 == p1:
            add(t0, t1, p0, p0)
            continue
        cuts = [t0]
        g = math.floor(t0 / h + _TOL) + 1
        while g * h < t1 - 1e-7:
            cuts.append(g * h)
            g += 1
        cuts.append(t1)
        prev = p0
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
            u = (c1 - t0) / (t1 - t0)
            q = p1 if c1 == t1 else (p0[0] + u * (p1[0] - p0[0]), p0[1] + u * (p1[1] - p0[1]))
            add(c0, c1, prev, q)
            prev = q
    g = (float(xy[-1][0]), float(xy[-1][1]))
    add(float(t[-1]), math.inf, g, g)
    return out


_F = NDArray[np.float64]


def _point_seg(p: _F, s0: _F, s1: _F) -> _F:
    d = s1 - s0
    dd = np.einsum("ij,ij->i", d, d)
    u = np.where(dd > 0, np.einsum("ij,ij->i", p - s0, d) / np.where(dd > 0, dd, 1.0), 0.0)
    q = s0 + np.clip(u, 0.0, 1.0)[:, None] * d
    out: _F = np.hypot(*(p - q).T)
    return out


def _cross(o: _F, p: _F, q: _F) -> _F:
    out: _F = (p[:, 0] - o[:, 0]) * (q[:, 1] - o[:, 1]) - (p[:, 1] - o[:, 1]) * (q[:, 0] - o[:, 0])
    return out


def _geoms(ab: _F) -> NDArray[np.object_]:
    """Shapely geometries of (n, 4) segments a→b (points where a == b)."""
    out: NDArray[np.object_] = segment_geoms(ab[:, :2], ab[:, 2:])
    return out


def segment_distance(a0: _F, a1: _F, b0: _F, b1: _F) -> _F:
    """Row-wise distance between segments [a0, a1] and [b0, b1] (arrays of shape (n, 2))."""
    d = np.minimum(
        np.minimum(_point_seg(a0, b0, b1), _point_seg(a1, b0, b1)),
        np.minimum(_point_seg(b0, a0, a1), _point_seg(b1, a0, a1)),
    )
    c1, c2 = _cross(a0, a1, b0), _cross(a0, a1, b1)
    c3, c4 = _cross(b0, b1, a0), _cross(b0, b1, a1)
    proper = (c1 * c2 < 0) & (c3 * c4 < 0)
    out: _F = np.where(proper, 0.0, d)
    return out


Pt = tuple[float, float]


def _point_seg1(p: Pt, s0: Pt, s1: Pt) -> float:
    dx, dy = s1[0] - s0[0], s1[1] - s0[1]
    dd = dx * dx + dy * dy
    u = ((p[0] - s0[0]) * dx + (p[1] - s0[1]) * dy) / dd if dd > 0 else 0.0
    u = min(1.0, max(0.0, u))
    return math.hypot(p[0] - s0[0] - u * dx, p[1] - s0[1] - u * dy)


def _cross1(o: Pt, p: Pt, q: Pt) -> float:
    return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])


def segment_distance1(a0: Pt, a1: Pt, b0: Pt, b1: Pt) -> float:
    """:func:`segment_distance` of one pair, in plain floats (no arrays: it is called per
    overlap edge, where numpy's per-call cost dominated)."""
    if (
        _cross1(a0, a1, b0) * _cross1(a0, a1, b1) < 0
        and _cross1(b0, b1, a0) * _cross1(b0, b1, a1) < 0
    ):
        return 0.0
    return min(
        _point_seg1(a0, b0, b1), _point_seg1(a1, b0, b1),
        _point_seg1(b0, a0, a1), _point_seg1(b1, a0, a1),
    )  # fmt: skip


@dataclass(frozen=True)
class Meeting:
    """X = ``first`` would pass L = ``late``'s path first: X's occurrences ``first_from``
    to ``first_to`` conflict with L's; ``pairs``: per conflicting L occurrence a, the last
    of X's in the stretch it conflicts with (a, b); ``late_from`` the least such a."""

    first: str
    late: str
    first_from: int
    first_to: int
    late_from: int
    pairs: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Allowed:
    """How far ``robot`` may go now (:func:`allowed`): it may enter every occurrence up to
    ``index`` without waiting for anybody (still never before their planned starts), and
    must then stop at ``point`` (the end of that occurrence, planned at ``t_planned``)
    until ``waiting_for`` (the occurrences of others it waits for there) are left; at its
    plan's end ``waiting_for`` is empty."""

    robot: str
    index: int
    point: tuple[float, float]
    t_planned: float
    waiting_for: tuple[Node, ...]


@dataclass
class PrecedenceGraph:
    """The dependency graph of every robot's committed occurrences (see module docstring).

    ``cur[r]`` is the occurrence robot r is in (all before it were left). Occurrences left
    are forgotten by the spatial index, so a graph's cost follows the live ones.
    """

    radius: float
    delta: float
    sub: int = SUB
    seq: dict[str, list[Occurrence]] = field(default_factory=dict)
    cur: dict[str, int] = field(default_factory=dict)
    preds: dict[Node, set[Node]] = field(default_factory=dict)
    succs: dict[Node, set[Node]] = field(default_factory=dict)
    overlaps: int = 0
    """Edges between occurrences whose planned intervals overlap (see module docstring)."""
    flips: int = 0
    """Edges that had to point at an occurrence its robot had already entered (expected 0)."""
    switches: int = 0
    """Meetings turned round (:meth:`switch`)."""
    untangled: int = 0
    """Overlap edges turned round because planned order would close a cycle with the pair's
    own neighbours (:meth:`blocked`; a rule of planned times and geometry, alike on every
    graph)."""
    refused: int = 0
    """Switches refused because they could have closed a cycle (or the search was cut)."""
    turn_overlaps: bool = True
    """Turn an overlap edge round when it would close a cycle. A graph that is one of many
    (each robot's own, :mod:`execution.tracking`) must not: whether an edge closes a cycle
    depends on what that graph holds, so two robots could order one pair both ways; there
    an overlap is ordered by planned start, then robot name, on every robot alike (a cycle
    then costs liveness, never safety)."""
    _arr: dict[str, tuple[_F, _F, NDArray[np.object_]]] = field(default_factory=dict)

    @property
    def contact(self) -> float:
        """Centre distance below which two bodies touch (2r)."""
        return 2.0 * self.radius

    def occ(self, n: Node) -> Occurrence:
        """The occurrence of node ``n``."""
        return self.seq[n[0]][n[1]]

    def done(self, n: Node) -> bool:
        """Has robot ``n[0]`` left occurrence ``n``?"""
        return n[1] < self.cur.get(n[0], 0)

    def waiting_for(self, n: Node) -> list[Node]:
        """The predecessors of ``n`` not yet left (enter ``n`` only when this is empty)."""
        return sorted(p for p in self.preds.get(n, ()) if not self.done(p))

    # --------------------------------------------------------------- building
    def start(self, robot: str, traj: Trajectory) -> None:
        """Robot ``robot`` exists, at the start of ``traj`` (its first trajectory)."""
        if robot in self.seq:
            raise ValueError(f"precedence: robot {robot!r} started twice")
        self.seq[robot] = []
        self.cur[robot] = 0
        self._append(robot, occurrences(traj, self.delta, self.sub))

    def commit(self, robot: str, traj: Trajectory) -> None:
        """``robot`` committed ``traj``: it replaces what was not entered from its start on."""
        if robot not in self.seq:
            self.start(robot, traj)
            return
        seq, c = self.seq[robot], self.cur[robot]
        ts = traj.start_time
        keep = len(seq)
        while keep - 1 > c and seq[keep - 1].t0 >= ts - _TOL:
            keep -= 1
        lost: set[Node] = set()
        for i in range(keep, len(seq)):
            lost |= self._forget((robot, i))
        del seq[keep:]
        self._arr.pop(robot, None)
        self._restore(robot, {q for q in lost if q[0] != robot})
        last = seq[-1]
        new = occurrences(traj, self.delta, self.sub)
        if last.t1 > ts:
            if last.moving:  # still moving at ts: the new part starts where that piece ends
                new = [o for o in new if o.t0 >= last.t1 - _TOL]
            else:
                last.t1 = max(last.t0, ts)
        self._append(robot, new)

    def leave(self, robot: str) -> Node:
        """``robot`` left its current occurrence and entered the next one; returns it."""
        c = self.cur[robot]
        if c + 1 >= len(self.seq[robot]):
            raise ValueError(f"precedence: {robot} has no occurrence after {c}")
        self.cur[robot] = c + 1
        return (robot, c + 1)

    # --------------------------------------------------------------- switching
    def meeting(self, first: str, late: str, t_end: float, extend: float = 0.0) -> Meeting | None:
        """Where ``first``, about to enter its next occurrence, meets ``late``'s live path
        among its occurrences planned to end by ``t_end`` (see module docstring); None:
        no conflict there, or ``late`` has already entered one of its occurrences in it.
        ``extend`` > 0: a stretch whose last occurrence is followed by more occurrences
        that conflict with ``late``'s path goes on over them (up to ``extend`` s of planned
        time past ``t_end``), so it never ends in the middle of a passage (a stretch cut
        there cannot be switched: the occurrence after it waits for the late robot, which
        would wait for the stretch, a cycle)."""
        j, seq = self.cur[first] + 1, self.seq[first]
        cl, lseq = self.cur[late], self.seq[late]
        xab, xt, _ = self._arrays(first)
        k = j
        while k < len(seq) - 1 and xt[k, 1] <= t_end:
            k += 1  # X's stretch lies in j..k-1, never its park
        if k == j or cl >= len(lseq):
            return None
        lab = self._arrays(late)[0][cl:]
        w = xab[j:k]  # only L's occurrences near the stretch's box can conflict with it
        c = self.contact
        lo = np.minimum(w[:, :2], w[:, 2:]).min(axis=0) - c
        hi = np.maximum(w[:, :2], w[:, 2:]).max(axis=0) + c
        near = np.flatnonzero(
            np.all(np.minimum(lab[:, :2], lab[:, 2:]) <= hi, axis=1)
            & np.all(np.maximum(lab[:, :2], lab[:, 2:]) >= lo, axis=1)
        )
        qa = np.repeat(w, len(near), axis=0)
        pa = np.tile(lab[near], (k - j, 1))
        d = segment_distance(qa[:, :2], qa[:, 2:], pa[:, :2], pa[:, 2:])
        hit = (d < c).reshape(k - j, len(near))
        bs, cn = np.nonzero(hit)
        cols = near[cn]
        if len(bs) == 0 or int(cols.min()) == 0:
            return None  # no meeting, or L is in it already
        last: dict[int, int] = {}
        for b, a in zip((bs + j).tolist(), (cols + cl).tolist(), strict=True):
            last[a] = max(last.get(a, b), b)
        b_to = int(bs.max()) + j
        if extend > 0:
            lab_all = self._arrays(late)[0][cl:]
            while b_to + 1 < len(seq) - 1 and xt[b_to + 1, 1] <= t_end + extend:
                row = np.tile(xab[b_to + 1], (len(lab_all), 1))
                d1 = segment_distance(row[:, :2], row[:, 2:], lab_all[:, :2], lab_all[:, 2:])
                hit1 = np.flatnonzero(d1 < c)
                if len(hit1) == 0:
                    break
                if int(hit1.min()) == 0:
                    return None  # the passage reaches where L is now
                b_to += 1
                for a in (hit1 + cl).tolist():
                    last[a] = b_to
        pairs = tuple(sorted(last.items()))
        return Meeting(first, late, j, b_to, pairs[0][0], pairs)

    def switch(self, m: Meeting, budget: int = 5000) -> bool:
        """Turn meeting ``m`` round (``m.first`` passes first) if that keeps the event
        graph acyclic; False (nothing changed) if it might not, or ``m.late`` has entered
        an occurrence of it since."""
        x, lr = m.first, m.late
        if self.cur[lr] >= m.late_from or self.cur[x] >= m.first_from:
            return False
        removed, added = self.turn(m)
        if self._reaches(x, (lr, m.late_from), m.first_to + 1, budget):
            self._rewire(added, removed)  # undo the turn
            self.refused += 1
            return False
        self.switches += 1
        return True

    def turn(self, m: Meeting) -> tuple[list[tuple[Node, Node]], list[tuple[Node, Node]]]:
        """Turn meeting ``m`` round without any check (what :meth:`switch` does once it has
        decided; a robot's graph that hears another robot's yield does it as that robot
        did, :mod:`execution.tracking`): every edge ``m.late`` → ``m.first`` into the
        stretch goes, each pair's late occurrence waits for the stretch's occurrence, and
        the waits beyond the stretch the removed edges stood for are made explicit.
        Returns (removed, added) edges."""
        x, lr = m.first, m.late
        removed = [
            (p, (x, b))
            for b in range(m.first_from, m.first_to + 1)
            for p in self.preds.get((x, b), ())
            if p[0] == lr
        ]
        added = [((x, b), (lr, a)) for a, b in m.pairs if (x, b) not in self.preds.get((lr, a), ())]
        added += self._beyond(m)
        self._rewire(removed, added)
        return removed, added

    def _rewire(self, drop: list[tuple[Node, Node]], add: list[tuple[Node, Node]]) -> None:
        """Remove the edges ``drop``, then add the edges ``add``."""
        for p, q in drop:
            self.preds[q].discard(p)
            self.succs[p].discard(q)
        for p, q in add:
            self.preds.setdefault(q, set()).add(p)
            self.succs.setdefault(p, set()).add(q)

    def _beyond(self, m: Meeting) -> list[tuple[Node, Node]]:
        """Edges L_a → X_b' for each L occurrence a of the meeting and the first X
        occurrence b' after the stretch it conflicts with: an edge L_a → X_b removed from
        the stretch stood for those too (only the first X occurrence waiting for L_a is
        kept, the later ones follow from X's order), so they are made explicit; not where
        X_b' is planned to end by L_a's start (X_b' went first there: such an edge would
        only close a cycle beyond the stretch, which the switch's search does not see).
        Planned times and geometry only: every graph that turns m adds the same."""
        x, lr = m.first, m.late
        xab = self._arrays(x)[0][m.first_to + 1 :]
        if len(xab) == 0:
            return []
        lab = self._arrays(lr)[0]
        out: list[tuple[Node, Node]] = []
        for a, _ in m.pairs:
            row = np.tile(lab[a], (len(xab), 1))
            hit = np.flatnonzero(
                segment_distance(row[:, :2], row[:, 2:], xab[:, :2], xab[:, 2:]) < self.contact
            )
            if len(hit):
                q = (x, m.first_to + 1 + int(hit[0]))
                if self.occ(q).t1 <= self.occ((lr, a)).t0 + _TOL:
                    continue  # X first there by plan, and so for the later ones
                if (lr, a) not in self.preds.get(q, ()):
                    out.append(((lr, a), q))
        return out

    def _reaches(self, x: str, start: Node, upto: int, budget: int) -> bool:
        """Might "enter ``start``" lead to "enter (x, c)" for some c ≤ ``upto`` (True also
        when the search needs more than ``budget`` events)? x's later events are not
        followed: they can lead to none of its earlier ones in an acyclic graph."""
        stack, seen = [start], {start}
        while stack:
            n = stack.pop()
            if n[0] == x:
                if n[1] <= upto:
                    return True
                continue
            for m in self.after(n):
                if m not in seen:
                    if len(seen) >= budget:
                        return True
                    seen.add(m)
                    stack.append(m)
        return False

    # --------------------------------------------------------------- internals
    def _arrays(self, robot: str) -> tuple[_F, _F, NDArray[np.object_]]:
        """(n, 4) segments a→b, (n, 2) planned intervals and the shapely geometries of
        ``robot``'s occurrences (cached until its sequence changes)."""
        hit = self._arr.get(robot)
        seq = self.seq[robot]
        if hit is None or len(hit[0]) != len(seq):
            ab = np.array([(*o.a, *o.b) for o in seq], dtype=float).reshape(-1, 4)
            tt = np.array([(o.t0, o.t1) for o in seq], dtype=float).reshape(-1, 2)
            hit = (ab, tt, _geoms(ab))
            self._arr[robot] = hit
        return hit

    def _forget(self, n: Node) -> set[Node]:
        """Drop a not-entered occurrence and every edge touching it; returns those that
        waited for it."""
        for p in self.preds.pop(n, set()):
            self.succs.get(p, set()).discard(n)
        waited = self.succs.pop(n, set())
        for q in waited:
            self.preds.get(q, set()).discard(n)
        return waited

    def _conflicts(
        self, robot: str, qab: _F
    ) -> tuple[list[str], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], _F]:
        """Live occurrences of other robots within 2r of the segments ``qab``: (the other
        robots, query row, other robot's position in that list, its occurrence index, its
        planned interval)."""
        import shapely  # (lazy, as in planner.conflicts)

        none = np.zeros(0, dtype=np.int64)
        others = [r for r in self.seq if r != robot and self.cur[r] < len(self.seq[r])]
        if not others or len(qab) == 0:
            return others, none, none, none, np.zeros((0, 2))
        parts = [self._arrays(r) for r in others]
        lo = [self.cur[r] for r in others]
        pab = np.concatenate([p[0][c:] for p, c in zip(parts, lo, strict=True)])
        pt = np.concatenate([p[1][c:] for p, c in zip(parts, lo, strict=True)])
        geoms = np.concatenate([p[2][c:] for p, c in zip(parts, lo, strict=True)])
        who = np.concatenate(
            [np.full(len(p[0]) - c, k) for k, (p, c) in enumerate(zip(parts, lo, strict=True))]
        )
        idx = np.concatenate([np.arange(c, len(p[0])) for p, c in zip(parts, lo, strict=True)])
        tree = shapely.STRtree(geoms)
        qi, pi = tree.query(_geoms(qab), predicate="dwithin", distance=self.contact)
        if len(qi) == 0:
            return others, none, none, none, np.zeros((0, 2))
        d = segment_distance(qab[qi, :2], qab[qi, 2:], pab[pi, :2], pab[pi, 2:])
        k = d < self.contact
        return others, qi[k], who[pi[k]], idx[pi[k]], pt[pi[k]]

    def _restore(self, robot: str, lost: set[Node]) -> None:
        """``robot``'s later occurrences were replaced; ``lost`` waited for one of them,
        which implied waiting for every earlier one it conflicts with (edges are reduced to
        the last): make that explicit again for the last such occurrence still live."""
        c, seq = self.cur[robot], self.seq[robot]
        if not lost or c >= len(seq):
            return
        kept = self._arrays(robot)[0][c:]
        for q in sorted(lost):
            if self.done(q) or q[1] >= len(self.seq[q[0]]):
                continue
            o = self.occ(q)
            row = np.tile(np.array([*o.a, *o.b], dtype=float), (len(kept), 1))
            hit = np.flatnonzero(
                segment_distance(kept[:, :2], kept[:, 2:], row[:, :2], row[:, 2:]) < self.contact
            )
            if len(hit):
                n = (robot, c + int(hit[-1]))
                self.preds.setdefault(q, set()).add(n)
                self.succs.setdefault(n, set()).add(q)

    def _append(self, robot: str, new: list[Occurrence]) -> None:
        """Add ``robot``'s occurrences ``new`` and order them against every live one.

        Of the occurrences of one other robot that must be left before q is entered only
        the last is kept (its robot leaves them in order), and of those that must wait for
        q only the first: at most two edges per (q, other robot), besides the overlaps.
        """
        seq = self.seq[robot]
        base = len(seq)
        seq.extend(new)
        self._arr.pop(robot, None)
        if not new:
            return
        qab, qt, _ = self._arrays(robot)
        others, qi, who, idx, pt = self._conflicts(robot, qab[base:])
        if len(qi) == 0:
            return
        qt = qt[base:]
        p_first = pt[:, 1] <= qt[qi, 0] + _TOL
        q_first = ~p_first & (qt[qi, 1] <= pt[:, 0] + _TOL)
        both = ~p_first & ~q_first
        # an occurrence its robot is already in goes first, whatever the times say (before
        # the reductions: the first occurrence that waits for q must be one not entered)
        entered = idx <= np.array([self.cur[r] for r in others], dtype=np.int64)[who]
        self.flips += int(np.count_nonzero(entered & ~p_first))
        p_first |= entered
        q_first &= ~entered
        both &= ~entered
        edges: list[tuple[Node, Node]] = []
        n_k = len(others)
        for mask, sign in ((p_first, 1), (q_first, -1)):
            q_m, k_m, i_m = qi[mask], who[mask], idx[mask]
            if len(q_m) == 0:
                continue
            key = q_m * n_k + k_m
            order = np.lexsort((sign * i_m, key))  # per key: the wanted index comes last
            key, i_m = key[order], i_m[order]
            last = np.flatnonzero(np.append(key[1:] != key[:-1], True))
            for kk, i in zip(key[last].tolist(), i_m[last].tolist(), strict=True):
                edges.append(((robot, base + kk // n_k), (others[kk % n_k], i)))
        for q, p in edges:
            self._edge(q, p, overlap=False)
        for q, k, i in zip(qi[both].tolist(), who[both].tolist(), idx[both].tolist(), strict=True):
            self._edge((robot, base + q), (others[k], i), overlap=True)

    def _edge(self, q: Node, p: Node, overlap: bool) -> bool:
        """Order the conflicting pair ``q`` (just committed), ``p`` (live); False: their
        planned intervals overlap and ``overlap`` is not set yet (ordered afterwards)."""
        oq, op = self.occ(q), self.occ(p)
        if self.cur[p[0]] >= p[1]:  # p already entered: it goes first, whatever the times
            first, then = p, q  # (an entered park or wait overlaps q: no edge was made)
        elif op.t1 <= oq.t0 + _TOL:
            first, then = p, q
        elif oq.t1 <= op.t0 + _TOL:
            first, then = q, p
        elif not overlap:
            return False
        else:  # an overlap (never reduced: it may be turned round, which is just as safe)
            self.overlaps += 1
            kq, kp = (oq.t0, q[0]), (op.t0, p[0])  # the same on every robot's graph
            first, then = (q, p) if kq < kp else (p, q)
            if self.blocked(first, then) and not self.blocked(then, first):
                first, then = then, first  # (planned times and geometry: alike everywhere)
                self.untangled += 1
            if (
                self.turn_overlaps
                and self._closes_cycle(first, then)
                and not self._closes_cycle(then, first)
            ):
                first, then = then, first
        if first == q and self.cur[p[0]] >= p[1]:  # p already entered: it must go first
            self.flips += 1
            first, then = p, q
        self.preds.setdefault(then, set()).add(first)
        self.succs.setdefault(first, set()).add(then)
        return True

    def blocked(self, first: Node, then: Node) -> bool:
        """Would the overlap edge ``first`` → ``then`` close a cycle with the pair's own
        neighbours, whatever the rest of the graph? Let A_p = ``first``, B_q = ``then``;
        A_p first means B enters B_q only once A is past A_p, i.e. in A_p+1, which begins
        at A_p's end point. A cycle, when B must be past B_q−1 before A enters A_p (B_q−1
        conflicts with A_p and is planned to end by A_p's start), or past B_q−1 or B_q
        before A enters A_p+1 (it conflicts with A_p's end point and is planned to end by
        A_p's end). Reads only the two occurrences, B_q−1 and A_p's end point: none of
        them changes while the pair exists (a commit replaces only what is planned after
        its start, and A_p+1 could be replaced, so its start point stands for it), and
        no progress nor timing: every robot's graph answers alike."""
        op, oq = self.occ(first), self.occ(then)
        end = (float(op.b[0]), float(op.b[1]))
        c = self.contact

        def near(o: Occurrence, a: Pt, b: Pt) -> bool:
            oa, ob = (float(o.a[0]), float(o.a[1])), (float(o.b[0]), float(o.b[1]))
            return segment_distance1(oa, ob, a, b) < c

        if oq.t1 <= op.t1 + _TOL and near(oq, end, end):
            return True
        if then[1] == 0:
            return False
        prev = self.occ((then[0], then[1] - 1))
        pa, pb = (float(op.a[0]), float(op.a[1])), end
        if prev.t1 <= op.t0 + _TOL and near(prev, pa, pb):
            return True
        return prev.t1 <= op.t1 + _TOL and near(prev, end, end)

    def after(self, n: Node) -> list[Node]:
        """Events that directly follow "enter ``n``": the robot's next occurrence and
        every occurrence waiting for ``n``'s predecessor (left when ``n`` is entered)."""
        r, i = n
        out = [(r, i + 1)] if i + 1 < len(self.seq[r]) else []
        if i > 0:
            out += [q for q in self.succs.get((r, i - 1), ()) if not self.done(q)]
        return out

    def _closes_cycle(self, first: Node, then: Node) -> bool:
        """Would ``first`` → ``then`` close a cycle ("enter then" already leads to "enter
        first+1")? Searched over occurrences planned to start before first+1 (+δ)."""
        r, i = first
        if i + 1 >= len(self.seq[r]):
            return False
        goal = (r, i + 1)
        t_max = self.seq[r][i + 1].t0 + self.delta
        stack, seen = [then], {then}
        while stack:
            n = stack.pop()
            if n == goal:
                return True
            for m in self.after(n):
                if m not in seen and self.occ(m).t0 <= t_max:
                    seen.add(m)
                    stack.append(m)
        return False


def allowed(g: PrecedenceGraph, robot: str) -> Allowed:
    """How far ``robot`` may go now, given what every robot has left (see
    :class:`Allowed`); changes when an order is switched. The executor's body, the world's
    and a ROS 2 body's controller all ask this one function."""
    seq, i = g.seq[robot], g.cur[robot]
    while i + 1 < len(seq) and not g.waiting_for((robot, i + 1)):
        i += 1
    block = tuple(g.waiting_for((robot, i + 1))) if i + 1 < len(seq) else ()
    return Allowed(robot, i, seq[i].b, seq[i].t1, block)


def find_cycle(g: PrecedenceGraph) -> list[Node] | None:
    """A cycle of the event graph over live occurrences, or None (no deadlock possible).

    Event "enter n" follows "enter n-1" of the same robot, and "enter q" follows "enter
    p+1" for every edge p → q (p is left when its robot enters p+1).
    """
    nodes = [(r, i) for r, s in g.seq.items() for i in range(g.cur[r], len(s))]
    after = g.after
    state: dict[Node, int] = {}
    for root in nodes:
        if root in state:
            continue
        stack: list[tuple[Node, Iterator[Node]]] = [(root, iter(after(root)))]
        state[root] = 1
        path = [root]
        while stack:
            n, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[n] = 2
                stack.pop()
                path.pop()
                continue
            s = state.get(nxt, 0)
            if s == 1:
                return path[path.index(nxt) :]
            if s == 0:
                state[nxt] = 1
                path.append(nxt)
                stack.append((nxt, iter(after(nxt))))
    return None


__all__ = [
    "SUB",
    "Allowed",
    "Meeting",
    "Occurrence",
    "PrecedenceGraph",
    "allowed",
    "find_cycle",
    "occurrences",
    "segment_distance",
]
