"""What the console's buttons do: one coroutine per action, on the view's loop.

Each takes ``(console, bus, operator, request)`` (``bus``: the session acting as
``operator``), checks the request (one-line :class:`ActionError` on bad
input), sends the order on the operator's own key and returns the fleet's answer as one
line, or raises :class:`ActionError` with the reason it was refused.

The orders are :mod:`fleet.operator`'s (the same as ``cobra task|robot|fleet``):

* ``task``: ``robot`` (a name, or ``"any"``: the idle robot nearest the first goal, by
  :func:`fleet.operator.nearest_idle` over the console's statuses), ``goals`` (endpoint
  names in order: several make a multi-stop task), ``if_busy``;
* ``cancel``: ``task_id`` (its robot from the board, or ``robot``);
* ``pause`` / ``resume``: one robot (``robot``);
* ``stop`` / ``go``: the whole fleet (every robot it knows, each on its own key);
* ``add`` / ``remove``: a roster change (``robot``, ``at``: an endpoint), checked by
  :func:`fleet.operator.check_change`, sent as ``roster_change`` sends it and confirmed
  by the holder's ``roster`` event (:func:`act_roster` says why not through it).
"""

from __future__ import annotations

import asyncio
import json
import secrets
import time
from typing import Any, Literal, Protocol

from fleet.bus import Bus
from fleet.keys import Keys
from planner.environment import Environment
from viz.board import Board


class ActionError(Exception):
    """An action the console refuses (one line: bad input, no right, nobody answered)."""


class Console(Protocol):
    """What an action needs of the console (:class:`viz.console.Console`)."""

    keys: Keys
    env: Environment | None
    board: Board

    def check_robot(self, name: Any) -> str: ...

    def check_endpoint(self, name: Any, what: str = "goal") -> str: ...

    def nearest_idle(self, goal: str) -> str | None: ...

    def robots_known(self) -> list[str]: ...

    def rosters(self) -> list[dict[str, Any]]: ...

    async def ask_status(self, timeout: float = 1.0) -> None: ...

    def expect(self, change_id: str) -> asyncio.Future[dict[str, Any]]: ...

    def unexpect(self, change_id: str) -> None: ...


MAX_GOALS = 20
"""Stops one task may have."""
ROSTER_TIMEOUT = 15.0
"""Wall seconds a roster change may take to be confirmed."""
QUERY_TIMEOUT = 3.0
"""Wall seconds a robot has to answer an order."""


def _error(text: str) -> Exception:
    return ActionError(text)


def goals_of(console: Console, req: dict[str, Any]) -> list[str]:
    """The request's goals (a list, or one string of names split by commas or spaces)."""
    raw = req.get("goals")
    if isinstance(raw, str):
        raw = raw.replace(",", " ").split()
    if not isinstance(raw, list) or not raw:
        raise _error("goals: give at least one endpoint (type it, or click one on the map)")
    if len(raw) > MAX_GOALS:
        raise _error(f"goals: at most {MAX_GOALS} stops, got {len(raw)}")
    return [console.check_endpoint(g) for g in raw]


def _task_message(goals: list[str], if_busy: Literal["wait", "reject"]) -> Any:
    from pydantic import ValidationError

    from fleet.messages import Task

    try:
        if len(goals) == 1:
            return Task(goal=goals[0], if_busy=if_busy)
        return Task(goal=goals[-1], goals=goals, if_busy=if_busy)
    except ValidationError as exc:
        raise _error(f"task: {exc.errors()[0]['msg']}") from None


