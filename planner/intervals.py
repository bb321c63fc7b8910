"""Closed-form collision intervals between a disc robot and other robots' linear pieces.

Used by SIPP (:mod:`planner.sipp`). Another robot's piece k moves from ``p0`` at ``t0``
at constant velocity ``w`` until ``t1`` (``p(t) = p0 + (t - t0) w``); contact distance
``R`` (sum of radii). Every function takes arrays over pieces and returns ``(lo, hi)``
arrays: the closed time interval that contains every collision instant, NaN where there is
none.

* :func:`wait_intervals` -- our robot stands at ``v``: ``|v - p(t)|^2 < R^2`` is a convex
  quadratic in t, one interval, intersected with [t0, t1].
* :func:`move_intervals` -- our robot leaves ``u`` at τ with velocity ``c`` for ``D``
  seconds (``q(t) = u + (t - τ) c``). With ``s = t - τ`` the relative position
  ``y = A + s B - τ w`` (``A = u - p0 + t0 w``, ``B = c - w``) is affine in (s, τ); the
  collision set {(s, τ): 0 ≤ s ≤ D, t0 ≤ τ + s ≤ t1, |y| < R} is convex, so its projection
  on τ is one interval. Its ends are extremes of τ over a convex set cut by four lines,
  found among closed-form candidates: corners of the parallelogram inside the disc, the
  roots of the quadratic on each of the four sides, and the two points where the ellipse's
  tangent is parallel to the s axis (``B · y = 0``, ``|y| = R``). A piece with ``t1 = inf``
  (a parked robot, ``w = 0``) gives [t0 - s_last, inf) with s_last the last instant of the
  move inside the disc.

Rounding: the independent judge (:mod:`planner.collision`) calls a distance below
``R - TOUCH_TOL`` a collision. We compute the set ``|y| ≤ R - TOUCH_TOL / 2`` -- a strict
superset -- and then widen both ends by ``PAD`` seconds plus a few ulps, so floating-point
error in the roots can only make an interval larger, never smaller.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from planner.collision import TOUCH_TOL

F = NDArray[np.float64]

PAD: Final[float] = 1e-9
"""Seconds every computed boundary is moved outward (besides a relative 4 ulps)."""

_SLACK: Final[float] = TOUCH_TOL / 2


def _widen(lo: F, hi: F) -> tuple[F, F]:
    lo = lo - (PAD + 4 * np.spacing(np.abs(lo)))
    hi = hi + (PAD + 4 * np.spacing(np.abs(np.where(np.isinf(hi), 0.0, hi))))
    return lo, hi


def _roots(a: F, b: F, c: F) -> tuple[F, F]:
    """Real roots r1 ≤ r2 of ``a x² + 2 b x + c = 0`` (a > 0); NaN where none or a = 0."""
    disc = b * b - a * c
    ok = (a > 0.0) & (disc >= 0.0)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    aa = np.where(ok, a, 1.0)
    # cancellation-free pair: q = -(b + sign(b) sq); roots q/a and c/q
    q = -(b + np.copysign(sq, b))
    r_a = q / aa
    with np.errstate(divide="ignore", invalid="ignore"):
        r_b = np.where(q != 0.0, c / np.where(q != 0.0, q, 1.0), r_a)
    r1, r2 = np.minimum(r_a, r_b), np.maximum(r_a, r_b)
    nan = np.full_like(r1, np.nan)
    return np.where(ok, r1, nan), np.where(ok, r2, nan)


def _dot(a: F, b: F) -> F:
    return np.asarray(a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1], dtype=np.float64)


def wait_intervals(v: F, t0: F, t1: F, p0: F, w: F, rr: F) -> tuple[F, F]:
    """Collision interval of a robot standing at ``v`` with each piece (see module).

    ``t0``, ``t1``, ``rr``: (n,); ``p0``, ``w``: (n, 2); ``v``: (2,) or (n, 2). ``t1`` may
    be inf (then w = 0).
    """
    r = np.maximum(rr - _SLACK, 0.0)
    d = v - p0  # y(t) = d - (t - t0) w
    a = _dot(w, w)
    b = -_dot(d, w)
    c = _dot(d, d) - r * r
    s1, s2 = _roots(a, b, c)
    still = a == 0.0
    inside = c <= 0.0
    lo = np.where(still, np.where(inside, t0, np.nan), t0 + np.maximum(s1, 0.0))
    hi = np.where(still, np.where(inside, t1, np.nan), t0 + s2)
    hi = np.minimum(hi, t1)
    empty = ~(lo <= hi)
    lo, hi = _widen(lo, hi)
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)


def move_intervals(u: F, c: F, dur: F | float, t0: F, t1: F, p0: F, w: F, rr: F) -> tuple[F, F]:
    """Departure times τ at which the move ``u + s c`` (0 ≤ s ≤ ``dur``) meets each piece.

    Shapes as in :func:`wait_intervals`; ``u`` and ``c`` are (2,) or (n, 2) (one move per
    piece), ``dur`` a number or (n,).
    """
    u = np.broadcast_to(u, p0.shape)
    c = np.broadcast_to(c, p0.shape)
    dur = np.broadcast_to(np.asarray(dur, dtype=np.float64), t0.shape)
    r = np.maximum(rr - _SLACK, 0.0)
    r2 = r * r
    tail = np.isinf(t1)
    t1f = np.where(tail, t0, t1)  # tails are handled separately below
    w = np.where(tail[:, None], 0.0, w)
    e = u - p0  # relative position when τ + s = t0 and s = 0 ...
    cc = _dot(c, c)
    big = np.inf
    lo = np.full(t0.shape, big)
    hi = np.full(t0.shape, -big)

    def take(tau: F, ok: NDArray[np.bool_]) -> None:
        nonlocal lo, hi
        ok = ok & np.isfinite(tau)
        lo = np.where(ok, np.minimum(lo, tau), lo)
        hi = np.where(ok, np.maximum(hi, tau), hi)

    A = e + t0[:, None] * w
    B = c - w

    def q(s: F | float, tau: F) -> F:
        y = A + np.asarray(s)[..., None] * B - tau[:, None] * w
        return np.asarray(_dot(y, y) - r2, dtype=np.float64)

    # corners of the parallelogram 0 ≤ s ≤ D, t0 ≤ τ + s ≤ t1
    zero = np.zeros_like(t0)
    for s, tau in ((zero, t0), (zero, t1f), (dur, t0 - dur), (dur, t1f - dur)):
        take(tau, q(s, tau) <= 0.0)
    # sides s = 0 and s = D: y = A' - τ w, τ ∈ [t0 - s, t1 - s]
    ww = _dot(w, w)
    for s in (zero, dur):
        a2 = A + s[:, None] * B
        x1, x2 = _roots(ww, -_dot(a2, w), _dot(a2, a2) - r2)
        for x in (x1, x2):
            take(x, (x >= t0 - s) & (x <= t1f - s))
    # sides τ + s = t0 and τ + s = t1: y = (u - p(t_k)) + s c, s ∈ [0, D]
    for tk in (t0, t1f):
        ek = u - (p0 + (tk - t0)[:, None] * w)
        x1, x2 = _roots(cc, _dot(ek, c), _dot(ek, ek) - r2)
        for x in (x1, x2):
            take(tk - x, (x >= 0.0) & (x <= dur))
    # interior extremes of τ: y ⟂ B, |y| = r, solve [B, -w] (s, τ) = y - A
    bb = _dot(B, B)
    det = -(B[:, 0] * w[:, 1] - B[:, 1] * w[:, 0])
    nb = np.sqrt(np.where(bb > 0.0, bb, 1.0))
    perp = np.stack((-B[:, 1], B[:, 0]), axis=1) / nb[:, None]
    good = (bb > 0.0) & (det != 0.0)
    dsafe = np.where(good, det, 1.0)
    for sign in (1.0, -1.0):
        rhs = sign * r[:, None] * perp - A
        # Cramer: s = (rhs x (-w)) / det, τ = (B x rhs) / det
        s = (rhs[:, 0] * -w[:, 1] - rhs[:, 1] * -w[:, 0]) / dsafe
        tau = (B[:, 0] * rhs[:, 1] - B[:, 1] * rhs[:, 0]) / dsafe
        take(tau, good & (s >= 0.0) & (s <= dur) & (tau + s >= t0) & (tau + s <= t1f))
    # parked pieces: [t0 - s_last, inf) where s_last = last s in [0, D] inside the disc
    x1, x2 = _roots(cc, _dot(e, c), _dot(e, e) - r2)
    ed = e + dur[:, None] * c
    end_in = _dot(ed, ed) - r2 <= 0.0
    s_last = np.where(end_in, dur, x2)
    hit = tail & (end_in | ((x2 >= 0.0) & (x1 <= dur)))
    lo = np.where(tail, np.where(hit, t0 - s_last, big), lo)
    hi = np.where(tail, np.where(hit, np.inf, -big), hi)
    empty = ~(lo <= hi)
    lo, hi = _widen(lo, hi)
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)
