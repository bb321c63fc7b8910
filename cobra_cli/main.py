"""The ``cobra`` command line: one entry point, subcommands in sibling modules."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cobra_cli.common import UserError
from planner.environment import EnvError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    from cobra_cli import (
        batch_cmd,
        bench_cmd,
        env_cmd,
        fleet_cmd,
        robot_cmd,
        ros2_cmd,
        secure_cmd,
        sim_cmd,
        task_cmd,
        viz_cmd,
    )

    p = argparse.ArgumentParser(prog="cobra", description="COBRA fleet command line")
    sub = p.add_subparsers(dest="command", required=True)
    env_cmd.register(sub)
    bench_cmd.register(sub)
    batch_cmd.register(sub)
    sim_cmd.register(sub)
    viz_cmd.register(sub)
    task_cmd.register(sub)
    fleet_cmd.register(sub)
    robot_cmd.register(sub)
    secure_cmd.register(sub)
    ros2_cmd.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (EnvError, UserError) as exc:
        print(f"cobra: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cobra: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
