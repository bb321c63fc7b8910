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
    def task(self, robot: str, by: str = ANY) -> str:
        """Put a task (JSON); also a queryable that replies accepted/rejected. ``by`` is
        the operator who sends it (the access control lets only that operator's
        certificate use its chunk); the robot serves every ``by``. A cancel
        (``{"cancel": id}``) and an operator command (:class:`fleet.messages.RobotCommand`:
        pause, resume) go here too; ``task(ANY, by)`` asks every robot at once
        (``cobra fleet stop``)."""
        return f"{self.root}/robots/{robot}/task/{by}"

    def events(self, robot: str) -> str:
        """A robot's events (JSON)."""
        return f"{self.root}/robots/{robot}/events"

    def status(self, robot: str) -> str:
        """Queryable: the robot's state as JSON (joined, phase, position, queue)."""
        return f"{self.root}/robots/{robot}/status"

    def hold(self, robot: str) -> str:
        """The robot core's order to its body (JSON :class:`fleet.messages.BodyHold`, an
        advanced publisher): hold at the next safe point, or go on. The world carries it."""
        return f"{self.root}/robots/{robot}/hold"

    @property
    def all_holds(self) -> str:
        """Every robot's body orders (the world subscribes here)."""
        return self.hold(ANY)

    def trajectory(self, robot: str) -> str:
        """A robot's committed trajectory (msgpack)."""
        return f"{self.root}/robots/{robot}/trajectory"

    def task_status(self, task_id: str) -> str:
        """Queryable: one task's state and times (JSON), answered by the robot owning it."""
        return f"{self.root}/tasks/{task_id}"

    def task_list(self, robot: str) -> str:
        """Queryable: every task record ``robot`` keeps, one JSON list (``cobra task list``;
        query :attr:`all_task_lists` for every robot's, each answers on its own key)."""
        return f"{self.root}/robots/{robot}/tasks"

    @property
    def all_task_lists(self) -> str:
        """Every robot's task list (:meth:`task_list`)."""
        return self.task_list(ANY)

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
    # Keys a sender writes on end in its own name (:func:`sender_of`): the access control
    # (fleet/acl.py) lets only that identity's certificate write there, so a receiver
    # that checks the payload against the key knows who sent it.
    @property
    def token_request(self) -> str:
        """Every robot's token broadcasts (requests, beacons): subscribe here."""
        return self.token_broadcast(ANY)

    def token_broadcast(self, robot: str) -> str:
        """Where ``robot`` broadcasts its token requests and beacons."""
        return f"{self.root}/token/request/{robot}"

    def token_query(self, robot: str, sender: str = ANY) -> str:
        """Queryable of ``robot`` for the token's direct messages from ``sender``: an
        accept, a prepare or a handover is a query to it, the reply its answer."""
        return f"{self.root}/token/query/{robot}/{sender}"

    @property
    def roster(self) -> str:
        """Roster changes (operator only, msgpack :class:`RosterChange`): subscribe here."""
        return self.roster_by(ANY)

    def roster_by(self, operator: str) -> str:
        """Where ``operator`` puts its roster changes."""
        return f"{self.root}/fleet/roster/{operator}"

    @property
    def token_log(self) -> str:
        """Holders announce grant/release here (for the monitor): subscribe here."""
        return self.token_log_of(ANY)

    def token_log_of(self, robot: str) -> str:
        """Where ``robot`` announces its grants and releases."""
        return f"{self.root}/token/log/{robot}"

    @property
    def clock(self) -> str:
        """Clock pings (empty puts, every robot every few seconds): the router stamps
        them, and every robot reads the stamps against its own clock: subscribe here."""
        return self.clock_of(ANY)

    def clock_of(self, robot: str) -> str:
        """Where ``robot`` puts its clock pings."""
        return f"{self.root}/clock/{robot}"

    @property
    def token_all(self) -> str:
        """Everything of the token protocol."""
        return f"{self.root}/token/**"

    # liveliness, world, monitor
    def alive(self, robot: str) -> str:
        """Liveliness token of ``robot``."""
        return f"{self.root}/alive/{robot}"

    def incarnation(self, robot: str, session: str) -> str:
        """Liveliness token of one process of ``robot`` (its Zenoh session id): two
        processes of one id show up as two tokens here, not as one on :meth:`alive`."""
        return f"{self.root}/alive/{robot}/{session}"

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
        return self.world_control_by(ANY)

    def world_control_by(self, operator: str) -> str:
        """Where ``operator`` puts its orders for the world."""
        return f"{self.root}/world/control/{operator}"

    @property
    def alerts(self) -> str:
        """Monitor alerts (JSON)."""
        return f"{self.root}/monitor/alerts"

    @property
    def control(self) -> str:
        """Run control (JSON): the launcher says 'stop' here (subscribe here)."""
        return self.control_by(ANY)

    def control_by(self, operator: str) -> str:
        """Where ``operator`` puts its run control."""
        return f"{self.root}/control/{operator}"


def sender_of(key: str) -> str:
    """The sender a per-sender key names (its last chunk: :meth:`Keys.token_broadcast`,
    :meth:`Keys.token_query`, :meth:`Keys.task`, :meth:`Keys.roster_by`, ...)."""
    return key.rsplit("/", 1)[-1]


def robot_of(key: str) -> str | None:
    """The robot id in ``cobra/<fleet>/robots/<id>/...`` or ``.../alive/<id>``."""
    parts = key.split("/")
    for marker in ("robots", "alive", "handover"):
        if marker in parts:
            i = parts.index(marker)
            if i + 1 < len(parts):
                return parts[i + 1]
    return None
