"""What a recording shows at any time: positions, paths ahead, waiting, alerts, counters.

A robot at time ``t`` follows its latest trajectory committed at or before ``t`` (before
its first commit it is not shown). It *waits for the token* from a task's ``accepted``
event until that task's ``planned`` (or ``rejected``) event; it *holds* the token from a
grant to the following release. The token queue length is the number of waiting robots
that do not hold the token. Every alert flashes its robots red for ``flash_s`` seconds.
:meth:`Timeline.to_json` gives the same data to the HTML player, which applies the same
rules in JavaScript.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet.recording import Recording
from planner.trajectory import Point, Trajectory

PALETTE = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
    "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#31a354", "#756bb1",
    "#636363", "#e6550d", "#6baed6", "#74c476",
]  # fmt: skip
"""Robot colours (no red: red means an alert)."""


def robot_order(names: Any) -> list[str]:
    """Robot ids in natural order (r2 before r10)."""
    return sorted(
        names, key=lambda s: [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", s)]
    )


@dataclass
class Track:
    """One robot's commits and intervals."""

    robot: str
    radius: float
    color: str
    times: list[float] = field(default_factory=list)
    trajs: list[Trajectory] = field(default_factory=list)
    waits: list[tuple[float, float, str | None]] = field(default_factory=list)
    holds: list[tuple[float, float]] = field(default_factory=list)

    def active(self, t: float) -> Trajectory | None:
        """The trajectory followed at ``t`` (None before the first commit)."""
        i = bisect.bisect_right(self.times, t) - 1
        return self.trajs[i] if i >= 0 else None

    def waiting(self, t: float) -> tuple[float, float, str | None] | None:
        """The wait interval containing ``t``, if any."""
        return next((w for w in self.waits if w[0] <= t < w[1]), None)

    def holding(self, t: float) -> bool:
        """Does the robot hold the token at ``t``?"""
        return any(a <= t < b for a, b in self.holds)


@dataclass
class RobotFrame:
    """One robot in one frame."""

    robot: str
    x: float
    y: float
    radius: float
    color: str
    path: NDArray[np.float64]
    goal: Point | None
    waiting: bool
    wait_goal: Point | None
    holder: bool
    alert: bool


@dataclass
class Frame:
    """Everything drawn at time ``t``."""

    t: float
    robots: list[RobotFrame]
    done: int
    total: int
    queue: int
    alerts: list[str]


