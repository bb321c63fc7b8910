"""A small local journal of accepted tasks, so a killed agent loses none.

One JSON file per robot: the tasks accepted and not yet finished, in order. Written
atomically (temporary file, fsync, rename) on every change. On restart the agent reads it
back: a task whose goal is where Φ says the robot already stands (it finished the move
while the agent was down) is reported done; the others are queued again. The ids of the
last :data:`KEEP_FINISHED` finished tasks are kept too, so that the robot can still say
which tasks it finished after a restart (its events may have been lost meanwhile).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

KEEP_FINISHED = 50
"""How many finished task ids the journal keeps."""


class Journal:
    """Pending tasks of one robot, persisted in ``path``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tasks: dict[str, dict[str, Any]] = {}
        self.finished: list[str] = []
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text())
                self.tasks = {t["task_id"]: t for t in data.get("tasks", [])}
                self.finished = [str(t) for t in data.get("finished", [])][-KEEP_FINISHED:]
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                self.tasks, self.finished = {}, []  # unreadable: start empty, don't crash

    def add(self, task_id: str, task: dict[str, Any], issued: float) -> None:
        """Remember an accepted task."""
        self.tasks[task_id] = {"task_id": task_id, "task": task, "issued": issued}
        self._write()

    def done(self, task_id: str | None, finished: bool = True) -> None:
        """Forget a finished (or, ``finished=False``, rejected) task."""
        if task_id is not None and self.tasks.pop(task_id, None) is not None:
            if finished:
                self.finished = [*self.finished, task_id][-KEEP_FINISHED:]
            self._write()

    def pending(self) -> list[dict[str, Any]]:
        """Accepted, unfinished tasks in acceptance order."""
        return list(self.tasks.values())

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w") as f:
            json.dump({"tasks": list(self.tasks.values()), "finished": self.finished}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
