"""The test robot's body: a differential drive with limits, noise and a path tracker.

:class:`DiffDrive` integrates a unicycle (x, y, heading) under speed and acceleration
limits, linear and angular. :class:`Tracker` follows a stamped path (the ``cobra/allowed``
part of the robot's plan): a reference point runs along the path by its stamps (so the body
is never ahead of its plan), the body drives towards a point ``lookahead`` ahead of where it
is (pure pursuit), turns on the spot when the heading error is large, and brakes so as to
stop at the path's end. :func:`noisy` is the localisation: the true position plus Gaussian
noise.

Pure computation: time comes in as an argument; no ROS here (:mod:`ros2_edge.testbot` is
the node around it). Defaults from the Open-RMF fleet configs (tinyRobot: linear 0.5 m/s,
0.75 m/s²; angular 0.6 rad/s, 2.0 rad/s²).
"""

from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass, field

Stamped = tuple[float, float, float]
"""(t, x, y): a path point and when the plan is there."""


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits (SI)."""

    v_max: float = 0.5
    a_max: float = 0.75
    w_max: float = 0.6
    aw_max: float = 2.0

    def __post_init__(self) -> None:
        if min(self.v_max, self.a_max, self.w_max, self.aw_max) <= 0:
            raise ValueError("drive limits must be positive")


def _toward(current: float, target: float, step: float) -> float:
    return current + max(-step, min(step, target - current))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class DiffDrive:
    """A unicycle's state; :meth:`step` applies a command under the limits."""

    x: float
    y: float
    theta: float = 0.0
    limits: Limits = field(default_factory=Limits)
    v: float = 0.0
    w: float = 0.0

    def step(self, v_cmd: float, w_cmd: float, dt: float) -> None:
        """Drive ``dt`` s with the commanded speeds (clipped, rate-limited)."""
        lim = self.limits
        v_cmd = max(0.0, min(lim.v_max, v_cmd))
        w_cmd = max(-lim.w_max, min(lim.w_max, w_cmd))
        self.v = _toward(self.v, v_cmd, lim.a_max * dt)
        self.w = _toward(self.w, w_cmd, lim.aw_max * dt)
        mid = self.theta + 0.5 * self.w * dt
        self.x += self.v * math.cos(mid) * dt
        self.y += self.v * math.sin(mid) * dt
        self.theta = _wrap(self.theta + self.w * dt)


def noisy(x: float, y: float, sigma: float, rng: random.Random) -> tuple[float, float]:
    """A localisation fix: (x, y) plus independent Gaussian noise of ``sigma`` m."""
    if sigma <= 0:
        return x, y
    return x + rng.gauss(0.0, sigma), y + rng.gauss(0.0, sigma)


