"""``cobra bench …``: benchmarks (filled in by the planner and evaluation work)."""

from __future__ import annotations

from typing import Any


def register(sub: Any) -> None:
    """Register the ``bench`` subcommands."""
    sub.add_parser("bench", help="benchmarks")
