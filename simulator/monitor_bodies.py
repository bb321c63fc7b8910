"""The monitor's judge of executed motion: bodies, not plans.

The world publishes each body's executed motion as knots (``Progress`` messages, every
``1/progress_hz`` s), each message from where the previous one ended to its time.
:class:`BodyJudge` joins them per robot and checks, exactly with
:func:`planner.collision.check_all`, every span of time that every body has reported:
a body's motion is piecewise linear between its knots, so nothing is sampled.

A message that does not start where the robot's previous one ended means messages were
lost (beyond what the world's advanced publisher could still replay): the motion in
between is *unknown*, not a straight line. A straight line there is a guess that can
raise a false contact (the body went round) and hide a true one (it went through); the
plans cannot stand in for it either (a late body is off its plan, which is what this
judge is for). So that robot is left out of the judgement for exactly that hole, every
other pair is judged as before, and the hole is reported (:attr:`BodyJudge.unknown`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planner.collision import check_all
from planner.trajectory import Trajectory

Knot = tuple[float, float, float]

EPS = 1e-9
"""Knot times closer than this (s) are the same instant."""


@dataclass
class BodyJudge:
    """Executed knots per robot; ``check`` judges the span all bodies have reported."""

    radius: dict[str, float] = field(default_factory=dict)
    knots: dict[str, list[Knot]] = field(default_factory=dict)
    checked: float = -1.0
    """Everything before this fleet time has been judged."""
    min_span: float = 1.0
    """Judge once at least this much (s) more of every body's motion is known."""
    collided: set[tuple[str, str]] = field(default_factory=set)
    gaps: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    """Per robot, the holes not judged yet: ``(from, to)`` with unknown motion."""
    unknown: list[tuple[str, float, float]] = field(default_factory=list)
    """Every hole ever found: ``(robot, from, to)``, not judged for that robot."""

    def add(self, robot: str, knots: list[Knot], radius: float) -> tuple[float, float] | None:
        """More of ``robot``'s executed motion (knots after those already known); the hole
        it leaves after what was known, if it does not start where that ended."""
        mine = self.knots.setdefault(robot, [])
        if radius > 0 or robot not in self.radius:
            self.radius[robot] = radius
        hole = None
        new = [(float(k[0]), float(k[1]), float(k[2])) for k in knots]
        if mine and new and new[0][0] > mine[-1][0] + EPS:
            hole = (mine[-1][0], new[0][0])
            self.gaps.setdefault(robot, []).append(hole)
            self.unknown.append((robot, *hole))
        for k in new:
            if not mine or k[0] > mine[-1][0] + EPS:
                mine.append(k)
        return hole

    def known(self) -> float:
        """Until when every body's motion is known (-inf: none)."""
        ends = [k[-1][0] for k in self.knots.values() if k]
        return min(ends) if len(ends) == len(self.knots) and ends else float("-inf")

    def check(self, force: bool = False) -> list[tuple[str, str, float, float]]:
        """New colliding pairs ``(a, b, t, d)`` over the newly known span."""
        upto = self.known()
        if len(self.knots) < 2 or upto < self.checked + (0.0 if force else self.min_span):
            return []
        lo = self.checked
        cuts = sorted({lo, upto} | {t for h in self.gaps.values() for g in h for t in g
                                    if lo < t < upto})  # fmt: skip
        out = []
        for s, e in zip(cuts, cuts[1:], strict=False):
            out += self._judge(s, e)
        for r, ks in self.knots.items():
            # drop what is no longer needed (keep the last knot before the span's end)
            keep = max(0, sum(1 for k in ks if k[0] <= upto) - 1)
            del ks[:keep]
            if r in self.gaps:
                self.gaps[r] = [g for g in self.gaps[r] if g[1] > upto]
        self.checked = upto
        return out

    def _judge(self, lo: float, upto: float) -> list[tuple[str, str, float, float]]:
        """Colliding pairs in ``[lo, upto]``, of the bodies whose motion is known there."""
        clip: dict[str, Trajectory] = {}
        for r, ks in self.knots.items():
            if any(g0 < upto - EPS and g1 > lo + EPS for g0, g1 in self.gaps.get(r, ())):
                continue  # a hole: unknown here, judged neither way
            tr = Trajectory(ks)
            s0 = max(lo, tr.start_time)
            if s0 >= upto:  # not there yet in this span (it joined later)
                continue
            inner = [k for k in ks if s0 < k[0] < upto]
            p0, p1 = tr.position(s0), tr.position(upto)
            clip[r] = Trajectory([(s0, *p0), *inner, (upto, *p1)])
        out = []
        for a, b, t, d in check_all(clip, self.radius):
            if (a, b) not in self.collided:
                self.collided.add((a, b))
                out.append((a, b, t, d))
        return out
