"""Every Zenoh key expression of the system, in one place (table in README).

``<fleet>`` names one fleet; everything it says lives under ``cobra/<fleet>/``.
"""

from __future__ import annotations

import re

ROOT = "cobra"
"""The first chunk of every key of the system."""
ANY = "*"
"""A name matching any fleet, robot or task in a key expression (:meth:`Keys.every_fleet`)."""

_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_name(kind: str, name: str) -> str:
    """A fleet or robot name usable in a key expression; ValueError otherwise."""
    if not _NAME.match(name):
        raise ValueError(f"{kind} name {name!r} must be 1-64 letters, digits, '-' or '_'")
    return name


class Keys:
    """Key expressions of one fleet."""

    def __init__(self, fleet: str) -> None:
        self.fleet = check_name("fleet", fleet)
        self.root = f"{ROOT}/{fleet}"

    @classmethod
    def every_fleet(cls) -> Keys:
        """The key expressions of every fleet (``cobra/*/...``); pass :data:`ANY` as the
        robot or task to match them all (the access-control rules of :mod:`fleet.acl`)."""
        keys = cls.__new__(cls)
        keys.fleet, keys.root = ANY, f"{ROOT}/{ANY}"
        return keys

    # robots: JSON for people, msgpack for machines
    def task(self, robot: str) -> str:
        """Put a task (JSON); also a queryable that replies accepted/rejected."""
        return f"{self.root}/robots/{robot}/task"

    def events(self, robot: str) -> str:
        """A robot's events (JSON)."""
        return f"{self.root}/robots/{robot}/events"

    def status(self, robot: str) -> str:
        """Queryable: the robot's state as JSON (joined, phase, position, queue)."""
        return f"{self.root}/robots/{robot}/status"

    def trajectory(self, robot: str) -> str:
        """A robot's committed trajectory (msgpack)."""
        return f"{self.root}/robots/{robot}/trajectory"

    def task_status(self, task_id: str) -> str:
        """Queryable: one task's state and times (JSON), answered by the robot owning it."""
        return f"{self.root}/tasks/{task_id}"

    @property
    def all_task_status(self) -> str:
        """What every robot serves the task states on (it answers for its own tasks)."""
        return self.task_status(ANY)

    def progress(self, robot: str) -> str:
        """A body's execution progress (msgpack, from the world)."""
        return f"{self.root}/robots/{robot}/progress"

    @property
    def all_progress(self) -> str:
        """Every body's progress."""
        return self.progress(ANY)

    @property
    def all_tasks(self) -> str:
        """Every robot's task key (to catch tasks for robots that do not exist)."""
        return self.task(ANY)

    @property
    def all_events(self) -> str:
        """Every robot's events."""
        return self.events(ANY)

    @property
    def all_trajectories(self) -> str:
        """Every robot's trajectory."""
        return self.trajectory(ANY)

    # token protocol (msgpack)
    @property
    def token_request(self) -> str:
        """Token requests, broadcast."""
        return f"{self.root}/token/request"

    def token_query(self, robot: str) -> str:
        """Queryable of ``robot`` for the token's direct messages: an accept, a prepare or
        a handover is a query to it, the reply its answer."""
        return f"{self.root}/token/query/{robot}"

    @property
    def roster(self) -> str:
        """Roster changes (operator only, msgpack :class:`RosterChange`)."""
        return f"{self.root}/fleet/roster"

    @property
    def token_log(self) -> str:
        """Holders announce grant/release here (for the monitor)."""
        return f"{self.root}/token/log"

    @property
    def clock(self) -> str:
        """Clock pings (empty puts, every robot every few seconds): the router stamps
        them, and every robot reads the stamps against its own clock."""
        return f"{self.root}/clock"

    @property
    def token_all(self) -> str:
        """Everything of the token protocol."""
        return f"{self.root}/token/**"

    # liveliness, world, monitor
    def alive(self, robot: str) -> str:
        """Liveliness token of ``robot``."""
        return f"{self.root}/alive/{robot}"

    @property
    def all_alive(self) -> str:
        """Liveliness of every robot."""
        return self.alive(ANY)

    @property
    def poses(self) -> str:
        """World poses of every robot (msgpack), 10 Hz."""
        return f"{self.root}/world/poses"

    @property
    def world_control(self) -> str:
        """Orders for the world (JSON :class:`fleet.messages.DelayCommand`): stop a body."""
        return f"{self.root}/world/control"

    @property
    def alerts(self) -> str:
        """Monitor alerts (JSON)."""
        return f"{self.root}/monitor/alerts"

    @property
    def control(self) -> str:
        """Run control (JSON): the launcher says 'stop' here."""
        return f"{self.root}/control"


def robot_of(key: str) -> str | None:
    """The robot id in ``cobra/<fleet>/robots/<id>/...`` or ``.../alive/<id>``."""
    parts = key.split("/")
    for marker in ("robots", "alive", "handover"):
        if marker in parts:
            i = parts.index(marker)
            if i + 1 < len(parts):
                return parts[i + 1]
    return None
