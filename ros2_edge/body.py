"""A robot's body over ROS 2 (``python -m agents --body ros2``): the agent's side.

With ROS 2 bodies there is no world process: each robot executes its own plan by
precedence, from what its body reports. :class:`Ros2Body` runs in the agent's process and
loop, beside the robot:

* from Zenoh it takes every committed trajectory (reliable, as the world did) and every
  other body's ``Progress``; they go into the robot's :class:`execution.tracking.BodyTracker`;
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
import sys
import time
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


@dataclass
class Latency:
    """Milliseconds from a pose to what follows from it (kept for the agent's log)."""

    ros_ms: list[float] = field(default_factory=list)
    """A pose's stamp → its arrival here (the body's ROS leg, same-host clocks)."""
    allowed_ms: list[float] = field(default_factory=list)
    """Another body's pose (its arrival at its robot) → this robot's allowed part grew."""
    lag_ms: list[float] = field(default_factory=list)
    """How much later than asked the agent's loop woke the periodic check (its queue)."""

    def summary(self) -> str:
        """One line: count, p50 and p95 of each."""

        def q(xs: list[float]) -> str:
            if not xs:
                return "n=0"
            s = sorted(xs)
            return (f"n={len(s)} p50={s[len(s) // 2]:.1f} ms "
                    f"p95={s[min(len(s) - 1, int(0.95 * len(s)))]:.1f} ms")  # fmt: skip

        return (f"pose->here {q(self.ros_ms)}; progress->allowed {q(self.allowed_ms)}; "
                f"loop lag {q(self.lag_ms)}")  # fmt: skip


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
        self._next_progress = 0.0
        self._since = clock.now()
        self._bad_frame = False
        self._waiting: list[str] = []
        self._latest: dict[str, tuple[float, list[Any]]] = {}
        self.paused = False
        """Its robot is paused (issue 29): the allowed part ends with the piece it drives."""

    # ------------------------------------------------------------ wiring
    def start(self) -> None:
        """Subscribe on Zenoh and ROS 2; start the periodic checks (on the running loop)."""
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path

        self._loop = asyncio.get_running_loop()
        r = self.s.robot
        self._ros = ros.Spinner(f"cobra_{r}", namespace=r)
        self._path_pub = self._ros.publisher(Path, "cobra/path", ros.latched())
        self._allowed_pub = self._ros.publisher(Path, "cobra/allowed", ros.latched())
        if self.s.pose_source == "odom":
            self._ros.subscribe(Odometry, "odom", ros.sensor(), self._on_ros_pose)
        else:
            self._ros.subscribe(PoseStamped, "pose", ros.sensor(), self._on_ros_pose)
        self.bus.subscribe_reliable(self.keys.all_trajectories, self._on_trajectory)
        self.bus.subscribe(self.keys.all_progress, self._on_progress)
        # its progress on an advanced publisher, as the world's: a router restart loses none
        self._progress_put = self.bus.publisher(self.keys.progress(r))
        self._task = asyncio.ensure_future(self._checks())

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
        if self.tracker.pose(now, x, y):
            self._publish_progress(now)
        self._refresh(now)

    def _on_trajectory(self, key: str, data: bytes) -> None:
        try:
            msg = unpack(data, TrajectoryMsg)
            if msg.robot != robot_of(key):
                raise ValueError("robot and key differ")
            traj = Trajectory(msg.knots)
        except (WireError, ValueError) as exc:
            print(f"body: ignored trajectory on {key}: {exc}"[:200], file=sys.stderr)
            return
        last = self._latest.get(msg.robot)
        if last is not None and (msg.knots == last[1] or traj.start_time < last[0] - 1e-9):
            return  # a copy, or older than what we have (a cache's history): no news
        self._latest[msg.robot] = (traj.start_time, msg.knots)
        self.tracker.commit(msg.robot, traj)
        now = self.clock.now()
        if msg.robot == self.s.robot:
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

    # ------------------------------------------------------------ outputs
    def _refresh(self, now: float) -> bool:
        """Publish the allowed part if it changed and raise or clear a hold; True if the
        allowed part grew."""
        hold = self.tracker.hold(now) if self.s.robot in self.tracker.graph.seq else None
        if self.tracker.last_pose is None and now - self._since < START_GRACE:
            hold = None  # still discovering the body: no alert yet (it stays put anyway)
        if hold is None and self.paused:
            hold = "paused by its robot"
        if (hold is None) != (self.held is None):
            kind: Literal["delayed", "resumed"] = "delayed" if hold is not None else "resumed"
            ev = Event(robot=self.s.robot, kind=kind, t=now, reason=hold or self.held,
                       late_s=self.tracker.late(now))  # fmt: skip
            self.bus.put(self.keys.events(self.s.robot), to_json(ev))
            print(f"body {self.s.robot} {now:.3f}: {kind}: {hold or self.held}", file=sys.stderr)
        self.held = hold
        allowed = self._paused_part(self.tracker.allowed(now))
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


__all__ = ["BodySettings", "Latency", "Ros2Body"]
