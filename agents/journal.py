"""The robot's journal of accepted tasks, so a killed agent loses none.

:class:`Journal` is pure state: the tasks accepted and not yet finished, in order, and the
ids of the last :data:`KEEP_FINISHED` finished tasks (the robot can still say which tasks
it finished after a restart, though its events may have been lost meanwhile). The robot
core changes it and asks its driver to persist it (:class:`agents.robot.Persist`); the
Zenoh agent writes it as JSON into the two slots of an :class:`agents.slots.SlotFile`
(:func:`write_journal`; overwritten in place and ``fdatasync``'ed before the write
returns, like the acceptor's state, so it survives a power cut) and reads it back on
restart with :func:`read_journal` (a journal from before the slots, one JSON file at
the path itself, is read too). A temporary file renamed over the old one, with fsync,
cost 3.5 ms per write on the robot's event loop (``docs/BENCHMARKS.md``), one of them on
every commit; an in-place overwrite with ``fdatasync`` about 0.3 ms.
It also keeps the last trajectory the robot departed on, written before it departs: a
restarted robot takes its position from there, never from Φ alone. On restart a task
whose goal is where that trajectory ends (it finished the move while the agent was down)
is reported done; the others are queued again.

``states`` holds the task records of :class:`agents.taskbook.TaskBook`
(:class:`~fleet.messages.TaskState`: state and times of each recent task), persisted as
their JSON; a journal written before it existed reads as having none, and an unreadable
record is left out. A task of several stops keeps the index of the stop it heads for
(``stop``, :meth:`Journal.reach`); ``holds`` says who paused the robot (``robot``,
``fleet``) and ``body_held`` whether it told its body to hold: a restarted robot stays
paused. Older journals have neither (not paused).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from agents.slots import SlotFile
from fleet.messages import TaskState

KEEP_FINISHED = 50
"""How many finished task ids the journal keeps."""


class Journal:
    """Pending and recently finished tasks of one robot (no I/O)."""

    def __init__(self, data: dict[str, Any] | None = None) -> None:
        self.tasks: dict[str, dict[str, Any]] = {}
        self.finished: list[str] = []
        self.trajectory: list[list[float]] | None = None
        """The last trajectory the robot departed on (``[[t, x, y], ...]``): where its body
        is or will stop, written before it departs."""
        self.states: dict[str, TaskState] = {}
        """Task records by task id (the robot's task book keeps them)."""
        self.holds: list[str] = []
        """Who paused the robot (empty: running)."""
        self.body_held = False
        """The robot told its body to hold (and not yet to go on)."""
        self._dumped: dict[str, tuple[TaskState, dict[str, Any]]] = {}
        if data and isinstance(data.get("states"), dict):
            for k, v in data["states"].items():
                st = _state(str(k), v)
                if st is not None:
                    self.states[st.task_id] = st
        if data:
            holds = data.get("holds")
            if isinstance(holds, list):
                self.holds = sorted({str(h) for h in holds if h in ("robot", "fleet")})
            self.body_held = data.get("body_held") is True
            try:
                self.tasks = {t["task_id"]: t for t in data.get("tasks", [])}
                self.finished = [str(t) for t in data.get("finished", [])][-KEEP_FINISHED:]
                traj = data.get("trajectory")
                if traj is not None:
                    self.trajectory = [
                        [float(v) for v in k[:3]] for k in traj if len(k) >= 3
                    ] or None
            except (KeyError, TypeError, AttributeError, ValueError):
                self.tasks, self.finished = {}, []  # unreadable: start empty, don't crash
                self.trajectory = None

    def add(self, task_id: str, task: dict[str, Any], issued: float) -> None:
        """Remember an accepted task."""
        self.tasks[task_id] = {"task_id": task_id, "task": task, "issued": issued}

    def done(self, task_id: str | None, finished: bool = True) -> bool:
        """Forget a finished (or, ``finished=False``, rejected) task; True if it changed."""
        if task_id is None or self.tasks.pop(task_id, None) is None:
            return False
        if finished:
            self.finished = [*self.finished, task_id][-KEEP_FINISHED:]
        return True

    def reach(self, task_id: str, stop: int) -> None:
        """A task of several stops heads for stop ``stop`` now (after a restart: from there)."""
        if task_id in self.tasks:
            self.tasks[task_id] = {**self.tasks[task_id], "stop": stop}

    def depart(self, knots: list[list[float]]) -> None:
        """The robot departs on ``knots`` (persist before it moves)."""
        self.trajectory = [list(k) for k in knots]

    def pending(self) -> list[dict[str, Any]]:
        """Accepted, unfinished tasks in acceptance order."""
        return list(self.tasks.values())

    def data(self) -> dict[str, Any]:
        """What to persist (JSON-serialisable)."""
        data: dict[str, Any] = {
            "tasks": list(self.tasks.values()),
            "finished": list(self.finished),
            "states": self._states(),
        }
        if self.trajectory is not None:
            data["trajectory"] = self.trajectory
        if self.holds or self.body_held:
            data["holds"], data["body_held"] = list(self.holds), self.body_held
        return data

    def _states(self) -> dict[str, dict[str, Any]]:
        """The records as JSON-ready dicts; an unchanged record's dict is made once (a
        record is replaced, never changed, when its task changes)."""
        out: dict[str, dict[str, Any]] = {}
        cache = self._dumped
        for tid, st in self.states.items():
            hit = cache.get(tid)
            if hit is None or hit[0] is not st:
                hit = cache[tid] = (st, st.model_dump())
            out[tid] = hit[1]
        if len(cache) > 2 * len(out) + 16:
            self._dumped = {t: cache[t] for t in out}
        return out


def _state(task_id: str, raw: Any) -> TaskState | None:
    """A persisted record (None: unreadable). A record without its id takes the key."""
    if isinstance(raw, TaskState):
        return raw
    if not isinstance(raw, dict) or "state" not in raw:
        return None
    try:
        return TaskState.model_validate({"task_id": task_id, **raw})
    except ValidationError:
        return None


def read_journal(path: str | Path | SlotFile) -> Journal | None:
    """The journal persisted at ``path`` (None: none there; unreadable: empty)."""
    raw = (path if isinstance(path, SlotFile) else SlotFile(path)).read()
    if raw is None:
        return None
    try:
        data = json.loads(raw)
    except ValueError:
        return Journal()
    return Journal(data if isinstance(data, dict) else None)


def write_journal(path: str | Path | SlotFile, data: dict[str, Any]) -> None:
    """Persist journal ``data`` (a torn write leaves the previous one readable)."""
    store = path if isinstance(path, SlotFile) else SlotFile(path)
    store.write(json.dumps(data).encode())
    if store is not path:
        store.close()
