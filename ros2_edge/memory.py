"""Where a ROS 2 agent's memory goes (``python -m ros2_edge.memory --import agents.process``).

Takes, in one process, the steps a ROS 2-bodied agent takes (first the modules named
with ``--import``, e.g. the agent's own, then rclpy, the message packages, a context, a
node with its DDS participant, an executor spinning in a thread, the body's two
publishers and its subscription) and prints the resident memory (RSS, from
``/proc/self/status``) after each. Without ``--import``: what rclpy costs on bare
Python. Linux only.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading
import time
from pathlib import Path

STATUS = Path("/proc/self/status")


def rss_mb() -> float:
    """This process's resident memory in MB (0.0 where /proc is not there)."""
    try:
        for line in STATUS.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def steps(modules: list[str] | None = None, settle: float = 1.0) -> list[tuple[str, float]]:
    """Import ``modules``, then take the body's ROS 2 steps one by one: (step, RSS MB
    after it) for each."""
    out = [("python", rss_mb())]
    if modules:
        for name in modules:
            importlib.import_module(name)
        out.append((f"import {', '.join(modules)}", rss_mb()))
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    out.append(("import rclpy", rss_mb()))
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as RosPath

    out.append(("message packages (nav_msgs, geometry_msgs)", rss_mb()))
    ctx = Context()
    rclpy.init(context=ctx)
    out.append(("rclpy.init (a context)", rss_mb()))
    node = rclpy.create_node("memory", namespace="memory", context=ctx)
    time.sleep(settle)  # discovery threads start
    out.append(("a node: the DDS participant", rss_mb()))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    time.sleep(settle / 2)
    out.append(("a single-threaded executor spinning in a thread", rss_mb()))
    node.create_publisher(RosPath, "cobra/path", 1)
    node.create_publisher(RosPath, "cobra/allowed", 1)
    node.create_subscription(PoseStamped, "pose", lambda msg: None, 10)
    time.sleep(settle)
    out.append(("2 publishers, 1 subscription", rss_mb()))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print each step's RSS and what it added."""
    p = argparse.ArgumentParser(prog="python -m ros2_edge.memory", description=__doc__)
    p.add_argument(
        "--import", dest="modules", action="append", default=[], metavar="MODULE",
        help="import MODULE first (repeatable), e.g. agents.process for the agent's own",
    )  # fmt: skip
    p.add_argument("--settle", type=float, default=1.0, help="wall s to let threads start")
    a = p.parse_args(argv)
    rmw = os.environ.get("RMW_IMPLEMENTATION", "default RMW")
    print(f"{rmw}, MALLOC_ARENA_MAX={os.environ.get('MALLOC_ARENA_MAX', 'unset')}")
    before = None
    try:
        taken = steps(a.modules, a.settle)
    except ImportError as exc:
        print(f"python -m ros2_edge.memory: error: {exc}", file=sys.stderr, flush=True)
        os._exit(2)
    for name, mb in taken:
        plus = "" if before is None else f"  (+{mb - before:.1f})"
        print(f"{name:50s} {mb:7.1f} MB{plus}", flush=True)
        before = mb
    os._exit(0)  # rclpy's threads would keep the process up


if __name__ == "__main__":
    raise SystemExit(main())
