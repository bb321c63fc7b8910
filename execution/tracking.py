"""Real bodies: progress from reported poses, the part a body may drive now, and holds.

A body that reports where it is (a localisation pose, noisy, off its path by its tracking
error) instead of being moved by the world needs its robot to do the world's work for it.
:class:`BodyTracker` is one robot's view of the fleet's precedence graph
(:class:`execution.precedence.PrecedenceGraph`): every committed trajectory, every other
body's progress (the last occurrence it left, as its own robot reports it) and its own
body's progress, derived here from its poses.

* **Progress.** The body has left its current occurrence when it is within ``reach`` of a
  moving piece's end (or projects past it), or, standing at a point, when it moved more
  than ``reach`` off that point onto the next piece (or reached the end of a next piece
  shorter than that), or when it is clearly (by half the
  reach) nearer to a later occurrence it may enter (it cut a corner). It only ever advances into an
  occurrence it was allowed to enter (below), one at a time and in order, and never while
  it is off its path.
* **Allowed.** The part of its trajectory it may drive now (:meth:`BodyTracker.allowed`):
  from the occurrence it is in up to the last one whose predecessors (the conflicting
  occurrences planned before it) have all been left, and which is planned to start no later
  than ``horizon`` after now. The horizon, shorter than the planning window, keeps every
  body out of occurrences planned after a commit's departure, so a new commit never has to
  order itself behind an occurrence someone already entered, and every robot's graph
  orders every conflicting pair the same way.
* **Acknowledged commits.** Each robot's graph orders an occurrence another robot has
  already entered first, and only that robot knows for sure what it has entered. So a
  robot's own new trajectory goes into its own graph only once every robot whose live
  occurrences come near it has acknowledged it: each robot's progress carries, per other
  robot, the start of the latest trajectory of that robot in its graph and the occurrence
  it was itself in when it put that trajectory there (:attr:`BodyTracker.seen`). The robot
  first moves each acknowledger up to that occurrence, then adds its trajectory: both
  graphs now order every pair of the two alike, whatever the network delayed. Until then
  (:attr:`BodyTracker.pending`) its body drives no occurrence planned from the new
  trajectory's start on, so every graph cuts the old trajectory at the same occurrence.
* **Holds.** A body not heard of for ``silence`` s, or farther than ``tolerance`` from its
  allowed path, is *held* (:meth:`BodyTracker.hold`): its allowed part shrinks to the
  occurrence it is in and its progress stops, so every robot that must let it pass first
  keeps waiting (it stays reserved from where it was last seen on); the adapter raises an
  event.

* **Yields** (``switching="yield"``, issue 28): switchable order without a central graph.
  Only the robot whose occurrences go first in a meeting may give that up
  (:meth:`BodyTracker.consider_yields`), and only beyond the furthest occurrence its
  body was ever allowed into (:attr:`BodyTracker.granted`); it turns the meeting round in
  its own graph first, then announces it in its progress (:meth:`BodyTracker.yields_out`,
  ``Progress.yields``); another robot's graph turns the same meeting only once it hears
  that robot's own yield, made on the trajectories it holds (:meth:`BodyTracker.reported`).
  The argument: docs/PROTOCOL.md, real bodies.

Pure computation: no clock, no I/O; every input carries its time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from execution.planning_view import predicted_times
from execution.precedence import SUB, Meeting, Occurrence, PrecedenceGraph
from planner.planners import PLANNING_WINDOW
from planner.trajectory import Trajectory

Knot = tuple[float, float, float]

WINDOW = 30
"""A pose is compared with at most this many occurrences ahead of the one the body is in
(a few metres of path: bounded work per pose however late the body is)."""


PACE_WINDOW = 3.0
"""Seconds over which a body's pace is measured (when it decides to yield)."""


