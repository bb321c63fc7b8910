"""``cobra task``: give a live fleet a task, follow it, ask how it is doing, cancel it.

    cobra task put r3 E17 [--deadline S] [--id ID] [--if-busy wait|reject] [--wait]
    cobra task put r3 E5 E17 --dwell 10 [--busy-timeout S]   (stops in order)
    cobra task put any E17 [--env warehouse]                 (the nearest idle robot)
    cobra task list [--robot r3] [--state queued] [--json]
    cobra task status ID
    cobra task cancel ID
    cobra task watch [--robot r3] [--for S]

Every subcommand takes ``--connect`` (the fleet's router) and ``--fleet``; ``--secure
DIR`` connects over mutual TLS as operator ``$COBRA_OPERATOR`` (default ``operator``) with
its certificate in DIR (``cobra secure init``; ``deploy/local.py --secure`` makes one in
its log folder as ``certs``), and tasks go on that operator's key. Events are read with
an advanced subscriber (:mod:`fleet.bus`): ``watch`` first prints the robots' recent
events (their caches), then live ones, and what it missed while the router was away;
a loss it cannot recover is printed as such. Bad input (an unknown robot or task, a
malformed goal) is one line on stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import secrets
import signal
import sys
import time
from typing import Any

from cobra_cli.common import UserError, fleet_options, run_as_operator
from fleet.acl import operator_name
from fleet.keys import robot_of
from fleet.messages import TASK_ID

TERMINAL = ("arrived", "rejected", "cancelled")
STATES = ("accepted", "queued", "planned", "departed", "arrived", "rejected", "cancelled")


def register(sub: Any) -> None:
    """Register ``task`` and its subcommands."""
    p = sub.add_parser("task", help="put, follow, query or cancel a task of a live fleet")
    tsub = p.add_subparsers(dest="task_command", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        fleet_options(q, 3.0, "query timeout (wall s)")

    put = tsub.add_parser(
        "put",
        help="give a robot a relocation task (one goal, or several stops in order)",
        description="Give a robot a task: go to one endpoint, or visit several in order.",
    )
    put.add_argument(
        "robot", help="robot name, e.g. r3, or 'any': the nearest idle robot (see --env)"
    )
    put.add_argument(
        "goal", nargs="+", help="endpoint to go to, e.g. E17; several: stops in that order"
    )
    put.add_argument(
        "--dwell",
        default=None,
        metavar="S[,S...]",
        help="seconds (fleet) to stand at each stop but the last: one value, or one per stop",
    )
    put.add_argument(
        "--busy-timeout",
        type=float,
        default=None,
        metavar="S",
        help="with --if-busy wait: reject the task if its goal is still another robot's "
        "destination after S fleet s",
    )
    put.add_argument(
        "--env",
        default="warehouse",
        help="the fleet's site (for 'any': where the robots and the goal are)",
    )
    put.add_argument("--deadline", type=float, default=None, help="deadline (fleet s from now)")
    put.add_argument("--id", default=None, help="task id (default: <robot>-<random>)")
    put.add_argument(
        "--if-busy",
        choices=("wait", "reject"),
        default="wait",
        help="when the goal is another robot's destination (default wait); reject: wait "
        "for the robot's verdict, exit 1 if it refuses",
    )
    put.add_argument("--wait", action="store_true", help="print its events until it ends")
    put.add_argument(
        "--wait-timeout",
        type=float,
        default=600.0,
        help="give up waiting after (wall s); also how long --if-busy reject waits for the "
        "robot's verdict (it knows whether the goal is taken once it plans)",
    )
    common(put)
    put.set_defaults(func=cmd_put)

    ls = tsub.add_parser(
        "list",
        help="every task the robots keep: one line each (oldest first)",
        description="Every task the live robots keep a record of, one line each.",
    )
    ls.add_argument("--robot", default=None, help="only this robot's tasks")
    ls.add_argument("--state", default=None, choices=STATES, help="only tasks in this state")
    ls.add_argument("--json", action="store_true", help="one JSON record per line")
    common(ls)
    ls.set_defaults(func=cmd_list)

    st = tsub.add_parser("status", help="the state of a task, with times")
    st.add_argument("id", help="task id")
    st.add_argument("--json", action="store_true", help="print the robot's JSON record")
    common(st)
    st.set_defaults(func=cmd_status)

    ca = tsub.add_parser("cancel", help="cancel a task whose trajectory is not committed yet")
    ca.add_argument("id", help="task id")
    ca.add_argument("--robot", default=None, help="the robot owning it (default: ask)")
    common(ca)
    ca.set_defaults(func=cmd_cancel)

    w = tsub.add_parser("watch", help="print task events as they happen (recent ones first)")
    w.add_argument("--robot", default=None, help="only this robot's events")
    w.add_argument("--history", type=int, default=10, help="recent events per robot first")
    w.add_argument("--for", dest="duration", type=float, default=None, help="stop after (wall s)")
    common(w)
    w.set_defaults(func=cmd_watch)


# ---------------------------------------------------------------- formatting
def format_event(ev: Any) -> str:
    """One readable line for a robot's event (:class:`fleet.messages.Event`)."""
    head = f"t={ev.t:8.1f}  {ev.robot:<5} {ev.kind:<9}"
    if ev.kind == "joined":
        return f"{head} at {ev.goal}"
    what = f" {ev.task_id or '-'}"
    if ev.goal:
        what += f" → {ev.goal}" if ev.kind != "arrived" else f" at {ev.goal}"
    if ev.kind == "planned" and ev.departure is not None and ev.arrival is not None:
        what += f" from {ev.start}, departs {ev.departure:.1f}, arrives {ev.arrival:.1f}"
    if ev.reason:
        what += f" ({ev.reason})"
    return head + what