async def act_task(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Give a robot (or the nearest idle one) a task of one or several stops."""
    from fleet.operator import put_task

    goals = goals_of(console, req)
    busy = req.get("if_busy", "wait")
    if busy not in ("wait", "reject"):
        raise _error("if_busy must be 'wait' or 'reject'")
    task = _task_message(goals, "wait" if busy == "wait" else "reject")
    who = req.get("robot")
    if who in (None, "", "any"):
        robot = console.nearest_idle(goals[0])
        if robot is None:
            raise _error("no idle robot: every joined robot has a task, is paused, or is silent")
    else:
        robot = console.check_robot(who)
    ans = await put_task(bus, console.keys, robot, task, operator, QUERY_TIMEOUT)
    route = " → ".join(goals)
    if not ans.accepted:
        raise _error(f"{robot} rejected the task to {route}: {ans.reason}"
                     if ans.answered else str(ans.reason))  # fmt: skip
    return f"{robot} accepted task {ans.task_id} to {route}"


async def act_cancel(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Cancel a task that has not departed."""
    from fleet.operator import cancel_task

    tid = req.get("task_id")
    if not isinstance(tid, str) or not tid or any(c in tid for c in "/*$?# "):
        raise _error("task_id: give the id of a task")
    robot = req.get("robot")
    if not robot:
        rec = console.board.tasks.get(tid)
        robot = rec["robot"] if rec is not None else None
    owner = console.check_robot(robot) if robot else None
    ans = await cancel_task(bus, console.keys, tid, operator, owner, QUERY_TIMEOUT)
    if not ans.cancelled:
        raise _error(f"{ans.robot} did not cancel task {tid}: {ans.reason}"
                     if ans.answered else str(ans.reason))  # fmt: skip
    return f"{ans.robot} cancelled task {tid}"


async def act_robot(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Pause a robot (it stops at its next safe point) or resume it."""
    from fleet.operator import robot_command

    robot = console.check_robot(req.get("robot"))
    cmd: Literal["pause", "resume"] = "pause" if req["op"] == "pause" else "resume"
    ans = await robot_command(bus, console.keys, robot, cmd, operator, QUERY_TIMEOUT)
    if not ans.ok:
        raise _error(f"{robot} did not {cmd}: {ans.reason}")
    await console.ask_status()  # the table shows it at once
    held = f" (held by {', '.join(ans.holds)})" if ans.holds else ""
    return f"{robot} {'paused' if ans.paused else 'resumed'}{held}"


async def act_fleet(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Stop (pause every robot, as a fleet stop) or resume the fleet.

    Each robot the console knows of is asked on its own task key (as
    ``fleet.operator.fleet_command`` does with one query on ``robots/*/task/<by>``), so
    a known robot that does not answer is named in the answer."""
    from fleet.messages import CommandAnswer, RobotCommand

    stop = req["op"] == "stop"
    cmd = RobotCommand(command="pause" if stop else "resume", scope="fleet")
    payload = cmd.model_dump_json().encode()
    robots = console.robots_known()
    if not robots:
        raise _error("no robot known yet: nothing sent")
    asks = [bus.get(console.keys.task(r, operator), payload, QUERY_TIMEOUT, first=True)
            for r in robots]  # fmt: skip
    answers, silent = [], []
    for r, replies in zip(robots, await asyncio.gather(*asks), strict=True):
        if not replies:
            silent.append(r)
            continue
        try:
            answers.append(CommandAnswer.model_validate({**json.loads(replies[0]), "robot": r}))
        except ValueError:
            silent.append(r)
    await console.ask_status()
    refused = [a for a in answers if not a.ok]
    what = "stopped" if stop else "resumed"
    text = f"fleet {what}: {len(answers) - len(refused)} of {len(robots)} robots"
    if refused:
        text += "; refused: " + ", ".join(f"{a.robot} ({a.reason})" for a in refused)
    if silent:
        text += "; no answer from " + ", ".join(silent)
    if not answers or refused:
        raise _error(text)
    return text


async def act_roster(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Add a robot to the roster (standing at endpoint ``at``) or remove one.

    Checked with :func:`fleet.operator.check_change` against the rosters of the
    console's statuses, then sent as ``fleet.operator.roster_change`` does (again each
    second: a holder may be between turns) and confirmed by the holder's event, which the
    console already follows (``roster_change`` itself asks every status again and
    subscribes anew on every call, and the bus cannot unsubscribe)."""
    from fleet.operator import check_change
    from token_protocol.token_messages import RosterChange, encode

    op = req["op"]
    robot = console.check_robot(req.get("robot"))
    at = None
    if req.get("at"):
        name = console.check_endpoint(req["at"], "at")
        if console.env is None:
            raise _error("at: the view has no --env to find the endpoint in")
        x, y = console.env.endpoint_position(name)
        at = (float(x), float(y))
    elif op == "add":
        raise _error("add: say at which endpoint the robot stands")
    radius = console.env.robot.radius if console.env is not None else 0.0
    why = check_change(op, robot, at, console.rosters(), radius)
    if why is not None:
        raise _error(f"{op} {robot}: {why}; nothing sent")
    change = RosterChange(op=op, robot=robot, change_id=secrets.token_hex(6), t=time.time(),
                          at=list(at) if at is not None else None)  # fmt: skip
    done = console.expect(change.change_id)
    end = time.monotonic() + ROSTER_TIMEOUT
    try:
        while time.monotonic() < end:
            bus.put(console.keys.roster_by(operator), encode(change))
            try:
                ev = await asyncio.wait_for(asyncio.shield(done), timeout=1.0)
            except TimeoutError:
                continue
            reason = str(ev.get("reason") or "")
            if ev.get("kind") == "rejected" or ev.get("refused"):
                raise _error(f"{op} {robot} refused by {ev.get('robot')}: {reason}")
            await console.ask_status()
            return f"roster: {reason} (by {ev.get('robot')})"
    finally:
        console.unexpect(change.change_id)
    raise _error(f"no robot confirmed '{op} {robot}' within {ROSTER_TIMEOUT:g} s")


ACTIONS = {
    "task": act_task, "cancel": act_cancel, "pause": act_robot, "resume": act_robot,
    "stop": act_fleet, "go": act_fleet, "add": act_roster, "remove": act_roster,
}  # fmt: skip
"""The console's actions by name (the page's ``op``; ``go``: resume the fleet)."""
