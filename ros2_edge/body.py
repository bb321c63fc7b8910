"""A robot's body over ROS 2 (``python -m agents --body ros2``): the agent's side.

With ROS 2 bodies there is no world process: each robot executes its own plan by
precedence, from what its body reports. :class:`Ros2Body` runs in the agent's process and
loop, beside the robot:

* from Zenoh it takes every other robot's committed trajectory (reliable, as the world
  did) and every other body's ``Progress``; from its agent, in this process and before the
  agent publishes it, each own committed trajectory (:meth:`Ros2Body.own_commit`; the
  router's copy is dropped); they go into the robot's
  :class:`execution.tracking.BodyTracker`. A new own trajectory that starts no later
  than the occurrence the body is already in is refused and the body held
  (:func:`past_cut`);
* from ROS 2 it reads where the body is: ``geometry_msgs/PoseStamped`` on ``/<robot>/pose``
  (or ``nav_msgs/Odometry`` on ``/<robot>/odom``, ``--ros-pose odom``), timed by its
  arrival on the fleet clock (a body's own clock may be off);
* to ROS 2 it publishes the committed trajectory (``nav_msgs/Path``, a stamp per pose, on
  ``/<robot>/cobra/path``) and the part the body may drive now (``/<robot>/cobra/allowed``,
  up to the next point where it must wait for another robot), both latched;
* to Zenoh it publishes its body's ``Progress`` (the occurrences left, whom it waits for,
  how late it is, the measured poses as the executed motion the monitor judges): at once
  when the body leaves an occurrence, else ``progress_hz`` times a second; and a
  ``delayed`` event when the body is held (silent, or off its path), ``resumed`` after.

The agent reads its own body's progress like any other (``use_progress``): a task is done
when the body is at its goal.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from execution.tracking import BodyTracker, TrackingConfig
from fleet.bus import Bus
from fleet.clock import SharedClock
from fleet.keys import Keys, robot_of
from fleet.messages import Event, Progress, TrajectoryMsg
from fleet.wire import WireError, pack, to_json, unpack
from planner.trajectory import Trajectory
from ros2_edge import ros

CUT_TOL = 1e-9
"""How much earlier than a new trajectory's start an occurrence that is kept must start
(the tolerance of :meth:`execution.precedence.PrecedenceGraph.commit`)."""

START_GRACE = 10.0
"""Seconds after start in which a body not heard of yet raises no alert (DDS discovery)."""


@dataclass(frozen=True)
class BodySettings:
    """What :class:`Ros2Body` needs of the agent's configuration."""

    robot: str
    radius: float
    delta: float
    tracking: TrackingConfig
    pose_source: str = "pose"
    progress_hz: float = 2.0
    check_hz: float = 10.0


LATENCY_SAMPLES = 20_000
"""Samples :class:`Latency` keeps of each kind, the latest (at 20 poses a second, the last
16 minutes): a robot runs for days, and unbounded lists grew by ~3.5 MB an hour."""


def _samples() -> deque[float]:
    return deque(maxlen=LATENCY_SAMPLES)


@dataclass
class Latency:
    """Milliseconds from a pose to what follows from it (kept for the agent's log; the
    latest :data:`LATENCY_SAMPLES` of each)."""

    ros_ms: deque[float] = field(default_factory=_samples)
    """A pose's stamp → its arrival here (the body's ROS leg, same-host clocks)."""
    allowed_ms: deque[float] = field(default_factory=_samples)
    """Another body's pose (its arrival at its robot) → this robot's allowed part grew."""
    lag_ms: deque[float] = field(default_factory=_samples)
    """How much later than asked the agent's loop woke the periodic check (its queue)."""

    def summary(self) -> str:
        """One line: count, p50 and p95 of each."""

        def q(xs: deque[float]) -> str:
            if not xs:
                return "n=0"
            s = sorted(xs)
            return (f"n={len(s)} p50={s[len(s) // 2]:.1f} ms "
                    f"p95={s[min(len(s) - 1, int(0.95 * len(s)))]:.1f} ms")  # fmt: skip

        return (f"pose->here {q(self.ros_ms)}; progress->allowed {q(self.allowed_ms)}; "
                f"loop lag {q(self.lag_ms)}")  # fmt: skip