def format_status(rec: dict[str, Any]) -> list[str]:
    """Readable lines for a robot's task record (:class:`agents.taskbook.TaskBook`)."""
    lines = [f"task {rec['task_id']} of {rec['robot']} to {rec['goal']}: {rec['state']}"]
    times = ", ".join(f"{k} {v:.1f}" for k, v in sorted(rec["times"].items(), key=_by_time))
    lines.append(f"  times (fleet s): {times}")
    if rec.get("departure") is not None and rec["state"] in ("planned", "departed"):
        lines.append(f"  departs {rec['departure']:.1f}, arrives {rec['arrival']:.1f}")
    if rec.get("reason"):
        lines.append(f"  reason: {rec['reason']}")
    if rec.get("replans"):
        lines.append(f"  planned again {rec['replans']} time(s)")
    return lines


def _by_time(item: tuple[str, float]) -> float:
    return item[1]


# ---------------------------------------------------------------- plumbing
def _keys(fleet: str) -> Any:
    from fleet.keys import Keys

    try:
        return Keys(fleet)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _robot(name: str) -> str:
    from fleet.keys import check_name

    try:
        return check_name("robot", name)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _task_id(tid: str) -> str:
    if not TASK_ID.match(tid):
        raise UserError(
            f"task id {tid!r} must be 1-128 characters without / * $ ? # or spaces, "
            "not starting with @"
        )
    return tid


async def _alive(bus: Any, keys: Any, robot: str, timeout: float) -> bool:
    return bool(await bus.get(keys.status(robot), None, timeout=timeout, first=True))


async def _records(bus: Any, keys: Any, tid: str, timeout: float) -> list[dict[str, Any]]:
    out = []
    for data in await bus.get(keys.task_status(tid), None, timeout=timeout):
        try:
            rec = json.loads(data)
        except ValueError:
            continue
        if isinstance(rec, dict) and rec.get("task_id") == tid:
            out.append(rec)
    return out


async def _settled(
    bus: Any, keys: Any, robot: str, tid: str, timeout: float, patience: float
) -> dict[str, Any] | None:
    """The robot's final answer to an accepted ``--if-busy reject`` task: whether its goal
    is another robot's destination is only known once the robot holds the token (Φ), so
    its record is read until it leaves ``accepted`` (planned: accepted; rejected or
    cancelled: not). A task queued behind one that waits for its goal is not decided
    before that one goes: then ``{"accepted": True, "behind": head task's record}``.
    None if it has not decided after ``patience`` wall s."""
    end = time.monotonic() + patience
    while time.monotonic() < end:
        for rec in await _records(bus, keys, tid, timeout):
            if rec.get("robot") != robot or rec.get("state") == "accepted":
                continue
            if rec["state"] in ("rejected", "cancelled"):
                return {"accepted": False, "reason": rec.get("reason") or rec["state"]}
            return {"accepted": True}
        status = await bus.get(keys.status(robot), None, timeout=timeout, first=True)
        queue = json.loads(status[0]).get("queue", []) if status else []
        if tid in queue and queue.index(tid) > 0:
            for head in await _records(bus, keys, queue[0], timeout):
                if head.get("robot") == robot and head.get("state") == "queued":
                    return {"accepted": True, "behind": head}
        await asyncio.sleep(0.2)
    return None


def _fail(text: str) -> int:
    print(f"cobra: {text}", file=sys.stderr)
    return 1


