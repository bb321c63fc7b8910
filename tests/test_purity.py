"""Rules that check themselves: the cores import no I/O, and the planner reads no clock."""

from __future__ import annotations

import ast
import importlib.util
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CORES = [
    *(m.name for m in pkgutil.walk_packages([str(ROOT / "planner")], "planner.")),
    *(m.name for m in pkgutil.walk_packages([str(ROOT / "token_protocol")], "token_protocol.")),
    *(m.name for m in pkgutil.walk_packages([str(ROOT / "execution")], "execution.")),
    *(m.name for m in pkgutil.walk_packages([str(ROOT / "batch")], "batch.")),
    "agents.agent_core",
    "agents.robot",
    "agents.journal",
    "agents.inbox",
    "agents.taskbook",
    "simulator.monitor_core",
    "memnet.vnet",
    "memnet.netsim",
    "fleet.acl",
    "fleet.keys",
    "fleet.messages",
    "fleet.wire",
]
"""Modules that must run anywhere: no Zenoh, no asyncio."""


def test_the_core_modules_import_neither_zenoh_nor_asyncio() -> None:
    """In a fresh interpreter: once the libraries the cores may use are loaded, importing
    every core loads no more of zenoh or asyncio. (pydantic loads asyncio itself, so for
    asyncio the check of import statements below is the one that bites.)"""
    code = (
        "import importlib, json, sys\n"
        "import msgpack, networkx, numpy, pydantic, shapely\n"
        "io = lambda: {m for m in sys.modules if m.split('.')[0] in ('zenoh', 'asyncio')}\n"
        "before = io()\n"
        f"for m in {CORES!r}: importlib.import_module(m)\n"
        "print(json.dumps(sorted(io() - before)), 'zenoh' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    loaded, zenoh = out.stdout.strip().splitlines()[-1].rsplit(" ", 1)
    assert json.loads(loaded) == [] and zenoh == "False"
    assert len(CORES) > 20


def test_no_core_module_names_zenoh_or_asyncio_in_its_imports() -> None:
    for name in CORES:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None, name
        tree = ast.parse(Path(spec.origin).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not any(n.split(".")[0] in ("zenoh", "asyncio") for n in names), name


def test_the_planner_reads_no_clock_of_its_own() -> None:
    import batch.methods as batch
    import planner.sipp as sipp
    import planner.terp as terp
    from planner.envjson import load_environment

    assert all("time" not in vars(m) for m in (terp, sipp, batch))
    env = load_environment("hall")
    no_clock = terp.TerpPlanner(env.roadmap, terp.TerpParams())
    with pytest.raises(ValueError, match="needs a clock"):
        no_clock.plan(0, 1, 0.0, 0.0, [], deadline=1.0)
    ticks = iter(range(1_000_000))
    counted = terp.TerpPlanner(env.roadmap, terp.TerpParams(), clock=lambda: float(next(ticks)))
    assert counted.plan(0, 1, 0.0, 0.0, [], deadline=0.5) is None  # its clock ran out at once
    assert counted.stats.result == "deadline"
