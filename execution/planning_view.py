"""The planning view: late robots as extra obstacles for a best response (issue 15, item 3).

Φ (the committed trajectories) and the precedence graph (:mod:`execution.precedence`) stay
exactly as committed. A robot that plans adds, *as extra obstacles only*, where each late
robot L will be: from L's progress (the occurrence it is in, entered at ``entered_at``)
its remaining occurrences are predicted to run as early as their plan allows
(:func:`predicted_times`: a late body catches up where its plan had a wait), and every
step of L's committed occupancy from its current occurrence on is blocked from its planned
step until the predicted end of that stretch (:func:`smeared`). The blocked set is the
union of L at its planned times, at its predicted times and in between: a plan that avoids
it neither crosses L's path where L still is nor slips in between (precedence would make it
wait for L there anyway). More constraints only: whatever is planned against the view is
also valid against Φ, so safety and the graph's acyclicity are untouched; if nothing can be
planned against the view the caller plans against Φ alone (completeness as before).

The same view for a planner in continuous time (SIPP: ``occupancy`` is None, its
``extra`` are :class:`planner.sipp.Hold`s): each remaining occurrence of L from the one
it is in is a disc covering that piece of its path (its midpoint, r + half its length),
standing from the piece's planned start to its predicted end (:func:`holds`), the same
union as the smear, without the δ grid. :func:`view_obstacles` and :func:`shifted_view`
build whichever form the planner's ``occupancy`` says; no planner is named.

Notation: o = an occurrence with planned [o.t0, o.t1]; (t0', t1') its predicted interval;
δ the step; an occupancy entry (s, x) blocks element x's table row during step s.

Pure computation: no clock, no I/O.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence

import numpy as np

from execution.precedence import SUB, Node, Occurrence, PrecedenceGraph, occurrences
from planner.planners import BestResponsePlanner, Obstacle
from planner.reservations import Occupancy
from planner.sipp import Hold
from planner.trajectory import Trajectory

_EPS = 1e-9


def predicted_times(
    seq: Sequence[Occurrence],
    cur: int,
    entered_at: float,
    now: float,
    resume: float | None = None,
) -> list[tuple[float, float]]:
    """Predicted (t0', t1') of ``seq[cur:]``: occurrence ``cur`` was entered at
    ``entered_at`` and is not left by ``now`` (nor, if the body announced a stop, before it
    ``resume``s and drives the rest of it); the rest run as early as their plan allows
    (never before the planned start, moving pieces at planned speed)."""
    out: list[tuple[float, float]] = []
    t = entered_at
    for i in range(cur, len(seq)):
        o = seq[i]
        t0 = max(o.t0, t) if i > cur else t
        t1 = t0 + (o.t1 - o.t0) if o.moving else max(t0, o.t1)
        if i == cur:
            t1 = max(t1, now)  # not left yet
            if resume is not None and math.isfinite(resume):
                t1 = max(t1, resume + (o.t1 - o.t0 if o.moving else 0.0))
        out.append((t0, t1))
        t = t1
    return out


def forecast(
    graph: PrecedenceGraph,
    entered: Mapping[str, float],
    now: float,
    resume: Mapping[str, float] | None = None,
) -> dict[str, list[tuple[float, float]]]:
    """Predicted (t0', t1') of every robot's occurrences from the one it is in, if no body
    is disturbed again: the precedence graph executed forward from the bodies' progress
    (robot r entered ``graph.cur[r]`` at ``entered[r]`` and has not left it by ``now``),
    each occurrence entered as soon as its plan, its robot and its predecessors allow.
    Unlike :func:`predicted_times` it knows who waits for a late robot (the knock-on).
    ``resume``: when stopped bodies said they go on (a ``delayed`` event's duration)."""
    resume = resume or {}
    seq, cur, preds = graph.seq, dict(graph.cur), graph.preds
    times: dict[str, list[tuple[float, float]]] = {}
    heap: list[tuple[float, str]] = []
    for r, c in cur.items():
        times[r] = predicted_times(seq[r][: c + 1], c, entered.get(r, now), now, resume.get(r))
        if c + 1 < len(seq[r]):
            heap.append((times[r][0][1], r))
    heapq.heapify(heap)
    waiters: dict[Node, list[str]] = {}
    while heap:
        t, r = heapq.heappop(heap)
        n = (r, cur[r] + 1)
        o = seq[r][n[1]]
        if o.t0 > t + _EPS:
            heapq.heappush(heap, (o.t0, r))
            continue
        block = None
        ps = preds.get(n)
        if ps:  # (most occurrences wait for nobody: no generator per occurrence)
            for p in ps:
                if p[1] >= cur[p[0]]:
                    block = p
                    break
        if block is not None:
            waiters.setdefault(block, []).append(r)
            continue
        left = (r, cur[r])
        cur[r] += 1
        times[r][-1] = (times[r][-1][0], t)
        t1 = t + (o.t1 - o.t0) if o.moving else max(t, o.t1)
        times[r].append((t, t1))
        for w in waiters.pop(left, []):
            heapq.heappush(heap, (t, w))
        if cur[r] + 1 < len(seq[r]):
            heapq.heappush(heap, (t1, r))
    for r, c in graph.cur.items():  # never released (cannot happen: the graph is acyclic)
        done = c + len(times[r])
        if done < len(seq[r]):
            last = times[r][-1]
            times[r] += predicted_times(seq[r], done - 1, last[0], last[1])[1:]
    return times


def lateness(seq: Sequence[Occurrence], times: Sequence[tuple[float, float]]) -> float:
    """How much later than planned the remaining occurrences are predicted to end (s)."""
    off = len(seq) - len(times)
    late = [t1 - seq[off + i].t1 for i, (_, t1) in enumerate(times) if math.isfinite(t1)]
    return max([0.0, *late])


def smeared(
    occ: Occupancy,
    seq: Sequence[Occurrence],
    cur: int,
    times: Sequence[tuple[float, float]],
    delta: float,
) -> Occupancy:
    """The late robot's extra obstacle: every entry of its committed occupancy ``occ``
    from occurrence ``cur`` on (``times``: :func:`predicted_times` of ``seq[cur:]``),
    blocked from its planned step to the step holding the predicted end of the
    occurrence the body is in then."""
    if cur >= len(seq) or len(times) != len(seq) - cur:
        raise ValueError("planning view: times must cover seq[cur:]")
    t0s = np.array([o.t0 for o in seq[cur:]])
    t1p = np.array([t1 for _, t1 in times])
    s_from = math.floor(seq[cur].t0 / delta + _EPS)
    steps: list[np.ndarray] = []
    elems: list[np.ndarray] = []
    extra: list[tuple[int, np.ndarray]] = []
    last = occ.end_step

    def until(s: np.ndarray) -> np.ndarray:
        """The last step to block for entries at steps ``s`` (the predicted end of the
        occurrence the body is in just before the step ends)."""
        i = np.searchsorted(t0s, (s + 1) * delta - _EPS, side="right") - 1
        t1 = t1p[np.clip(i, 0, len(t1p) - 1)]
        t1 = np.where(np.isfinite(t1), t1, (s + 1) * delta)  # the park: already in occ
        e: np.ndarray = np.maximum(np.ceil(t1 / delta - _EPS).astype(np.int64) - 1, s)
        return e

    keep = occ.steps >= s_from
    if np.any(keep):
        s, x = occ.steps[keep], occ.elems[keep]
        e = until(s)
        n = e - s + 1
        steps.append(np.repeat(s, n) + _ranks(n))
        elems.append(np.repeat(x, n))
        last = max(last, int(e.max()) + 1)
    for s1, cols in occ.extra:
        if s1 >= s_from:
            e1 = int(until(np.array([s1]))[0])
            extra += [(k, cols) for k in range(s1, e1 + 1)]
            last = max(last, e1 + 1)
    if last > occ.end_step:  # the park as committed, until the extended end step
        park = np.arange(occ.end_step, last, dtype=np.int64)
        if occ.park_elem >= 0:
            steps.append(park)
            elems.append(np.full(len(park), occ.park_elem, dtype=np.int64))
        else:
            extra += [(int(k), occ.park_block) for k in park]
    return Occupancy(
        steps=np.concatenate(steps) if steps else np.zeros(0, dtype=np.int64),
        elems=np.concatenate(elems) if elems else np.zeros(0, dtype=np.int64),
        extra=tuple(extra),
        end_step=last,
        park_elem=occ.park_elem,
        park_block=occ.park_block,
    )


def late_obstacle(
    occ: Occupancy,
    seq: Sequence[Occurrence],
    cur: int,
    entered_at: float,
    now: float,
    delta: float,
    threshold: float,
    times: Sequence[tuple[float, float]] | None = None,
) -> Occupancy | None:
    """The extra obstacle of one robot for the planning view: :func:`smeared` if it is
    predicted ``threshold`` s or more late, else None (on time, or parked). ``times``:
    its :func:`forecast` (default: :func:`predicted_times`, the robot alone)."""
    if cur + 1 >= len(seq):
        return None  # parked: its park is in Φ as it is
    if times is None:
        times = predicted_times(seq, cur, entered_at, now)
    if lateness(seq[cur:], times) < threshold:
        return None
    return smeared(occ, seq, cur, times, delta)


def shifted_obstacle(
    occ: Occupancy,
    traj: Trajectory,
    late: float,
    now: float,
    delta: float,
    sub: int = SUB,
    resume: float | None = None,
) -> Occupancy | None:
    """The extra obstacle of a robot on ``traj`` (committed, occupancy ``occ``) whose body is
    ``late`` s behind it at ``now`` (its progress; ``resume``: a stopped body goes on
    then), predicted alone (:func:`predicted_times` from where its plan was ``late`` s
    ago); None: nothing of it is left to run."""
    seq = occurrences(traj, delta, sub)
    t0s = np.array([o.t0 for o in seq])
    cur = max(0, int(np.searchsorted(t0s, now - late - _EPS, side="right")) - 1)
    if cur + 1 >= len(seq) or (late <= 0 and resume is None):
        return None
    entered = min(now, seq[cur].t0 + late)
    return smeared(occ, seq, cur, predicted_times(seq, cur, entered, now, resume), delta)


def holds(
    seq: Sequence[Occurrence],
    cur: int,
    times: Sequence[tuple[float, float]],
    radius: float,
    pad: float = 0.0,
) -> list[Hold]:
    """The late robot's extra obstacle in continuous time: every occurrence of ``seq``
    from ``cur`` on but the park (in Φ already) and the instants between pieces (their
    point is in both neighbours), as a disc covering it (``radius`` + half its length,
    at its midpoint) from its planned start to its predicted end (``times``, as for
    :func:`smeared`), widened by ``pad`` on both sides: a piece of the planner's own
    path (δ/sub long) that comes within 2r of it is then planned wholly before or after
    it, as precedence orders them (the δ grid does that for TERP)."""
    if cur >= len(seq) or len(times) != len(seq) - cur:
        raise ValueError("planning view: times must cover seq[cur:]")
    out: list[Hold] = []
    for o, (_, t1p) in zip(seq[cur:], times, strict=True):
        if math.isinf(o.t1) or (o.t0 == o.t1 and o.a == o.b):
            continue
        half = 0.5 * math.dist(o.a, o.b)
        mx, my = 0.5 * (o.a[0] + o.b[0]), 0.5 * (o.a[1] + o.b[1])
        end = max(o.t1, t1p) if math.isfinite(t1p) else o.t1
        out.append(Hold(mx, my, radius + half, o.t0 - pad, end + pad))
    return out


def view_obstacles(
    planner: BestResponsePlanner,
    traj: Trajectory,
    seq: Sequence[Occurrence],
    cur: int,
    times: Sequence[tuple[float, float]],
    delta: float,
) -> list[Obstacle]:
    """One late robot (on ``traj``, occurrences ``seq``, in ``seq[cur]``, predicted
    ``times`` from there) as ``planner``'s extra obstacles: the smeared occupancy for a
    step-grid planner, :func:`holds` for one in continuous time."""
    occ = planner.occupancy(traj)
    if occ is not None:
        return [smeared(occ, seq, cur, times, delta)]
    return list(holds(seq, cur, times, planner.params.radius, delta / SUB))


def late_view(
    planner: BestResponsePlanner,
    traj: Trajectory,
    seq: Sequence[Occurrence],
    cur: int,
    entered_at: float,
    now: float,
    threshold: float,
    times: Sequence[tuple[float, float]] | None = None,
) -> list[Obstacle]:
    """:func:`late_obstacle` for any planner: the robot's extra obstacles if it is
    predicted ``threshold`` s or more late (else none)."""
    if cur + 1 >= len(seq):
        return []
    if times is None:
        times = predicted_times(seq, cur, entered_at, now)
    if lateness(seq[cur:], times) < threshold:
        return []
    return view_obstacles(planner, traj, seq, cur, times, planner.params.delta)


def shifted_view(
    planner: BestResponsePlanner,
    traj: Trajectory,
    late: float,
    now: float,
    sub: int = SUB,
    resume: float | None = None,
) -> list[Obstacle]:
    """:func:`shifted_obstacle` for any planner (the agents' view: each robot alone, from
    how late its body is)."""
    delta = planner.params.delta
    seq = occurrences(traj, delta, sub)
    t0s = np.array([o.t0 for o in seq])
    cur = max(0, int(np.searchsorted(t0s, now - late - _EPS, side="right")) - 1)
    if cur + 1 >= len(seq) or (late <= 0 and resume is None):
        return []
    entered = min(now, seq[cur].t0 + late)
    times = predicted_times(seq, cur, entered, now, resume)
    return view_obstacles(planner, traj, seq, cur, times, delta)


def _ranks(n: np.ndarray) -> np.ndarray:
    """0, 1, …, n[0]-1, 0, 1, …, n[1]-1, … (for repeated entries)."""
    total = int(n.sum())
    out: np.ndarray = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
    return out


__all__ = [
    "forecast",
    "holds",
    "late_view",
    "shifted_view",
    "view_obstacles",
    "late_obstacle",
    "lateness",
    "predicted_times",
    "shifted_obstacle",
    "smeared",
]