# ---------------------------------------------------------------- subcommands
def cmd_put(args: argparse.Namespace) -> int:
    """``cobra task put``."""
    from pydantic import ValidationError

    from fleet.messages import Event, Task
    from fleet.wire import WireError, from_json

    if args.robot == "any":
        return _put_any(args)
    keys, robot = _keys(args.fleet), _robot(args.robot)
    tid = _task_id(args.id) if args.id else f"{robot}-{secrets.token_hex(3)}"
    try:
        task = Task.model_validate(task_fields(args, tid))
    except ValidationError as exc:
        e = exc.errors()[0]
        flags = {"deadline_s": "--deadline", "task_id": "--id", "dwell_s": "--dwell",
                 "wait_timeout_s": "--busy-timeout"}  # fmt: skip
        where = flags.get(str(e["loc"][0]), "goal") if e["loc"] else "task"
        raise UserError(f"{where}: {e['msg'].removeprefix('Value error, ')}") from None

    async def body(bus: Any) -> int:
        if not await _alive(bus, keys, robot, args.timeout):
            raise UserError(f"no robot {robot!r} answers in fleet {args.fleet!r}")
        events: asyncio.Queue[Event] = asyncio.Queue()

        def on_event(key: str, data: bytes) -> None:
            try:
                ev = from_json(data, Event)
            except WireError:
                return
            if ev.task_id == tid and ev.robot == robot_of(key):  # only its robot says so
                events.put_nowait(ev)

        if args.wait:  # before the task goes out: its first events are not missed
            bus.subscribe_reliable(keys.events(robot), on_event, history=1)
            await asyncio.sleep(0.2)
        replies = await bus.get(
            keys.task(robot, operator_name()),
            task.model_dump_json(exclude_none=True).encode(),
            timeout=args.timeout,
            first=True,
        )
        if not replies:
            return _fail(f"{robot} did not answer within {args.timeout:g} s")
        verdict = json.loads(replies[0])
        if verdict.get("accepted") and task.if_busy == "reject":
            settled = await _settled(bus, keys, robot, tid, args.timeout, args.wait_timeout)
            if settled is None:
                return _fail(
                    f"{robot} accepted task {tid} but had not planned it after "
                    f"{args.wait_timeout:g} s: it may still be refused (cobra task status {tid})"
                )
            verdict = settled
        if not verdict.get("accepted"):
            return _fail(f"{robot} rejected task {tid}: {verdict.get('reason')}")
        line = f"{robot} accepted task {tid} to {task.goal}"
        if (head := verdict.get("behind")) is not None:  # --if-busy reject, not decided yet
            line += (
                f"; not decided yet: it waits behind task {head['task_id']} ({head['state']}: "
                f"{head.get('reason')}), and whether {task.goal} is free is known when its "
                f"turn comes (cobra task status {tid})"
            )
        print(line, flush=True)
        if not args.wait:
            return 0
        end = time.monotonic() + args.wait_timeout
        while True:
            try:
                ev = await asyncio.wait_for(events.get(), timeout=max(0.0, end - time.monotonic()))
            except TimeoutError:
                return _fail(f"task {tid} had not ended after {args.wait_timeout:g} s")
            if ev.kind == "accepted":
                continue  # said above
            print(format_event(ev), flush=True)
            if ev.kind in TERMINAL:
                return 0 if ev.kind == "arrived" else 1

    return run_as_operator(args, body)


def cmd_status(args: argparse.Namespace) -> int:
    """``cobra task status``."""
    keys, tid = _keys(args.fleet), _task_id(args.id)

    async def body(bus: Any) -> int:
        recs = await _records(bus, keys, tid, args.timeout)
        if not recs:
            raise UserError(f"no robot of fleet {args.fleet!r} knows task {tid!r}")
        for rec in recs:
            print(json.dumps(rec) if args.json else "\n".join(format_status(rec)))
        return 0

    return run_as_operator(args, body)


def cmd_cancel(args: argparse.Namespace) -> int:
    """``cobra task cancel``."""
    keys, tid = _keys(args.fleet), _task_id(args.id)
    given = _robot(args.robot) if args.robot else None

    async def body(bus: Any) -> int:
        robot = given
        if robot is None:
            owners = sorted({r["robot"] for r in await _records(bus, keys, tid, args.timeout)})
            if not owners:
                raise UserError(f"no robot of fleet {args.fleet!r} knows task {tid!r}")
            if len(owners) > 1:
                raise UserError(f"task {tid!r} is known to {', '.join(owners)}: give --robot")
            robot = owners[0]
        replies = await bus.get(
            keys.task(robot, operator_name()),
            json.dumps({"cancel": tid}).encode(),
            timeout=args.timeout,
            first=True,
        )
        if not replies:
            raise UserError(f"no robot {robot!r} answers in fleet {args.fleet!r}")
        answer = json.loads(replies[0])
        if not answer.get("cancelled"):
            return _fail(f"{robot} did not cancel task {tid}: {answer.get('reason')}")
        print(f"{robot} cancelled task {tid}")
        return 0

    return run_as_operator(args, body)


