"""``cobra ros2 bridge``: the fleet for ROS 2 tools (RViz markers, tasks from ROS 2 topics).

The flags are generated from :class:`ros2_bridge.config.BridgeConfig`; the bridge itself
(:mod:`ros2_bridge.bridge`, rclpy) is imported only when the command runs, so ``cobra``
works without the ``[ros2]`` extra. See ``docs/ROS2.md`` (the bridge).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from cobra_cli.common import UserError

EXTRA = "pip install 'cobra-fleet[ros2]' (rclpy and the message packages of ROS 2 Jazzy)"


def register(sub: Any) -> None:
    """Register ``ros2`` and its subcommand ``bridge``."""
    from fleet.cli import add_model_args
    from ros2_bridge.config import BridgeConfig

    p = sub.add_parser("ros2", help="ROS 2 tools: the fleet bridge")
    rsub = p.add_subparsers(dest="ros2_command", required=True)
    b = rsub.add_parser(
        "bridge", help="the fleet as RViz markers; tasks from /cobra/tasks and goal poses"
    )
    add_model_args(b, BridgeConfig)
    b.set_defaults(func=cmd_bridge)


def cmd_bridge(args: argparse.Namespace) -> int:
    """Run the bridge until Ctrl-C."""
    from fleet.acl import CERTS_ENV, cert_path, operator_name
    from fleet.cli import ConfigError, model_from_args
    from fleet.keys import Keys
    from planner.envjson import load_environment
    from ros2_bridge.config import BridgeConfig

    try:
        cfg = model_from_args(BridgeConfig, args)
        Keys(cfg.fleet)
    except (ConfigError, ValueError) as exc:
        raise UserError(str(exc)) from None
    if cfg.secure:
        if not cert_path(Path(cfg.secure), operator_name()).is_file():
            raise UserError(
                f"--secure {cfg.secure}: no {operator_name()}.crt there (cobra secure init)"
            )
        os.environ[CERTS_ENV] = cfg.secure
    env = load_environment(cfg.env) if cfg.env else None
    try:
        import ros2_bridge.ros  # noqa: F401 - rclpy and the messages are installed
    except ImportError as exc:
        raise UserError(f"cobra ros2 bridge needs rclpy ({exc.name} missing): {EXTRA}") from None
    import zenoh

    from ros2_bridge import bridge

    try:
        return bridge.run(cfg, env)
    except zenoh.ZError as exc:
        reason = str(exc).split("  at ")[0].strip().splitlines()[0]
        raise UserError(
            f"cannot connect to {', '.join(cfg.connect or ['the router'])}: {reason}"
        ) from None
