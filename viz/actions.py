"""What the console's buttons do: one coroutine per action, on the view's loop.

Each takes ``(console, bus, operator, request)`` (``bus``: the session acting as
``operator``), checks the request (one-line :class:`viz.console.ActionError` on bad
input), sends the order on the operator's own key and returns the fleet's answer as one
line, or raises :class:`~viz.console.ActionError` with the reason it was refused.

* ``task``: ``robot`` (a name, or ``"any"``: the idle robot nearest the first goal),
  ``goals`` (endpoint names in order), ``if_busy``;
* ``cancel``: ``task_id`` (its robot from the board, or ``robot``);
* ``add`` / ``remove``: a roster change (``robot``, ``at``: an endpoint), confirmed by
  the holder's ``roster`` event.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import time
from typing import TYPE_CHECKING, Any

from fleet.bus import Bus

if TYPE_CHECKING:
    from viz.console import Console

MAX_GOALS = 20
"""Stops one task may have."""
ROSTER_TIMEOUT = 6.0
"""Wall seconds a roster change may take to be confirmed."""
QUERY_TIMEOUT = 3.0
"""Wall seconds a robot has to answer an order."""


def _error(text: str) -> Exception:
    from viz.console import ActionError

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


async def act_task(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Give a robot (or the nearest idle one) a task."""
    from pydantic import ValidationError

    from fleet.messages import Task

    goals = goals_of(console, req)
    if_busy = req.get("if_busy", "wait")
    if if_busy not in ("wait", "reject"):
        raise _error("if_busy must be 'wait' or 'reject'")
    who = req.get("robot")
    if who in (None, "", "any"):
        robot = console.nearest_idle(goals[0])
        if robot is None:
            raise _error("no idle robot: every joined robot has a task (or none answers)")
    else:
        robot = console.check_robot(who)
    if len(goals) > 1:
        raise _error("multi-stop tasks are not supported by this fleet's task message yet")
    tid = f"{robot}-{secrets.token_hex(3)}"
    try:
        task = Task(goal=goals[0], task_id=tid, if_busy=if_busy)
    except ValidationError as exc:
        raise _error(f"task: {exc.errors()[0]['msg']}") from None
    payload = task.model_dump_json(exclude_none=True).encode()
    replies = await bus.get(console.keys.task(robot, operator), payload, QUERY_TIMEOUT, first=True)
    if not replies:
        raise _error(f"{robot} did not answer within {QUERY_TIMEOUT:g} s")
    verdict = json.loads(replies[0])
    if not verdict.get("accepted"):
        raise _error(f"{robot} rejected the task to {goals[0]}: {verdict.get('reason')}")
    return f"{robot} accepted task {verdict.get('task_id', tid)} to {' → '.join(goals)}"


async def act_cancel(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Cancel a task that has not departed."""
    tid = req.get("task_id")
    if not isinstance(tid, str) or not tid or any(c in tid for c in "/*$?# "):
        raise _error("task_id: give the id of a task")
    robot = req.get("robot")
    if not robot:
        rec = console.board.tasks.get(tid)
        if rec is None:
            raise _error(f"no task {tid!r} on the board: give its robot")
        robot = rec["robot"]
    robot = console.check_robot(robot)
    payload = json.dumps({"cancel": tid}).encode()
    replies = await bus.get(console.keys.task(robot, operator), payload, QUERY_TIMEOUT, first=True)
    if not replies:
        raise _error(f"{robot} did not answer within {QUERY_TIMEOUT:g} s")
    answer = json.loads(replies[0])
    if not answer.get("cancelled"):
        raise _error(f"{robot} did not cancel task {tid}: {answer.get('reason')}")
    return f"{robot} cancelled task {tid}"


async def act_roster(console: Console, bus: Bus, operator: str, req: dict[str, Any]) -> str:
    """Add a robot to the roster (standing at endpoint ``at``) or remove one."""
    from token_protocol.token_messages import RosterChange, encode

    op = req["op"]
    robot = console.check_robot(req.get("robot"))
    at = None
    if req.get("at"):
        name = console.check_endpoint(req["at"], "at")
        if console.env is None:
            raise _error("at: the view has no --env to find the endpoint in")
        at = [float(v) for v in console.env.endpoint_position(name)]
    elif op == "add":
        raise _error("add: say at which endpoint the robot stands")
    roster = console.board.roster()
    if roster is not None:
        if op == "add" and robot in roster["members"]:
            raise _error(f"{robot} is already a member of the fleet; nothing sent")
        if op == "remove" and robot not in roster["members"]:
            raise _error(f"{robot} is not a member of the fleet; nothing sent")
    change = RosterChange(op=op, robot=robot, change_id=secrets.token_hex(6), t=time.time(),
                          at=at)  # fmt: skip
    done = console.expect(change.change_id)
    end = time.monotonic() + ROSTER_TIMEOUT
    try:
        while time.monotonic() < end:
            # sent again each second: a holder may be between turns
            bus.put(console.keys.roster_by(operator), encode(change))
            try:
                ev = await asyncio.wait_for(asyncio.shield(done), timeout=1.0)
            except TimeoutError:
                continue
            reason = str(ev.get("reason") or "")
            if ev.get("kind") == "rejected" or ev.get("refused"):
                raise _error(f"{op} {robot} refused by {ev.get('robot')}: {reason}")
            return f"roster: {reason} (by {ev.get('robot')})"
    finally:
        console.unexpect(change.change_id)
    raise _error(f"no robot confirmed '{op} {robot}' within {ROSTER_TIMEOUT:g} s")


ACTIONS = {"task": act_task, "cancel": act_cancel, "add": act_roster, "remove": act_roster}
"""The console's actions by name (the page's ``op``)."""
