"""A robot's task desk: every task's state with times, and cancels (pure, no I/O).

:class:`TaskBook` follows the robot's own events and keeps one record per task: its
``state`` (one of :data:`STATES`), the fleet time it first entered each state
(``times``), the reason given for the state it is in, the planned departure and arrival,
and how often it was planned again. The records are a dict the journal persists
(``Journal.states``), so a restarted robot still answers for its tasks; the newest
:data:`KEEP` are kept.

Event → state: accepted → ``accepted``; queued → ``queued``; planned → ``planned``;
departed → ``departed``; arrived, rejected, cancelled → the terminal state of that name;
replanned → back to ``accepted`` if the plan was void (withdrawn), else unchanged. An
``accepted`` for a task in a terminal state starts a new record (an id used again); one
for a live task is its replay after a restart (state ``accepted``, first times kept). A
``rejected`` event naming a live task as a duplicate is about the new submission, not
the task, and changes nothing.

:class:`TaskDesk` is what the agent process asks: the state of a task, and cancelling one
(:meth:`agents.agent_core.AgentCore.handle_cancel`); it turns the robot's actions into the
book's updates and the journal writes they need.
"""

from __future__ import annotations

import json
from typing import Any

from agents.agent_core import Emit
from agents.robot import Persist, Publish, RobotAction, RobotNode
from fleet.messages import Cancel, Event
from fleet.wire import MAX_PAYLOAD, from_json

STATES = ("accepted", "queued", "planned", "departed", "arrived", "rejected", "cancelled")
"""A task's states; the last three are terminal."""
TERMINAL = frozenset({"arrived", "rejected", "cancelled"})
KEEP = 200
"""Records a robot keeps (the oldest finished ones go first)."""
PERSISTED = frozenset({"accepted", "queued", "arrived", "rejected", "cancelled"})
"""Events whose record change is written at once; the others (planned, departed,
replanned) go with the next write: after a restart the robot takes such a task up again
from ``accepted`` anyway."""
DUPLICATE = "duplicate task id"
"""How the core's reason for refusing a task id it knows begins."""


class TaskBook:
    """Task records of one robot from its events (see the module docstring)."""

    def __init__(self, robot: str, records: dict[str, dict[str, Any]] | None = None) -> None:
        self.robot = robot
        self.records: dict[str, dict[str, Any]] = records if records is not None else {}

    def apply(self, ev: Event) -> bool:
        """Take one of the robot's events into account; True if a record changed."""
        tid = ev.task_id
        if tid is None or ev.kind == "joined":
            return False
        rec = self.records.get(tid)
        live = rec is not None and rec["state"] not in TERMINAL
        if ev.kind == "accepted":
            if rec is None or not live:
                self.records.pop(tid, None)
                self.records[tid] = _new(self.robot, ev)
                self._trim()
            else:  # replayed from the journal after a restart
                assert rec is not None
                rec["restarts"] = rec.get("restarts", 0) + 1
                self._enter(rec, "accepted", ev, "accepted again after a restart")
            return True
        if ev.kind == "rejected" and rec is not None and (ev.reason or "").startswith(DUPLICATE):
            return False
        if rec is None:
            if ev.kind not in TERMINAL:
                return False  # a task the book never saw accepted
            rec = self.records[tid] = _new(self.robot, ev)
            self._trim()
        elif not live:
            return False
        if ev.kind == "replanned":
            rec["replans"] = rec.get("replans", 0) + 1
            rec["reason"] = ev.reason
            if rec["state"] == "planned":
                self._enter(rec, "accepted", ev, ev.reason)
            return True
        if ev.kind in ("planned", "departed"):
            rec["departure"], rec["arrival"] = ev.departure, ev.arrival
        if ev.kind == "arrived":
            rec["arrival"] = ev.t
        self._enter(rec, ev.kind, ev, ev.reason)
        return True

    def get(self, task_id: str) -> dict[str, Any] | None:
        """The record of ``task_id`` (None: this robot does not know it)."""
        return self.records.get(task_id)

    def _enter(self, rec: dict[str, Any], state: str, ev: Event, reason: str | None) -> None:
        rec["state"], rec["t"] = state, ev.t
        rec.setdefault("times", {}).setdefault(state, ev.t)
        rec["reason"] = reason  # why it is in this state (None: no reason given)

    def _trim(self) -> None:
        over = len(self.records) - KEEP
        if over <= 0:
            return
        old = [t for t, r in self.records.items() if r["state"] in TERMINAL][:over]
        for t in old or list(self.records)[:over]:
            del self.records[t]


def _new(robot: str, ev: Event) -> dict[str, Any]:
    return {
        "task_id": ev.task_id,
        "robot": robot,
        "goal": ev.goal,
        "state": ev.kind,
        "t": ev.t,
        "times": {ev.kind: ev.t},
        "reason": ev.reason,
        "deadline": ev.deadline,
        "departure": None,
        "arrival": None,
        "replans": 0,
    }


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


class TaskDesk:
    """Status and cancel of one robot's tasks, over its :class:`RobotNode` (no I/O)."""

    def __init__(self, node: RobotNode) -> None:
        self.node = node
        journal = node.journal
        self.book = TaskBook(node.robot, journal.states if journal is not None else None)

    def observe(self, actions: list[RobotAction]) -> list[RobotAction]:
        """The robot's actions about to be carried out, as they must be carried out: the
        book updated from their events, and the journal written (once, fresh, where the
        robot first wanted it written, or first) when the robot asked for it or a task
        entered a state worth keeping across a restart (:data:`PERSISTED`)."""
        journal = self.node.journal
        write = False
        for a in actions:
            if isinstance(a, Publish) and isinstance(a.msg, Event):
                if self.book.apply(a.msg) and a.msg.kind in PERSISTED:
                    write = True
                if a.msg.kind == "cancelled" and journal is not None:
                    journal.done(a.msg.task_id, finished=False)  # never replayed
        if journal is None:
            return actions
        first = next((i for i, a in enumerate(actions) if isinstance(a, Persist)), None)
        if first is None and not write:
            return actions
        rest = [a for a in actions if not isinstance(a, Persist)]
        at = 0 if first is None else first
        return [*rest[:at], Persist(journal.data()), *rest[at:]]

    def cancel(self, task_id: str, now: float) -> tuple[dict[str, Any], list[RobotAction]]:
        """Cancel ``task_id``: the answer for the sender and the actions."""
        why, actions = self.node.core.handle_cancel(task_id, now)
        if why is not None:
            return {"cancelled": False, "task_id": task_id, "reason": why}, []
        out: list[RobotAction] = [
            Publish("events", a.event) for a in actions if isinstance(a, Emit)
        ]
        return {"cancelled": True, "task_id": task_id}, out

    def status(self, task_id: str) -> dict[str, Any] | None:
        """What the robot knows of ``task_id`` (None: nothing)."""
        return self.book.get(task_id)
