"""``cobra fleet add|remove``: change a live fleet's roster, one member at a time.

    cobra fleet add r51 --at E5 --env warehouse [--fleet demo] [--connect ENDPOINT]
    cobra fleet remove r7 [--at E5 --env warehouse] [--fleet demo]

The change is a :class:`~token_protocol.token_messages.RosterChange` on
``cobra/<fleet>/fleet/roster/<operator>`` (only operators may put there, each on its own
key, ``--secure DIR``); the robot that holds the token proposes it, and it is in force
once a majority of the acceptors stored it, which that robot reports as a ``roster``
event. An added robot is reserved in Φ where ``--at`` says it stands until it joins; a
removed robot is no longer served the token (its last trajectory stays in Φ as an
obstacle: take the robot away; ``remove --at`` says where its body stopped, so a
trajectory it never took is dropped).

Before sending, the command asks every live robot's status for the newest roster it knows
(:func:`check_change`): adding a member, removing a robot that is not one, or adding at an
endpoint where Φ has another robot stand or end up is refused at once, in one line (exit
2), and nothing is sent. A refusal by the holder (a ``rejected`` event, or a ``roster``
event with ``refused: true``) exits 1 with its reason.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import secrets
import sys
import time
from typing import Any

from cobra_cli.common import UserError, run_as_operator
from fleet.acl import operator_name


def register(sub: Any) -> None:
    """Register ``fleet add`` and ``fleet remove``."""
    p = sub.add_parser("fleet", help="add a robot to a live fleet's roster, or remove one")
    fsub = p.add_subparsers(dest="fleet_command", required=True)
    for op in ("add", "remove"):
        q = fsub.add_parser(op, help=f"{op} one member")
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
        q.add_argument("--connect", action="append", default=None, help="Zenoh router endpoint")
        q.add_argument("--fleet", default="demo", help="fleet name (default demo)")
        q.add_argument(
            "--secure",
            default=None,
            metavar="DIR",
            help="connect over TLS with the operator's certificate in DIR (cobra secure init)",
        )
        q.add_argument(
            "--timeout", type=float, default=15.0, help="wait this long for the fleet (wall s)"
        )
        q.set_defaults(func=cmd_fleet, op=op)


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

    def version(r: dict[str, Any]) -> tuple[tuple[Any, ...], int]:
        return (tuple(r["version"][0]), int(r["version"][1]))

    if not rosters:
        return None
    top = max(version(r) for r in rosters)
    newest = [r for r in rosters if version(r) == top]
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


async def fleet_rosters(bus: Any, keys: Any, timeout: float = 2.0) -> list[dict[str, Any]]:
    """The rosters the live robots report in their status (see :func:`check_change`)."""
    out = []
    for data in await bus.get(keys.status("*"), None, timeout=timeout):
        try:
            ros = json.loads(data).get("roster")
        except (ValueError, AttributeError):
            continue
        if isinstance(ros, dict) and {"version", "members", "ends"} <= set(ros):
            out.append(ros)
    return out


def cmd_fleet(args: argparse.Namespace) -> int:
    """Send the change and wait until the fleet reports it in force."""
    from fleet.keys import Keys, check_name
    from token_protocol.token_messages import RosterChange, encode

    try:
        check_name("robot", args.robot)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    at = None
    radius = 0.0
    if args.at is not None:
        from planner.envjson import load_environment

        try:
            env = load_environment(args.env)
        except Exception as exc:  # noqa: BLE001 - one line for any unreadable site
            raise UserError(f"--env {args.env}: {exc}".splitlines()[0]) from None
        if args.at not in env.endpoints:
            raise UserError(f"--at {args.at!r} is not an endpoint of {env.name}")
        at = list(env.endpoint_position(args.at))
        radius = env.robot.radius
    keys = Keys(args.fleet)
    change = RosterChange(op=args.op, robot=args.robot, change_id=secrets.token_hex(6),
                          t=time.time(), at=at)  # fmt: skip

    async def body(bus: Any) -> int:
        done: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()

        def on_event(key: str, data: bytes) -> None:
            try:
                ev = json.loads(data)
            except ValueError:
                return
            if ev.get("kind") in ("roster", "rejected") and ev.get("task_id") == change.change_id:
                if not done.done():
                    done.set_result(ev)

        why = check_change(
            args.op, args.robot, (at[0], at[1]) if at else None, await fleet_rosters(bus, keys),
            radius,
        )  # fmt: skip
        if why is not None:
            where = f" (--at {args.at})" if args.op == "add" and args.at else ""
            raise UserError(f"{args.op} {args.robot}{where}: {why}; nothing sent")
        bus.subscribe(keys.all_events, on_event)
        await asyncio.sleep(0.2)  # the subscription reaches the router
        end = time.monotonic() + args.timeout
        while time.monotonic() < end and not done.done():
            bus.put(
                keys.roster_by(operator_name()), encode(change)
            )  # repeated: a holder may be between turns
            try:
                ev = await asyncio.wait_for(asyncio.shield(done), timeout=1.0)
            except TimeoutError:
                continue
            reason = str(ev.get("reason") or "")
            if ev.get("kind") == "rejected" or ev.get("refused"):
                print(f"cobra: {args.op} {args.robot} refused by {ev.get('robot')}: {reason}",
                      file=sys.stderr)  # fmt: skip
                return 1
            print(f"roster: {reason} (by {ev.get('robot')})")
            return 0
        print(
            f"cobra: no robot confirmed '{args.op} {args.robot}' within {args.timeout:g} s "
            "(is the fleet running, and a majority of its acceptors up?)",
            file=sys.stderr,
        )
        return 1

    return run_as_operator(args, body)
