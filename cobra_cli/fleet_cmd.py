"""``cobra fleet``: list a live fleet, stop or resume it, change its roster.

    cobra fleet list [--json] [--fleet demo] [--connect ENDPOINT]
    cobra fleet stop|resume [--fleet demo]
    cobra fleet add r51 --at E5 --env warehouse [--fleet demo] [--connect ENDPOINT]
    cobra fleet remove r7 [--at E5 --env warehouse] [--fleet demo]

``list`` asks every robot's status (:func:`fleet.operator.fleet_list`): one line per
robot (member, acceptor, where it stands, state, task, last heard, roster version),
members that do not answer included as ``silent``; ``--json`` one JSON object per line.
``stop`` pauses every robot at its next safe point (:func:`fleet.operator.fleet_command`;
operator only, on each robot's task key), ``resume`` lets the robots a fleet stop
paused go on (a robot paused on its own, ``cobra robot pause``, stays paused).

A roster change is a :class:`~token_protocol.token_messages.RosterChange` on
``cobra/<fleet>/fleet/roster/<operator>`` (only operators may put there, each on its own
key, ``--secure DIR``); the robot that holds the token proposes it, and it is in force
once a majority of the acceptors stored it, which that robot reports as a ``roster``
event. An added robot is reserved in Φ where ``--at`` says it stands until it joins; a
removed robot is no longer served the token (its last trajectory stays in Φ as an
obstacle: take the robot away; ``remove --at`` says where its body stopped, so a
trajectory it never took is dropped).

Before sending, the command asks every live robot's status for the newest roster it knows
(:func:`fleet.operator.check_change`): adding a member, removing a robot that is not one,
or adding at an endpoint where Φ has another robot stand or end up is refused at once, in
one line (exit 2), and nothing is sent. A refusal by the holder (a ``rejected`` event, or
a ``roster`` event with ``refused: true``) exits 1 with its reason.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from cobra_cli.common import UserError, fleet_options, run_as_operator
from fleet.acl import operator_name
from fleet.operator import FleetRow, check_change, fleet_rosters

__all__ = ["check_change", "fleet_rosters", "format_row", "register"]


def _common(q: argparse.ArgumentParser, timeout: float) -> None:
    fleet_options(q, timeout, f"wait this long (wall s, default {timeout:g})")


def register(sub: Any) -> None:
    """Register ``fleet list|stop|resume|add|remove``."""
    p = sub.add_parser(
        "fleet",
        help="list a live fleet, stop or resume it, add a robot to its roster or remove one",
        description="List a live fleet, stop or resume every robot, change its roster.",
    )
    fsub = p.add_subparsers(dest="fleet_command", required=True)
    ls = fsub.add_parser(
        "list",
        help="every robot: member, acceptor, where, state, task, last heard, roster version",
        description="One line per robot of the fleet (members that do not answer: silent).",
    )
    ls.add_argument("--json", action="store_true", help="one JSON object per robot and line")
    _common(ls, 2.0)
    ls.set_defaults(func=cmd_list)
    for op, text in (
        ("stop", "pause every robot at its next safe point (operator only)"),
        ("resume", "let every robot a fleet stop paused go on (operator only)"),
    ):
        q = fsub.add_parser(op, help=text, description=text[0].upper() + text[1:] + ".")
        q.add_argument("--json", action="store_true", help="every robot's answer as JSON")
        _common(q, 3.0)
        q.set_defaults(func=cmd_stop, op=op)
    for op in ("add", "remove"):
        q = fsub.add_parser(op, help=f"{op} one member", description=f"{op.title()} one member.")
        q.add_argument("robot", help="robot name, e.g. r51")
        where = (
            "endpoint where the robot stands"
            if op == "add"
            else "endpoint where the removed robot's body stopped: of its two reservations "
            "(the trajectory it follows and the one it may not have taken) only the one "
            "ending there stays (docs/PROTOCOL.md)"
        )
        q.add_argument("--at", default=None, help=where)
        q.add_argument("--env", default="warehouse", help="the fleet's site (for --at)")
        _common(q, 15.0)
        q.set_defaults(func=cmd_fleet, op=op)


def _keys(fleet: str) -> Any:
    from fleet.keys import Keys

    try:
        return Keys(fleet)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _ago(heard: float | None) -> str:
    return "-" if heard is None else f"{max(0.0, time.time() - heard):.1f}s ago"


def format_row(row: FleetRow) -> str:
    """One readable line for a robot of ``cobra fleet list``."""
    role = ("member" if row.member else "guest") + (",acceptor" if row.acceptor else "")
    where = row.endpoint or "-"
    if row.position is not None:
        where += f" ({row.position[0]:.1f}, {row.position[1]:.1f})"
    task = row.task or "-"
    if row.stop is not None:
        task += f" stop {row.stop + 1}"
    if row.queue:
        task += f" +{len(row.queue)} queued"
    extra = []
    if row.paused:
        extra.append("paused by " + ",".join(row.holds))
    if row.stopped:
        extra.append("body stopped")
    elif row.delayed:
        extra.append(f"body {row.late_s:.1f}s late")
    ballot = "-" if row.ballot is None else f"{'.'.join(str(b) for b in row.ballot)}#{row.seq}"
    heard = _ago(row.heard) if row.answered else "silent"
    line = (f"{row.robot:<6} {role:<16} {row.state:<9} at {where:<22} task {task:<18} "
            f"heard {heard:<10} roster {ballot}")  # fmt: skip
    return line + (f"  [{'; '.join(extra)}]" if extra else "")


def cmd_list(args: argparse.Namespace) -> int:
    """``cobra fleet list``."""
    from fleet.operator import fleet_list

    keys = _keys(args.fleet)

    async def body(bus: Any) -> int:
        rows = await fleet_list(bus, keys, args.timeout)
        if not rows:
            print(f"cobra: no robot of fleet {args.fleet!r} answers", file=sys.stderr)
            return 1
        for row in rows:
            print(row.model_dump_json() if args.json else format_row(row))
        return 0

    return run_as_operator(args, body)


def cmd_stop(args: argparse.Namespace) -> int:
    """``cobra fleet stop|resume``."""
    from fleet.operator import fleet_command

    keys = _keys(args.fleet)

    async def body(bus: Any) -> int:
        res = await fleet_command(bus, keys, args.op, operator_name(), args.timeout)
        if args.json:
            print(res.model_dump_json())
        else:
            for a in res.answers:
                state = "paused" if a.paused else "running"
                why = f" ({a.reason})" if a.reason else ""
                print(f"{a.robot:<6} {'ok' if a.ok else 'refused':<8} {state}{why}")
            verb = "stopped" if args.op == "stop" else "resumed"
            for r in res.silent:
                print(f"{r:<6} silent   (no answer: not {verb})")
        if not res.answers:
            print(f"cobra: no robot of fleet {args.fleet!r} answered", file=sys.stderr)
            return 1
        return 0 if all(a.ok for a in res.answers) and not res.silent else 1

    return run_as_operator(args, body)


def cmd_fleet(args: argparse.Namespace) -> int:
    """Send the change and wait until the fleet reports it in force."""
    from fleet.keys import check_name
    from fleet.operator import RosterRefused, roster_change

    try:
        check_name("robot", args.robot)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    at: tuple[float, float] | None = None
    radius = 0.0
    if args.at is not None:
        from planner.envjson import load_environment

        try:
            env = load_environment(args.env)
        except Exception as exc:  # noqa: BLE001 - one line for any unreadable site
            raise UserError(f"--env {args.env}: {exc}".splitlines()[0]) from None
        if args.at not in env.endpoints:
            raise UserError(f"--at {args.at!r} is not an endpoint of {env.name}")
        x, y = env.endpoint_position(args.at)
        at, radius = (float(x), float(y)), env.robot.radius
    keys = _keys(args.fleet)

    async def body(bus: Any) -> int:
        try:
            res = await roster_change(bus, keys, args.op, args.robot, at, operator_name(),
                                      args.timeout, radius)  # fmt: skip
        except RosterRefused as exc:
            where = f" (--at {args.at})" if args.op == "add" and args.at else ""
            raise UserError(f"{args.op} {args.robot}{where}: {exc}; nothing sent") from None
        if res.ok:
            print(f"roster: {res.reason} (by {res.by_robot})")
            return 0
        if not res.confirmed:
            print(f"cobra: {res.reason} (is the fleet running, and a majority of its "
                  "acceptors up?)", file=sys.stderr)  # fmt: skip
            return 1
        print(f"cobra: {args.op} {args.robot} refused by {res.by_robot}: {res.reason}",
              file=sys.stderr)  # fmt: skip
        return 1

    return run_as_operator(args, body)
