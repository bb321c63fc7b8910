"""The delay benchmark's tables: paired seeds, the cost per injected second, bad input."""

from __future__ import annotations

from typing import Any

import pytest

from evaluation.delay_sweep import cost_table, main, table


def row(mode: str, seed: int, prol: float, injected: float) -> dict[str, Any]:
    return {
        "env": "warehouse", "robots": 10, "seed": seed, "mode": mode, "tasks": 40, "done": 40,
        "success": True, "collisions": 0, "deadlocks": 0, "travel_prolongation": prol,
        "injected_s": injected, "overlap_edges": 0, "makespan": 100.0, "wall_s": 1.0,
    }  # fmt: skip


def test_cost_table_pairs_seeds_and_divides_by_each_modes_injected_delay() -> None:
    rows = [row("plan", 1, 1.0, 0.0), row("plan", 2, 3.0, 0.0)]
    rows += [row("precedence", 1, 9.0, 80.0), row("precedence", 2, 11.0, 80.0)]
    rows += [row("view", 1, 5.0, 160.0)]  # seed 2 missing: both are compared on seed 1
    text, data = cost_table(rows)
    d = data["warehouse"][10]
    assert d["seeds"] == 1 and d["plan"] == 1.0 and d["precedence"] == 9.0
    assert d["precedence:extra"] == pytest.approx((9.0 - 1.0) / 2.0)  # 80 s / 40 tasks
    assert d["view:extra"] == pytest.approx((5.0 - 1.0) / 4.0)
    assert "| warehouse | 10 | 1 | 1.00 | – |" in text  # precedence-0 did not run
    assert "| view | 1 |" in table(rows)


def test_unknown_mode_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--modes", "plan,fast"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fast" in err
