"""The operator console's picture of a fleet: robot table, task queue and history, roster.

:class:`Board` is pure state (no I/O, wall time passed in): it takes the robots' events
(JSON :class:`fleet.messages.Event`), their status answers (JSON, ``robots/<id>/status``)
and task records (JSON :class:`fleet.messages.TaskState`), and :meth:`Board.snapshot`
gives what the console page shows. A payload naming another robot than its key is
dropped and counted in ``bad``, as is one that does not parse.

A task's state follows its robot's events as the robot's own task book does (accepted,
queued, planned, departed, then arrived, rejected or cancelled); ``times`` holds the fleet
time it first entered each state (and ``reached I`` when it reached stop I, from 0, of
several, as the robot's record says). A
record from the robot (its task-state answer) replaces
what the events said when it is newer (its ``t``).
"""

from __future__ import annotations

import json
import re
from typing import Any

from fleet.keys import ANY, robot_of

TERMINAL = ("arrived", "rejected", "cancelled")
"""The states a task ends in."""
TASK_KINDS = ("accepted", "queued", "planned", "departed", "arrived", "rejected", "cancelled")
"""Events that set a task's state (``replanned`` of a planned task sets it back to
accepted: its plan was withdrawn)."""
_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
HISTORY = 200
"""Finished tasks the board keeps (the oldest go first)."""


def _load(data: bytes) -> dict[str, Any] | None:
    try:
        d = json.loads(data)
    except ValueError:
        return None
    return d if isinstance(d, dict) else None


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


