"""The ROS 2 memory probe (ros2_edge/memory.py) prints every step with its RSS."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("nav_msgs.msg", reason="ROS 2 messages (nav_msgs) are not installed")
ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "ROS_DOMAIN_ID": "79", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    cmd = [sys.executable, "-m", "ros2_edge.memory", "--settle", "0.2", *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)


def test_every_step_is_printed_with_its_rss() -> None:
    r = _run("--import", "fleet.messages")
    assert r.returncode == 0, r.stdout + r.stderr
    rows = re.findall(r"^(.+?)\s+(\d+\.\d) MB", r.stdout, flags=re.M)
    names = [n.strip() for n, _ in rows]
    assert names[:3] == ["python", "import fleet.messages", "import rclpy"], r.stdout
    assert names[-1] == "2 publishers, 1 subscription" and len(names) == 8, r.stdout
    mbs = [float(mb) for _, mb in rows]
    assert all(mb > 5 for mb in mbs) and mbs[2] > mbs[0], mbs  # rclpy costs something


def test_a_module_that_is_not_there_is_one_line() -> None:
    r = _run("--import", "no_such_module_here")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stdout + r.stderr
    assert "error: No module named 'no_such_module_here'" in r.stderr
