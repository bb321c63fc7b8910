"""The monitor's judge of executed motion: bodies, not plans.

The world publishes each body's executed motion as knots (``Progress`` messages, every
``1/progress_hz`` s). :class:`BodyJudge` joins them per robot and checks, exactly with
:func:`planner.collision.check_all`, every span of time that every body has reported:
a body's motion is piecewise linear between its knots, so nothing is sampled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planner.collision import check_all
from planner.trajectory import Trajectory

Knot = tuple[float, float, float]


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

    def add(self, robot: str, knots: list[Knot], radius: float) -> None:
        """More of ``robot``'s executed motion (knots after those already known)."""
        mine = self.knots.setdefault(robot, [])
        if radius > 0 or robot not in self.radius:
            self.radius[robot] = radius
        for k in knots:
            if not mine or k[0] > mine[-1][0] + 1e-12:
                mine.append((float(k[0]), float(k[1]), float(k[2])))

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
        clip: dict[str, Trajectory] = {}
        for r, ks in self.knots.items():
            tr = Trajectory(ks)
            s0 = max(lo, tr.start_time)
            if s0 >= upto:  # not there yet in this span (it joined later)
                continue
            inner = [k for k in ks if s0 < k[0] < upto]
            p0, p1 = tr.position(s0), tr.position(upto)
            clip[r] = Trajectory([(s0, *p0), *inner, (upto, *p1)])
            # drop what is no longer needed (keep the last knot before the span's end)
            keep = max(0, sum(1 for k in ks if k[0] <= upto) - 1)
            del ks[:keep]
        self.checked = upto
        out = []
        for a, b, t, d in check_all(clip, self.radius):
            if (a, b) not in self.collided:
                self.collided.add((a, b))
                out.append((a, b, t, d))
        return out
