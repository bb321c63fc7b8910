"""The bridge's Zenoh side and its run loop (``cobra ros2 bridge``).

:class:`Bridge` connects to the fleet as the ``operator`` identity (it puts tasks; the
``viewer`` identity may not), feeds a :class:`ros2_bridge.scene.FleetScene` from the keys
the live view reads (world poses, committed trajectories, task events, progress) and
publishes the scene's markers ``rate`` times a second through a ROS side
(:class:`ros2_bridge.ros.RosSide`, or any object with its three methods, for tests).

A task from ROS 2 goes out as ``cobra task put`` sends it: a query with the task's JSON
on the robot's task key. Every event the robot then emits for that task (accepted,
queued, planned, departed, arrived, rejected, ...) is published on the events topic as
the robot's own :class:`fleet.messages.Event` JSON; what the bridge itself refuses (bad
JSON, a goal pose far from every endpoint, a robot that does not answer) is a
``rejected`` event with a one-line reason. Every handler runs on the asyncio loop.
"""

from __future__ import annotations

import asyncio
import faulthandler
import secrets
import signal
import statistics
import sys
import time
from typing import Any, Protocol

from fleet.acl import operator_name
from fleet.keys import Keys
from fleet.messages import Event, Task
from fleet.wire import to_json
from planner.environment import Environment
from ros2_bridge.config import BridgeConfig
from ros2_bridge.scene import FleetScene, MarkerSpec, parse_task

TERMINAL = ("arrived", "rejected", "cancelled")


class RosPort(Protocol):
    """What the bridge needs of its ROS 2 side."""

    def publish_markers(self, specs: list[MarkerSpec]) -> int:
        """Publish one marker array."""
        ...

    def publish_event(self, text: str) -> None:
        """Publish one task event (JSON)."""
        ...

    def watch_goals(self, robot: str) -> None:
        """Take goal poses for ``robot``."""
        ...


