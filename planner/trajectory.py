"""Piecewise-linear space-time trajectories of disc robots.

A :class:`Trajectory` is a list of knots ``(t, x, y)`` (seconds, metres) with
non-decreasing times; between consecutive knots the robot moves along a straight
line at constant velocity.  Outside the knot span the robot is stationary: before
:attr:`Trajectory.start_time` it sits at the first point and after
:attr:`Trajectory.end_time` it stays at the last point forever.

Canonical form: consecutive knots that are exact duplicates (same time and same
position) are collapsed into one, so the stored times are strictly increasing.
Two knots with the same time but different positions (a teleport) are rejected.
Equality and hashing compare the stored knots exactly; use :meth:`Trajectory.simplified`
first to compare motions rather than knot lists.

The wire format (:meth:`Trajectory.to_wire` / :meth:`Trajectory.from_wire`) is a
plain ``[[t, x, y], ...]`` list of floats, which msgpack packs losslessly.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

Point = tuple[float, float]
"""A planar position ``(x, y)`` in metres."""

Piece = tuple[float, float, Point, Point]
"""A linear motion piece ``(t0, t1, p0, p1)``: from ``p0`` at ``t0`` to ``p1`` at ``t1``."""

KnotsLike = Sequence[Sequence[float]] | NDArray[np.floating[Any]]
"""Anything convertible to an ``(n, 3)`` float array of ``(t, x, y)`` knots."""

_FIELDS: Final = ("_t", "_xy", "_x", "_y", "_arrival", "_hash")


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.flags.writeable = False
    return a


class Trajectory:
    """Immutable piecewise-linear trajectory from knots ``(t, x, y)``.

    ``t`` (shape ``(n,)``) and ``xy`` (shape ``(n, 2)``) are read-only float64 arrays.
    Raises :class:`ValueError` (one-line message) on an empty knot list, a wrong shape,
    NaN/inf values, decreasing times or two different positions at the same time.
    """

    __slots__ = _FIELDS

    _t: NDArray[np.float64]
    _xy: NDArray[np.float64]
    _x: NDArray[np.float64]
    _y: NDArray[np.float64]
    _arrival: float
    _hash: int

    def __init__(self, knots: KnotsLike) -> None:
        try:
            k = np.array(knots, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"trajectory: knots must be (t, x, y) numbers: {exc}") from None
        if k.ndim != 2 or k.shape[1] != 3:
            if k.size == 0:
                raise ValueError("trajectory: empty knot list")
            raise ValueError(f"trajectory: knots must have shape (n, 3), got {k.shape}")
        if k.shape[0] == 0:
            raise ValueError("trajectory: empty knot list")
        if not np.all(np.isfinite(k)):
            i = int(np.flatnonzero(~np.all(np.isfinite(k), axis=1))[0])
            raise ValueError(f"trajectory: knot {i} is not finite: {k[i].tolist()}")
        k += 0.0  # normalise -0.0 to 0.0 so that equal trajectories hash equally
        dt = np.diff(k[:, 0])
        if np.any(dt < 0.0):
            i = int(np.flatnonzero(dt < 0.0)[0])
            raise ValueError(
                f"trajectory: knot times decrease at knot {i + 1} "
                f"({float(k[i, 0])!r} -> {float(k[i + 1, 0])!r})"
            )
        same_t = dt == 0.0
        if np.any(same_t):
            moved = same_t & np.any(k[1:, 1:] != k[:-1, 1:], axis=1)
            if np.any(moved):
                i = int(np.flatnonzero(moved)[0])
                raise ValueError(
                    f"trajectory: knots {i} and {i + 1} share time {float(k[i, 0])!r} "
                    f"but have different positions"
                )
            k = k[np.concatenate(([True], ~same_t))]
        self._init_arrays(k[:, 0].copy(), k[:, 1:].copy())

    def _init_arrays(self, t: NDArray[np.float64], xy: NDArray[np.float64]) -> None:
        """Set the (already validated, canonical) arrays and derived fields."""
        sa = object.__setattr__
        sa(self, "_t", _readonly(t))
        sa(self, "_xy", _readonly(xy))
        sa(self, "_x", _readonly(np.ascontiguousarray(xy[:, 0])))
        sa(self, "_y", _readonly(np.ascontiguousarray(xy[:, 1])))
        moving = np.flatnonzero(np.any(xy != xy[-1], axis=1))
        sa(self, "_arrival", float(t[moving[-1] + 1]) if moving.size else float(t[0]))
        sa(self, "_hash", hash((t.tobytes(), xy.tobytes())))

    # -- construction helpers -------------------------------------------------------

    @classmethod
    def from_knots(cls, knots: KnotsLike) -> Trajectory:
        """Build a trajectory from ``(t, x, y)`` knots (same as the constructor)."""
        return cls(knots)

    @classmethod
    def stationary(cls, x: float, y: float, t0: float = 0.0) -> Trajectory:
        """A single-knot trajectory: at ``(x, y)`` forever (starting at ``t0``)."""
        return cls([(t0, x, y)])

    @classmethod
    def from_wire(cls, data: object) -> Trajectory:
        """Decode :meth:`to_wire` output (a list of ``[t, x, y]`` numbers); validates."""
        if not isinstance(data, list | tuple):
            raise ValueError(
                f"trajectory wire data: expected a list of [t, x, y], got {type(data).__name__}"
            )
        if not data:
            raise ValueError("trajectory wire data: empty knot list")
        rows: list[tuple[float, float, float]] = []
        for i, row in enumerate(data):
            if not isinstance(row, list | tuple) or len(row) != 3:
                raise ValueError(f"trajectory wire data: knot {i} is not a [t, x, y] triple")
            for v in row:
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(
                        f"trajectory wire data: knot {i} has a non-number {type(v).__name__}"
                    )
            rows.append((float(row[0]), float(row[1]), float(row[2])))
        return cls(rows)

    # -- immutability, equality ---------------------------------------------------

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Trajectory is immutable")

    def __delattr__(self, name: str) -> None:
        raise AttributeError("Trajectory is immutable")

    def __reduce__(self) -> tuple[type[Trajectory], tuple[list[list[float]]]]:
        return (Trajectory, (self.to_wire(),))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Trajectory):
            return NotImplemented
        return (
            self._hash == other._hash
            and np.array_equal(self._t, other._t)
            and np.array_equal(self._xy, other._xy)
        )

    def __hash__(self) -> int:
        return self._hash

    def __len__(self) -> int:
        """Number of (canonical) knots."""
        return int(self._t.shape[0])

    def __repr__(self) -> str:
        x0, y0 = self.start
        x1, y1 = self.goal
        return (
            f"Trajectory(n={len(self)}, t=[{self.start_time:.3f}, {self.end_time:.3f}], "
            f"({x0:.3f}, {y0:.3f}) -> ({x1:.3f}, {y1:.3f}))"
        )

    # -- properties ---------------------------------------------------------------

    @property
    def t(self) -> NDArray[np.float64]:
        """Knot times, shape ``(n,)``, strictly increasing, read-only."""
        return self._t

    @property
    def xy(self) -> NDArray[np.float64]:
        """Knot positions, shape ``(n, 2)``, read-only."""
        return self._xy

    @property
    def start_time(self) -> float:
        """Time of the first knot."""
        return float(self._t[0])

    @property
    def end_time(self) -> float:
        """Time of the last knot (the robot stays at :attr:`goal` afterwards)."""
        return float(self._t[-1])

    @property
    def duration(self) -> float:
        """``end_time - start_time``."""
        return float(self._t[-1] - self._t[0])

    @property
    def start(self) -> Point:
        """First position ``(x, y)``."""
        return (float(self._x[0]), float(self._y[0]))

    @property
    def goal(self) -> Point:
        """Final position ``(x, y)``."""
        return (float(self._x[-1]), float(self._y[-1]))

    @property
    def arrival_time(self) -> float:
        """Earliest time after which the position never changes again.

        This is the time of the first knot of the final run of knots located exactly
        at :attr:`goal` (``start_time`` if the robot never moves).
        """
        return self._arrival

    # -- evaluation ---------------------------------------------------------------

    def position(self, t: float) -> Point:
        """Position at time ``t`` (clamped to the first/last point outside the span)."""
        if not t > self._t[0]:  # also catches NaN -> start (np.interp would give NaN)
            if math.isnan(t):
                raise ValueError("trajectory: position() at NaN time")
            return self.start
        if t >= self._t[-1]:
            return self.goal
        return (
            float(np.interp(t, self._t, self._x)),
            float(np.interp(t, self._t, self._y)),
        )

    def positions(self, ts: NDArray[np.floating[Any]] | Sequence[float]) -> NDArray[np.float64]:
        """Vectorised :meth:`position`: array of shape ``ts.shape + (2,)``."""
        tt = np.asarray(ts, dtype=np.float64)
        out = np.empty((*tt.shape, 2), dtype=np.float64)
        out[..., 0] = np.interp(tt, self._t, self._x)
        out[..., 1] = np.interp(tt, self._t, self._y)
        return out

    def pieces(self, t_from: float, t_to: float) -> Iterator[Piece]:
        """Yield the linear pieces ``(t0, t1, p0, p1)`` covering ``[t_from, t_to]``.

        Includes the implicit stationary part before :attr:`start_time` and after
        :attr:`end_time`; ``t_to`` may be ``math.inf`` (the last piece then ends at
        infinity, with ``p1 == p0 == goal``).  ``t_from == t_to`` yields one
        zero-length piece.  Consecutive pieces share their end/start times.
        """
        if math.isnan(t_from) or math.isnan(t_to) or math.isinf(t_from):
            raise ValueError("trajectory: pieces() needs a finite t_from and t_to >= t_from")
        if t_to < t_from:
            raise ValueError(f"trajectory: pieces() with t_to={t_to!r} < t_from={t_from!r}")
        inner = self._t[(self._t > t_from) & (self._t < t_to)].tolist()
        times = [t_from, *inner, t_to]
        p_prev = self.position(t_from)
        for t0, t1 in zip(times[:-1], times[1:], strict=True):
            p1 = self.goal if math.isinf(t1) else self.position(t1)
            yield (t0, t1, p_prev, p1)
            p_prev = p1

    # -- transformations ------------------------------------------------------------

    def shifted(self, dt: float) -> Trajectory:
        """The same motion delayed by ``dt`` seconds (negative = earlier)."""
        if not math.isfinite(dt):
            raise ValueError(f"trajectory: shift must be finite, got {dt!r}")
        return Trajectory(np.column_stack((self._t + dt, self._xy)))

    def simplified(self, tol: float = 1e-9) -> Trajectory:
        """Drop interior knots where the velocity does not change.

        A knot is dropped when every dropped knot stays within ``tol`` metres of the
        straight constant-velocity motion between the kept neighbours, so
        :meth:`position` changes by at most ``tol`` for every ``t``.  The first and last
        knot (hence ``start_time`` and ``end_time``) are always kept.
        """
        n = len(self)
        if n <= 2:
            return self
        t: list[float] = self._t.tolist()
        xy: list[list[float]] = self._xy.tolist()
        keep = [0]
        for i in range(1, n - 1):  # plain floats: a few knots, numpy's call cost dominates
            a, b = keep[-1], i + 1
            ta, (xa, ya), (xb, yb) = t[a], xy[a], xy[b]
            span, dx, dy = t[b] - ta, xb - xa, yb - ya
            for k in range(a + 1, b):
                f = (t[k] - ta) / span
                if math.hypot(xy[k][0] - (xa + f * dx), xy[k][1] - (ya + f * dy)) > tol:
                    keep.append(i)
                    break
        keep.append(n - 1)
        if len(keep) == n:
            return self
        idx = np.asarray(keep)
        return Trajectory(np.column_stack((self._t[idx], self._xy[idx])))

    # -- wire format ----------------------------------------------------------------

    def to_wire(self) -> list[list[float]]:
        """Compact ``[[t, x, y], ...]`` list of Python floats (msgpack-friendly)."""
        rows: list[list[float]] = np.column_stack((self._t, self._xy)).tolist()
        return rows