class Board:
    """Robots, tasks and roster of one fleet, for the console (see the module docstring)."""

    def __init__(self) -> None:
        self.status: dict[str, dict[str, Any]] = {}
        self.status_wall: dict[str, float] = {}
        self.heard: dict[str, float] = {}
        self.tasks: dict[str, dict[str, Any]] = {}
        self.fleet_t: float | None = None
        self.bad = 0

    # ------------------------------------------------------------------ inputs
    def heard_from(self, robot: str, wall: float) -> None:
        """Something of ``robot`` arrived at wall time ``wall``."""
        self.heard[robot] = max(wall, self.heard.get(robot, wall))

    def on_status(self, key: str, data: bytes, wall: float) -> None:
        """A robot's status answer (``key``: the key it came on; a reply to a query on
        ``robots/*/status`` comes on that expression, and its payload names the robot)."""
        d = _load(data)
        robot = robot_of(key)
        if robot == ANY and d is not None and isinstance(d.get("robot"), str):
            robot = d["robot"]  # a robot answers on the query's key expression
        if d is None or robot is None or d.get("robot") != robot or not _NAME.match(robot):
            self.bad += 1
            return
        self.status[robot] = d
        self.status_wall[robot] = wall
        self.heard_from(robot, wall)

    def on_event(self, key: str, data: bytes, wall: float) -> None:
        """A robot's event (or the world's on that robot's events key)."""
        d = _load(data)
        robot = robot_of(key)
        if d is None or robot is None or d.get("robot") != robot:
            self.bad += 1
            return
        self.heard_from(robot, wall)
        t, kind, tid = _num(d.get("t")), d.get("kind"), d.get("task_id")
        if t is not None:
            self.fleet_t = t if self.fleet_t is None else max(self.fleet_t, t)
        if not isinstance(tid, str) or t is None:
            return
        if kind == "replanned" and tid in self.tasks and self.tasks[tid]["state"] == "planned":
            kind = "accepted"  # the plan was withdrawn: it waits for the token again
        if kind == "reached" and tid in self.tasks and isinstance(d.get("stop"), int):
            # a stop of several but the last: the state stays
            self.tasks[tid]["times"].setdefault(f"reached {d['stop']}", t)
            return
        if kind not in TASK_KINDS:
            return
        rec = self.tasks.get(tid)
        if kind == "rejected" and rec is not None and rec["robot"] == robot:
            if rec["state"] not in TERMINAL and "duplicate" in str(d.get("reason")):
                return  # about a second submission of a live task, not the task
        again = kind == "accepted" and rec is not None and rec["state"] in TERMINAL
        if rec is None or rec["robot"] != robot or again:
            rec = {"task_id": tid, "robot": robot, "goal": None, "state": kind, "t": t,
                   "times": {}, "reason": None, "departure": None, "arrival": None}  # fmt: skip
            self.tasks[tid] = rec
        goals = d.get("goals")
        if isinstance(goals, list) and goals:
            rec["goal"] = " → ".join(str(g) for g in goals)
        elif isinstance(d.get("goal"), str) and (rec["goal"] is None or kind == "accepted"):
            rec["goal"] = d["goal"]
        if rec["state"] in TERMINAL and kind not in TERMINAL:
            return  # a late event of a task that already ended
        if kind != rec["state"] or d.get("reason"):  # a reason is about the state it gives
            rec["reason"] = str(d["reason"])[:200] if d.get("reason") else None
        rec["state"], rec["t"] = kind, t
        rec["times"].setdefault(kind, t)
        for f in ("departure", "arrival"):
            if _num(d.get(f)) is not None:
                rec[f] = _num(d[f])
        self._trim()

    def on_task_record(self, rec: dict[str, Any]) -> None:
        """A robot's record of one task (:class:`fleet.messages.TaskState` as a dict)."""
        tid, robot, t = rec.get("task_id"), rec.get("robot"), _num(rec.get("t"))
        if not isinstance(tid, str) or not isinstance(robot, str) or t is None:
            self.bad += 1
            return
        if rec.get("state") not in TASK_KINDS:
            self.bad += 1
            return
        old = self.tasks.get(tid)
        if old is not None and old["robot"] == robot and old["t"] >= t:
            return  # the events said as much, or more
        got = rec.get("times")
        times: dict[str, Any] = got if isinstance(got, dict) else {}
        goals = rec.get("goals")
        goal = (" → ".join(str(g) for g in goals) if isinstance(goals, list) and goals
                else rec.get("goal"))  # fmt: skip
        self.tasks[tid] = {
            "task_id": tid, "robot": robot, "goal": goal, "state": rec["state"], "t": t,
            "times": {str(k): float(v) for k, v in times.items() if _num(v) is not None},
            "reason": rec.get("reason"), "departure": _num(rec.get("departure")),
            "arrival": _num(rec.get("arrival")),
        }  # fmt: skip
        self._trim()

    def _trim(self) -> None:
        done = [k for k, r in self.tasks.items() if r["state"] in TERMINAL]
        for k in done[: max(0, len(done) - HISTORY)]:
            del self.tasks[k]

    # ------------------------------------------------------------------ output
    def roster(self) -> dict[str, Any] | None:
        """The newest roster the robots report (members, acceptors), or None."""
        best: tuple[Any, ...] | None = None
        out = None
        for st in self.status.values():
            ros = st.get("roster")
            if not isinstance(ros, dict):
                continue
            try:
                v = (tuple(ros["version"][0]), int(ros["version"][1]))
                members, acceptors = list(ros["members"]), list(ros.get("acceptors", []))
            except (KeyError, TypeError, ValueError, IndexError):
                continue
            if best is None or v > best:
                best, out = v, {"members": sorted(members, key=_natural),
                                "acceptors": sorted(acceptors, key=_natural)}  # fmt: skip
        return out

    def robots(
        self,
        wall: float,
        poses: dict[str, tuple[float, float]],
        late: dict[str, str],
        stale_s: float = 5.0,
    ) -> list[dict[str, Any]]:
        """The robot table: every robot with a status, a pose or an event."""
        from fleet.operator import newest_roster, row_of

        roster = newest_roster(list(self.status.values()))
        members = set(roster["members"]) if roster else set()
        names = set(self.status) | set(poses) | set(self.heard) | members
        out = []
        for r in sorted(names, key=_natural):
            st = self.status.get(r, {})
            row = row_of(st, roster) if st else None
            heard = self.heard.get(r)
            current = st.get("current")
            if current is None:
                live = [t for t in self.tasks.values() if t["robot"] == r and t["state"] in
                        ("planned", "departed")]  # fmt: skip
                current = live[-1]["task_id"] if live else None
            cur = self.tasks.get(current) if isinstance(current, str) else None
            pose = poses.get(r)
            out.append({
                "id": r,
                "joined": st.get("joined"),
                "phase": st.get("phase"),
                "state": row.state if row else "silent" if r in members else "unknown",
                "member": r in members,
                "at": st.get("at"),
                "task": current,
                "goal": cur["goal"] if cur else None,
                "queue": list(st.get("queue") or []),
                "x": None if pose is None else round(pose[0], 2),
                "y": None if pose is None else round(pose[1], 2),
                "heard_s": None if heard is None else round(max(0.0, wall - heard), 1),
                "stale": heard is None or wall - heard > stale_s,
                "late": late.get(r),
                "paused": bool(st.get("paused")),
                "holds": list(st.get("holds") or []),
                "token": st.get("token"),
            })  # fmt: skip
        return out

    def task_lists(self) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """(queue: tasks not ended, oldest first; history: ended tasks, newest first)."""
        live = [r for r in self.tasks.values() if r["state"] not in TERMINAL]
        done = [r for r in self.tasks.values() if r["state"] in TERMINAL]
        live.sort(key=lambda r: (min(r["times"].values(), default=r["t"]), r["task_id"]))
        done.sort(key=lambda r: (r["t"], r["task_id"]), reverse=True)
        return live, done

    def idle_robots(self) -> list[str]:
        """Joined robots with no task (current or queued) and not paused."""
        return [r for r, st in sorted(self.status.items()) if st.get("joined")
                and st.get("current") is None and not st.get("queue")
                and not st.get("paused")]  # fmt: skip


def _natural(name: str) -> tuple[str, int, str]:
    head = name.rstrip("0123456789")
    tail = name[len(head) :]
    return (head, int(tail) if tail else -1, name)
