"""What the bridge knows of the fleet and the markers it draws (pure: no rclpy, no Zenoh).

:class:`FleetScene` is fed the fleet's Zenoh payloads (world poses, committed
trajectories, task events, body progress; handlers ``(key, payload)``) and gives
:class:`MarkerSpec` records, one per RViz marker, in the bridge's frame:

* ``roadmap``: the roadmap edges (one line list) and the endpoints (one point list);
* ``robots``: a cylinder of the body's radius per robot, at its reported pose (or, with no
  world poses, where its committed trajectory says it is, or the endpoint its ``joined``
  event names), and its name above it;
* ``paths``: the rest of each robot's committed trajectory (a line strip);
* ``goals``: each robot's goal, flat on the floor (a task's goal from its ``accepted``
  event, the committed trajectory's end once planned, until it arrives).

:func:`parse_task` reads a JSON task from ROS 2 (``{"robot": "r3", "goal": "E17", ...}``,
the fields of :class:`fleet.messages.Task` plus the robot), :meth:`FleetScene.snap` the
endpoint nearest a goal pose. Bad payloads are counted in ``bad`` and ignored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fleet.keys import check_name
from fleet.messages import Event, Poses, Progress, Task, TrajectoryMsg
from fleet.wire import WireError, from_json, unpack
from planner.environment import RADIUS, Environment
from planner.trajectory import Trajectory
from viz.timeline import PALETTE, robot_order

Kind = Literal["line_list", "line_strip", "cylinder", "points", "text"]
RGBA = tuple[float, float, float, float]
ROADMAP: RGBA = (0.6, 0.6, 0.6, 0.8)
ENDPOINT: RGBA = (0.2, 0.2, 0.2, 1.0)
LABEL: RGBA = (0.0, 0.0, 0.0, 1.0)
HEIGHT = 0.4
"""Height (m) of a robot's cylinder."""


@dataclass(frozen=True)
class MarkerSpec:
    """One RViz marker: its namespace, id, kind, points or pose, size, colour, text."""

    ns: str
    id: int
    kind: Kind
    points: tuple[tuple[float, float], ...] = ()
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color: RGBA = (1.0, 1.0, 1.0, 1.0)
    text: str = ""


def rgba(hex_color: str, alpha: float = 1.0) -> RGBA:
    """``#rrggbb`` as RGBA floats in [0, 1]."""
    h = hex_color.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4))
    return (r, g, b, alpha)


