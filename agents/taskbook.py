"""A robot's task book: every task's state with times (pure, no I/O).

:class:`TaskBook` follows the robot's own events and keeps one
:class:`~fleet.messages.TaskState` per task: its ``state`` (one of :data:`STATES`), the
fleet time it first entered each state (``times``), the reason given for the state it is
in, the planned departure and arrival, and how often it was planned again. The records
are the journal's (``Journal.states``), so a restarted robot still answers for its tasks;
the newest :data:`KEEP` are kept. The book is a part of :class:`agents.robot.RobotNode`,
which feeds it every event it emits and persists the journal when a record changed in a
way worth keeping (:data:`PERSISTED`).

Event → state: accepted → ``accepted``; queued → ``queued``; planned → ``planned``;
departed → ``departed``; arrived, rejected, cancelled → the terminal state of that name;
replanned → back to ``accepted`` if the plan was void (withdrawn), else unchanged;
``reached`` (a stop of several but the last) → unchanged, at that stop (``stop``, and
``times["reached <i>"]``). An
event with a ``stop`` index moves the record's ``stop`` and ``goal`` there. An
``accepted`` for a task in a terminal state starts a new record (an id used again); one
for a live task is its replay after a restart (state ``accepted``, first times kept). A
``rejected`` event naming a live task as a duplicate is about the new submission, not
the task, and changes nothing.

:func:`cancel_of` tells a cancel request (``{"cancel": "<task_id>"}``) and
:func:`command_of` an operator command (``{"command": "pause"}``) from a task on the
robot's task key.
"""

from __future__ import annotations

import json
from typing import Any, get_args

from fleet.messages import Cancel, Event, RobotCommand, TaskState, TaskStateName
from fleet.wire import MAX_PAYLOAD, from_json

STATES: tuple[str, ...] = get_args(TaskStateName)
"""A task's states; the last three are terminal."""
TERMINAL = frozenset({"arrived", "rejected", "cancelled"})
KEEP = 200
"""Records a robot keeps (the oldest finished ones go first)."""
PERSISTED = frozenset({"accepted", "queued", "reached", "arrived", "rejected", "cancelled"})
"""Events whose record change is written at once; the others (planned, departed,
replanned) go with the next write: after a restart the robot takes such a task up again
from ``accepted`` anyway."""
DUPLICATE = "duplicate task id"
"""How the core's reason for refusing a task id it knows begins."""


class TaskBook:
    """Task records of one robot from its events (see the module docstring).

    ``records`` (task id → :class:`TaskState`, oldest first) is shared with the journal
    when the robot has one. A record is never changed in place: a new one replaces it."""

    def __init__(self, robot: str, records: dict[str, TaskState] | None = None) -> None:
        self.robot = robot
        self.records: dict[str, TaskState] = records if records is not None else {}

    def apply(self, ev: Event) -> bool:
        """Take one of the robot's events into account; True if a record changed."""
        tid = ev.task_id
        if tid is None or ev.kind == "joined":
            return False
        rec = self.records.get(tid)
        live = rec is not None and rec.state not in TERMINAL
        if ev.kind == "accepted":
            if rec is None or not live:
                self.records.pop(tid, None)
                self.records[tid] = _new(self.robot, tid, ev)
                self._trim()
            else:  # replayed from the journal after a restart
                assert rec is not None
                why = "accepted again after a restart"
                self.records[tid] = _enter(rec, "accepted", ev, why, restarts=rec.restarts + 1)
            return True
        if ev.kind == "rejected" and rec is not None and (ev.reason or "").startswith(DUPLICATE):
            return False
        if rec is None:
            if ev.kind not in TERMINAL:
                return False  # a task the book never saw accepted
            rec = self.records[tid] = _new(self.robot, tid, ev)
            self._trim()
        elif not live:
            return False
        if ev.kind == "replanned":
            replans = rec.replans + 1
            if rec.state == "planned":
                self.records[tid] = _enter(rec, "accepted", ev, ev.reason, replans=replans)
            else:
                self.records[tid] = rec.model_copy(update={"replans": replans, "reason": ev.reason})
            return True
        if ev.kind == "reached":  # ``times`` gets "reached <i>" (a stop's index, from 0)
            times = {**rec.times, f"reached {ev.stop}": ev.t}
            self.records[tid] = rec.model_copy(update={
                "stop": ev.stop, "goal": ev.goal, "reason": ev.reason, "t": ev.t, "times": times,
            })  # fmt: skip
            return True
        if ev.kind not in STATES:
            return False  # not a task state (delayed, resumed: the world's)
        more = {}
        if ev.kind in ("planned", "departed"):
            more = {"departure": ev.departure, "arrival": ev.arrival}
        elif ev.kind == "arrived":
            more = {"arrival": ev.t}
        self.records[tid] = _enter(rec, ev.kind, ev, ev.reason, **more)
        return True

    def get(self, task_id: str) -> TaskState | None:
        """The record of ``task_id`` (None: this robot does not know it)."""
        return self.records.get(task_id)

    def _trim(self) -> None:
        over = len(self.records) - KEEP
        if over <= 0:
            return
        old = [t for t, r in self.records.items() if r.state in TERMINAL][:over]
        for t in old or list(self.records)[:over]:
            del self.records[t]


def _enter(rec: TaskState, state: str, ev: Event, reason: str | None, **more: Any) -> TaskState:
    """``rec`` in ``state`` since ``ev``; ``reason``: why (None: no reason given)."""
    times = rec.times if state in rec.times else {**rec.times, state: ev.t}
    if ev.stop is not None:
        more = {"stop": ev.stop, "goal": ev.goal, **more}
    return rec.model_copy(update={"state": state, "t": ev.t, "times": times, "reason": reason,
                                  **more})  # fmt: skip


def _new(robot: str, tid: str, ev: Event) -> TaskState:
    return TaskState(
        task_id=tid,
        robot=robot,
        goal=ev.goal,
        state=ev.kind,  # type: ignore[arg-type]
        t=ev.t,
        times={ev.kind: ev.t},
        reason=ev.reason,
        deadline=ev.deadline,
        goals=ev.goals,
        stop=ev.stop,
    )


def cancel_of(data: bytes) -> str | None:
    """The task id of a cancel request (``{"cancel": "<task_id>"}``), None if ``data`` is
    not one; :class:`WireError` for a malformed cancel."""
    if b'"cancel"' not in data:
        return None
    try:
        raw = json.loads(data)
    except ValueError:
        return None  # not JSON at all: the task parser says so
    if not isinstance(raw, dict) or "cancel" not in raw:
        return None
    return from_json(data, Cancel, limit=MAX_PAYLOAD).cancel


def command_of(data: bytes) -> RobotCommand | None:
    """An operator command (``{"command": "pause"}``), None if ``data`` is not one;
    :class:`WireError` for a malformed command."""
    if b'"command"' not in data:
        return None
    try:
        raw = json.loads(data)
    except ValueError:
        return None
    if not isinstance(raw, dict) or "command" not in raw:
        return None
    return from_json(data, RobotCommand, limit=MAX_PAYLOAD)
