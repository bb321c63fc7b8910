"""The operator's client library: what ``cobra fleet|task|robot`` and the dashboard ask a
live fleet, as typed async functions over a bus (:class:`fleet.bus.Bus`, or anything with
its ``get``/``put``/``subscribe``: :class:`OperatorBus`). The one place both use.

Reading (any identity may):

- ``await fleet_list(bus, keys, timeout)`` → ``list[FleetRow]``: every robot that answers
  its status queryable, plus every member of the newest roster they report that did not
  answer (``answered=False``, state ``silent``): member, acceptor, endpoint and position,
  phase and one-word state, current task and queue, when its answer came (``heard``,
  Unix s) and its fleet time, the roster version (``ballot``, ``seq``), paused (and by
  whom), delayed/stopped (its body, from the world's progress).
- ``await task_list(bus, keys, robot=None, state=None, timeout)`` →
  ``list[TaskState]``: the task records every robot serves on
  ``cobra/<fleet>/robots/<id>/tasks`` (its task book: the newest 200), oldest first,
  filtered.

Acting (an operator identity ``by``: the access control lets only that certificate
use the key chunk ``by``):

- ``await put_task(bus, keys, robot, task, by, timeout, endpoints=None)`` →
  :class:`TaskAnswer` (accepted, or rejected with the reason). ``robot=None``: the
  nearest idle robot (:func:`nearest_idle`, straight-line distance from where it stands
  to the task's first stop; ``endpoints`` maps names to (x, y), needed then).
- ``await cancel_task(bus, keys, task_id, by, robot=None, timeout)`` → :class:`CancelAnswer`
  (``robot=None``: the robot that knows the task).
- ``await robot_command(bus, keys, robot, "pause"|"resume", by, timeout)`` →
  :class:`~fleet.messages.CommandAnswer`.
- ``await fleet_command(bus, keys, "stop"|"resume", by, timeout)`` →
  :class:`FleetCommandResult` (every robot's answer, and the members that gave none).
- ``await roster_change(bus, keys, op, robot, at, by, timeout, radius)`` →
  :class:`RosterResult`; :func:`check_change` is its check before sending (also used by
  the dashboard to refuse at once).

Nothing here prints or exits: the callers turn answers into lines, JSON or pages.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import secrets
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fleet.keys import ANY, Keys
from fleet.messages import CommandAnswer, RobotCommand, Task, TaskState

DELAYED_S = 1.0
"""A body this much (s) behind its plan is shown as delayed."""


class OperatorBus(Protocol):
    """What the operator functions need of a bus (:class:`fleet.bus.Bus` has it)."""

    async def get(
        self, selector: str, payload: bytes | None, timeout: float, first: bool = False
    ) -> list[bytes]: ...

    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key: str, handler: Callable[[str, bytes], None]) -> None: ...


class FleetRow(BaseModel):
    """One robot as ``cobra fleet list`` shows it (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")
    robot: str
    member: bool
    acceptor: bool
    answered: bool
    state: str
    """One word: silent, joining, idle, waiting, planning, moving, paused, stopped, delayed."""
    joined: bool = False
    phase: str | None = None
    endpoint: str | None = None
    position: tuple[float, float] | None = None
    task: str | None = None
    stop: int | None = None
    queue: list[str] = Field(default_factory=list)
    heard: float | None = None
    """When its status answer came (Unix s; None: it gave none)."""
    t: float | None = None
    """Its fleet time in that answer (s)."""
    ballot: list[Any] | None = None
    seq: int | None = None
    token: str | None = None
    paused: bool = False
    holds: list[str] = Field(default_factory=list)
    late_s: float = 0.0
    stopped: bool = False
    delayed: bool = False


class TaskAnswer(BaseModel):
    """A robot's answer to a task (``answered=False``: none came; ``robot``: who got it)."""

    model_config = ConfigDict(extra="forbid")
    robot: str | None
    accepted: bool
    task_id: str | None = None
    reason: str | None = None
    answered: bool = True


class CancelAnswer(BaseModel):
    """A robot's answer to a cancel."""

    model_config = ConfigDict(extra="forbid")
    robot: str | None
    cancelled: bool
    task_id: str
    reason: str | None = None
    answered: bool = True


class FleetCommandResult(BaseModel):
    """``fleet stop|resume``: every answer, and the roster members that gave none."""

    model_config = ConfigDict(extra="forbid")
    command: str
    answers: list[CommandAnswer]
    silent: list[str] = Field(default_factory=list)


class RosterResult(BaseModel):
    """A roster change's outcome: ``ok`` (in force), refused, or nobody confirmed it."""

    model_config = ConfigDict(extra="forbid")
    ok: bool
    change_id: str
    by_robot: str | None = None
    reason: str = ""
    confirmed: bool = True


def natural(name: str) -> tuple[Any, ...]:
    """Sort key: ``r2`` before ``r10``."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


# ------------------------------------------------------------------ reading
async def statuses(bus: OperatorBus, keys: Keys, timeout: float) -> list[dict[str, Any]]:
    """Every status answer (:meth:`agents.robot.RobotNode.status`), with ``heard``."""
    out = []
    for data in await bus.get(keys.status(ANY), None, timeout=timeout):
        try:
            st = json.loads(data)
        except ValueError:
            continue
        if isinstance(st, dict) and isinstance(st.get("robot"), str):
            st["heard"] = time.time()
            out.append(st)
    return out


def newest_roster(answers: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The newest roster among status answers (by its version), None if none has one."""
    rosters = [a["roster"] for a in answers if _is_roster(a.get("roster"))]
    if not rosters:
        return None
    top: dict[str, Any] = max(rosters, key=_version)
    return top


def _is_roster(r: Any) -> bool:
    return isinstance(r, dict) and {"version", "members", "ends"} <= set(r)


def _version(r: Mapping[str, Any]) -> tuple[tuple[Any, ...], int]:
    return (tuple(r["version"][0]), int(r["version"][1]))


def row_of(st: Mapping[str, Any], roster: Mapping[str, Any] | None) -> FleetRow:
    """A status answer as a row (``roster``: the fleet's newest one)."""
    r = str(st["robot"])
    members = set(roster["members"]) if roster else set()
    acceptors = set(roster.get("acceptors", [])) if roster else set()
    own = st.get("roster") if _is_roster(st.get("roster")) else None
    pos = st.get("position")
    late = float(st.get("late_s") or 0.0)
    paused, stopped = bool(st.get("paused")), bool(st.get("stopped"))
    joined, phase = bool(st.get("joined")), st.get("phase")
    if not joined:
        state = "joining"
    elif paused:
        state = "paused"
    elif stopped:
        state = "stopped"
    elif late >= DELAYED_S:
        state = "delayed"
    else:
        state = str(phase)
    return FleetRow(
        robot=r, member=r in members, acceptor=r in acceptors, answered=True, state=state,
        joined=joined, phase=phase, endpoint=st.get("at"),
        position=(float(pos[0]), float(pos[1])) if isinstance(pos, list) and len(pos) == 2
        else None,
        task=st.get("current"), stop=st.get("stop"), queue=list(st.get("queue") or []),
        heard=st.get("heard"), t=st.get("t"),
        ballot=own["version"][0] if own else None, seq=own["version"][1] if own else None,
        token=st.get("token"), paused=paused, holds=list(st.get("holds") or []),
        late_s=late, stopped=stopped, delayed=late >= DELAYED_S,
    )  # fmt: skip


async def fleet_list(bus: OperatorBus, keys: Keys, timeout: float = 2.0) -> list[FleetRow]:
    """Every robot that answers, and the silent members of the newest roster (module
    docstring), sorted by name."""
    answers = await statuses(bus, keys, timeout)
    roster = newest_roster(answers)
    rows = {a["robot"]: row_of(a, roster) for a in answers}
    if roster is not None:
        acceptors = set(roster.get("acceptors", []))
        for m in roster["members"]:
            if m not in rows:
                end = roster["ends"].get(m)
                rows[m] = FleetRow(robot=m, member=True, acceptor=m in acceptors,
                                   answered=False, state="silent",
                                   position=(end[0], end[1]) if end else None)  # fmt: skip
    return [rows[r] for r in sorted(rows, key=natural)]


async def task_list(
    bus: OperatorBus,
    keys: Keys,
    robot: str | None = None,
    state: str | None = None,
    timeout: float = 2.0,
) -> list[TaskState]:
    """The task records the robots serve (module docstring), by the time they entered
    their state; ``robot``/``state``: only those."""
    out: list[TaskState] = []
    for data in await bus.get(keys.all_task_lists, None, timeout=timeout):
        try:
            raw = json.loads(data)
        except ValueError:
            continue
        for rec in raw if isinstance(raw, list) else [raw]:
            try:
                ts = TaskState.model_validate(rec)
            except ValidationError:
                continue
            if (robot is None or ts.robot == robot) and (state is None or ts.state == state):
                out.append(ts)
    return sorted(out, key=lambda s: (min(s.times.values(), default=s.t), s.task_id))


# ------------------------------------------------------------------ tasks
def nearest_idle(
    rows: list[FleetRow], goal: tuple[float, float], exclude: frozenset[str] = frozenset()
) -> FleetRow | None:
    """The idle robot (joined, not paused, nothing current or queued) standing nearest to
    ``goal`` in a straight line (ties: by name); None if none is idle."""
    idle = [
        r for r in rows
        if r.answered and r.joined and r.phase == "idle" and not r.paused and not r.queue
        and r.task is None and r.position is not None and r.robot not in exclude
    ]  # fmt: skip
    if not idle:
        return None

    def dist(r: FleetRow) -> tuple[float, tuple[Any, ...]]:
        assert r.position is not None
        return (math.hypot(r.position[0] - goal[0], r.position[1] - goal[1]), natural(r.robot))

    return min(idle, key=dist)


async def put_task(
    bus: OperatorBus,
    keys: Keys,
    robot: str | None,
    task: Task,
    by: str,
    timeout: float = 3.0,
    endpoints: Mapping[str, tuple[float, float]] | None = None,
) -> TaskAnswer:
    """Give ``task`` to ``robot`` (None: the nearest idle one, ``endpoints`` needed) and
    return its answer. A task without an id gets ``<robot>-<random>``."""
    if robot is None:
        if endpoints is None or task.stops[0] not in endpoints:
            why = f"goal {task.stops[0]!r} is not an endpoint of the site"
            return TaskAnswer(robot=None, accepted=False, task_id=task.task_id, reason=why,
                              answered=False)  # fmt: skip
        best = nearest_idle(await fleet_list(bus, keys, timeout), endpoints[task.stops[0]])
        if best is None:
            return TaskAnswer(robot=None, accepted=False, task_id=task.task_id,
                              reason="no robot is idle", answered=False)  # fmt: skip
        robot = best.robot
    if task.task_id is None:
        task = task.model_copy(update={"task_id": f"{robot}-{secrets.token_hex(3)}"})
    payload = task.model_dump_json(exclude_none=True).encode()
    replies = await bus.get(keys.task(robot, by), payload, timeout=timeout, first=True)
    if not replies:
        return TaskAnswer(robot=robot, accepted=False, task_id=task.task_id,
                          reason=f"{robot} did not answer within {timeout:g} s",
                          answered=False)  # fmt: skip
    ans = _dict(replies[0])
    return TaskAnswer(robot=robot, accepted=bool(ans.get("accepted")),
                      task_id=ans.get("task_id") or task.task_id,
                      reason=ans.get("reason"))  # fmt: skip


async def owners(bus: OperatorBus, keys: Keys, task_id: str, timeout: float) -> list[str]:
    """The robots that know task ``task_id``."""
    found = set()
    for data in await bus.get(keys.task_status(task_id), None, timeout=timeout):
        rec = _dict(data)
        if rec.get("task_id") == task_id and isinstance(rec.get("robot"), str):
            found.add(rec["robot"])
    return sorted(found, key=natural)


async def cancel_task(
    bus: OperatorBus,
    keys: Keys,
    task_id: str,
    by: str,
    robot: str | None = None,
    timeout: float = 3.0,
) -> CancelAnswer:
    """Cancel ``task_id`` at ``robot`` (None: the one robot that knows it)."""
    if robot is None:
        who = await owners(bus, keys, task_id, timeout)
        if len(who) != 1:
            why = f"no robot knows task {task_id!r}"
            if who:
                why = f"task {task_id!r} is known to {', '.join(who)}: name the robot"
            return CancelAnswer(robot=None, cancelled=False, task_id=task_id, reason=why,
                                answered=False)  # fmt: skip
        robot = who[0]
    payload = json.dumps({"cancel": task_id}).encode()
    replies = await bus.get(keys.task(robot, by), payload, timeout=timeout, first=True)
    if not replies:
        return CancelAnswer(robot=robot, cancelled=False, task_id=task_id,
                            reason=f"{robot} did not answer within {timeout:g} s",
                            answered=False)  # fmt: skip
    ans = _dict(replies[0])
    return CancelAnswer(robot=robot, cancelled=bool(ans.get("cancelled")), task_id=task_id,
                        reason=ans.get("reason"))  # fmt: skip


# ------------------------------------------------------------------ pause, stop
def _answer(robot: str, data: bytes) -> CommandAnswer:
    raw = _dict(data)
    try:
        return CommandAnswer.model_validate({"robot": robot, **raw})
    except ValidationError:
        return CommandAnswer(robot=robot, ok=False, paused=False, reason="unreadable answer")


async def robot_command(
    bus: OperatorBus,
    keys: Keys,
    robot: str,
    command: Literal["pause", "resume"],
    by: str,
    timeout: float = 3.0,
) -> CommandAnswer:
    """Pause or resume one robot; its answer (``ok=False``, reason: none came)."""
    payload = RobotCommand(command=command).model_dump_json().encode()
    replies = await bus.get(keys.task(robot, by), payload, timeout=timeout, first=True)
    if not replies:
        return CommandAnswer(robot=robot, ok=False, paused=False,
                             reason=f"{robot} did not answer within {timeout:g} s")  # fmt: skip
    return _answer(robot, replies[0])


async def fleet_command(
    bus: OperatorBus,
    keys: Keys,
    command: Literal["stop", "resume"],
    by: str,
    timeout: float = 3.0,
) -> FleetCommandResult:
    """Pause (``stop``) or resume every robot at once; the members that did not answer
    are listed (they are not stopped: a robot that was down hears nothing of it)."""
    rows = await fleet_list(bus, keys, timeout)
    cmd = RobotCommand(command="pause" if command == "stop" else "resume", scope="fleet")
    replies = await bus.get(keys.task(ANY, by), cmd.model_dump_json().encode(), timeout=timeout)
    answers = []
    for data in replies:
        raw = _dict(data)
        if isinstance(raw.get("robot"), str):
            answers.append(_answer(raw["robot"], data))
    heard = {a.robot for a in answers}
    silent = [r.robot for r in rows if r.member and r.robot not in heard]
    answers.sort(key=lambda a: natural(a.robot))
    return FleetCommandResult(command=command, answers=answers, silent=silent)


# ------------------------------------------------------------------ roster
def check_change(
    op: str,
    robot: str,
    at: tuple[float, float] | None,
    rosters: list[dict[str, Any]],
    radius: float,
) -> str | None:
    """Why ``op robot`` (``at``: where an added robot stands, m) cannot be right by the
    newest of ``rosters`` (the robots' status answers, :meth:`agents.robot.RobotNode.roster`),
    or None (also when no robot answered: nothing to check against). An added robot must
    not stand within two radii of where Φ has another robot end up (parked, or the
    reservation of one not joined yet, ghosts included) of that newest version."""
    from token_protocol.actions import ghost_owner

    if not rosters:
        return None
    top = max(_version(r) for r in rosters)
    newest = [r for r in rosters if _version(r) == top]
    members = set(newest[0]["members"])
    if op == "add" and robot in members:
        return f"{robot} is already a member of the fleet ({len(members)} members)"
    if op == "remove" and robot not in members:
        shown = ", ".join(sorted(members)[:12]) + (", ..." if len(members) > 12 else "")
        return f"{robot} is not a member of the fleet (members: {shown})"
    if op == "add" and at is not None:
        for r in newest:
            for key, (x, y) in sorted(r["ends"].items()):
                owner = ghost_owner(key) or key
                d = math.hypot(x - at[0], y - at[1])
                if owner != robot and d < 2 * radius:
                    return (f"--at is taken: {owner} stands or ends {d:.2f} m from there "
                            "(its reservation in Φ)")  # fmt: skip
    return None


async def fleet_rosters(bus: OperatorBus, keys: Keys, timeout: float = 2.0) -> list[dict[str, Any]]:
    """The rosters the live robots report in their status (see :func:`check_change`)."""
    return [a["roster"] for a in await statuses(bus, keys, timeout) if _is_roster(a.get("roster"))]


class RosterRefused(ValueError):
    """The change is wrong by the fleet's newest roster (:func:`check_change`): not sent."""


async def roster_change(
    bus: OperatorBus,
    keys: Keys,
    op: Literal["add", "remove"],
    robot: str,
    at: tuple[float, float] | None,
    by: str,
    timeout: float = 15.0,
    radius: float = 0.0,
) -> RosterResult:
    """Add or remove ``robot`` (``at``: where it stands, m) and wait until a robot reports
    the change in force or refused. :class:`RosterRefused` (nothing sent) if
    :func:`check_change` finds it wrong."""
    from token_protocol.token_messages import RosterChange, encode

    change = RosterChange(op=op, robot=robot, change_id=secrets.token_hex(6), t=time.time(),
                          at=list(at) if at is not None else None)  # fmt: skip
    done: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()

    def on_event(key: str, data: bytes) -> None:
        ev = _dict(data)
        if ev.get("kind") in ("roster", "rejected") and ev.get("task_id") == change.change_id:
            if not done.done():
                done.set_result(ev)

    why = check_change(op, robot, at, await fleet_rosters(bus, keys), radius)
    if why is not None:
        raise RosterRefused(why)
    bus.subscribe(keys.all_events, on_event)
    await asyncio.sleep(0.2)  # the subscription reaches the router
    end = time.monotonic() + timeout
    while time.monotonic() < end and not done.done():
        bus.put(keys.roster_by(by), encode(change))  # repeated: a holder may be between turns
        try:
            ev = await asyncio.wait_for(asyncio.shield(done), timeout=1.0)
        except TimeoutError:
            continue
        reason = str(ev.get("reason") or "")
        refused = ev.get("kind") == "rejected" or bool(ev.get("refused"))
        return RosterResult(ok=not refused, change_id=change.change_id,
                            by_robot=ev.get("robot"), reason=reason)  # fmt: skip
    why = f"no robot confirmed '{op} {robot}' within {timeout:g} s"
    return RosterResult(ok=False, change_id=change.change_id, confirmed=False, reason=why)


def _dict(data: bytes) -> dict[str, Any]:
    try:
        raw = json.loads(data)
    except ValueError:
        return {}
    return raw if isinstance(raw, dict) else {}
