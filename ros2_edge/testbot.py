"""The ROS 2 test robot: a simulated differential drive that follows ``cobra/allowed``.

    python -m ros2_edge.testbot --robot r3 --x 4.0 --y 2.5 [--v-max 0.5 --a-max 0.75]
        [--noise 0.02] [--rate-hz 20] [--publish pose|odom] [--clock-offset 0]

An rclpy node in namespace ``/<robot>``: it subscribes to ``/<robot>/cobra/allowed``
(``nav_msgs/Path``, latched), drives its body (:mod:`ros2_edge.drive`: speed and
acceleration limits, pure-pursuit tracking, never ahead of the path's stamps) and publishes
where its localisation says it is, with noise, as ``geometry_msgs/PoseStamped`` on
``/<robot>/pose`` (or ``nav_msgs/Odometry`` on ``/<robot>/odom``) in frame ``map``. It
reads the stamps on its own clock (``--clock-offset`` s from this host's). This is the
worked example of docs/ROS2.md: a real robot replaces the simulated body (or the node
forwards the allowed path to its controller).
"""

from __future__ import annotations

import math
import random
import signal
import sys
import threading
import time
from typing import Any

from pydantic import BaseModel, Field

from fleet.cli import config_or_exit
from fleet.keys import check_name
from ros2_edge import ros
from ros2_edge.drive import DiffDrive, Limits, Tracker, noisy


class TestbotConfig(BaseModel):
    """The test robot's settings (defaults: Open-RMF's tinyRobot, 2 cm localisation noise)."""

    robot: str = Field(description="robot name: its ROS namespace /<robot>")
    x: float = Field(default=0.0, description="start position x (m, frame map)")
    y: float = Field(default=0.0, description="start position y (m, frame map)")
    theta: float = Field(default=0.0, description="start heading (rad)")
    v_max: float = Field(default=0.5, gt=0, description="top speed (m/s)")
    a_max: float = Field(default=0.75, gt=0, description="acceleration limit (m/s²)")
    w_max: float = Field(default=0.6, gt=0, description="top turn rate (rad/s)")
    aw_max: float = Field(default=2.0, gt=0, description="angular acceleration limit (rad/s²)")
    noise: float = Field(default=0.02, ge=0, description="localisation noise σ (m)")
    rate_hz: float = Field(default=20.0, ge=1, le=100, description="pose publications per second")
    control_hz: float = Field(default=50.0, ge=5, le=500, description="control steps per second")
    publish: str = Field(default="pose", pattern="^(pose|odom)$", description="pose or odom")
    clock_offset: float = Field(default=0.0, description="this robot's clock minus the host's (s)")
    seed: int = Field(default=0, description="noise seed")


READY = "testbot: ready"
"""Printed (stderr) once the node publishes."""


class Testbot:
    """The node's logic, stepped by :meth:`step` (the driver owns the clock)."""

    def __init__(self, cfg: TestbotConfig) -> None:
        self.cfg = cfg
        lim = Limits(cfg.v_max, cfg.a_max, cfg.w_max, cfg.aw_max)
        self.body = DiffDrive(cfg.x, cfg.y, cfg.theta, lim)
        self.tracker = Tracker()
        self.rng = random.Random(cfg.seed)
        self.lock = threading.Lock()

    def on_allowed(self, knots: list[tuple[float, float, float]]) -> None:
        """A new allowed path (Unix stamps)."""
        with self.lock:
            if knots:
                self.tracker.follow(knots, self.body.x, self.body.y)

    def step(self, t: float, dt: float) -> None:
        """Drive ``dt`` s at host time ``t``."""
        with self.lock:
            v, w = self.tracker.command(self.body, t + self.cfg.clock_offset)
            self.body.step(v, w, dt)

    def fix(self) -> tuple[float, float, float]:
        """Where the localisation says the body is: (x, y, heading)."""
        with self.lock:
            b = self.body
            x, y = noisy(b.x, b.y, self.cfg.noise, self.rng)
            return x, y, b.theta


def run(cfg: TestbotConfig) -> None:
    """Run the node until SIGTERM/SIGINT."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path

    bot = Testbot(cfg)
    spin = ros.Spinner(f"testbot_{cfg.robot}", namespace=cfg.robot)
    spin.subscribe(Path, "cobra/allowed", ros.latched(), lambda m: bot.on_allowed(ros.knots_of(m)))
    if cfg.publish == "odom":
        pub = spin.publisher(Odometry, "odom", 10)
    else:
        pub = spin.publisher(PoseStamped, "pose", 10)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(READY, file=sys.stderr, flush=True)
    dt = 1.0 / cfg.control_hz
    pose_every = 1.0 / cfg.rate_hz
    nxt = last = next_pose = time.monotonic()
    try:
        while not stop.is_set():
            now, mono = time.time(), time.monotonic()
            elapsed = min(0.5, mono - last)  # the time that passed, however late we run
            last = mono
            steps = max(1, math.ceil(elapsed / dt - 1e-9))
            for k in range(steps):
                bot.step(now - elapsed + (k + 1) * elapsed / steps, elapsed / steps)
            if mono >= next_pose:
                next_pose = max(next_pose + pose_every, mono)
                x, y, yaw = bot.fix()
                msg: Any = ros.pose_stamped(now + cfg.clock_offset, x, y, yaw)
                if cfg.publish == "odom":
                    odom = Odometry()
                    odom.header = msg.header
                    odom.child_frame_id = f"{cfg.robot}/base_link"
                    odom.pose.pose = msg.pose
                    odom.twist.twist.linear.x = bot.body.v
                    odom.twist.twist.angular.z = bot.body.w
                    msg = odom
                pub.publish(msg)
            nxt = max(nxt + dt, time.monotonic())
            stop.wait(max(0.0, nxt - time.monotonic()))
    finally:
        spin.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m ros2_edge.testbot``: one test robot."""
    cfg = config_or_exit(TestbotConfig, "ros2_edge.testbot", __doc__, argv)
    if cfg is None:
        return 2
    try:
        check_name("robot", cfg.robot)
        if not all(math.isfinite(v) for v in (cfg.x, cfg.y, cfg.theta, cfg.clock_offset)):
            raise ValueError("positions, heading and clock offset must be finite")
    except ValueError as exc:
        print(f"ros2_edge.testbot: error: {exc}", file=sys.stderr)
        return 2
    why = ros.missing()
    if why is not None:
        print(f"ros2_edge.testbot: error: {why}", file=sys.stderr)
        return 2
    run(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