def parse_task(text: str) -> tuple[str, Task]:
    """A ROS 2 JSON task: the robot and its :class:`Task`; ValueError with one line."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"malformed JSON ({exc.msg})") from None
    if not isinstance(d, dict):
        raise ValueError('a task is a JSON object {"robot": ..., "goal": ...}')
    robot = d.pop("robot", None)
    if not isinstance(robot, str):
        raise ValueError('a task needs "robot": the name of the robot to send')
    check_name("robot", robot)
    try:
        return robot, from_json(json.dumps(d).encode(), Task)
    except WireError as exc:
        raise ValueError(str(exc)) from None


class FleetScene:
    """The fleet as the bridge draws it (see the module docstring)."""

    def __init__(self, env: Environment | None = None) -> None:
        self.env = env
        self.t: float | None = None
        self.poses: dict[str, tuple[float, float]] = {}
        self.trajs: dict[str, Trajectory] = {}
        self.radii: dict[str, float] = {}
        self.goals: dict[str, tuple[float, float]] = {}
        self.parked: dict[str, tuple[float, float]] = {}
        self.ids: dict[str, int] = {}
        self.bad = 0
        self._roadmap = self._roadmap_markers()

    # ------------------------------------------------------------------ feeds
    @property
    def robots(self) -> list[str]:
        """Every robot seen so far, in natural order."""
        return robot_order(self.ids)

    def _seen(self, robot: str, t: float | None = None) -> None:
        self.ids.setdefault(robot, len(self.ids))
        if t is not None and (self.t is None or t > self.t):
            self.t = t

    def on_poses(self, key: str, data: bytes) -> None:
        """World poses (msgpack :class:`Poses`)."""
        try:
            msg = unpack(data, Poses)
        except WireError:
            self.bad += 1
            return
        self.poses = {r: (float(p[0]), float(p[1])) for r, p in msg.poses.items()}
        for r in self.poses:
            self._seen(r, msg.t)

    def on_trajectory(self, key: str, data: bytes) -> None:
        """A committed trajectory (msgpack :class:`TrajectoryMsg`)."""
        try:
            msg = unpack(data, TrajectoryMsg)
            traj = Trajectory(msg.knots)
        except (WireError, ValueError):
            self.bad += 1
            return
        self.trajs[msg.robot], self.radii[msg.robot] = traj, msg.radius
        if traj.arrival_time > traj.start_time:
            self.goals[msg.robot] = traj.goal
        self._seen(msg.robot, msg.t_commit)

    def on_progress(self, key: str, data: bytes) -> None:
        """A body's progress (msgpack :class:`Progress`): only its time counts here."""
        try:
            msg = unpack(data, Progress)
        except WireError:
            self.bad += 1
            return
        self._seen(msg.robot, msg.t)

    def on_event(self, key: str, data: bytes) -> Event | None:
        """A task event (JSON :class:`Event`): goals come and go; returns the event."""
        try:
            ev = from_json(data, Event)
        except WireError:
            self.bad += 1
            return None
        self._seen(ev.robot, ev.t)
        at = (
            self.env.endpoint_position(ev.goal)
            if self.env and ev.goal in self.env.endpoints
            else None
        )
        if ev.kind == "accepted" and at is not None:
            self.goals[ev.robot] = at
        elif ev.kind == "joined" and at is not None:
            self.parked[ev.robot] = at
        elif ev.kind in ("arrived", "rejected", "cancelled"):
            self.goals.pop(ev.robot, None)
        return ev

    # ------------------------------------------------------------------ goals
    def snap(self, x: float, y: float) -> tuple[str, float]:
        """The endpoint nearest ``(x, y)`` and its distance (m); ValueError without one."""
        if self.env is None or not self.env.endpoints:
            raise ValueError("the bridge has no environment (--env): goal poses cannot be snapped")
        names = self.env.endpoint_names
        pos = self.env.roadmap.pos[[self.env.endpoints[n] for n in names]]
        d = np.hypot(pos[:, 0] - x, pos[:, 1] - y)
        i = int(np.argmin(d))
        return names[i], float(d[i])

    # ---------------------------------------------------------------- markers
    def position(self, robot: str) -> tuple[float, float] | None:
        """Where ``robot`` is drawn: its pose, else its trajectory at the scene's time, else
        the endpoint it joined at (None: nothing known yet)."""
        if robot in self.poses:
            return self.poses[robot]
        tr = self.trajs.get(robot)
        if tr is None:
            return self.parked.get(robot)
        return tr.position(self.t if self.t is not None else tr.start_time)

    def markers(self) -> list[MarkerSpec]:
        """Every marker of the scene now (the roadmap first)."""
        out = list(self._roadmap)
        default_r = self.env.robot.radius if self.env else RADIUS
        for robot in self.robots:
            i = self.ids[robot]
            pos = self.position(robot)
            if pos is None:
                continue
            r = self.radii.get(robot, default_r)
            color = rgba(PALETTE[i % len(PALETTE)])
            x, y = pos
            body = (2 * r, 2 * r, HEIGHT)
            out.append(MarkerSpec("robots", i, "cylinder", x=x, y=y, z=HEIGHT / 2, scale=body,
                                  color=color))  # fmt: skip
            out.append(MarkerSpec("labels", i, "text", x=x, y=y, z=HEIGHT + 0.3,
                                  scale=(0.0, 0.0, 0.5), color=LABEL, text=robot))  # fmt: skip
            tr = self.trajs.get(robot)
            t = self.t
            if tr is not None and t is not None and t < tr.arrival_time:
                ahead = [tuple(p) for p in tr.xy[tr.t > t].tolist()]
                pts = ((x, y), *((float(a), float(b)) for a, b in ahead))
                out.append(MarkerSpec("paths", i, "line_strip", points=pts,
                                      scale=(0.1, 0.0, 0.0), color=color))  # fmt: skip
            goal = self.goals.get(robot)
            if goal is not None:
                flat, faint = (2 * r, 2 * r, 0.04), color[:3] + (0.4,)
                out.append(MarkerSpec("goals", i, "cylinder", x=goal[0], y=goal[1], z=0.02,
                                      scale=flat, color=faint))  # fmt: skip
        return out

    def _roadmap_markers(self) -> list[MarkerSpec]:
        if self.env is None:
            return []
        rm = self.env.roadmap
        seg = [(float(x), float(y)) for e in rm.edges.tolist() for x, y in rm.pos[e].tolist()]
        ends = [(float(p[0]), float(p[1])) for p in rm.pos[list(self.env.endpoints.values())]]
        return [
            MarkerSpec("roadmap", 0, "line_list", points=tuple(seg), scale=(0.03, 0.0, 0.0),
                       color=ROADMAP),
            MarkerSpec("roadmap", 1, "points", points=tuple(ends), scale=(0.15, 0.15, 0.0),
                       color=ENDPOINT),
        ]  # fmt: skip
