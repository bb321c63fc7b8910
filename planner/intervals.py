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
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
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
    r = np.maximum(rr - _SLACK, 0.0)
    r2 = r * r
    D = np.broadcast_to(np.asarray(dur, dtype=np.float64), t0.shape)
    tail = np.isinf(t1)
    t1f = np.where(tail, t0, t1)  # tails are finished separately below
    w = np.where(tail[:, None], 0.0, w)
    e = u - p0  # y at (s = 0, τ = t0): the other at p0, we at u
    e1 = e - (t1f - t0)[:, None] * w  # y at (s = 0, τ = t1)
    A = e + t0[:, None] * w  # y(s, τ) = A + s B - τ w
    B = c - w
    A1 = A + D[:, None] * B  # y(D, τ) = A1 - τ w
    ww, cc = _dot(w, w), _dot(c, c) + np.zeros_like(t0)
    # the four sides: s = 0, s = D (parameter τ), τ + s = t0, τ + s = t1 (parameter s)
    qa = np.stack((ww, ww, cc, cc))
    qb = np.stack((-_dot(A, w), -_dot(A1, w), _dot(e, c), _dot(e1, c)))
    qc = np.stack((_dot(A, A), _dot(A1, A1), _dot(e, e), _dot(e1, e1))) - r2
    x1, x2 = _roots(qa, qb, qc)
    zero = np.zeros_like(t0)
    xlo = np.stack((t0, t0 - D, zero, zero))
    xhi = np.stack((t1f, t1f - D, D, D))
    sgn = np.array([1.0, 1.0, -1.0, -1.0])[:, None]
    off = np.stack((zero, zero, t0, t1f))
    cand = [off + sgn * x1, off + sgn * x2]
    ok = [(x1 >= xlo) & (x1 <= xhi), (x2 >= xlo) & (x2 <= xhi)]
    # corners (0, t0), (0, t1), (D, t0 - D), (D, t1 - D): q from the side coefficients
    q_end = qc[2:] + 2.0 * D * qb[2:] + D * D * cc
    cand.append(np.stack((t0, t1f, t0 - D, t1f - D)))
    ok.append(np.vstack((qc[2:], q_end)) <= 0.0)
    # interior extremes of τ: y ⟂ B, |y| = r; solve [B, -w] (s, τ) = y - A (Cramer)
    bb = _dot(B, B)
    det = B[:, 1] * w[:, 0] - B[:, 0] * w[:, 1]
    good = (bb > 0.0) & (det != 0.0)
    dsafe = np.where(good, det, 1.0)
    k = r / np.sqrt(np.where(bb > 0.0, bb, 1.0))
    for sign in (1.0, -1.0):
        rx = -sign * k * B[:, 1] - A[:, 0]
        ry = sign * k * B[:, 0] - A[:, 1]
        s = (rx * -w[:, 1] + ry * w[:, 0]) / dsafe
        tau = (B[:, 0] * ry - B[:, 1] * rx) / dsafe
        cand.append(tau[None, :])
        ok.append((good & (s >= 0.0) & (s <= D) & (tau + s >= t0) & (tau + s <= t1f))[None, :])
    tau_all = np.vstack(cand)
    ok_all = np.vstack(ok) & np.isfinite(tau_all)
    lo = np.where(ok_all, tau_all, np.inf).min(axis=0)
    hi = np.where(ok_all, tau_all, -np.inf).max(axis=0)
    # parked pieces: [t0 - s_last, inf), s_last = the last s in [0, D] inside the disc
    end_in = q_end[0] <= 0.0
    s_last = np.where(end_in, D, x2[2])
    hit = tail & (end_in | ((x2[2] >= 0.0) & (x1[2] <= D)))
    lo = np.where(tail, np.where(hit, t0 - s_last, np.inf), lo)
    hi = np.where(tail, np.where(hit, np.inf, -np.inf), hi)
    empty = ~(lo <= hi)
    lo, hi = _widen(lo, hi)
    return np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)