@dataclass
class Tracker:
    """Follows one stamped path (see the module docstring)."""

    lookahead: float = 0.3
    turn_on_spot: float = 0.6
    """Heading error (rad) above which the body turns without driving."""
    k_v: float = 1.5
    """How hard the body closes the gap to the reference point (1/s)."""
    k_w: float = 2.5
    corner: float = 0.35
    """A heading change (rad) at a path point above which the body stops there to turn."""
    path: list[Stamped] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    corners: list[float] = field(default_factory=list)
    """Arc lengths of the path's corners (where the body must stand to turn)."""
    at: float = 0.0
    """Arc length of the body's projection on the path (only grows)."""

    def follow(self, path: list[Stamped], x: float, y: float) -> None:
        """A new path to follow (it starts near where the body is)."""
        self.path = list(path)
        self.stamps = [k[0] for k in self.path]
        self.s = [0.0]
        for (_, x0, y0), (_, x1, y1) in zip(self.path, self.path[1:], strict=False):
            self.s.append(self.s[-1] + math.hypot(x1 - x0, y1 - y0))
        self.corners = []
        heading = None
        for (_, x0, y0), (_, x1, y1), s0 in zip(self.path, self.path[1:], self.s, strict=False):
            if math.hypot(x1 - x0, y1 - y0) < 1e-9:
                continue
            h = math.atan2(y1 - y0, x1 - x0)
            if heading is not None and abs(_wrap(h - heading)) > self.corner:
                self.corners.append(s0)
            heading = h
        self.at = 0.0
        self._project(x, y)

    def _point(self, s: float) -> tuple[float, float]:
        """The path point at arc length ``s`` (clipped to the path)."""
        p, ss = self.path, self.s
        if s <= 0 or len(p) == 1:
            return p[0][1], p[0][2]
        i = bisect.bisect_left(ss, s)
        if i >= len(p):
            return p[-1][1], p[-1][2]
        seg = ss[i] - ss[i - 1]
        u = 0.0 if seg == 0 else (s - ss[i - 1]) / seg
        return (p[i - 1][1] + u * (p[i][1] - p[i - 1][1]),
                p[i - 1][2] + u * (p[i][2] - p[i - 1][2]))  # fmt: skip

    def _reference(self, t: float) -> float:
        """Arc length where the plan is at ``t`` (by the stamps; the end after the last)."""
        p, ss = self.path, self.s
        if t <= p[0][0]:
            return 0.0
        i = bisect.bisect_left(self.stamps, t)
        if i >= len(p):
            return ss[-1]
        dt = p[i][0] - p[i - 1][0]
        u = 1.0 if dt <= 0 else (t - p[i - 1][0]) / dt
        return ss[i - 1] + u * (ss[i] - ss[i - 1])

    def _project(self, x: float, y: float) -> None:
        """Move :attr:`at` forward to the nearest path point within 1 m ahead."""
        p, ss = self.path, self.s
        best, best_d = self.at, math.inf
        for i in range(max(1, bisect.bisect_left(ss, self.at)), len(p)):
            if ss[i - 1] > self.at + 1.0:
                break
            if ss[i] < self.at:
                continue
            (_, x0, y0), (_, x1, y1) = p[i - 1], p[i]
            seg = ss[i] - ss[i - 1]
            if seg == 0:
                continue
            u = ((x - x0) * (x1 - x0) + (y - y0) * (y1 - y0)) / (seg * seg)
            u = min(1.0, max(0.0, u))
            d = math.hypot(x - x0 - u * (x1 - x0), y - y0 - u * (y1 - y0))
            if d < best_d - 1e-9:
                best, best_d = max(self.at, ss[i - 1] + u * seg), d
        self.at = best

    def command(self, body: DiffDrive, t: float) -> tuple[float, float]:
        """(v, ω) for the body at time ``t``: stop without a path or at its end."""
        if not self.path:
            return 0.0, 0.0
        self._project(body.x, body.y)
        end = self.s[-1]
        ref = self._reference(t)
        gap = ref - self.at
        to_end = end - self.at
        ahead = min(end, self.at + self.lookahead)
        k = bisect.bisect_right(self.corners, self.at + 0.02)
        corner = self.corners[k] if k < len(self.corners) else None
        if corner is not None:
            ahead = min(ahead, corner)  # aim no further than the next corner
        tx, ty = self._point(ahead)
        dist = math.hypot(tx - body.x, ty - body.y)
        if to_end < 0.01 and dist < 0.02:
            return 0.0, 0.0
        err = _wrap(math.atan2(ty - body.y, tx - body.x) - body.theta) if dist > 1e-3 else 0.0
        w = self.k_w * err
        if abs(err) > self.turn_on_spot:
            return 0.0, w
        lim = body.limits
        v_ref = (self._reference(t + 0.1) - ref) / 0.1  # the plan's speed now
        v = max(0.0, v_ref + self.k_v * gap)
        if gap <= 0.0 and dist > 0.02 and to_end < self.lookahead:
            v = self.k_v * dist  # settle on the end point
        k = bisect.bisect_right(self.corners, self.at + 0.02)
        corner = self.corners[k] if k < len(self.corners) else None
        stop_at = end if corner is None else corner
        to_stop = max(0.0, stop_at - self.at)
        v = min(v, math.sqrt(2.0 * lim.a_max * to_stop) + 0.05, lim.v_max)
        return v * math.cos(err), w


__all__ = ["DiffDrive", "Limits", "Stamped", "Tracker", "noisy"]
