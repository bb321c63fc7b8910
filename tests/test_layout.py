"""The layout checks itself: packages import only the rooms below them, modules form no
import cycle, nothing imports another module's private names, every module says what it
is and ``docs/ARCHITECTURE.md`` lists it.

Every import counts, a lazy one inside a function too: a cycle through a deferred import
is still a cycle for a reader.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]

BELOW: dict[str, set[str]] = {
    "planner": set(),
    "token_protocol": set(),
    "fleet": {"token_protocol"},
    "execution": {"planner"},
    "batch": {"planner"},
    "ros2_edge": {"planner", "execution", "fleet"},
    "agents": {"planner", "token_protocol", "execution", "fleet", "ros2_edge"},
    "simulator": {"planner", "token_protocol", "execution", "fleet", "agents", "ros2_edge"},
    "viz": {"planner", "token_protocol", "fleet"},
    "memnet": {
        "planner",
        "token_protocol",
        "execution",
        "fleet",
        "agents",
        "simulator",
        "ros2_edge",
    },
    "deploy": {
        "planner",
        "token_protocol",
        "execution",
        "fleet",
        "agents",
        "simulator",
        "viz",
        "ros2_edge",
    },
}
"""Which of our packages each package may import (the rest may import any below them)."""
BELOW["evaluation"] = set(BELOW) | {"memnet", "deploy", "batch"}
BELOW["ros2_bridge"] = {"planner", "token_protocol", "fleet", "viz"}
BELOW["cobra_cli"] = set(BELOW)
PACKAGES = tuple(BELOW)


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = f
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, str | None]]:
    """(module imported, name taken from it or None) for every import of ours in a file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.split(".")[0] in PACKAGES]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] not in PACKAGES:
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((sub, None) if sub in MODULES else (mod, a.name))
    return out


def _graph() -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_nodes_from(MODULES)
    for name, path in MODULES.items():
        for mod, _ in _imports(name, path):
            if mod in MODULES and mod != name:
                g.add_edge(name, mod)
    return g


def test_no_import_cycle_between_modules() -> None:
    cycles = [sorted(c) for c in nx.strongly_connected_components(_graph()) if len(c) > 1]
    assert cycles == [], f"modules importing each other: {cycles}"


def test_packages_import_only_rooms_below() -> None:
    bad = sorted(
        f"{a} -> {b}"
        for a, b in _graph().edges
        if (pa := a.split(".")[0]) != (pb := b.split(".")[0]) and pb not in BELOW[pa]
    )
    assert bad == [], "imports against the layering:\n" + "\n".join(bad)


def test_no_private_names_across_modules() -> None:
    bad = []
    for name, path in MODULES.items():
        for mod, taken in _imports(name, path):
            if mod == name:
                continue
            if taken and taken.startswith("_") and not taken.startswith("__"):
                bad.append(f"{name}: from {mod} import {taken}")
            # a private module is its own package's business (h11's ``_state``)
            if any(p.startswith("_") and not p.startswith("__") for p in mod.split(".")):
                if mod.split(".")[0] != name.split(".")[0]:
                    bad.append(f"{name}: import of {mod}, private to its package")
    assert bad == [], "\n".join(bad)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_says_what_it_is(name: str) -> None:
    doc = ast.get_docstring(ast.parse(MODULES[name].read_text()))
    assert doc and len(doc.split()) >= 4, f"{name} has no docstring saying what it is"
    assert not re.fullmatch(r"COBRA fleet: \w+ package\.?", doc.strip()), name


def test_architecture_lists_every_module() -> None:
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    missing = []
    for path in MODULES.values():
        rel = path.relative_to(ROOT).as_posix()
        if path.name == "__init__.py":
            continue
        if f"`{rel}`" not in text:
            missing.append(rel)
    assert missing == [], "docs/ARCHITECTURE.md does not list: " + ", ".join(missing)


ROS = ("rclpy", "geometry_msgs", "nav_msgs", "std_msgs", "visualization_msgs", "builtin_interfaces")


def test_only_the_ros2_packages_import_ros() -> None:
    """ROS 2 is an optional extra: only ``ros2_edge`` (bodies) and ``ros2_bridge`` (the
    fleet view for ROS tools) import it."""
    bad = []
    for name, path in MODULES.items():
        if name.split(".")[0] in ("ros2_edge", "ros2_bridge"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names] if isinstance(node, ast.Import)
                else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            )  # fmt: skip
            bad += [f"{name}: {n}" for n in names if n.split(".")[0] in ROS]
    assert bad == [], bad
