"""The COBRA robot's logic as a sans-IO state machine (no Zenoh, no asyncio, no sleeping).

Inputs: ``handle_task`` (a task arrives), ``handle_token`` (the robot now holds the token
with Φ, every robot's trajectory), ``handle_plan`` (the planner's answer), ``handle_timer``
(time has passed); with the token protocol's commit rule also ``handle_withdrawn`` (the
released plan was not committed: stay put, plan again) and ``handle_revoked`` (the grant
became void while planning). Each returns a list of actions for the driver to carry out:
:class:`RequestToken`, :class:`Plan`, :class:`Commit`, :class:`ReleaseToken`, :class:`Emit`.
``now`` is always passed in. The fast simulation and the Zenoh agent process drive this
same class.

Phases: ``idle`` → (task) ``waiting`` for the token → ``planning`` (holding it) →
``moving`` (token released, trajectory committed) → ``idle`` on arrival, or ``waiting``
again if more tasks are queued. Tasks are queued FIFO and never dropped.

A task whose goal is another robot's destination *waits* (``queued`` event, once): the
robot gives the token back, stays ``idle`` and asks again when that robot's trajectory
says it leaves the goal (:meth:`AgentCore.goal_moved`) or, at the latest, after a poll
interval (w, 2w, then 4w); unless the task says ``if_busy="reject"`` (``rejected``). A task
is cancelled (:meth:`AgentCore.handle_cancel`) while it waits in the queue or is being
planned (the plan is then dropped, never committed); once its trajectory is committed it
is refused with a reason.

Fixed window: depart at now + w rounded up to the δ grid (w = 3 s by default). Adaptive:
w starts at one δ and doubles (up to the fixed window) each time planning does not finish
before the departure it was asked for; a retry always departs strictly later. Planning that
fails is retried with a later departure while the token is still held: in a well-formed
infrastructure a best response always exists once every other robot is parked (thesis,
Lemma 34).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from fleet.messages import Event, Task
from planner.planners import PLANNING_WINDOW
from planner.terp import DELTA
from planner.trajectory import Trajectory
from token_protocol import ghost_owner

EPS_POS = 1e-6
MAX_FAILS = 3
"""Failed plans in one grant after which a robot gives the token up (and backs off)."""
"""Two positions closer than this (m, per axis) are the same spot."""


def endpoint_at(endpoints: Mapping[str, tuple[float, float]], p: tuple[float, float]) -> str | None:
    """The endpoint at position ``p`` (None: ``p`` is at no endpoint)."""
    for name, q in endpoints.items():
        if _same_spot(p, q):
            return name
    return None


def _same_spot(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return abs(a[0] - b[0]) < EPS_POS and abs(a[1] - b[1]) < EPS_POS


@dataclass(frozen=True)
class AgentConfig:
    """Agent parameters: ``planning_window`` w (s), ``adaptive`` window, time step δ (s)."""

    planning_window: float = PLANNING_WINDOW
    adaptive: bool = False
    delta: float = DELTA
    keep_records: int | None = None
    """Keep only this many task records (None: all; a long-running agent needs a bound)."""
    use_progress: bool = False
    """Read the bodies' progress (:meth:`AgentCore.handle_progress`; a world executing by
    precedence publishes it): plan with late robots as extra obstacles (:attr:`Plan.late`)
    and, once the own body has reported, report arrival when the body has arrived."""
    late_threshold: float = 0.2
    """A robot this much (s) or more behind its plan is late (with ``use_progress``)."""
    arrive_within: float = EPS_POS
    """With ``use_progress``: the body has arrived once its reported position is this close
    to the goal (m; a measured pose, ``--body ros2``, is never exactly on it)."""


@dataclass(frozen=True)
class RequestToken:
    """Ask for the token."""


@dataclass(frozen=True)
class Plan:
    """Compute a best response; answer with ``handle_plan`` before ``t_depart`` if possible."""

    start: str
    goal: str
    t_min: float
    t_depart: float
    reserved: tuple[Trajectory, ...]
    n: int = 0
    """Which request this is: answers to an older one are ignored."""
    late: tuple[tuple[Trajectory, float, float | None], ...] = ()
    """With ``use_progress``: late robots' entries of Φ, how late their bodies are at
    ``t_min`` (s) and when a stopped one goes on (None: not known); the planner may add
    where they will be as extra obstacles
    (:mod:`execution.planning_view`; more constraints only, Φ stays as it is)."""


@dataclass(frozen=True)
class Commit:
    """Publish this robot's new trajectory (before the token is released)."""

    trajectory: Trajectory


