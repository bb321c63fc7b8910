"""Exact collision check between disc trajectories -- the independent judge.

This module deliberately depends only on numpy, the standard library and
:mod:`planner.trajectory`; it shares no code with the planner's own conflict
bookkeeping, so it can be used to verify plans.

The math
--------
Two discs of radii ``ra`` and ``rb`` collide when their centre distance is below
``R = ra + rb``.  Both trajectories are piecewise linear in time and stationary
outside their knot spans, so the check covers ``[T0, inf)`` with
``T0 = max(a.start_time, b.start_time)`` (before ``T0`` at least one robot does not
exist yet).  Cutting that span at the union of both knot times gives pieces on which
*both* robots move linearly, hence so does their relative position::

    p(t) = p0 + (t - t0) / (t1 - t0) * dp,     dp = p1 - p0,   t in [t0, t1].

With ``u = (t - t0) / (t1 - t0)`` in ``[0, 1]`` the squared distance is the convex
quadratic ``|p0 + u dp|^2 = A u^2 + 2 B u + |p0|^2`` with ``A = dp.dp`` and
``B = p0.dp``.  Its minimum over the piece is at ``u* = clip(-B / A, 0, 1)``
(``u* = 0`` when ``A == 0``).  A piece is in conflict when that minimum distance is
below ``R - TOUCH_TOL`` (touching within 1 nm is allowed).  The entry time is the
smaller root of ``A u^2 + 2 B u + C = 0`` with ``C = |p0|^2 - R^2``, computed in the
cancellation-free form ``u1 = C / (-B + sqrt(B^2 - A C))`` (valid for ``B < 0``,
``C >= 0``), and clamped to the piece start when the discs already overlap there.
After both trajectories ended the relative position is constant; that final
infinite piece is represented by a zero-length piece at the last breakpoint.

No sampling is involved anywhere.  :func:`first_conflict` and :func:`min_distance`
are vectorised with numpy over all pieces of a pair; ``_first_conflict_scalar`` and
``_min_distance_scalar`` are plain-Python reference implementations (``t``-param form
with the relative velocity ``w``) used by the tests to cross-check them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from planner.trajectory import Trajectory

TOUCH_TOL: Final[float] = 1e-9
"""Penetration depth (m) below which two discs are considered merely touching."""

Conflict = tuple[float, float]
"""``(t, d)``: entry time of the first conflict and the closest approach on that piece."""

_F = NDArray[np.float64]


def _check_radius(r: float, what: str) -> float:
    r = float(r)
    if not (math.isfinite(r) and r >= 0.0):
        raise ValueError(f"collision: {what} must be a finite non-negative number, got {r!r}")
    return r


# --------------------------------------------------------------------------------------
# vectorised implementation
# --------------------------------------------------------------------------------------


def _breakpoints(a: Trajectory, b: Trajectory, t_from: float, t_to: float) -> tuple[_F, _F, _F]:
    """Breakpoint times in ``[t_from, t_to]`` and the relative position ``a - b`` there.

    Breakpoints are ``t_from``, every knot time of ``a`` or ``b`` strictly inside the
    span and ``t_to`` if finite.  Duplicates are kept: they only make zero-length pieces.
    For ``t_to == inf`` the last breakpoint is at or after both end times, so the
    relative position is constant after it.  Returns ``(ts, rx, ry)``.
    """
    ts = np.sort(np.concatenate((a.t, b.t)))
    inner = ts[(ts > t_from) & (ts < t_to)]
    if math.isinf(t_to):
        ts = np.concatenate(((t_from,), inner))
    else:
        ts = np.concatenate(((t_from,), inner, (t_to,)))
    axy, bxy = a.xy, b.xy
    rx = np.interp(ts, a.t, axy[:, 0]) - np.interp(ts, b.t, bxy[:, 0])
    ry = np.interp(ts, a.t, axy[:, 1]) - np.interp(ts, b.t, bxy[:, 1])
    return ts, rx, ry


def _closest(rx: _F, ry: _F) -> tuple[_F, _F, _F, _F]:
    """Closest approach on every piece: ``(dx, dy, u*, d)`` per breakpoint.

    Piece ``k`` runs from breakpoint ``k`` to ``k + 1``; the last entry is the
    zero-length piece at the final breakpoint (``dx = dy = 0``).
    """
    dx = np.empty_like(rx)
    dy = np.empty_like(ry)
    np.subtract(rx[1:], rx[:-1], out=dx[:-1])
    np.subtract(ry[1:], ry[:-1], out=dy[:-1])
    dx[-1] = 0.0
    dy[-1] = 0.0
    # A == 0 implies dx == dy == 0 and hence B == 0, so the guard never changes u* there.
    u = -(rx * dx + ry * dy) / np.maximum(dx * dx + dy * dy, 1e-300)
    np.clip(u, 0.0, 1.0, out=u)
    mx = rx + u * dx
    my = ry + u * dy
    return dx, dy, u, np.sqrt(mx * mx + my * my)


def _entry_time(
    t0: float, t1: float, px: float, py: float, dx: float, dy: float, rr: float
) -> float:
    """Smaller root of ``|p0 + u dp| = rr`` as a time, clamped to ``[t0, t1]``."""
    c = px * px + py * py - rr * rr
    b = px * dx + py * dy
    if c <= 0.0 or b >= 0.0:
        return t0
    a = dx * dx + dy * dy
    q = -b + math.sqrt(max(b * b - a * c, 0.0))
    u1 = min(max(c / q, 0.0), 1.0)
    return t0 + u1 * (t1 - t0)


def _first_conflict_vec(a: Trajectory, b: Trajectory, rr: float) -> Conflict | None:
    """Vectorised core of :func:`first_conflict` for ``R = rr``."""
    thr = rr - TOUCH_TOL
    if thr <= 0.0:
        return None
    ts, rx, ry = _breakpoints(a, b, max(a.start_time, b.start_time), math.inf)
    dx, dy, _u, d = _closest(rx, ry)
    hit = d < thr
    k = int(np.argmax(hit))
    if not hit[k]:
        return None
    t1 = ts[k + 1] if k + 1 < ts.shape[0] else ts[k]
    t = _entry_time(
        float(ts[k]), float(t1), float(rx[k]), float(ry[k]), float(dx[k]), float(dy[k]), rr
    )
    return (t, float(d[k]))


def first_conflict(a: Trajectory, b: Trajectory, ra: float, rb: float) -> Conflict | None:
    """First conflict of discs ``ra`` on ``a`` and ``rb`` on ``b``, or ``None``.

    Checks ``[max(a.start_time, b.start_time), inf)``.  Returns ``(t, d)``: ``t`` is the
    earliest time on the first conflicting piece at which the centre distance is below
    ``ra + rb`` (clamped to the piece start); ``d`` is the minimum centre distance over
    that piece.  Distances in ``[ra + rb - TOUCH_TOL, ra + rb)`` count as touching.
    """
    rr = _check_radius(ra, "ra") + _check_radius(rb, "rb")
    return _first_conflict_vec(a, b, rr)


def first_conflicting(
    a: Trajectory, others: Sequence[Trajectory], ra: float, rb: Sequence[float] | float
) -> int | None:
    """Index of the first of ``others`` that conflicts with ``a``, or ``None``.

    The same test as :func:`first_conflict` for every pair ``(a, others[j])`` with radii
    ``ra`` and ``rb`` (one radius or one per other), in one numpy pass over all pairs: the
    breakpoints of pair ``j`` are ``T0_j = max(a.start_time, b_j.start_time)`` and every
    knot time of ``a`` or ``b_j`` after it; ``b_j``'s position at ``a``'s knots is found
    by a running maximum over the merged, sorted knot lists (no per-pair loop).
    """
    m = len(others)
    if m == 0:
        return None
    ra = _check_radius(ra, "ra")
    if isinstance(rb, (int, float)):
        rbs = np.full(m, _check_radius(rb, "rb"))
    else:
        rbs = np.array([_check_radius(x, "rb") for x in rb], dtype=np.float64)
    nb = np.array([len(b.t) for b in others])
    end = np.cumsum(nb)
    beg = end - nb
    bt = np.concatenate([b.t for b in others])
    bxy = np.concatenate([b.xy for b in others])
    bid = np.repeat(np.arange(m), nb)
    t0 = np.maximum(a.start_time, bt[beg])
    na = len(a.t)
    # queries (b at a's knots after T0, and at T0) and b's own knots after T0
    qt = np.concatenate((np.tile(a.t, m), t0))
    qg = np.concatenate((np.repeat(np.arange(m), na), np.arange(m)))
    qk = np.concatenate((qt[: na * m] > t0[qg[: na * m]], np.ones(m, dtype=bool)))
    qt, qg = qt[qk], qg[qk]
    # the last knot of b_j at or before each query: knots sort before queries on ties
    ct = np.concatenate((bt, qt))
    cg = np.concatenate((bid, qg))
    isq = np.concatenate((np.zeros(len(bt), dtype=np.int8), np.ones(len(qt), dtype=np.int8)))
    order = np.lexsort((isq, ct, cg))
    mark = np.concatenate((np.arange(len(bt)), np.full(len(qt), -1)))[order]
    last = np.maximum.accumulate(mark)[isq[order] == 1]
    qpos = order[isq[order] == 1] - len(bt)  # which query each of those is
    k = np.empty(len(qt), dtype=np.int64)
    k[qpos] = last
    g_beg, g_end = beg[qg], end[qg] - 1
    k = np.maximum(k, g_beg)  # before b_j's first knot: at its first point
    inner = (k < g_end) & (qt > bt[k])
    k1 = np.where(inner, k + 1, k)
    span = np.where(inner, bt[k1] - bt[k], 1.0)
    frac = np.where(inner, (qt - bt[k]) / span, 0.0)
    qb = bxy[k] + frac[:, None] * (bxy[k1] - bxy[k])
    bk = bt > t0[bid]
    ts = np.concatenate((qt, bt[bk]))
    gs = np.concatenate((qg, bid[bk]))
    pb = np.concatenate((qb, bxy[bk]))
    pa = np.column_stack((np.interp(ts, a.t, a.xy[:, 0]), np.interp(ts, a.t, a.xy[:, 1])))
    o = np.lexsort((ts, gs))
    gs, rel = gs[o], (pa - pb)[o]
    d = np.zeros_like(rel)
    same = gs[1:] == gs[:-1]
    d[:-1] = np.where(same[:, None], rel[1:] - rel[:-1], 0.0)
    rx, ry, dx, dy = rel[:, 0], rel[:, 1], d[:, 0], d[:, 1]
    u = -(rx * dx + ry * dy) / np.maximum(dx * dx + dy * dy, 1e-300)
    np.clip(u, 0.0, 1.0, out=u)
    mx, my = rx + u * dx, ry + u * dy
    hit = np.sqrt(mx * mx + my * my) < (ra + rbs - TOUCH_TOL)[gs]
    if not hit.any():
        return None
    return int(gs[hit].min())


def _span(
    a: Trajectory, b: Trajectory, t_from: float | None, t_to: float | None
) -> tuple[float, float]:
    lo = max(a.start_time, b.start_time) if t_from is None else float(t_from)
    hi = math.inf if t_to is None else float(t_to)
    if not math.isfinite(lo) or math.isnan(hi) or hi < lo:
        raise ValueError(f"collision: bad time span [{lo!r}, {hi!r}]")
    return lo, hi


def min_distance(
    a: Trajectory, b: Trajectory, t_from: float | None = None, t_to: float | None = None
) -> tuple[float, float]:
    """``(t, d)``: earliest time of the minimum centre distance ``d`` over a span.

    The span defaults to ``[max(a.start_time, b.start_time), inf)``; ``t_to`` may be
    ``math.inf``.  On the final infinite stationary part the time reported is the
    start of that part.
    """
    lo, hi = _span(a, b, t_from, t_to)
    ts, rx, ry = _breakpoints(a, b, lo, hi)
    _dx, _dy, u, d = _closest(rx, ry)
    k = int(np.argmin(d))
    dt = float(ts[k + 1] - ts[k]) if k + 1 < ts.shape[0] else 0.0
    return (float(ts[k]) + float(u[k]) * dt, float(d[k]))


def _bbox(tr: Trajectory) -> _F:
    xy = tr.xy
    return np.concatenate((xy.min(axis=0), xy.max(axis=0)))


def check_all(
    trajs: Mapping[str, Trajectory], radii: Mapping[str, float] | float
) -> list[tuple[str, str, float, float]]:
    """All conflicting pairs ``(ida, idb, t, d)`` with ``ida < idb``, sorted by ``t``.

    ``radii`` is one radius for every robot or a mapping id -> radius.  Pairs whose
    bounding boxes (over the whole trajectories, inflated by the radii) do not overlap
    are skipped; the others are checked with the vectorised :func:`first_conflict`.
    """
    ids = sorted(trajs)
    if not ids:
        return []
    if isinstance(radii, Mapping):
        missing = [i for i in ids if i not in radii]
        if missing:
            raise ValueError(f"collision: no radius for robot {missing[0]!r}")
        rad = np.array([_check_radius(radii[i], f"radius of {i!r}") for i in ids])
    else:
        rad = np.full(len(ids), _check_radius(radii, "radius"))
    boxes = np.array([_bbox(trajs[i]) for i in ids])  # (n, 4): xmin, ymin, xmax, ymax
    lo = boxes[:, :2] - rad[:, None]
    hi = boxes[:, 2:] + rad[:, None]
    overlap = np.all((lo[:, None, :] < hi[None, :, :]) & (lo[None, :, :] < hi[:, None, :]), axis=2)
    ii, jj = np.nonzero(np.triu(overlap, k=1))
    out: list[tuple[str, str, float, float]] = []
    for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
        c = _first_conflict_vec(trajs[ids[i]], trajs[ids[j]], float(rad[i] + rad[j]))
        if c is not None:
            out.append((ids[i], ids[j], c[0], c[1]))
    out.sort(key=lambda r: (r[2], r[0], r[1]))
    return out


# --------------------------------------------------------------------------------------
# scalar reference implementation (plain Python floats; used to cross-check)
# --------------------------------------------------------------------------------------


def _scalar_pieces(
    a: Trajectory, b: Trajectory, t_from: float, t_to: float
) -> list[tuple[float, float, float, float, float, float]]:
    """Pieces ``(t0, t1, px, py, wx, wy)``: relative position at ``t0`` and velocity."""
    times = sorted({float(t) for t in a.t} | {float(t) for t in b.t})
    times = [t_from, *(t for t in times if t_from < t < t_to)]
    if math.isfinite(t_to):
        times.append(t_to)
    out: list[tuple[float, float, float, float, float, float]] = []
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        ax0, ay0 = a.position(t0)
        bx0, by0 = b.position(t0)
        ax1, ay1 = a.position(t1)
        bx1, by1 = b.position(t1)
        h = t1 - t0
        px, py = ax0 - bx0, ay0 - by0
        if h > 0.0:
            wx, wy = ((ax1 - bx1) - px) / h, ((ay1 - by1) - py) / h
        else:
            wx, wy = 0.0, 0.0
        out.append((t0, t1, px, py, wx, wy))
    tl = times[-1]
    ax, ay = a.position(tl)
    bx, by = b.position(tl)
    out.append((tl, tl, ax - bx, ay - by, 0.0, 0.0))  # final point / stationary forever
    return out


def _scalar_closest(
    t0: float, t1: float, px: float, py: float, wx: float, wy: float
) -> tuple[float, float]:
    """``(s*, d)``: offset from ``t0`` of the closest approach on a piece and its distance."""
    ww = wx * wx + wy * wy
    s = 0.0 if ww == 0.0 else min(max(-(px * wx + py * wy) / ww, 0.0), t1 - t0)
    return s, math.hypot(px + wx * s, py + wy * s)


def _first_conflict_scalar(a: Trajectory, b: Trajectory, ra: float, rb: float) -> Conflict | None:
    """Reference implementation of :func:`first_conflict` (one Python loop per piece)."""
    rr = _check_radius(ra, "ra") + _check_radius(rb, "rb")
    t_start = max(a.start_time, b.start_time)
    for t0, t1, px, py, wx, wy in _scalar_pieces(a, b, t_start, math.inf):
        _s, d = _scalar_closest(t0, t1, px, py, wx, wy)
        if d < rr - TOUCH_TOL:
            # |p + w s|^2 = rr^2  <=>  ww s^2 + 2 pw s + (pp - rr^2) = 0
            ww = wx * wx + wy * wy
            pw = px * wx + py * wy
            c = px * px + py * py - rr * rr
            if c <= 0.0 or ww == 0.0:
                return (t0, d)
            s_in = (-pw - math.sqrt(max(pw * pw - ww * c, 0.0))) / ww
            return (t0 + min(max(s_in, 0.0), t1 - t0), d)
    return None


def _min_distance_scalar(
    a: Trajectory, b: Trajectory, t_from: float | None = None, t_to: float | None = None
) -> tuple[float, float]:
    """Reference implementation of :func:`min_distance`."""
    lo, hi = _span(a, b, t_from, t_to)
    best: tuple[float, float] = (math.nan, math.inf)
    for t0, t1, px, py, wx, wy in _scalar_pieces(a, b, lo, hi):
        s, d = _scalar_closest(t0, t1, px, py, wx, wy)
        if d < best[1]:
            best = (t0 + s, d)
    return best


__all__: Final[list[str]] = [
    "TOUCH_TOL",
    "check_all",
    "first_conflict",
    "first_conflicting",
    "min_distance",
]
