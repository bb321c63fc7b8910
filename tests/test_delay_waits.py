"""Where delays cost: the wait analysis of one delayed run (small fleet), and bad input."""

from __future__ import annotations

import pytest

from evaluation.delay_waits import breakdown, main, report
from execution.executor import Wait


def wait(t0: float, t1: float, state: str, depth: int = 1) -> Wait:
    return Wait("r1", t0, t1, "r0", 3, state, False, 4.0, 6.0, depth, "cross")


def test_breakdown_sums_seconds_per_category_most_first() -> None:
    ws = [wait(0, 2, "moving"), wait(5, 10, "stopped"), wait(11, 12, "moving", 2)]
    assert breakdown(ws, lambda w: w.state) == [("stopped", 5.0, 1), ("moving", 3.0, 2)]
    text = report(ws, 4, 4.0, 10.0)
    assert "waits by precedence 3, 8 s (2.00 per injected s)" in text
    assert "| stopped | 5 | 62% | 1 |" in text and "| 2 | 1 | 12% | 1 |" in text


def test_a_small_delayed_run_is_analysed(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--env", "warehouse", "--robots", "6", "--seed", "2", "--stops", "6:3-8"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "warehouse, 6 robots, seed 2, precedence:" in out and "0 collisions" in out
    assert "| blocker was | seconds | share | waits |" in out


def test_a_mode_without_delays_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--mode", "plan"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "plan" in err