class Bridge:
    """Fleet state in, markers and task events out (see the module docstring)."""

    def __init__(self, cfg: BridgeConfig, bus: Any, env: Environment | None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.keys = Keys(cfg.fleet)
        self.scene = FleetScene(env)
        self.ros: RosPort | None = None
        self.mine: set[str] = set()
        self.sent = 0
        self.published = 0
        self.tick_s: list[float] = []
        """Wall seconds each marker array took to build and publish."""
        self._tasks: set[asyncio.Task[None]] = set()

    def attach(self) -> None:
        """Subscribe the fleet's feeds (events and trajectories with their history)."""
        self.bus.subscribe(self.keys.poses, self.scene.on_poses)
        self.bus.subscribe(self.keys.all_progress, self.scene.on_progress)
        self.bus.subscribe_reliable(self.keys.all_trajectories, self.scene.on_trajectory)
        self.bus.subscribe_reliable(self.keys.all_events, self.on_event)

    # ---------------------------------------------------------------- fleet → ROS
    def on_event(self, key: str, data: bytes) -> None:
        """A robot's event: the scene learns from it; ours go to ROS 2."""
        ev = self.scene.on_event(key, data)
        if ev is None or ev.task_id not in self.mine:
            return
        self._say(ev)
        if ev.kind in TERMINAL:
            self.mine.discard(ev.task_id)

    def tick(self) -> int:
        """Publish the markers once; take goal poses of robots seen for the first time."""
        assert self.ros is not None
        t0 = time.perf_counter()
        for robot in self.scene.robots:
            self.ros.watch_goals(robot)
        self.published += 1
        n = self.ros.publish_markers(self.scene.markers())
        self.tick_s.append(time.perf_counter() - t0)
        return n

    def _say(self, ev: Event) -> None:
        if self.ros is not None:
            self.ros.publish_event(to_json(ev).decode())

    def _refuse(self, robot: str, reason: str, task_id: str | None = None) -> None:
        t = self.scene.t if self.scene.t is not None else 0.0
        self._say(Event(robot=robot or "-", kind="rejected", t=t, task_id=task_id, reason=reason))

    # ---------------------------------------------------------------- ROS → fleet
    def on_ros_task(self, text: str) -> None:
        """A JSON task from the tasks topic."""
        try:
            robot, task = parse_task(text)
        except ValueError as exc:
            self._refuse("", f"bad task: {exc}")
            return
        self._send(robot, task)

    def on_ros_goal(self, robot: str, frame: str, x: float, y: float) -> None:
        """A goal pose from ``/<robot>/goal_pose``: the nearest endpoint becomes the goal."""
        if frame not in ("", self.cfg.frame):
            self._refuse(robot, f"goal pose in frame {frame!r}, not {self.cfg.frame!r}")
            return
        try:
            goal, dist = self.scene.snap(x, y)
        except ValueError as exc:
            self._refuse(robot, str(exc))
            return
        if dist > self.cfg.snap:
            far = f"goal ({x:.2f}, {y:.2f}) is {dist:.2f} m from the nearest endpoint {goal}"
            self._refuse(robot, f"{far} (more than --snap {self.cfg.snap:g})")
            return
        self._send(robot, Task(goal=goal))

    def _send(self, robot: str, task: Task) -> None:
        tid = task.task_id or f"{robot}-ros-{secrets.token_hex(3)}"
        task = task.model_copy(update={"task_id": tid})
        self.mine.add(tid)
        job = asyncio.get_running_loop().create_task(self._put(robot, task))
        self._tasks.add(job)
        job.add_done_callback(self._tasks.discard)

    async def _put(self, robot: str, task: Task) -> None:
        tid = task.task_id
        payload = task.model_dump_json(exclude_none=True).encode()
        replies = await self.bus.get(
            self.keys.task(robot, operator_name()), payload, timeout=self.cfg.timeout, first=True
        )
        self.sent += 1
        if not replies:
            self.mine.discard(tid or "")
            self._refuse(robot, f"{robot} did not answer within {self.cfg.timeout:g} s", tid)
        # accepted or not, the robot's own events (accepted / rejected) say so


async def serve(cfg: BridgeConfig, env: Environment | None, stop: asyncio.Event) -> Bridge:
    """Run the bridge until ``stop`` is set; returns it (with its counters)."""
    from fleet.bus import ROUTER, client_config, open_bus
    from ros2_bridge.ros import RosSide

    bus = await open_bus(client_config(operator_name(), cfg.connect or [ROUTER]))
    bridge = Bridge(cfg, bus, env)
    loop = asyncio.get_running_loop()

    def post(fn: Any, *args: Any) -> None:
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:
            pass  # the loop closed while ROS 2 still delivered

    ros = RosSide(
        cfg.frame, cfg.markers_topic, cfg.tasks_topic, cfg.events_topic,
        on_task=lambda text: post(bridge.on_ros_task, text),
        on_goal=lambda *a: post(bridge.on_ros_goal, *a),
        domain_id=cfg.domain_id,
    )  # fmt: skip
    bridge.ros = ros
    bridge.attach()
    period = 1.0 / cfg.rate
    try:
        while not stop.is_set():
            bridge.tick()
            try:
                await asyncio.wait_for(stop.wait(), timeout=period)
            except TimeoutError:
                pass
    finally:
        ros.close()
        bus.close()
    return bridge


def run(cfg: BridgeConfig, env: Environment | None) -> int:
    """``cobra ros2 bridge``: serve until SIGINT/SIGTERM."""

    faulthandler.register(signal.SIGUSR1, all_threads=True)  # kill -USR1: where it waits

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        print(f"ros2 bridge: fleet {cfg.fleet} -> {cfg.markers_topic}, tasks on "
              f"{cfg.tasks_topic}, events on {cfg.events_topic}", flush=True)  # fmt: skip
        b = await serve(cfg, env, stop)
        ms = sorted(1000.0 * s for s in b.tick_s) or [0.0]
        print(f"ros2 bridge: {b.published} marker arrays (median {statistics.median(ms):.1f} "
              f"ms, max {ms[-1]:.1f} ms each), {b.sent} tasks sent, {b.scene.bad} bad "
              f"payloads", file=sys.stderr)  # fmt: skip
        return 0

    return asyncio.run(main())