@dataclass(frozen=True)
class ReleaseToken:
    """Hand the token on with the updated Φ."""

    phi: dict[str, Trajectory]


@dataclass(frozen=True)
class Emit:
    """Report an event."""

    event: Event


Action = RequestToken | Plan | Commit | ReleaseToken | Emit


@dataclass
class TaskRecord:
    """Timing of one task, for metrics (times on the driver's clock, s)."""

    task_id: str
    goal: str
    start: str
    issued: float
    token_requested: float | None = None
    token_granted: float | None = None
    plan_started: float | None = None
    plan_ms: float = 0.0
    replans: int = 0
    give_backs: int = 0
    departure: float | None = None
    arrival: float | None = None
    rejected: str | None = None
    deadline: float | None = None
    cancelled: float | None = None


@dataclass
class _Busy:
    """The head task ``task_id`` waits: its ``goal`` is ``owner``'s destination."""

    task_id: str
    goal: str
    owner: str
    polls: int = 0


@dataclass
class AgentCore:
    """One robot's COBRA logic (see module docstring)."""

    robot: str
    endpoints: Mapping[str, tuple[float, float]]
    start: str
    config: AgentConfig = field(default_factory=AgentConfig)
    t0: float = 0.0

    def __post_init__(self) -> None:
        if self.start not in self.endpoints:
            raise ValueError(f"robot {self.robot}: start {self.start!r} is not an endpoint")
        self.phase = "idle"
        self.at = self.start
        x, y = self.endpoints[self.start]
        self.trajectory = Trajectory.stationary(x, y, self.t0)
        self.queue: deque[tuple[Task, TaskRecord]] = deque()
        self.records: list[TaskRecord] = []
        self.current: TaskRecord | None = None
        self._phi: dict[str, Trajectory] = {}
        self._window = 0.0
        self._departed = True
        self._counter = 0
        self._pending: Plan | None = None
        self._task_ids: set[str] = set()
        self._plans = 0
        self._asked_at = self.t0
        self._retry_at: float | None = None
        self._fails = 0  # plans that failed during the current grant
        self._task: Task | None = None  # the task of ``current``
        self._before: tuple[Trajectory, str] | None = None  # trajectory, endpoint before it
        self._busy: _Busy | None = None  # the head task waits for another robot's goal
        self._dropping = False  # the task being planned was cancelled: drop its plan
        self._late: dict[str, tuple[float, float, bool, float | None]] = {}  # (t, late_s,
        # stopped, resume_at) per robot
        self._body: tuple[float, tuple[float, float], float] | None = None  # own progress

    # ------------------------------------------------------------------ inputs
    def handle_task(self, task: Task, now: float) -> list[Action]:
        """A task arrives: reject it with a reason, or queue it (and ask for the token)."""
        self._counter += 1
        tid = task.task_id or f"{self.robot}-{self._counter}"
        rec = TaskRecord(task_id=tid, goal=task.goal, start="", issued=now)
        if task.deadline_s is not None:
            rec.deadline = now + task.deadline_s
        if task.goal not in self.endpoints:
            return self._reject(rec, f"goal {task.goal!r} is not an endpoint", now)
        if task.task_id is not None and task.task_id in self._task_ids:
            return self._reject(rec, f"duplicate task id {task.task_id!r}", now)
        if task.task_id is not None:
            self._task_ids.add(task.task_id)
        self.queue.append((task, rec))
        out: list[Action] = [Emit(self._event("accepted", now, rec))]
        if self.phase == "idle":
            out += self._want_token(now)
        return out

    def handle_token(self, phi: Mapping[str, Trajectory], now: float) -> list[Action]:
        """The robot holds the token: take the next valid task and ask for a plan."""
        if self.phase != "waiting":
            return [ReleaseToken(dict(phi))]  # not wanted (stale grant): pass it on
        self._phi = dict(phi)
        self._fails = 0
        out: list[Action] = []
        while self.queue:
            task, rec = self.queue[0]
            holder = self._reservation_at(task.goal)
            if holder is not None:  # not a destination: a start reserved for a moment
                self.phase = "idle"
                self._retry_at = now + self.config.planning_window
                reason = f"goal {task.goal} is reserved while {holder} confirms its departure"
                return [*out, Emit(self._event("replanned", now, rec, reason)),
                        ReleaseToken(self._phi)]  # fmt: skip
            owner = self._destination_owner(task.goal)
            if owner is not None and task.if_busy == "wait":
                return [*out, *self._wait_for_goal(rec, owner, now)]
            self.queue.popleft()
            self._busy = None
            if owner is not None:
                self._record(rec)
                rec.rejected = f"goal {task.goal} is the destination of robot {owner}"
                out.append(Emit(self._event("rejected", now, rec, rec.rejected)))
                continue
            rec.start = self.at
            if rec.token_requested is None:  # the head was rejected: this one asked too
                rec.token_requested = self._asked_at
            rec.token_granted = now
            self.current, self._task = rec, task
            self._record(rec)
            self._window = (
                self.config.delta if self.config.adaptive else self.config.planning_window
            )
            self.phase = "planning"
            return [*out, self._plan(now)]
        self.phase = "idle"
        return [*out, ReleaseToken(self._phi)]

    def handle_plan(
        self,
        traj: Trajectory | None,
        now: float,
        n: int | None = None,
        departs: float | None = None,
    ) -> list[Action]:
        """The planner answered (``None``: no plan in time): commit, or retry later.

        ``n``: the :attr:`Plan.n` answered; an answer to a superseded request is ignored.
        ``departs``: ``traj`` was planned ahead to depart then, not at the request's
        ``t_depart`` (speculative planning, :mod:`agents.speculation`).
        """
        rec = self.current
        if self.phase != "planning" or rec is None or self._pending is None:
            return []
        if n is not None and n != self._pending.n:
            return []
        if departs is not None and traj is not None:
            self._pending = replace(self._pending, t_depart=departs)
        if self._dropping:
            return self._drop_cancelled(now)
        late = traj is not None and now > self._pending.t_depart + 1e-9
        if traj is None and self._hopeless(self._pending):
            return self._give_back(rec, now)
        if traj is None:
            self._fails += 1
            if self._fails >= MAX_FAILS:  # the others wait: let them go first, back off
                why = f"no plan in {self._fails} tries against this Φ"
                return self._give_back(rec, now, why)
        if traj is None or late:
            rec.replans += 1
            reason = "planning finished after departure" if late else "no plan before departure"
            self._window = self._next_window()
            out: list[Action] = [Emit(self._event("replanned", now, rec, reason))]
            return [*out, self._plan(now)]
        rec.plan_ms = (now - (rec.plan_started or now)) * 1000.0
        rec.departure = self._pending.t_depart
        rec.arrival = traj.arrival_time
        traj = _continue(self.trajectory, traj, now)
        self._before = (self.trajectory, self.at)
        self.trajectory = traj
        self._phi[self.robot] = traj
        self.at = rec.goal
        self.phase = "moving"
        self._departed = False
        ev = self._event("planned", now, rec)
        return [Emit(ev), Commit(traj), ReleaseToken(self._phi)]

    def handle_timer(self, now: float) -> list[Action]:
        """Time has passed: report departure and arrival; start the next task."""
        out: list[Action] = []
        if self._retry_at is not None and now >= self._retry_at - 1e-9:
            self._retry_at = None
            if self.phase == "idle" and self.queue:
                out += self._want_token(now)
        rec = self.current
        if self.phase != "moving" or rec is None:
            return out
        if not self._departed and rec.departure is not None and now >= rec.departure - 1e-9:
            self._departed = True
            out.append(Emit(self._event("departed", now, rec)))
        if self._departed and now >= self.trajectory.arrival_time - 1e-9 and self._body_in():
            if self._body is not None:  # the body's arrival (as late as its progress)
                rec.arrival = max(self.trajectory.arrival_time, self._body[0])
            out.append(Emit(self._event("arrived", now, rec)))
            self.current, self._task, self._before = None, None, None
            self.phase = "idle"
            if self.queue:
                out += self._want_token(now)
        return out

    def handle_withdrawn(
        self, previous: Trajectory | None, reason: str, now: float
    ) -> list[Action]:
        """The plan just released was not committed: the robot stays on ``previous`` (its
        last committed trajectory; None: the one before the plan) and plans the task again."""
        rec, task = self.current, self._task
        if self.phase != "moving" or rec is None or task is None or self._before is None:
            return []
        traj, at = self._before
        self.trajectory = previous if previous is not None else traj
        self.at = rec.start or at
        return self._requeue(rec, task, f"withdrawn: {reason}", now)

    def handle_revoked(self, reason: str, now: float) -> list[Action]:
        """The token granted for planning is void: drop the plan, wait for the token again."""
        rec, task = self.current, self._task
        if self.phase != "planning" or rec is None or task is None:
            return []
        if self._dropping:
            return self._drop_cancelled(now, release=False)
        return self._requeue(rec, task, f"revoked: {reason}", now)

    def _requeue(self, rec: TaskRecord, task: Task, reason: str, now: float) -> list[Action]:
        """Put the current task back at the head of the queue and ask for the token."""
        self._phi[self.robot] = self.trajectory
        rec.replans += 1
        rec.departure = rec.arrival = rec.token_granted = None
        if rec in self.records:
            self.records.remove(rec)
        self.current, self._task, self._pending, self._before = None, None, None, None
        self._departed = True
        self.queue.appendleft((task, rec))
        ev = self._event("replanned", now, rec, reason)
        return [Emit(ev), *self._want_token(now)]

    def handle_join(self, trajectory: Trajectory) -> None:
        """The robot joins the fleet following ``trajectory`` (Φ's entry after a restart,
        or where it parks): it stands, or will stop, at that trajectory's goal."""
        self.trajectory = trajectory
        self.at = endpoint_at(self.endpoints, trajectory.goal) or self.at

    def handle_trajectory(self, robot: str, traj: Trajectory) -> None:
        """Another robot published a trajectory (keeps the early destination check fresh)."""
        if robot != self.robot:
            self._phi[robot] = traj

    def handle_progress(
        self,
        robot: str,
        t: float,
        late_s: float,
        stopped: bool,
        pos: tuple[float, float] | None,
        now: float,
        resume_at: float | None = None,
    ) -> list[Action]:
        """A body's progress (``pos``: where it is at ``t``; None: not said; ``resume_at``:
        when a stopped body goes on, if known). Others' lateness goes into the next plan;
        the own body's arrival completes the task."""
        if not self.config.use_progress:
            return []
        if robot != self.robot:
            self._late[robot] = (t, late_s, stopped, resume_at if stopped else None)
            return []
        if pos is None:
            return []
        self._body = (t, pos, late_s)
        return self.handle_timer(now) if self.phase == "moving" else []

    def _body_in(self) -> bool:
        """Has the body arrived at the trajectory's goal (True without progress: the
        plan's arrival is then all the core knows)? Bodies are never early, so a body at
        the goal, on time, after the planned arrival, is parked there."""
        b = self._body
        if b is None:
            return True
        t, pos, late = b
        tr = self.trajectory
        near = math.dist(pos, tr.goal) <= self.config.arrive_within or _same_spot(pos, tr.goal)
        return t >= tr.arrival_time - 1e-9 and late <= 1e-9 and near

    def late_robots(self, now: float) -> tuple[tuple[Trajectory, float, float | None], ...]:
        """Late robots' Φ entries, how late they are at ``now`` (a stopped body gets later
        while it stands) and when a stopped one goes on (None: not known)."""
        out = []
        for r, (t, late, stopped, resume) in sorted(self._late.items()):
            est = late + max(0.0, now - t) if stopped else late
            tr = self._phi.get(r)
            if resume is not None and resume <= now:
                resume = None
            ahead = est + (resume - now if resume is not None else 0.0)
            if r != self.robot and tr is not None and ahead >= self.config.late_threshold:
                out.append((tr, est, resume))
        return tuple(out)

    def knows(self, task_id: str | None) -> bool:
        """A task with this id was accepted already."""
        return task_id is not None and task_id in self._task_ids

    def next_timer(self) -> float | None:
        """When ``handle_timer`` should next be called (None: nothing scheduled)."""
        if self._retry_at is not None:
            return self._retry_at
        if self.phase != "moving" or self.current is None:
            return None
        if not self._departed and self.current.departure is not None:
            return self.current.departure
        if self._body is not None:
            return None  # the body's progress says when it has arrived
        return self.trajectory.arrival_time

    # ------------------------------------------------- waiting tasks and cancel
    def handle_cancel(self, task_id: str, now: float) -> tuple[str | None, list[Action]]:
        """Cancel task ``task_id``: ``(None, actions)`` if it is cancelled (a ``cancelled``
        event), else ``(reason, [])``. A queued task leaves the queue; the task being
        planned is dropped (its plan is never committed, the token goes on unchanged);
        a task whose trajectory is committed cannot be cancelled any more."""
        for i, (_, rec) in enumerate(self.queue):
            if rec.task_id == task_id:
                del self.queue[i]
                if i == 0 and self._busy is not None:
                    self._busy = None
                    self._retry_at = now if self.queue and self.phase == "idle" else None
                return None, self._cancelled(rec, now)
        cur = self.current
        if cur is not None and cur.task_id == task_id:
            if self.phase == "planning" and not self._dropping:
                self._dropping = True
                return None, self._cancelled(cur, now)
            if self._dropping:
                return f"task {task_id} is cancelled already", []
            if self._departed:
                return f"task {task_id} departed at {cur.departure:.1f} s", []
            return (
                f"task {task_id} is planned: its trajectory is committed and departs at "
                f"{cur.departure:.1f} s",
                [],
            )
        for rec in reversed(self.records):
            if rec.task_id == task_id:
                if rec.cancelled is not None:
                    return f"task {task_id} is cancelled already", []
                if rec.rejected is not None:
                    return f"task {task_id} was rejected: {rec.rejected}", []
                return f"task {task_id} has arrived", []
        return f"robot {self.robot} has no task {task_id!r}", []

    def goal_moved(self, robot: str, goal: tuple[float, float], now: float) -> bool:
        """``robot`` committed a trajectory ending at ``goal``: if the waiting task's goal
        was its destination and is no more, ask for the token now (True: the driver must
        call :meth:`handle_timer`)."""
        b = self._busy
        if b is None or b.owner != robot or self.phase != "idle":
            return False
        if _same_spot(goal, self.endpoints[b.goal]):
            return False
        self._retry_at = now
        return True

    def _wait_for_goal(self, rec: TaskRecord, owner: str, now: float) -> list[Action]:
        """The head task's goal is ``owner``'s destination: give the token back and ask
        again later (the ``queued`` event only the first time)."""
        first = self._busy is None or self._busy.task_id != rec.task_id
        polls = 0 if first or self._busy is None else self._busy.polls + 1
        self._busy = _Busy(rec.task_id, rec.goal, owner, polls)
        self.phase = "idle"
        self._retry_at = now + self.config.planning_window * min(2**polls, 4)
        rec.token_requested = None  # its token wait starts when it asks again
        out: list[Action] = []
        if first:
            reason = f"goal {rec.goal} is the destination of robot {owner}"
            out.append(Emit(self._event("queued", now, rec, reason)))
        return [*out, ReleaseToken(self._phi)]

    def _cancelled(self, rec: TaskRecord, now: float) -> list[Action]:
        rec.cancelled = now
        if rec not in self.records:
            self._record(rec)
        return [Emit(self._event("cancelled", now, rec))]

    def _drop_cancelled(self, now: float, release: bool = True) -> list[Action]:
        """The plan of a cancelled task came (or the grant was revoked): forget it; the
        token goes on with Φ as it was."""
        self._dropping = False
        self.current, self._task, self._pending = None, None, None
        self.phase = "idle"
        if self.queue:
            self._retry_at = now  # the next task asks for the token again
        return [ReleaseToken(self._phi)] if release else []

    # ----------------------------------------------------------------- helpers
    def _want_token(self, now: float) -> list[Action]:
        """Ask for the token for the task at the head of the queue (its token wait starts
        now; tasks behind it wait for their robot, not for the token)."""
        self.phase = "waiting"
        self._asked_at = now
        if self.queue and self.queue[0][1].token_requested is None:
            self.queue[0][1].token_requested = now
        return [RequestToken()]

    def _plan(self, now: float) -> Plan:
        rec = self.current
        assert rec is not None
        d = self.config.delta
        if rec.plan_started is None:
            rec.plan_started = now
        t_min = max(now, self.trajectory.arrival_time)
        t_depart = math.ceil((t_min + self._window) / d - 1e-9) * d
        if self._pending is not None and self._pending.goal == rec.goal and rec.replans:
            # a retry always departs strictly later than the attempt it replaces
            t_depart = max(t_depart, self._pending.t_depart + d)
        reserved = tuple(t for r, t in sorted(self._phi.items()) if r != self.robot)
        self._plans += 1
        late = self.late_robots(t_min) if self.config.use_progress else ()
        self._pending = Plan(rec.start, rec.goal, t_min, t_depart, reserved, self._plans, late)
        return self._pending

    def _hopeless(self, p: Plan) -> bool:
        """No plan departing this late exists: every other robot is parked by then, so
        Φ itself must block this robot (a trajectory through where it stands, or its
        goal taken for good; only an inconsistent Φ does that, see docs/PROTOCOL.md)."""
        parked = max((t.end_time for t in p.reserved), default=p.t_min)
        return p.t_depart > max(parked, p.t_min) + self.config.planning_window

    def _give_back(self, rec: TaskRecord, now: float, why: str | None = None) -> list[Action]:
        """Holding the token cannot help: release it, keep the task, ask again later
        (after a back-off that doubles with every give-back of the task, up to 8 windows)."""
        task = self._task
        assert task is not None
        rec.replans += 1
        rec.give_backs += 1
        self.current, self._task, self._pending = None, None, None
        if rec in self.records:
            self.records.remove(rec)
        self.queue.appendleft((task, rec))
        self.phase = "idle"
        back = self.config.planning_window * min(8, 2 ** (rec.give_backs - 1))
        self._retry_at = now + back
        what = why or "no plan exists against Φ (it blocks this robot)"
        reason = f"{what}; the token goes on, retry in {back:.1f} s"
        return [Emit(self._event("replanned", now, rec, reason)), ReleaseToken(self._phi)]

    def _next_window(self) -> float:
        w, full = self._window, self.config.planning_window
        return min(full, 2 * w) if self.config.adaptive else full

    def _reservation_at(self, goal: str) -> str | None:
        """The robot whose start Φ reserves at ``goal`` (a ghost key: the token protocol
        keeps a robot's start until it confirms it departed), if any."""
        for r, t in sorted(self._phi.items()):
            owner = ghost_owner(r)
            if owner is not None and _same_spot(t.goal, self.endpoints[goal]):
                return owner
        return None

    def _destination_owner(self, goal: str) -> str | None:
        for r, t in sorted(self._phi.items()):
            if r != self.robot and ghost_owner(r) is None:
                if _same_spot(t.goal, self.endpoints[goal]):
                    return r
        return None

    def _record(self, rec: TaskRecord) -> None:
        self.records.append(rec)
        keep = self.config.keep_records
        if keep is not None and len(self.records) > 2 * keep:
            del self.records[:-keep]

    def finished(self, n: int = 50) -> list[str]:
        """Ids of the last ``n`` tasks this robot completed (newest last)."""
        done = [
            r.task_id
            for r in self.records
            if r.rejected is None and r.arrival is not None and r is not self.current
        ]
        return done[-n:]

    def _reject(self, rec: TaskRecord, reason: str, now: float) -> list[Action]:
        rec.rejected = reason
        self._record(rec)
        return [Emit(self._event("rejected", now, rec, reason))]

    def _event(self, kind: str, now: float, rec: TaskRecord, reason: str | None = None) -> Event:
        return Event(
            robot=self.robot,
            kind=kind,  # type: ignore[arg-type]
            t=now,
            task_id=rec.task_id,
            goal=rec.goal,
            reason=reason,
            departure=rec.departure,
            arrival=rec.arrival,
            plan_ms=rec.plan_ms if kind == "planned" else None,
            start=rec.start or None,
            token_wait=(
                rec.token_granted - rec.token_requested
                if rec.token_granted is not None and rec.token_requested is not None
                else None
            ),
            issued=rec.issued,
            deadline=rec.deadline,
        )


def _continue(old: Trajectory, new: Trajectory, now: float) -> Trajectory:
    """``new``, preceded by what is left of ``old`` after ``now`` if it is still moving.

    A plan always starts once the robot is at rest (t_min >= the old arrival), but the
    robot may still be finishing ``old`` when the plan is committed (after a restart, say):
    Φ must then keep that motion, since a trajectory "is" at its first point before it
    starts.
    """
    if old.arrival_time <= now or new.start_time <= now:
        return new
    x0, y0 = old.position(now)
    knots = [(now, x0, y0)]
    knots += [
        (float(t), float(x), float(y))
        for t, (x, y) in zip(old.t.tolist(), old.xy.tolist(), strict=True)
        if now + 1e-9 < t < new.start_time - 1e-9
    ]
    knots += [
        (float(t), float(x), float(y))
        for t, (x, y) in zip(new.t.tolist(), new.xy.tolist(), strict=True)
    ]
    return Trajectory(knots)
