"""``cobra robot pause|resume R``: hold one robot of a live fleet, or let it go on.

    cobra robot pause r3 [--json] [--fleet demo] [--connect ENDPOINT] [--secure DIR]
    cobra robot resume r3

``pause`` sends a :class:`~fleet.messages.RobotCommand` on the robot's task key (operators
only, ``--secure DIR``): the robot plans no departure from then on (it still accepts
tasks, and queues them), drops a plan it is making, and a robot on its way tells its body
to hold at its next safe point; its trajectory stays in Φ, so the robots behind it wait
by precedence. ``resume`` lifts every hold of the robot (its own and a fleet stop's):
its body goes on, and its queued tasks are planned again. The robot's answer is printed
(``--json``: as JSON); no answer exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from cobra_cli.common import UserError, fleet_options, run_as_operator
from fleet.acl import operator_name


def register(sub: Any) -> None:
    """Register ``robot pause`` and ``robot resume``."""
    p = sub.add_parser(
        "robot",
        help="pause one robot of a live fleet at its next safe point, or resume it",
        description="Pause one robot at its next safe point, or resume it.",
    )
    rsub = p.add_subparsers(dest="robot_command", required=True)
    for op, text in (
        ("pause", "stop at the next safe point and depart no more (tasks are queued)"),
        ("resume", "go on (lifts the robot's own pause and a fleet stop)"),
    ):
        q = rsub.add_parser(op, help=text, description=text[0].upper() + text[1:] + ".")
        q.add_argument("robot", help="robot name, e.g. r3")
        q.add_argument("--json", action="store_true", help="print the robot's answer as JSON")
        fleet_options(q, 3.0)
        q.set_defaults(func=cmd_robot, op=op)


def cmd_robot(args: argparse.Namespace) -> int:
    """``cobra robot pause|resume``."""
    from fleet.keys import Keys, check_name
    from fleet.operator import robot_command

    try:
        keys, robot = Keys(args.fleet), check_name("robot", args.robot)
    except ValueError as exc:
        raise UserError(str(exc)) from None

    async def body(bus: Any) -> int:
        ans = await robot_command(bus, keys, robot, args.op, operator_name(), args.timeout)
        if args.json:
            print(ans.model_dump_json())
        elif ans.ok:
            state = "paused" if ans.paused else "running"
            holds = f" (by {', '.join(ans.holds)})" if ans.holds else ""
            why = f": {ans.reason}" if ans.reason else ""
            print(f"{robot} {state}{holds}, {ans.phase}{why}")
        else:
            print(f"cobra: {robot}: {ans.reason}", file=sys.stderr)
        return 0 if ans.ok else 1

    return run_as_operator(args, body)