@dataclass(frozen=True)
class TrackingConfig:
    """How a reported pose is read against the plan (metres, seconds)."""

    tolerance: float = 0.3
    """A body farther than this from its allowed path is off it (held)."""
    reach: float = 0.05
    """An occurrence's end counts as reached this close (a point as left this far off)."""
    silence: float = 1.0
    """A body not heard of for this long is silent (held)."""
    horizon: float = 1.5
    """Allowed never reaches into an occurrence planned to start later than now + this
    (keep it below the planning window)."""
    acks: bool = True
    """Add the own trajectories only once acknowledged (see the module docstring);
    False: at once, as before (kept to show what the fault search finds without)."""
    switching: str = "off"
    """``yield``: switchable order without central agreement (see the module docstring,
    *Yields*); ``take``: the search's control, a waiting robot takes the swap itself
    without hearing a yield (unsafe); ``off``: never."""
    yield_margin: float = 0.5
    """A robot yields only if the other is predicted through the meeting this long before
    it could reach it (s; the yield's way through the network)."""

    def __post_init__(self) -> None:
        if min(self.tolerance, self.reach, self.silence) <= 0 or self.horizon < 0:
            raise ValueError("tracking: tolerance, reach and silence must be positive")
        if self.switching not in ("off", "yield", "take"):
            raise ValueError("tracking: switching must be off, yield or take")
        if self.reach >= self.tolerance:
            raise ValueError("tracking: reach must be smaller than the tolerance")


@dataclass(frozen=True)
class Yield:
    """The yielding robot ``late`` lets ``first`` pass first: its meeting
    (:class:`execution.precedence.Meeting`) turned round, valid for the two robots'
    trajectories starting at ``first_version`` and ``late_version``."""

    n: int
    """The yielder's count of its yields (each is applied once, in this order)."""
    first: str
    late: str
    first_version: float
    late_version: float
    meeting: Meeting

    def wire(self) -> tuple[int, str, float, float, int, int, list[tuple[int, int]]]:
        """As it goes out in the yielder's progress (``Progress.yields``)."""
        m = self.meeting
        return (self.n, self.first, self.first_version, self.late_version, m.first_from,
                m.first_to, [(a, b) for a, b in m.pairs])  # fmt: skip


YieldWire = tuple[int, str, float, float, int, int, Sequence[Sequence[int]]]


