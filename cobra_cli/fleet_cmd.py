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
"""

from __future__ import annotations

import argparse
import asyncio
import json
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
            "--timeout", type=float, default=10.0, help="wait this long for the fleet (wall s)"
        )
        q.set_defaults(func=cmd_fleet, op=op)


def cmd_fleet(args: argparse.Namespace) -> int:
    """Send the change and wait until the fleet reports it in force."""
    from fleet.keys import Keys, check_name
    from token_protocol.token_messages import RosterChange, encode

    try:
        check_name("robot", args.robot)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    at = None
    if args.at is not None:
        from planner.envjson import load_environment

        try:
            env = load_environment(args.env)
        except Exception as exc:  # noqa: BLE001 - one line for any unreadable site
            raise UserError(f"--env {args.env}: {exc}".splitlines()[0]) from None
        if args.at not in env.endpoints:
            raise UserError(f"--at {args.at!r} is not an endpoint of {env.name}")
        at = list(env.endpoint_position(args.at))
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
            if ev.get("kind") == "roster" and ev.get("task_id") == change.change_id:
                if not done.done():
                    done.set_result(ev)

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
            print(f"roster: {ev.get('reason')} (by {ev.get('robot')})")
            return 0
        print(
            f"cobra: no robot confirmed '{args.op} {args.robot}' within {args.timeout:g} s "
            "(is the fleet running, and a majority of its acceptors up?)",
            file=sys.stderr,
        )
        return 1

    return run_as_operator(args, body)