def cmd_watch(args: argparse.Namespace) -> int:
    """``cobra task watch``."""
    from fleet.messages import Event
    from fleet.wire import WireError, from_json

    keys = _keys(args.fleet)
    robot = _robot(args.robot) if args.robot else None
    if args.history < 1:
        raise UserError("--history must be at least 1")

    async def body(bus: Any) -> int:
        def on_event(key: str, data: bytes) -> None:
            try:
                ev = from_json(data, Event)
                if ev.robot != robot_of(key):
                    print(f"(dropped: an event on {key} names {ev.robot})", flush=True)
                    return
                print(format_event(ev), flush=True)
            except WireError as exc:
                print(f"(unreadable event on {key}: {exc})", flush=True)

        def on_miss(source: str, n: int) -> None:
            print(f"(lost for good: {n} event(s) on {source})", flush=True)

        key = keys.events(robot) if robot else keys.all_events
        bus.subscribe_reliable(key, on_event, history=args.history, on_miss=on_miss)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        try:
            await asyncio.wait_for(stop.wait(), timeout=args.duration)
        except TimeoutError:
            pass
        return 0

    return run_as_operator(args, body)


# ---------------------------------------------------------------- issue 29: stops, any, list
def task_fields(args: argparse.Namespace, tid: str) -> dict[str, Any]:
    """The task ``cobra task put`` describes: one goal or several stops (``--dwell``:
    one value for every stop, or one per stop), ``--busy-timeout``."""
    goals: list[str] = list(args.goal) if isinstance(args.goal, list) else [args.goal]
    out: dict[str, Any] = {"task_id": tid, "if_busy": args.if_busy}
    if len(goals) > 1:
        out["goals"] = goals
    else:
        out["goal"] = goals[0]
    if args.deadline is not None:
        out["deadline_s"] = args.deadline
    if getattr(args, "busy_timeout", None) is not None:
        out["wait_timeout_s"] = args.busy_timeout
    dwell = getattr(args, "dwell", None)
    if dwell is not None:
        try:
            values = [float(v) for v in str(dwell).split(",")]
        except ValueError:
            raise UserError(f"--dwell {dwell!r}: give seconds, e.g. 10 or 10,5,0") from None
        if len(goals) == 1:
            raise UserError("--dwell: a task of one goal has no stop to stand at")
        out["dwell_s"] = values[0] if len(values) == 1 else values
    return out


def _put_any(args: argparse.Namespace) -> int:
    """``cobra task put any ...``: pick the nearest idle robot, then put the task there."""
    from fleet.operator import fleet_list, nearest_idle
    from planner.envjson import load_environment

    keys = _keys(args.fleet)
    try:
        env = load_environment(args.env)
    except Exception as exc:  # noqa: BLE001 - one line for any unreadable site
        raise UserError(f"--env {args.env}: {exc}".splitlines()[0]) from None
    first = args.goal[0] if isinstance(args.goal, list) else args.goal
    if first not in env.endpoints:
        raise UserError(f"goal {first!r} is not an endpoint of {env.name} (--env)")
    goal = env.endpoint_position(first)

    async def pick(bus: Any) -> int:
        best = nearest_idle(await fleet_list(bus, keys, args.timeout), (goal[0], goal[1]))
        if best is None:
            return _fail(f"no robot of fleet {args.fleet!r} is idle (cobra fleet list)")
        args.robot = best.robot
        return 0

    rc = run_as_operator(args, pick)
    if rc != 0:
        return rc
    print(f"the nearest idle robot to {first} is {args.robot}", flush=True)
    return cmd_put(args)


def format_task(rec: Any) -> str:
    """One readable line for a task record (:class:`fleet.messages.TaskState`)."""
    goal = rec.goal or "-"
    if rec.goals:
        i = rec.stop if rec.stop is not None else 0
        goal = " → ".join(f"[{g}]" if k == i else g for k, g in enumerate(rec.goals))
    when = f"t={rec.t:8.1f}"
    why = f"  ({rec.reason})" if rec.reason else ""
    return f"{when}  {rec.robot:<6} {rec.task_id:<14} {rec.state:<9} {goal}{why}"


def cmd_list(args: argparse.Namespace) -> int:
    """``cobra task list``."""
    from fleet.operator import task_list

    keys = _keys(args.fleet)
    robot = _robot(args.robot) if args.robot else None

    async def body(bus: Any) -> int:
        recs = await task_list(bus, keys, robot, args.state, args.timeout)
        if not recs:
            which = f" of {robot}" if robot else ""
            state = f" in state {args.state}" if args.state else ""
            print(f"(no task{which}{state} known to fleet {args.fleet!r})", file=sys.stderr)
            return 0
        for rec in recs:
            print(rec.model_dump_json() if args.json else format_task(rec))
        return 0

    return run_as_operator(args, body)