def _project(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """Parameter of ``p``'s projection on the line a→b (0 at a, 1 at b; a point: 0)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    dd = dx * dx + dy * dy
    return 0.0 if dd == 0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / dd


def _distance(p: tuple[float, float], o: Occurrence) -> float:
    """Distance from ``p`` to the segment an occurrence covers."""
    u = min(1.0, max(0.0, _project(p, o.a, o.b)))
    return math.hypot(p[0] - o.a[0] - u * (o.b[0] - o.a[0]), p[1] - o.a[1] - u * (o.b[1] - o.a[1]))


@dataclass
class BodyTracker:
    """Robot ``robot``'s view of everyone's execution (see the module docstring)."""

    robot: str
    radius: float
    delta: float
    config: TrackingConfig = field(default_factory=TrackingConfig)
    sub: int = SUB

    def __post_init__(self) -> None:
        # one robot's graph of many: overlaps ordered alike everywhere, never turned round
        self.graph = PrecedenceGraph(self.radius, self.delta, self.sub, turn_overlaps=False)
        self.trajectory: Trajectory | None = None
        """The own robot's latest committed trajectory."""
        self.reported_left: dict[str, int] = {}
        self.last_pose: Knot | None = None
        self.knots: list[Knot] = []
        """Own poses not yet handed out (:meth:`take_knots`)."""
        self.off = False
        self.pending: list[Trajectory] = []
        """Own trajectories not yet in the graph: they wait for acknowledgements."""
        self.seen: dict[str, tuple[float, int]] = {}
        """Per other robot: the start of its latest trajectory in this graph, and the
        occurrence the own body was in when it was added (-1: the own robot was not in
        the graph yet). Goes out with the own progress."""
        self.acks: dict[str, tuple[float, int]] = {}
        """What the other robots said of the own trajectories (their :attr:`seen`)."""
        self.granted = -1
        """The furthest own occurrence the body was ever allowed into (it may be anywhere
        up to there): the own robot yields only meetings beyond it."""
        self.yields: list[Yield] = []
        """The own yields still to announce (:meth:`yields_out`)."""
        self.heard: set[tuple[str, int]] = set()
        """Yields of others applied to this graph (yielder, its count)."""
        self.given: tuple[float | None, set[int]] = (None, set())
        """Own occurrences (of the own trajectory starting then) that others' yields let
        go first: the own robot never yields them back (no yielding to and fro)."""
        self._count = 0
        self.entered_at = 0.0
        """When the own body entered the occurrence it is in (its last pose then)."""
        self._pace: list[tuple[float, float]] = []
        """(t, planned time reached) of the own body over the last few seconds."""

    # ------------------------------------------------------------------ inputs
    def commit(self, robot: str, traj: Trajectory) -> None:
        """``robot`` committed ``traj`` (the own robot's too: it waits for its
        acknowledgements, :attr:`pending`)."""
        if robot == self.robot:
            self.pending.append(traj)
            self._apply_pending()
            return
        self.graph.commit(robot, traj)
        self.seen[robot] = (traj.start_time, self.graph.cur.get(self.robot, -1))
        if robot in self.reported_left:
            self._catch_up(robot)

    def reported(
        self,
        robot: str,
        left: int,
        ack: tuple[float, int] | None = None,
        yields: Sequence[YieldWire] = (),
    ) -> bool:
        """Another robot says its body left its occurrences up to index ``left`` (and,
        ``ack``, what it has of the own trajectories: its :attr:`seen` of this robot;
        ``yields``, the meetings it let others pass first); True if that is news (its
        body got further in this graph, an own trajectory went in, or a yield)."""
        if robot == self.robot:
            return False
        self.reported_left[robot] = max(left, self.reported_left.get(robot, -1))
        news = self._hear(robot, yields)
        if ack is not None and ack > self.acks.get(robot, (-math.inf, -1)):
            self.acks[robot] = ack
            news = self._apply_pending() or news
            news = self._hear(robot, yields) or news  # those made on the trajectory just in
        if robot not in self.graph.seq:
            return news
        before = self.graph.cur[robot]
        self._catch_up(robot)
        return news or self.graph.cur[robot] != before

    def pose(self, t: float, x: float, y: float) -> bool:
        """The own body is at (x, y) at ``t``; True if it left an occurrence."""
        last = self.last_pose
        if last is not None and t <= last[0]:
            return False  # out of order or repeated: the newer one counts
        self.last_pose = (t, x, y)
        self.knots.append((t, x, y))
        if self.robot not in self.graph.seq:
            return False
        moved = False
        g, p = self.graph, (x, y)
        seq = g.seq[self.robot]
        end = self.allowed_end(t)
        c = g.cur[self.robot]
        if end > c:  # clearly nearer to a later allowed occurrence (a corner cut): there
            d = [_distance(p, o) for o in seq[c : min(end, c + WINDOW) + 1]]
            j = min(range(len(d)), key=d.__getitem__)
            if j > 0 and d[j] < d[0] - 0.5 * self.config.reach:
                for _ in range(j):
                    g.leave(self.robot)
                moved = True
        while g.cur[self.robot] < end:
            c = g.cur[self.robot]
            o, n = seq[c], seq[c + 1]
            if _distance(p, n) > self.config.tolerance:
                break
            if o.moving:
                gone = math.dist(p, o.b) <= self.config.reach or _project(p, o.a, o.b) >= 1.0
            else:  # (a piece shorter than the reach: left once its end is reached)
                r = self.config.reach
                gone = not n.moving or (
                    (math.dist(p, o.a) > r or math.dist(p, n.b) <= r)
                    and _project(p, n.a, n.b) > 0.0
                )
            if not gone:
                break
            g.leave(self.robot)
            moved = True
        if moved:
            self.entered_at = t
        if self.config.switching != "off":
            self._pace = [q for q in self._pace if q[0] >= t - PACE_WINDOW]
            self._pace.append((t, t - self.late(t)))
        self.off = self._off_path(p, g.cur[self.robot], end)
        return moved

    # ------------------------------------------------------------------ outputs
    def left(self) -> int:
        """Index of the last occurrence the own body left (-1: none, or no plan yet)."""
        return self.graph.cur.get(self.robot, 0) - 1

    def allowed_end(self, now: float) -> int:
        """The last occurrence the own body may be in at ``now`` (the one place where this
        module asks the precedence graph how far a robot may go)."""
        g, r = self.graph, self.robot
        seq, i = g.seq[r], g.cur[r]
        limit = now + self.config.horizon
        if self.config.switching != "off":  # a late body too sees only a horizon ahead
            limit = min(now, seq[i].t1) + self.config.horizon  # (so it can yield beyond)
        cut = self.pending[0].start_time if self.pending else math.inf
        while (
            i + 1 < len(seq)
            and seq[i + 1].t0 <= limit
            and seq[i + 1].t0 < cut - 1e-9
            and not g.waiting_for((r, i + 1))
        ):
            i += 1
        self.granted = max(self.granted, i)
        return i

    def waiting_for(self, now: float) -> list[str]:
        """The robots the own body waits for at the end of its allowed part."""
        if self.robot not in self.graph.seq:
            return []
        g, r = self.graph, self.robot
        i = self.allowed_end(now)
        if i + 1 >= len(g.seq[r]) or g.seq[r][i + 1].t0 > now + self.config.horizon:
            return []
        return sorted({n[0] for n in g.waiting_for((r, i + 1))})

    def hold(self, now: float) -> str | None:
        """Why the own body is held at ``now`` (None: it is not)."""
        last = self.last_pose
        if last is None or now - last[0] > self.config.silence:
            since = "ever" if last is None else f"{now - last[0]:.1f} s"
            return f"body silent (no pose for {since})"
        if self.off:
            return f"body off its path (more than {self.config.tolerance:g} m)"
        return None

    def allowed(self, now: float) -> list[Knot]:
        """The planned knots the own body may drive now: from the start of the occurrence
        it is in to the end of the last one it may enter; held: that occurrence only."""
        if self.robot not in self.graph.seq:
            return []
        g = self.graph
        seq, c = g.seq[self.robot], g.cur[self.robot]
        end = c if self.hold(now) is not None else self.allowed_end(now)
        out: list[Knot] = []
        for o in seq[c : end + 1]:
            for t, (x, y) in ((o.t0, o.a), (o.t1, o.b)):
                if math.isfinite(t) and (not out or out[-1] != (t, x, y)):
                    out.append((t, x, y))
        return out

    def late(self, t: float) -> float:
        """How far the own body is behind its plan at ``t`` (s), from its last pose."""
        if self.robot not in self.graph.seq or self.last_pose is None:
            return 0.0
        seq, c = self.graph.seq[self.robot], self.graph.cur[self.robot]
        o = seq[c]
        if o.moving:
            u = min(1.0, max(0.0, _project(self.last_pose[1:], o.a, o.b)))
            return max(0.0, t - (o.t0 + u * (o.t1 - o.t0)))
        return max(0.0, t - seq[c + 1].t0) if c + 1 < len(seq) else 0.0

    def version(self, robot: str) -> float | None:
        """The start of ``robot``'s latest trajectory in this graph (None: none)."""
        if robot == self.robot:
            return None if self.trajectory is None else self.trajectory.start_time
        got = self.seen.get(robot)
        return None if got is None else got[0]

    def consider_yields(self, now: float) -> bool:
        """Let robots that wait for the own body pass first where that is safe and
        worth it (``switching``: see the module docstring, *Yields*); True if the own
        graph changed. ``take`` (the control): the own robot, waiting, takes the others'
        meetings itself."""
        mode = self.config.switching
        if mode == "off" or self.robot not in self.graph.seq or self.pending:
            return False
        g, me = self.graph, self.robot
        window = PLANNING_WINDOW - self.delta / self.sub
        done = False
        if mode == "take":
            c = g.cur[me]
            for late in sorted({n[0] for n in g.waiting_for((me, c + 1))} if c + 1 < len(
                    g.seq[me]) else ()):  # fmt: skip
                m = g.meeting(me, late, now + window)
                done = m is not None and g.switch(m) or done
            return done
        my_seq = g.seq[me]
        for x in sorted(g.seq):
            if x == me or self.version(x) is None or g.cur[x] + 1 >= len(g.seq[x]):
                continue
            t_end = min(now, g.seq[x][g.cur[x]].t1) + window  # planned from where x is
            if not self._waits_for_me(x, t_end - window + self.config.horizon):
                continue  # x is not about to wait for the own robot
            m = g.meeting(x, me, t_end)
            if m is None or m.late_from <= self.granted:
                continue  # none, or the own body may be in it already
            if self.given[0] == self.version(me) and any(a in self.given[1] for a, _ in m.pairs):
                continue  # given by x's yield: not back
            if not any(
                p[0] == me
                for b in range(m.first_from, m.first_to + 1)
                for p in g.preds.get((x, b), ())
            ):
                continue  # x passes first in this stretch already
            if self.waiting_for(now):
                t_late = math.inf  # blocked by somebody else before it
            else:  # at the pace it kept lately (planned seconds per second)
                ts = predicted_times(my_seq[: m.late_from + 1], g.cur[me], self.entered_at, now)
                t_late = now + (ts[-1][0] - now) / self.pace()
            xs = predicted_times(g.seq[x][: m.first_to + 1], g.cur[x], now, now)
            if xs[-1][1] + self.config.yield_margin > t_late:
                continue
            lv, xv = self.version(me), self.version(x)
            if lv is None or xv is None or not g.switch(m):
                continue
            self._count += 1
            self.yields.append(Yield(self._count, x, me, xv, lv, m))
            done = True
        return done

    def _waits_for_me(self, x: str, t_start: float) -> bool:
        """Does one of ``x``'s next occurrences planned to start by ``t_start`` wait for
        the own robot?"""
        g, me = self.graph, self.robot
        seq, b = g.seq[x], g.cur[x] + 1
        while b < len(seq) - 1 and seq[b].t0 <= t_start:
            if any(p[0] == me for p in g.preds.get((x, b), ())):
                return True
            b += 1
        return False

    def pace(self) -> float:
        """The own body's planned seconds per second over the last :data:`PACE_WINDOW` s
        (1 when on time or not known; at least 0.05)."""
        if len(self._pace) < 2 or self._pace[-1][0] - self._pace[0][0] < 0.5 * PACE_WINDOW:
            return 1.0
        (t0, p0), (t1, p1) = self._pace[0], self._pace[-1]
        return min(1.0, max(0.05, (p1 - p0) / (t1 - t0)))

    def yields_out(self) -> list[tuple[int, str, float, float, int, int, list[tuple[int, int]]]]:
        """The own yields the others may still need (for the own progress): those on the
        own latest trajectory whose occurrences the own body has not all left, while the
        other has not left its stretch (as far as the own graph knows)."""
        g, me = self.graph, self.robot
        c, v = g.cur.get(me, 0), self.version(me)
        self.yields = [
            y for y in self.yields
            if y.late_version == v and c <= max(a for a, _ in y.meeting.pairs)
            and g.cur.get(y.first, 0) <= y.meeting.first_to
        ]  # fmt: skip
        return [y.wire() for y in self.yields]

    def take_knots(self) -> list[Knot]:
        """The own poses since the last call (the body's executed motion, as measured),
        from the last pose of the previous call on: each batch starts where the previous
        ended, so a reader (the monitor's body judge) sees a lost batch as a hole."""
        out = self.knots
        self.knots = out[-1:]
        return out

    # ------------------------------------------------------------------ internals
    def _apply_pending(self) -> bool:
        """Add the own trajectories every robot near them has acknowledged; True if any."""
        done = False
        while self.pending:
            traj = self.pending[0]
            need = self._near(traj) if self.config.acks else []
            ts = traj.start_time - 1e-9
            if any(self.acks.get(r, (-math.inf, -1))[0] < ts for r in need):
                break
            for r in need:  # as far as it was when it added the trajectory: it went first
                self.reported_left[r] = max(self.reported_left.get(r, -1), self.acks[r][1] - 1)
                self._catch_up(r)
            self.graph.commit(self.robot, traj)
            self.trajectory = traj
            self.pending.pop(0)
            done = True
        return done

    def _hear(self, robot: str, yields: Sequence[YieldWire]) -> bool:
        """Apply ``robot``'s own yields made on the trajectories this graph holds now
        (each once; any other is ignored: its robot keeps waiting, which is safe)."""
        if self.config.switching != "yield":
            return False
        g, done = self.graph, False
        for w in sorted(yields, key=lambda w: w[0]):
            n, x, xv, lv, b0, b1, pairs = w
            key = (robot, int(n))
            if key in self.heard or x == robot or x not in g.seq or robot not in g.seq:
                continue
            if self.version(x) != xv or self.version(robot) != lv or not pairs:
                continue
            pp = tuple(sorted((int(a), int(b)) for a, b in pairs))
            n_x, n_l = len(g.seq[x]), len(g.seq[robot])
            if not (0 <= b0 <= b1 < n_x - 1) or any(
                not (0 <= a < n_l and b0 <= b <= b1) for a, b in pp
            ):
                continue  # not about these trajectories: ignored
            g.turn(Meeting(x, robot, b0, b1, pp[0][0], pp))
            self.heard.add(key)
            if x == self.robot:
                v = self.version(x)
                if self.given[0] != v:
                    self.given = (v, set())
                self.given[1].update(b for _, b in pp)
            done = True
        return done

    def _near(self, traj: Trajectory) -> list[str]:
        """The other robots whose live occurrences come within 2r of ``traj``'s box."""
        xs, ys = traj.xy[:, 0], traj.xy[:, 1]
        c = self.graph.contact
        lo_x, hi_x, lo_y, hi_y = xs.min() - c, xs.max() + c, ys.min() - c, ys.max() + c
        out = []
        for r, seq in self.graph.seq.items():
            if r == self.robot:
                continue
            for o in seq[self.graph.cur[r] :]:
                if (
                    min(o.a[0], o.b[0]) <= hi_x
                    and max(o.a[0], o.b[0]) >= lo_x
                    and min(o.a[1], o.b[1]) <= hi_y
                    and max(o.a[1], o.b[1]) >= lo_y
                ):
                    out.append(r)
                    break
        return out

    def _catch_up(self, robot: str) -> None:
        g = self.graph
        target = self.reported_left[robot] + 1
        while g.cur[robot] < target and g.cur[robot] + 1 < len(g.seq[robot]):
            g.leave(robot)

    def _off_path(self, p: tuple[float, float], c: int, end: int) -> bool:
        seq = self.graph.seq[self.robot]
        end = min(max(c, end), c + WINDOW)
        return min(_distance(p, o) for o in seq[c : end + 1]) > self.config.tolerance


__all__ = ["BodyTracker", "Knot", "TrackingConfig"]
