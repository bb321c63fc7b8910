"""The monitor's logic without I/O: collisions, deadlines, planning windows, token overlap.

* every committed trajectory is checked with the exact judge against every other robot's
  executed trajectory (its committed trajectories joined in time order); while what the
  monitor knows of the other robot may be stale (it was gone, is back since less than
  ``settle``, or a replay arrived late), the check waits (:meth:`MonitorCore.flush`):
  after a heal, replays arrive in any order across robots, and a replayed trajectory
  judged against another robot's superseded one gave false alerts;
* world poses are checked pairwise at every update (distance < r_a + r_b);
* the bodies' executed motion (the world's ``Progress`` knots) is judged exactly, span by
  span (:mod:`simulator.monitor_bodies`): late bodies are what may collide, not plans; a
  hole in a body's progress is a ``body-unknown`` alert, not judged (never a straight line);
* a task's deadline is its ``deadline_s`` if given, else the bound from Lemma 34 of the
  thesis: issue time + n·(R + w), n = number of robots, R = duration of the longest shortest
  path between two endpoints at v_max, w = planning window; a task that waited for its goal
  (``queued``: another robot's destination, outside the lemma) has that bound counted from
  when it was planned, and none while it waits; a cancelled task has none;
* a trajectory received after its own departure time is a planning-window violation;
  one delivered more than a planning window after its commit (recovered from its
  publisher's cache after an outage, :mod:`fleet.bus`) is judged by its commit time
  instead, and counted as a late delivery (a planning window cannot be judged by a
  router's restart);
* no two robots may hold the token in overlapping intervals (from the holders' grant and
  release announcements).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from execution.motion import join
from fleet.messages import Alert, Event, Poses, Progress, TokenLog, TrajectoryMsg
from planner.collision import first_conflict
from planner.trajectory import Trajectory
from simulator.monitor_bodies import BodyJudge


@dataclass
class MonitorTask:
    """What the monitor makes of one task from its robot's events: its metrics (issue,
    start, token wait, planning time, departure, actual arrival) and the monitor's own
    judgement (the deadline it holds the task to, whether it missed it, whether it waits
    for its goal). The robot's own view of the task is another thing,
    :class:`fleet.messages.TaskState` (states with times; its ``arrival`` is the planned
    one until the task arrives, and its deadline is only the task's own)."""

    robot: str
    task_id: str
    goal: str
    issued: float
    deadline: float
    start: str | None = None
    token_wait: float | None = None
    plan_ms: float | None = None
    departure: float | None = None
    arrival: float | None = None
    missed: bool = False
    waiting: bool = False  # queued for a goal, with the default deadline


@dataclass
class MonitorCore:
    """Feeds: trajectories, poses, events, token log; out: alerts and a report."""

    robots: int
    longest_path_s: float
    window: float
    t0_of: Any = None  # callable (start, goal) -> t0 seconds, optional
    executed: dict[str, Trajectory] = field(default_factory=dict)
    radius: dict[str, float] = field(default_factory=dict)
    margin: float = 0.0
    """The planning margin (m) inside each published radius: plans are judged with it,
    bodies without it (a body inside another's margin but 2r clear touches nothing)."""
    tasks: dict[tuple[str, str], MonitorTask] = field(default_factory=dict)
    alerts: list[Alert] = field(default_factory=list)
    holds: dict[str, tuple[tuple[int, str], float]] = field(default_factory=dict)
    intervals: list[tuple[str, tuple[int, str], float, float]] = field(default_factory=list)
    commit_ms: list[float] = field(default_factory=list)
    regenerations: int = 0
    overlap_tol: float = 1e-3
    handover_ms: list[float] = field(default_factory=list)
    handover_at: list[float] = field(default_factory=list)  # fleet time of each handover_ms
    joined: set[str] = field(default_factory=set)
    all_joined_t: float | None = None  # when the last of ``robots`` robots joined
    collided: set[tuple[str, str]] = field(default_factory=set)
    pose_collided: set[tuple[str, str]] = field(default_factory=set)
    trajectories: int = 0
    late_deliveries: int = 0
    missed_samples: int = 0
    bodies: BodyJudge = field(default_factory=BodyJudge)
    delays: int = 0
    forged: int = 0
    forged_seen: set[tuple[str, str]] = field(default_factory=set)
    sessions: dict[str, set[str]] = field(default_factory=dict)  # robot -> live processes
    settle: float = 3.0
    """Fleet s after a robot is seen again (or after a late delivery) during which what
    the monitor knows of it may still be stale: replays are still coming."""
    max_hold: float = 30.0
    """A robot gone this long (fleet s) is judged by what the monitor knows of it."""
    gone: dict[str, float] = field(default_factory=dict)  # robot -> since when
    back: dict[str, float] = field(default_factory=dict)  # robot -> settled from then on
    held_until: float = float("-inf")  # a late delivery: everyone may be stale until then
    pending: dict[tuple[str, str], float] = field(default_factory=dict)
    """Held checks: ``(a, b) -> since``: a's executed motion from ``since`` against b's."""
    held_checks: int = 0

    def _alert(self, kind: str, t: float, robots: list[str], detail: str) -> Alert:
        a = Alert(kind=kind, t=t, robots=robots, detail=detail)  # type: ignore[arg-type]
        self.alerts.append(a)
        return a

    def default_deadline(self, issued: float) -> float:
        """Lemma-34 bound for a task issued at ``issued``."""
        return issued + self.robots * (self.longest_path_s + self.window)

    def on_trajectory(self, msg: TrajectoryMsg, t_recv: float) -> list[Alert]:
        """A committed trajectory: check it against everyone and its departure time."""
        out: list[Alert] = []
        new = Trajectory(msg.knots)
        self.trajectories += 1
        t = t_recv
        if t_recv - msg.t_commit > self.window:
            self.late_deliveries += 1
            t = msg.t_commit
        if t > msg.departure + 1e-6 and new.duration > 0:
            how = "received" if t == t_recv else "committed"
            out.append(self._alert(
                "window-violation", t, [msg.robot],
                f"trajectory {how} at {t:.3f} s, after its departure {msg.departure:.3f} s",
            ))  # fmt: skip
        if t != t_recv:  # a replay: any robot's replays may still be on their way
            self.held_until = max(self.held_until, t_recv + self.settle)
        old = self.executed.get(msg.robot)
        self.executed[msg.robot] = join(old, new) if old is not None else new
        self.radius[msg.robot] = msg.radius
        for other, tr in sorted(self.executed.items()):
            if other == msg.robot:
                continue
            if self.unsettled(other, t_recv):  # its newer commits may not be here yet
                key = (msg.robot, other)
                self.pending[key] = min(self.pending.get(key, new.start_time), new.start_time)
                self.held_checks += 1
                continue
            out += self._collision(msg.robot, other, new, tr)
        return out

    def _collision(self, a: str, b: str, ta: Trajectory, tb: Trajectory) -> list[Alert]:
        c = first_conflict(ta, tb, self.radius[a], self.radius[b])
        pair = tuple(sorted((a, b)))
        if c is None or pair in self.collided:
            return []
        self.collided.add(pair)  # type: ignore[arg-type]
        return [self._alert(
            "collision", c[0], list(pair),
            f"trajectories of {pair[0]} and {pair[1]} come {c[1]:.3f} m close at t={c[0]:.3f} s",
        )]  # fmt: skip

    def unsettled(self, robot: str, now: float) -> bool:
        """May the monitor's view of ``robot``'s trajectories be stale at ``now``? While
        it is gone (for at most :attr:`max_hold`), for :attr:`settle` after it is back,
        and for everyone for :attr:`settle` after a late (replayed) delivery."""
        since = self.gone.get(robot)
        return (
            now < self.held_until
            or (since is not None and now < since + self.max_hold)
            or now < self.back.get(robot, float("-inf"))
        )

    def on_robot_alive(self, robot: str, t: float) -> None:
        """Liveliness sees ``robot`` (again): after an outage its replays are coming."""
        if self.gone.pop(robot, None) is not None:
            self.back[robot] = t + self.settle

    def flush(self, now: float, force: bool = False) -> list[Alert]:
        """Judge the held checks whose robots have settled (``force``: all of them): a's
        executed motion since the held trajectory's start against b's, both as known now
        (newer commits were planned against the older ones, so nothing true is hidden
        and nothing stale is judged)."""
        out: list[Alert] = []
        for (a, b), since in sorted(self.pending.items()):
            if not force and (self.unsettled(a, now) or self.unsettled(b, now)):
                continue
            del self.pending[(a, b)]
            out += self._collision(a, b, _since(self.executed[a], since), self.executed[b])
        return out

    def on_missed(self, source: str, n: int, t: float) -> list[Alert]:
        """``n`` messages of ``source`` are lost for good (no longer in its cache)."""
        self.missed_samples += n
        return [self._alert("missed-samples", t, [], f"{n} message(s) on {source} are lost")]

    def on_progress(self, msg: Progress, force: bool = False) -> list[Alert]:
        """A body's executed motion: judge every span all bodies have reported."""
        body_r = max(0.0, self.radius.get(msg.robot, 0.0) - self.margin)
        hole = self.bodies.add(msg.robot, msg.knots, body_r)
        out = []
        if hole is not None:  # never a straight line across it, never silent either
            out.append(self._alert(
                "body-unknown", hole[0], [msg.robot],
                f"executed motion of {msg.robot} unknown {hole[0]:.3f}-{hole[1]:.3f} s "
                "(progress lost): not judged there",
            ))  # fmt: skip
        for a, b, t, d in self.bodies.check(force):
            out.append(self._alert(
                "body-collision", t, [a, b],
                f"executed motion of {a} and {b} comes {d:.3f} m close at t={t:.3f} s",
            ))  # fmt: skip
        return out

    def on_poses(self, msg: Poses) -> list[Alert]:
        """World poses: any two bodies overlapping right now?"""
        names = sorted(msg.poses)
        if len(names) < 2:
            return []
        p = np.asarray([msg.poses[n] for n in names], dtype=float)
        r = np.asarray([self.radius.get(n, 0.0) for n in names])
        d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
        lim = r[:, None] + r[None, :] - 1e-9
        out = []
        for i, j in zip(*np.nonzero(np.triu(d < lim, 1)), strict=True):
            pair = (names[int(i)], names[int(j)])
            if pair not in self.pose_collided:
                self.pose_collided.add(pair)
                out.append(
                    self._alert(
                        "pose-collision",
                        msg.t,
                        list(pair),
                        f"bodies overlap: distance {d[i, j]:.3f} m",
                    )
                )
        return out

    def on_event(self, ev: Event) -> list[Alert]:
        """Task events from the robots."""
        key = (ev.robot, ev.task_id or "")
        if ev.kind == "joined":
            self.joined.add(ev.robot)
            if self.all_joined_t is None and len(self.joined) >= self.robots:
                self.all_joined_t = ev.t
            return []
        if ev.kind == "accepted":
            dl = ev.deadline if ev.deadline is not None else self.default_deadline(ev.t)
            self.tasks[key] = MonitorTask(ev.robot, ev.task_id or "", ev.goal or "", ev.t, dl)
            return []
        if ev.kind == "delayed":
            self.delays += 1
            return []
        if ev.kind == "interlock":  # a body that is not where its robot's trajectory says
            return [self._alert("interlock", ev.t, [ev.robot], ev.reason or "")]
        if ev.kind == "rejected":
            self.tasks.pop(key, None)
            return [self._alert("rejected-task", ev.t, [ev.robot], ev.reason or "")]
        st = self.tasks.get(key)
        if st is None:
            return []
        if ev.kind == "queued" and ev.deadline is None:
            st.waiting = True
        elif ev.kind == "cancelled":
            self.tasks.pop(key, None)
        elif ev.kind == "planned":
            st.start, st.token_wait, st.plan_ms = ev.start, ev.token_wait, ev.plan_ms
            st.departure = ev.departure
            if st.waiting:
                st.waiting = False
                st.deadline = self.default_deadline(ev.t)
        elif ev.kind == "arrived":
            st.arrival = ev.t
            if ev.t > st.deadline + 1e-6 and not st.missed:
                st.missed = True
                return [
                    self._alert(
                        "missed-deadline",
                        ev.t,
                        [ev.robot],
                        f"task {st.task_id} arrived {ev.t - st.deadline:.1f} s late",
                    )
                ]
        return []

    def on_token_log(self, log: TokenLog) -> list[Alert]:
        """Grant/release announcements: holding intervals of one lineage (epoch and the
        robot that won its election) must not overlap.

        Intervals are compared by their shared-clock times, not by arrival order (the
        recipient's grant may reach the monitor before the sender's release). A token of a
        newer epoch (regenerated after a holder was lost) may overlap the lost holder's
        interval: that holder's grant is void, and the protocol never commits its plan.
        """
        if log.kind == "handover":
            if log.handover_ms is not None:
                self.handover_ms.append(log.handover_ms)
                self.handover_at.append(log.t)
        elif log.kind == "regenerated":
            self.regenerations += 1
        elif log.kind == "commit":
            if log.commit_ms is not None:
                self.commit_ms.append(log.commit_ms)
        elif log.kind == "grant":
            self.holds[log.robot] = ((log.epoch, log.origin), log.t)
        else:
            return self._close(log.robot, log.t)
        return []

    def on_forged(self, key: str, owner: str | None, claimed: str, t: float) -> list[Alert]:
        """A message on ``owner``'s key whose payload names ``claimed``: dropped, counted,
        and alerted once per key and claimed name."""
        self.forged += 1
        if (key, claimed) in self.forged_seen:
            return []
        self.forged_seen.add((key, claimed))
        who = sorted({x for x in (owner, claimed) if x})
        return [self._alert("forged-message", t, who, f"{key} carried {claimed!r}'s message")]

    def on_incarnation(self, robot: str, session: str, alive: bool, t: float) -> list[Alert]:
        """A process of ``robot`` (Zenoh session ``session``) appeared or vanished; two at
        once is a ``duplicate-robot`` alert."""
        live = self.sessions.setdefault(robot, set())
        if not alive:
            live.discard(session)
            return []
        live.add(session)
        if len(live) < 2:
            return []
        return [
            self._alert(
                "duplicate-robot", t, [robot], f"{len(live)} processes: {', '.join(sorted(live))}"
            )
        ]

    def on_robot_gone(self, robot: str, t: float) -> list[Alert]:
        """Liveliness lost ``robot``: whatever it held, it holds no more; what it commits
        meanwhile (on the other side of a cut) reaches the monitor later."""
        self.gone.setdefault(robot, t)
        self.back.pop(robot, None)
        return self._close(robot, t)

    def _close(self, robot: str, t: float) -> list[Alert]:
        held = self.holds.pop(robot, None)
        if held is None:
            return []
        epoch, since = held
        out: list[Alert] = []
        others = self.intervals + [(r, ep, s, float("inf")) for r, (ep, s) in self.holds.items()]
        for other, ep, s, e in others:
            if other == robot or ep != epoch:
                continue
            if max(since, s) < min(t, e) - self.overlap_tol:
                out.append(self._alert(
                    "token-overlap", max(since, s), [robot, other],
                    f"{robot} held the token (epoch {epoch[0]}) {since:.3f}-{t:.3f} s, {other} "
                    f"{s:.3f}-{e:.3f} s",
                ))  # fmt: skip
        self.intervals.append((robot, epoch, since, t))
        if len(self.intervals) > 200:
            del self.intervals[:100]
        return out

    def check_deadlines(self, now: float) -> list[Alert]:
        """Tasks not done by their deadline."""
        out = []
        for st in self.tasks.values():
            if st.arrival is None and now > st.deadline and not st.missed and not st.waiting:
                st.missed = True
                out.append(
                    self._alert(
                        "missed-deadline",
                        now,
                        [st.robot],
                        f"task {st.task_id} not done by its deadline",
                    )
                )
        return out

    def report(self, now: float) -> dict[str, Any]:
        """The final report: per-task rows, counts, handover figures, alerts."""
        self.check_deadlines(now)
        self.flush(now, force=True)
        rows = []
        for st in sorted(self.tasks.values(), key=lambda s: (s.issued, s.robot)):
            t0 = self.t0_of(st.start, st.goal) if (self.t0_of and st.start) else None
            window = travel = total = None
            if st.departure is not None:
                window = st.departure - st.issued
                if st.arrival is not None and t0 is not None:
                    travel, total = st.arrival - st.departure - t0, st.arrival - st.issued - t0
            rows.append({
                "robot": st.robot, "task_id": st.task_id, "start": st.start, "goal": st.goal,
                "issued": st.issued, "deadline": st.deadline, "token_wait": st.token_wait,
                "plan_ms": st.plan_ms, "departure": st.departure, "arrival": st.arrival,
                "t0": t0,
                "window": window,
                "travel_prolongation": travel,
                "total_prolongation": total,
                "missed_deadline": st.missed,
            })  # fmt: skip
        waits = [st.token_wait for st in self.tasks.values() if st.token_wait is not None]
        kinds = [a.kind for a in self.alerts]
        hand = sorted(self.handover_ms)
        j = self.all_joined_t
        run = sorted(
            ms for ms, t in zip(self.handover_ms, self.handover_at, strict=True)
            if j is not None and t >= j
        )  # fmt: skip
        return {
            "tasks_total": len(rows),
            "tasks_completed": sum(1 for r in rows if r["arrival"] is not None),
            "collisions": kinds.count("collision")
            + kinds.count("pose-collision")
            + kinds.count("body-collision"),
            "trajectory_collisions": kinds.count("collision"),
            "pose_collisions": kinds.count("pose-collision"),
            "body_collisions": kinds.count("body-collision"),
            "body_judged_until": self.bodies.checked,
            "body_unknown_s": sum(b - a for _, a, b in self.bodies.unknown),
            "delayed_events": self.delays,
            "missed_deadlines": kinds.count("missed-deadline"),
            "window_violations": kinds.count("window-violation"),
            "token_overlaps": kinds.count("token-overlap"),
            "token_regenerations": self.regenerations,
            "rejected_tasks": kinds.count("rejected-task"),
            "trajectories": self.trajectories,
            "late_deliveries": self.late_deliveries,
            "held_trajectory_checks": self.held_checks,
            "missed_samples": self.missed_samples,
            "handovers": len(hand),
            "token_handover_p50_ms": _pct(hand, 50),
            "token_handover_p99_ms": _pct(hand, 99),
            # the same after every robot joined (start-up: 50 processes importing at once)
            "handovers_after_join": len(run),
            "token_handover_after_join_p50_ms": _pct(run, 50),
            "token_handover_after_join_p99_ms": _pct(run, 99),
            "commits": len(self.commit_ms),
            "commit_p50_ms": _pct(sorted(self.commit_ms), 50),
            "commit_p99_ms": _pct(sorted(self.commit_ms), 99),
            "mean_token_wait_ms": statistics.fmean(waits) * 1000 if waits else None,
            "tasks": rows,
            "alerts": [a.model_dump() for a in self.alerts],
        }


def _since(tr: Trajectory, t: float) -> Trajectory:
    """``tr`` from ``t`` on (all of it if it starts later)."""
    if t <= tr.start_time:
        return tr
    later = [(float(a), float(x), float(y)) for a, (x, y) in zip(tr.t, tr.xy, strict=True)
             if a > t]  # fmt: skip
    return Trajectory([(t, *tr.position(t)), *later])


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None
