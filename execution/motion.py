"""Executed motion from committed trajectories: the one definition every judge uses.

A robot follows each trajectory it commits from that trajectory's start until the start
of the next one (a trajectory is stationary outside its knots: parked at its end). Its
executed motion is these pieces joined in commit order (:func:`executed_motion`,
:func:`join`). A trajectory that does not start where the body stands at that moment is a
*jump* (:func:`jump`: a robot planning from a place it is not, e.g. restarted with a stale
Φ): the joined motion then runs straight from the body's last knot to the new start,
which no body can do; judges report jumps beside collisions.

Used by the monitor (:mod:`simulator.monitor_core`), the run metrics
(:mod:`simulator.metrics`), the in-memory fleet (:mod:`memnet.netsim`) and the after-run
judge (:mod:`deploy.judge`). Pure computation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from planner.trajectory import Point, Trajectory

_CUT_EPS = 1e-9
"""Knots of the old trajectory this close before the new one's start are dropped."""
_SAME_T = 1e-12
"""Knots closer in time than this are one instant (the later knot's position wins)."""


def join(old: Trajectory, new: Trajectory) -> Trajectory:
    """``old`` up to ``new``'s start, then ``new`` (one step of a robot's executed motion)."""
    cut = new.start_time
    t_old, xy_old = old.t.tolist(), old.xy.tolist()
    knots = [(t, x, y) for t, (x, y) in zip(t_old, xy_old, strict=True) if t < cut - _CUT_EPS]
    if knots:
        x, y = old.position(cut)
        knots.append((cut, x, y))
    knots += [(t, x, y) for t, (x, y) in zip(new.t.tolist(), new.xy.tolist(), strict=True)]
    out: list[tuple[float, float, float]] = []
    for k in knots:
        if out and k[0] <= out[-1][0] + _SAME_T:
            out[-1] = k if k[0] > out[-1][0] else (out[-1][0], k[1], k[2])
            continue
        out.append(k)
    return Trajectory(out)


def executed_motion(parts: Iterable[Trajectory], start: Point | None = None) -> Trajectory:
    """A robot's whole executed motion: ``parts`` (its committed trajectories in commit
    order) joined by :func:`join`; without any, parked at ``start`` from t = 0."""
    out: Trajectory | None = None
    for tr in parts:
        out = tr if out is None else join(out, tr)
    if out is not None:
        return out
    if start is None:
        raise ValueError("executed motion: no trajectory and no start")
    return Trajectory.stationary(start[0], start[1], 0.0)


@dataclass(frozen=True)
class Jump:
    """``new`` starts ``distance`` m from where ``old`` has the body at ``new``'s start
    (``body``); the joined motion moves straight from the body at ``since`` (its last knot
    before the start) to ``new``'s start at ``t``."""

    t: float
    distance: float
    body: Point
    start: Point
    since: float


def jump(old: Trajectory, new: Trajectory) -> Jump:
    """Where ``new`` starts against where the body on ``old`` is then (see :class:`Jump`;
    ``distance`` 0: no jump)."""
    t = new.start_time
    bx, by = old.position(t)
    sx, sy = new.start
    before = [x for x in old.t.tolist() if x < t - _CUT_EPS]
    return Jump(t, math.hypot(bx - sx, by - sy), (bx, by), (sx, sy), before[-1] if before else t)


__all__ = ["Jump", "executed_motion", "join", "jump"]
