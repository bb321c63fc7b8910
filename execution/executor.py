"""Executing committed trajectories with late bodies: by precedence or by the clock.

:class:`Executor` moves every body through its occurrences (:mod:`execution.precedence`):
it never enters an occurrence before its planned start (never early, so never faster than
planned, hence never faster than v_max), drives a moving piece at its planned speed or
slower (:mod:`execution.delays`), and stands still while stopped. With ``precedence`` it
enters an occurrence only once every conflicting occurrence planned before it has been
left; without it (*timed* execution, what the world did before) a late body simply runs its
plan late, and may meet someone. With ``switching`` (issue 28), a body held at a boundary by
a late robot L tries to pass first: if its stretch of conflicts with L (planned to end within
``horizon``, the planning window, less one piece) is predicted to be done before L can reach
its first occurrence in it, and L has not entered any, the meeting is turned round
(:meth:`execution.precedence.PrecedenceGraph.switch`, kept only if the graph stays
acyclic). The prediction only chooses; what makes it safe is that every conflicting pair is
still ordered.

Sans-IO and event-driven: the driver calls :meth:`Executor.run_until` with its clock and
:meth:`Executor.next_time` says when something next happens; outputs are read from
:attr:`Executor.arrivals` (a body reached the park of its latest trajectory),
:attr:`Executor.notes` (``delayed``/``resumed``) and :attr:`Executor.progress` (occurrences
left), which the driver drains. :meth:`Executor.executed` is the motion actually executed,
exactly (piecewise linear), for the judge.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace

from execution.delays import Delays, ScriptedStop
from execution.planning_view import predicted_times
from execution.precedence import SUB, Allowed, Node, PrecedenceGraph, allowed, find_cycle
from planner.planners import PLANNING_WINDOW
from planner.trajectory import Trajectory

_EPS = 1e-9


@dataclass
class Note:
    """``delayed`` (the body stands still against its plan) or ``resumed``."""

    robot: str
    kind: str  # "delayed" | "resumed"
    t: float
    reason: str
    delay_s: float | None = None
    late_s: float = 0.0


@dataclass
class Progress:
    """``robot`` left occurrence ``index`` at ``t``; ``knots``: executed since the last one."""

    robot: str
    index: int
    t: float
    knots: list[tuple[float, float, float]]


@dataclass(frozen=True)
class Event:
    """One event the executor processed: ``robot`` at ``t``, woken by ``by`` (``""``: it
    scheduled itself; ``"input"``: a commit or a stop; else the robot whose leaving an
    occurrence released it), in ``state`` (occurrence, moving, fraction, stop end, waits)
    before it."""

    t: float
    robot: str
    by: str
    state: tuple[int, bool, float, float, int]


@dataclass(frozen=True)
class Wait:
    """One wait by precedence (:attr:`Executor.wait_log`): ``robot`` stood at a boundary
    from ``t0`` to ``t1`` for ``blocker``'s occurrence ``index``. When it began: the
    blocker was ``state`` (``stopped``, ``waiting`` itself, ``moving`` or ``standing``),
    ``inside`` that occurrence or ``ahead`` s of planned time before it, ``late`` s behind
    its plan; ``depth``: the chain of waits from ``robot`` to the first robot not waiting
    (1: the blocker does not wait); ``kind``: how the two paths meet there (``cross``,
    ``follow``, ``head-on``, or ``stand`` when either is not moving)."""

    robot: str
    t0: float
    t1: float
    blocker: str
    index: int
    state: str
    inside: bool
    ahead: float
    late: float
    depth: int
    kind: str


@dataclass
class _Body:
    knots: list[tuple[float, float, float]]
    pos: tuple[float, float]
    moving: bool = False
    seg_t: float = 0.0
    u0: float = 0.0
    rate: float = 0.0
    finish: float = 0.0
    """When the piece being driven ends if nothing stops the body again (its remaining
    driving time, fixed when it is entered and shifted by each stop: never a sum of
    fractions, whose rounding could leave it forever just short of 1)."""
    remaining: float = 0.0
    """Seconds of driving left on the piece when a stop held it."""
    stop_end: float = -math.inf
    stop_reason: str = ""
    stopped_at: float = 0.0
    until_stop: float = math.inf
    script_from: float = 0.0
    waiting: list[Node] = field(default_factory=list)
    wait_since: float = 0.0
    arrived: bool = True
    sent: int = 0
    sent_t: float = -math.inf
    injected: float = 0.0


@dataclass
class Executor:
    """Every robot's body (see module docstring)."""

    radius: float
    delta: float
    delays: Delays = field(default_factory=Delays)
    precedence: bool = True
    sub: int = SUB
    arrivals: list[tuple[str, float]] = field(default_factory=list)
    notes: list[Note] = field(default_factory=list)
    progress: list[Progress] = field(default_factory=list)
    keep_progress: bool = False
    """Fill :attr:`progress` (the world publishes it; the fast simulation does not need it)."""
    clock_offsets: dict[str, float] = field(default_factory=dict)
    """A body that keeps its own clock: it reads ``t + offset`` at the driver's time ``t``
    and enters an occurrence when *its* clock reaches the planned start (a fast clock runs
    the plan early, a slow one late). Precedence still orders it (issue 26, item 4)."""
    trace: list[Event] | None = None
    """If a list: every event processed is appended (for tests of the event loop)."""
    switching: bool = False
    """Switchable order (see module docstring; needs ``precedence``)."""
    horizon: float = PLANNING_WINDOW
    """A switched stretch must be planned to end within this (s, the planning window: a
    plan committed later departs after it, so it cannot close a cycle through it)."""

    switch_extend: float = 0.0
    """With ``switching``: a stretch that would end in the middle of a passage through the
    late robot's path goes on over it, up to this many s past the horizon
    (:meth:`PrecedenceGraph.meeting`'s ``extend``; 0: cut at the horizon)."""
    wait_log: list[Wait] | None = None
    """If a list: every wait by precedence is appended when it ends (for the analysis of
    where delays cost, :mod:`evaluation.delay_waits`)."""

    def __post_init__(self) -> None:
        self.graph = PrecedenceGraph(self.radius, self.delta, self.sub)
        self.bodies: dict[str, _Body] = {}
        self._heap: list[tuple[float, int, str, str]] = []
        self._n = 0
        self._waiters: dict[Node, set[str]] = {}
        self.now = 0.0
        self._open: dict[str, Wait] = {}
        self.entered: dict[str, float] = {}
        """When each robot entered the occurrence it is in (its progress, as published)."""

    # ------------------------------------------------------------------ inputs
    def start(self, robot: str, traj: Trajectory) -> None:
        """``robot`` stands at the start of ``traj`` (its first trajectory) from its start."""
        self.graph.start(robot, traj)
        t0, (x, y) = traj.start_time, traj.start
        self.bodies[robot] = _Body(knots=[(t0, x, y)], pos=(x, y))
        self.bodies[robot].until_stop = self.delays.moving_until_stop(robot)
        self.entered[robot] = t0
        self._wake(robot, max(t0, self.now))

    def commit(self, robot: str, traj: Trajectory, now: float) -> None:
        """``robot`` committed ``traj`` at ``now``."""
        self.run_until(now)
        if robot not in self.bodies:
            self.start(robot, traj)
            return
        self.graph.commit(robot, traj)
        self.bodies[robot].arrived = False
        self._wake(robot, now, "input")  # others meet their new predecessors at their next boundary

    def stop(self, robot: str, duration: float, now: float) -> None:
        """Stop ``robot`` now for ``duration`` seconds (inf: frozen for good)."""
        self.run_until(now)
        self.delays.add_stop(ScriptedStop(robot, now, duration))
        self._wake(robot, now, "input")

    def run_until(self, t: float) -> None:
        """Carry out everything that happens up to ``t``."""
        while self._heap and self._heap[0][0] <= t + _EPS:
            when, _, robot, by = heapq.heappop(self._heap)
            self.now = max(self.now, when)
            if self.trace is not None:
                b = self.bodies[robot]
                st = (self.graph.cur[robot], b.moving, b.u0, b.stop_end, len(b.waiting))
                self.trace.append(Event(self.now, robot, by, st))
            self._step(robot, self.now)
        self.now = max(self.now, t)

    def next_time(self) -> float | None:
        """When :meth:`run_until` next has something to do (None: nothing scheduled)."""
        return self._heap[0][0] if self._heap else None

    # ------------------------------------------------------------------ outputs
    def position(self, robot: str, t: float) -> tuple[float, float]:
        """Where ``robot``'s body is at ``t`` (≥ the last event processed)."""
        b = self.bodies[robot]
        if not b.moving or t <= b.seg_t or b.stop_end > t:
            return b.pos
        o = self.graph.occ((robot, self.graph.cur[robot]))
        u = min(1.0, b.u0 + b.rate * (t - b.seg_t))
        return (o.a[0] + u * (o.b[0] - o.a[0]), o.a[1] + u * (o.b[1] - o.a[1]))

    def executed(self, robot: str) -> Trajectory:
        """The motion of ``robot`` executed so far (stationary after the last knot)."""
        b = self.bodies[robot]
        knots = list(b.knots)
        if b.moving and b.stop_end <= self.now:
            x, y = self.position(robot, self.now)
            knots.append((self.now, x, y))
        return Trajectory(knots)

    def executed_since(self, robot: str, t: float) -> list[tuple[float, float, float]]:
        """The knots executed since the last call, ending with the position at ``t``
        (≥ the last event processed); the calls' knots joined make :meth:`executed`."""
        b = self.bodies[robot]
        ks = [k for k in b.knots[b.sent :] if k[0] > b.sent_t + 1e-12 and k[0] <= t]
        x, y = self.position(robot, t)
        if not ks or t > ks[-1][0] + 1e-12:
            ks.append((t, x, y))
        b.sent, b.sent_t = len(b.knots) - 1, t
        return ks

    def waiting(self, robot: str) -> list[str]:
        """The robots ``robot`` waits for (precedence), empty if it does not."""
        return sorted({n[0] for n in self.bodies[robot].waiting})

    def stopped(self, robot: str, t: float) -> bool:
        """Does a disturbance hold ``robot`` at ``t``?"""
        return self.bodies[robot].stop_end > t

    def resume_at(self, robot: str, t: float) -> float | None:
        """When a stop that holds ``robot`` at ``t`` ends (None: not stopped, or frozen)."""
        end = self.bodies[robot].stop_end
        return end if t < end < math.inf else None

    def arrived(self, robot: str) -> bool:
        """Is ``robot``'s body in the park of its latest trajectory?"""
        return self.bodies[robot].arrived

    def injected(self, robot: str) -> float:
        """Seconds of delay injected into ``robot`` (stops and slow driving)."""
        return self.bodies[robot].injected

    def allowed(self, robot: str) -> Allowed:
        """How far ``robot``'s body may go now (:func:`execution.precedence.allowed`)."""
        return allowed(self.graph, robot)

    def deadlock(self) -> list[Node] | None:
        """A wait cycle among the robots, if any (None: no deadlock)."""
        return find_cycle(self.graph) if self.precedence else None

    # ------------------------------------------------------------------ internals
    def _wake(self, robot: str, t: float, by: str = "") -> None:
        self._n += 1
        heapq.heappush(self._heap, (t, self._n, robot, by))

    def late(self, robot: str, t: float) -> float:
        """How far ``robot``'s body is behind its plan at ``t`` (s)."""
        b, g = self.bodies[robot], self.graph
        c, seq = g.cur[robot], g.seq[robot]
        if b.moving:
            o = seq[c]
            return max(0.0, t - (o.t0 + b.u0 * (o.t1 - o.t0)))
        return max(0.0, t - seq[c + 1].t0) if c + 1 < len(seq) else 0.0

    def _note(self, robot: str, kind: str, t: float, reason: str, delay: float | None) -> None:
        self.notes.append(Note(robot, kind, t, reason, delay, self.late(robot, t)))

    def _knot(self, b: _Body, t: float, p: tuple[float, float]) -> None:
        if t > b.knots[-1][0] + 1e-12:
            b.knots.append((t, p[0], p[1]))
        b.pos = p

    def _step(self, robot: str, now: float) -> None:
        b = self.bodies[robot]
        if b.stop_end > now + _EPS:
            if math.isfinite(b.stop_end):
                self._wake(robot, b.stop_end)
            return
        if b.stop_end > -math.inf:
            self._knot(b, b.stop_end, b.pos)
            self._note(robot, "resumed", now, b.stop_reason, now - b.stopped_at)
            if b.moving:
                b.seg_t, b.finish = now, now + b.remaining
            b.stop_end = -math.inf
        if b.moving and not self._drive(robot, b, now):
            return
        self._boundary(robot, b, now)

    def _start_stop(self, robot: str, b: _Body, now: float, d: float, why: str) -> None:
        b.stop_end, b.stopped_at, b.stop_reason = now + d, now, why
        b.remaining = max(0.0, b.finish - now)
        b.injected += d if math.isfinite(d) else 0.0  # frozen for good: counted apart
        self._note(robot, "delayed", now, why, d)
        if math.isfinite(b.stop_end):
            self._wake(robot, b.stop_end)

    def _drive(self, robot: str, b: _Body, now: float) -> bool:
        """Move along the current piece up to ``now``; True once it is finished.

        The piece is finished when ``now`` reaches ``b.finish`` (the very instant this
        method scheduled itself for), so every wake it schedules is strictly later than
        ``now``: the executor's time advances on every event."""
        g = self.graph
        o = g.occ((robot, g.cur[robot]))
        dt = now - b.seg_t
        b.until_stop -= dt
        if now >= b.finish - _EPS:
            self._knot(b, now, o.b)
            b.moving = False
            return True
        u = min(1.0, b.u0 + b.rate * dt)
        p = (o.a[0] + u * (o.b[0] - o.a[0]), o.a[1] + u * (o.b[1] - o.a[1]))
        self._knot(b, now, p)
        b.seg_t, b.u0 = now, u
        s = self.delays.scripted(robot, b.script_from)
        if s is not None and s.t <= now + _EPS:
            b.script_from = s.t + 1e-6
            self._start_stop(robot, b, now, s.duration, "stopped (scripted)")
            return False
        if b.until_stop <= _EPS:
            b.until_stop = self.delays.moving_until_stop(robot)
            self._start_stop(robot, b, now, self.delays.stop_duration(robot), "stopped")
            return False
        nxt = min(b.finish, now + b.until_stop, s.t if s is not None else math.inf)
        self._wake(robot, nxt)
        return False

    def _boundary(self, robot: str, b: _Body, now: float) -> None:
        """Between two occurrences: enter the next one when it is time and allowed."""
        g = self.graph
        c = g.cur[robot]
        seq = g.seq[robot]
        if c + 1 >= len(seq):
            return
        nxt = seq[c + 1]
        s = self.delays.scripted(robot, b.script_from)
        if s is not None and s.t <= max(now, nxt.t0) + _EPS and nxt.moving:
            if s.t > now + _EPS:
                self._wake(robot, s.t)
                return
            b.script_from = s.t + 1e-6
            self._start_stop(robot, b, now, s.duration, "stopped (scripted)")
            return
        off = self.clock_offsets.get(robot, 0.0)
        if now + off < nxt.t0 - _EPS:
            self._wake(robot, nxt.t0 - off)
            return
        if self.precedence:
            block = g.waiting_for((robot, c + 1))
            if block and self.switching and self._switch(robot, block, now):
                block = g.waiting_for((robot, c + 1))
            if block:
                if not b.waiting and self.wait_log is not None:
                    self._open[robot] = self._wait(robot, block[0], now)
                if not b.waiting:
                    b.wait_since = now
                    who = ", ".join(sorted({n[0] for n in block}))
                    self._note(robot, "delayed", now, f"waiting for {who}", None)
                b.waiting = block
                for n in block:
                    self._waiters.setdefault(n, set()).add(robot)
                return
            if b.waiting:
                w = self._open.pop(robot, None)
                if w is not None and self.wait_log is not None:
                    self.wait_log.append(replace(w, t1=now))
                b.waiting = []
                last = self.notes[-1] if self.notes else None
                if now - b.wait_since < 1e-6 and last is not None and last.robot == robot:
                    self.notes.pop()  # released at once: no delay worth an event
                else:
                    self._note(robot, "resumed", now, "precedence", now - b.wait_since)
        self._enter(robot, b, now)

    def _state(self, robot: str, now: float) -> str:
        b = self.bodies[robot]
        if b.stop_end > now:
            return "stopped"
        return "waiting" if b.waiting else ("moving" if b.moving else "standing")

    def _wait(self, robot: str, n: Node, now: float) -> Wait:
        """A wait of ``robot`` for occurrence ``n`` beginning ``now``, classified."""
        g, lr = self.graph, n[0]
        cl = g.cur[lr]
        depth, r, seen = 1, lr, {robot, lr}
        while self.bodies[r].waiting:
            r = self.bodies[r].waiting[0][0]
            if r in seen:
                break
            seen.add(r)
            depth += 1

        def heading(rr: str, i: int) -> float | None:
            seq = g.seq[rr]
            for o in seq[i : i + 4]:
                if o.moving:
                    return math.atan2(o.b[1] - o.a[1], o.b[0] - o.a[0])
            return None

        hx, hl = heading(robot, g.cur[robot] + 1), heading(lr, n[1])
        kind = "stand"
        if hx is not None and hl is not None:
            d = abs((hx - hl + math.pi) % (2 * math.pi) - math.pi)
            kind = "follow" if d < 0.5 else ("head-on" if d > math.pi - 0.5 else "cross")
        ahead = max(0.0, g.occ(n).t0 - g.occ((lr, cl)).t0)
        st = self._state(lr, now)
        return Wait(
            robot, now, now, lr, n[1], st, n[1] == cl, ahead, self.late(lr, now), depth, kind
        )

    def _switch(
        self, robot: str, block: list[Node], now: float, t_end: float | None = None
    ) -> bool:
        """Try to pass each late robot in ``block`` first (a stretch planned to end by
        ``t_end``, default ``now`` + the horizon); True if any meeting turned."""
        g, done = self.graph, False
        mine = None
        if t_end is None:
            t_end = now + self.horizon - self.delta / self.sub
        for late in sorted({n[0] for n in block}):
            m = g.meeting(robot, late, t_end, self.switch_extend)
            if m is None:
                continue
            lb = self.bodies[late]
            resume = lb.stop_end if lb.stop_end > now else None
            if resume is not None and math.isinf(resume):
                t_late = math.inf  # frozen for good
            else:
                c = g.cur[late]
                ts = predicted_times(
                    g.seq[late][: m.late_from + 1], c, self.entered[late], now, resume
                )
                t_late = ts[m.late_from - c][0]
            if mine is None:
                c = g.cur[robot]
                mine = predicted_times(g.seq[robot], c, self.entered[robot], now)
            if mine[m.first_to - g.cur[robot]][1] <= t_late and g.switch(m):
                done = True
        return done

    def _enter(self, robot: str, b: _Body, now: float) -> None:
        g = self.graph
        left = (robot, g.cur[robot])
        self._knot(b, now, b.pos)
        g.leave(robot)
        self.entered[robot] = now
        if self.keep_progress:
            self.progress.append(Progress(robot, left[1], now, b.knots[b.sent :]))
            b.sent = len(b.knots) - 1
        for w in sorted(self._waiters.pop(left, set())):
            self._wake(w, now, robot)
        o = g.occ((robot, g.cur[robot]))
        if o.moving:
            f = self.delays.speed_factor(robot)
            dur = o.t1 - o.t0
            b.injected += dur / f - dur
            b.moving, b.seg_t, b.u0, b.rate = True, now, 0.0, f / dur
            b.finish = now + dur / f
            if self._drive(robot, b, now):
                self._boundary(robot, b, now)
            return
        if math.isinf(o.t1):
            b.arrived = True
            self.arrivals.append((robot, now))
        self._boundary(robot, b, now)
