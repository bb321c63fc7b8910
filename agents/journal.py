"""A small local journal of accepted tasks, so a killed agent loses none.

One JSON file per robot: the tasks accepted and not yet finished, in order. Written
atomically (temporary file, fsync, rename) on every change. On restart the agent reads it
back: a task whose goal is where Φ says the robot already stands (it finished the move
while the agent was down) is reported done; the others are queued again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


class Journal:
    """Pending tasks of one robot, persisted in ``path``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tasks: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text())
                self.tasks = {t["task_id"]: t for t in data.get("tasks", [])}
            except (OSError, ValueError, KeyError, TypeError):
                self.tasks = {}  # unreadable journal: start empty rather than crash

    def add(self, task_id: str, task: dict[str, Any], issued: float) -> None:
        """Remember an accepted task."""
        self.tasks[task_id] = {"task_id": task_id, "task": task, "issued": issued}
        self._write()

    def done(self, task_id: str | None) -> None:
        """Forget a finished or rejected task."""
        if task_id is not None and self.tasks.pop(task_id, None) is not None:
            self._write()

    def pending(self) -> list[dict[str, Any]]:
        """Accepted, unfinished tasks in acceptance order."""
        return list(self.tasks.values())

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w") as f:
            json.dump({"tasks": list(self.tasks.values())}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