class Timeline:
    """Derived view of a :class:`Recording` (see module docstring)."""

    def __init__(
        self, rec: Recording, endpoints: dict[str, Point] | None = None, flash_s: float = 2.0
    ) -> None:
        self.rec = rec
        self.endpoints = endpoints or {}
        names = robot_order({c.robot for c in rec.commits} | set(rec.radii))
        default_r = next(iter(rec.radii.values()), 0.5)
        self.tracks = {
            r: Track(r, rec.radii.get(r, default_r), PALETTE[i % len(PALETTE)])
            for i, r in enumerate(names)
        }
        for c in sorted(rec.commits, key=lambda c: c.t_commit):
            tr = self.tracks[c.robot]
            tr.times.append(c.t_commit)
            tr.trajs.append(Trajectory(c.knots))
        self._intervals()
        self.done_times = sorted(e.t for e in rec.events if e.kind == "arrived")
        self.total = len({(e.robot, e.task_id) for e in rec.events if e.kind == "accepted"})
        self.flashes = [
            (a.t, a.t + flash_s, list(a.robots), f"{a.kind}: {' '.join(a.robots)} {a.detail}")
            for a in rec.alerts
        ]
        self.queue = self._queue_steps()

    def _intervals(self) -> None:
        end = self.rec.t_end
        open_waits: dict[tuple[str, str | None], tuple[float, str | None]] = {}
        for e in sorted(self.rec.events, key=lambda e: e.t):
            if e.robot not in self.tracks:
                continue
            key = (e.robot, e.task_id)
            if e.kind == "accepted":
                open_waits[key] = (e.t, e.goal)
            elif e.kind in ("planned", "rejected") and key in open_waits:
                t0, goal = open_waits.pop(key)
                self.tracks[e.robot].waits.append((t0, e.t, goal))
        for (robot, _), (t0, goal) in open_waits.items():
            self.tracks[robot].waits.append((t0, max(end, t0), goal))
        since: dict[str, float] = {}
        for g in sorted(self.rec.token, key=lambda g: g.t):
            if g.robot not in self.tracks:
                continue
            if g.kind == "grant":
                since[g.robot] = g.t
            elif g.kind == "release" and g.robot in since:
                self.tracks[g.robot].holds.append((since.pop(g.robot), g.t))
        for robot, t0 in since.items():
            self.tracks[robot].holds.append((t0, max(end, t0)))

    def _queue_steps(self) -> list[tuple[float, int]]:
        points = sorted(
            {t for tr in self.tracks.values() for iv in tr.waits + tr.holds for t in iv[:2]}
        )
        steps: list[tuple[float, int]] = [(-np.inf, 0)]
        for t in points:
            n = self._queue_at(t)
            if n != steps[-1][1]:
                steps.append((t, n))
        return steps[1:]

    def _queue_at(self, t: float) -> int:
        return sum(
            1 for tr in self.tracks.values() if tr.waiting(t) is not None and not tr.holding(t)
        )

    def frame(self, t: float) -> Frame:
        """The state at time ``t``."""
        flashing = [f for f in self.flashes if f[0] <= t < f[1]]
        red = {r for f in flashing for r in f[2]}
        robots = []
        for r, tr in self.tracks.items():
            traj = tr.active(t)
            if traj is None:
                continue
            x, y = traj.position(t)
            ahead = t < traj.arrival_time
            if ahead:
                later = traj.xy[traj.t > t]
                path = np.vstack(([[x, y]], later))
            else:
                path = np.empty((0, 2))
            w = tr.waiting(t)
            robots.append(
                RobotFrame(
                    robot=r,
                    x=x,
                    y=y,
                    radius=tr.radius,
                    color=tr.color,
                    path=path,
                    goal=traj.goal if ahead else None,
                    waiting=w is not None,
                    wait_goal=self.endpoints.get(w[2] or "") if w is not None else None,
                    holder=tr.holding(t),
                    alert=r in red,
                )
            )
        i = bisect.bisect_right([s[0] for s in self.queue], t) - 1
        return Frame(
            t=t,
            robots=robots,
            done=bisect.bisect_right(self.done_times, t),
            total=self.total,
            queue=self.queue[i][1] if i >= 0 else 0,
            alerts=[f[3] for f in flashing],
        )

    def to_json(self) -> dict[str, Any]:
        """Compact, JSON-ready form for the HTML player (times and metres, 4 decimals).

        ``commits`` per robot: ``[t_commit, [t, x, y, t, x, y, ...], arrival_time]``.
        """

        def r4(v: float) -> float:
            return round(float(v), 4)

        tracks = {}
        for r, tr in self.tracks.items():
            tracks[r] = {
                "radius": tr.radius,
                "color": tr.color,
                "commits": [
                    [r4(t), [r4(v) for v in np.column_stack((j.t, j.xy)).ravel()], j.arrival_time]
                    for t, j in zip(tr.times, tr.trajs, strict=True)
                ],
                "waits": [[r4(a), r4(b), g] for a, b, g in tr.waits],
                "holds": [[r4(a), r4(b)] for a, b in tr.holds],
            }
        return {
            "t0": self.rec.t_start,
            "t1": self.rec.t_end,
            "tracks": tracks,
            "done": [r4(t) for t in self.done_times],
            "total": self.total,
            "queue": [[r4(t), n] for t, n in self.queue],
            "flashes": [[r4(a), r4(b), rs, text] for a, b, rs, text in self.flashes],
        }