def past_cut(tracker: BodyTracker, traj: Trajectory) -> str | None:
    """Why the own body must not take ``traj`` (None: it may): it is already in an
    occurrence planned to start at or after ``traj``'s start, so its graph would keep that
    occurrence where another robot's graph, knowing less of its progress, replaces it
    (:meth:`execution.precedence.PrecedenceGraph.commit`), and the occurrence indices in
    progress messages would mean different things. A trajectory planned from rest never
    does that (docs/PROTOCOL.md, "Real bodies"); this is the check, not a hope."""
    g, r = tracker.graph, tracker.robot
    if r not in g.seq or g.cur[r] == 0:
        return None  # every graph has it at its first occurrence: all cut it alike
    o = g.seq[r][g.cur[r]]
    if o.t0 < traj.start_time - CUT_TOL:
        return None
    return (f"body past the start of its new trajectory ({traj.start_time:.3f} s; it is "
            f"in an occurrence planned from {o.t0:.3f} s): held where it is for good, "
            f"needs the operator")  # fmt: skip


class Ros2Body:
    """The ROS 2 body of one robot (see the module docstring)."""

    def __init__(self, settings: BodySettings, bus: Bus, clock: SharedClock, keys: Keys) -> None:
        if abs(clock.speed - 1.0) > 1e-9:
            raise ValueError("a ROS 2 body runs in real time: --speed 1")
        self.s, self.bus, self.clock, self.keys = settings, bus, clock, keys
        self.tracker = BodyTracker(
            settings.robot, settings.radius, settings.delta, settings.tracking
        )
        self.latency = Latency()
        self.held: str | None = None
        self._allowed: list[tuple[float, float, float]] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Future[None] | None = None
        self._ros: ros.Spinner | None = None
        self._path_pub: Any = None
        self._allowed_pub: Any = None
        self._progress_put: Callable[[bytes], None] = lambda data: None
        self._next_progress = 0.0
        self._since = clock.now()
        self._bad_frame = False
        self._waiting: list[str] = []
        self._latest: dict[str, tuple[float, list[Any]]] = {}
        self.paused = False
        """Its robot is paused (issue 29): the allowed part ends with the piece it drives."""
        self._own_in_process = False
        self.refused: str | None = None
        """Why the body is held for good (:func:`past_cut`): it stands in an occurrence
        planned at or after the start of a new own trajectory, so its graph would cut the
        old one otherwise than the others'. Its progress stays where it was."""

    # ------------------------------------------------------------ wiring
    def start(self) -> None:
        """Subscribe on Zenoh and ROS 2; start the periodic checks (on the running loop)."""
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path

        self._loop = asyncio.get_running_loop()
        r = self.s.robot
        self._ros = ros.Spinner(f"cobra_{r}", namespace=r)
        path = self._ros.publisher(Path, "cobra/path", ros.latched())
        allowed = self._ros.publisher(Path, "cobra/allowed", ros.latched())
        if self.s.pose_source == "odom":
            self._ros.subscribe(Odometry, "odom", ros.sensor(), self._on_ros_pose)
        else:
            self._ros.subscribe(PoseStamped, "pose", ros.sensor(), self._on_ros_pose)
        # its progress on an advanced publisher, as the world's: a router restart loses none
        self.attach(path, allowed, self.bus.publisher(self.keys.progress(r)))
        self.bus.subscribe_reliable(self.keys.all_trajectories, self._on_trajectory)
        self.bus.subscribe(self.keys.all_progress, self._on_progress)
        self._task = asyncio.ensure_future(self._checks())

    def attach(self, path: Any, allowed: Any, progress: Callable[[bytes], None]) -> None:
        """Where the outputs go: the ROS 2 publishers of the path and the allowed part
        (anything with ``publish(nav_msgs/Path)``) and the Zenoh progress put
        (:meth:`start` attaches the real ones; a test, recorders)."""
        self._path_pub, self._allowed_pub, self._progress_put = path, allowed, progress

    def close(self) -> None:
        """Stop; the latency summary goes to the log."""
        if self._task is not None:
            self._task.cancel()
        if self._ros is not None:
            self._ros.close()
        print(f"body {self.s.robot}: {self.latency.summary()}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------ inputs
    def _on_ros_pose(self, msg: Any) -> None:
        """On the ROS thread: hand the pose to the loop."""
        pose = msg.pose.pose if hasattr(msg, "child_frame_id") else msg.pose
        sent = ros.seconds(msg.header.stamp)
        x, y = float(pose.position.x), float(pose.position.y)
        if msg.header.frame_id not in ("", ros.FRAME, "odom"):
            if not self._bad_frame:  # said once: the body stays silent to us (held)
                self._bad_frame = True
                print(f"body {self.s.robot}: ignored poses in frame {msg.header.frame_id!r}, "
                      f"not {ros.FRAME!r}", file=sys.stderr)  # fmt: skip
            return
        if self._loop is None:
            return
        self._loop.call_soon_threadsafe(self._on_pose, x, y, sent, self._wall())

    def _on_pose(self, x: float, y: float, sent: float, got: float) -> None:
        if sent > 0:
            self.latency.ros_ms.append((got - sent) * 1000.0)
        now = self.clock.now()
        if self.refused is not None:  # held for good: measured (for the monitor), not read
            self.tracker.knots.append((now, x, y))
            self.tracker.last_pose = (now, x, y)
        elif self.tracker.pose(now, x, y):
            self._publish_progress(now)
        self._refresh(now)

    def _on_trajectory(self, key: str, data: bytes) -> None:
        """A committed trajectory from Zenoh: another robot's, or (only until the agent
        hands over its first, :meth:`own_commit`) an own one this process did not make."""
        try:
            msg = unpack(data, TrajectoryMsg)
            if msg.robot != robot_of(key):
                raise ValueError("robot and key differ")
            traj = Trajectory(msg.knots)
        except (WireError, ValueError) as exc:
            print(f"body: ignored trajectory on {key}: {exc}"[:200], file=sys.stderr)
            return
        if msg.robot == self.s.robot and self._own_in_process:
            return  # every own commit came in process, in order: this is a copy or older
        self._take(msg, traj)

    def own_commit(self, msg: TrajectoryMsg) -> None:
        """The own robot committed ``msg``: called by the agent in this process, at once,
        before the commit is published, so the own graph holds it (waiting for its
        acknowledgements) before any other robot can; the router's copy is then dropped
        (:meth:`_on_trajectory`). Why this makes every graph cut the old trajectory alike:
        docs/PROTOCOL.md, "Real bodies"."""
        if msg.robot != self.s.robot:
            raise ValueError(f"own_commit: {msg.robot!r} is not {self.s.robot!r}")
        self._own_in_process = True
        self._take(msg, Trajectory(msg.knots))

    def _take(self, msg: TrajectoryMsg, traj: Trajectory) -> None:
        last = self._latest.get(msg.robot)
        if last is not None and (msg.knots == last[1] or traj.start_time < last[0] - 1e-9):
            return  # a copy, or older than what we have (a cache's history): no news
        self._latest[msg.robot] = (traj.start_time, msg.knots)
        now = self.clock.now()
        own = msg.robot == self.s.robot
        if own and self.refused is None:
            self.refused = past_cut(self.tracker, traj)
            if self.refused is not None:  # said at once, even if held already (silent)
                print(f"body {self.s.robot} {now:.3f}: {self.refused}", file=sys.stderr)
                self.held = None
        if own and self.refused is not None:
            self._refresh(now)  # held where it is, for good: the graph stays as it was
            return
        self.tracker.commit(msg.robot, traj)
        if own:
            self._path_pub.publish(ros.path_msg(self._unix(msg.knots), self._wall()))
        else:  # acknowledge it at once: its robot adds it to its own graph only then
            self._publish_progress(now)
        self._refresh(now)

    def _on_progress(self, key: str, data: bytes) -> None:
        try:
            msg = unpack(data, Progress)
        except WireError:
            return
        if msg.robot != robot_of(key) or msg.robot == self.s.robot:
            return
        ack = msg.seen.get(self.s.robot)
        if not self.tracker.reported(msg.robot, msg.left, ack, msg.yields):
            return  # nothing new (most messages: more measured poses only)
        now = self.clock.now()
        if self._refresh(now):
            self.latency.allowed_ms.append((now - msg.t) * 1000.0)

    async def _checks(self) -> None:
        """Holds and periodic progress, ``check_hz`` times a second."""
        period = 1.0 / self.s.check_hz
        while True:
            now = self.clock.now()
            if self.tracker.consider_yields(now):  # switchable order (tracking: yields)
                self._publish_progress(now)
            self._refresh(now)
            if now >= self._next_progress:
                self._publish_progress(now)
            t0 = time.monotonic()
            await asyncio.sleep(period)
            self.latency.lag_ms.append((time.monotonic() - t0 - period) * 1000.0)

    def pause(self, hold: bool) -> None:
        """Its robot says hold (paused) or go on: while held, the body may drive to the
        end of the occurrence it is in, no further (its next safe point)."""
        self.paused = hold
        self._refresh(self.clock.now())

    def _paused_part(self, allowed: list[Any]) -> list[Any]:
        """``allowed`` cut at the end of the occurrence the body is in."""
        g, r = self.tracker.graph, self.s.robot
        if not self.paused or r not in g.seq or not allowed:
            return allowed
        end = g.seq[r][g.cur[r]].t1
        return [k for k in allowed if k[0] <= end + 1e-9] or allowed[:1]

    def _here(self) -> list[Any]:
        """The knots of the occurrence the own body is in (all it may drive when held)."""
        g, r = self.tracker.graph, self.s.robot
        if r not in g.seq:
            return []
        o = g.seq[r][g.cur[r]]
        return [(t, x, y) for t, (x, y) in ((o.t0, o.a), (o.t1, o.b)) if math.isfinite(t)]

    # ------------------------------------------------------------ outputs
    def _refresh(self, now: float) -> bool:
        """Publish the allowed part if it changed and raise or clear a hold; True if the
        allowed part grew."""
        hold = self.tracker.hold(now) if self.s.robot in self.tracker.graph.seq else None
        if self.tracker.last_pose is None and now - self._since < START_GRACE:
            hold = None  # still discovering the body: no alert yet (it stays put anyway)
        if hold is None and self.paused:
            hold = "paused by its robot"
        if self.refused is not None:
            hold = self.refused
        if (hold is None) != (self.held is None):
            kind: Literal["delayed", "resumed"] = "delayed" if hold is not None else "resumed"
            ev = Event(robot=self.s.robot, kind=kind, t=now, reason=hold or self.held,
                       late_s=self.tracker.late(now))  # fmt: skip
            self.bus.put(self.keys.events(self.s.robot), to_json(ev))
            print(f"body {self.s.robot} {now:.3f}: {kind}: {hold or self.held}", file=sys.stderr)
        self.held = hold
        allowed = self._paused_part(self.tracker.allowed(now))
        if self.refused is not None:
            allowed = self._here()
        old = self._allowed
        if not allowed or (old is not None and allowed[-1] == old[-1]):
            return False  # the same end: the path published still holds
        grew = old is not None and allowed[-1][0] > old[-1][0] and old[-1] in allowed
        self._allowed = allowed
        self._allowed_pub.publish(ros.path_msg(self._unix(allowed), self._wall()))
        return grew

    def _publish_progress(self, now: float) -> None:
        self._next_progress = now + 1.0 / self.s.progress_hz
        t = self.tracker
        if self.s.robot not in t.graph.seq:
            t.take_knots()  # not joined yet: the monitor knows no body before its start
            if t.seen:  # but the others need its acknowledgements (execution/tracking.py)
                self._progress_put(pack(Progress(robot=self.s.robot, t=now, left=-1,
                                                 seen=dict(t.seen))))  # fmt: skip
            return
        waiting = t.waiting_for(now)
        if waiting != self._waiting:
            self._waiting = waiting
            who = ", ".join(waiting) or "nobody"
            print(f"body {self.s.robot} {now:.3f}: left {t.left()}, waits for {who}",
                  file=sys.stderr)  # fmt: skip
        msg = Progress(
            robot=self.s.robot, t=now, left=t.left(), waiting_for=waiting,
            late_s=t.late(now), stopped=self.held is not None, knots=t.take_knots(),
            seen=dict(t.seen), yields=t.yields_out(),
        )  # fmt: skip
        self._progress_put(pack(msg))

    def _wall(self) -> float:
        """Unix time on this robot's own clock (its computer's: ``--clock-offset``)."""
        return self.clock.epoch + self.clock.now()

    def _unix(self, knots: Any) -> list[tuple[float, float, float]]:
        """Fleet-time knots as Unix-time knots (ROS stamps)."""
        e = self.clock.epoch
        return [(e + float(k[0]), float(k[1]), float(k[2])) for k in knots]


__all__ = ["BodySettings", "Latency", "Ros2Body", "past_cut"]
