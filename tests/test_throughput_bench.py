"""``cobra bench throughput`` (issue 27): a tiny run of both modes, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cobra_cli.main import main
from evaluation.throughput_bench import busy_fraction
from fleet.messages import TokenLog

KEYS = {"robots", "speculative", "tasks_per_s", "token_busy", "token_wait_p50_s",
        "token_wait_p95_s", "plan_p95_ms", "commit_p50_ms", "replans", "collisions"}  # fmt: skip


def test_a_tiny_run_of_both_modes_writes_its_rows(tmp_path: Path) -> None:
    out = tmp_path / "t.json"
    cmd = [sys.executable, "-m", "cobra_cli", "bench", "throughput", "--env", "warehouse",
           "--robots", "6", "--speculative", "off,on", "--first-delay", "1", "--settle", "3",
           "--request-repeat", "1", "--jobs", "2", "--json", str(out)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "] 12/12" in r.stderr  # the progress bar (6 joins, 6 tasks)
    rows = json.loads(out.read_text())["results"]
    assert [row["speculative"] for row in rows] == [False, True]
    for row in rows:
        assert KEYS <= set(row) and row["robots"] == 6
        assert row["collisions"] == 0 and row["stale"] == 0
        assert row["tasks_done"] == row["tasks_issued"] - row["tasks_rejected"] > 0
        assert row["tasks_per_s"] > 0 and 0 < row["token_busy"] <= 1
    off, on = rows
    assert off["spec_asked"] == 0 and off["replans"] == 0
    assert on["spec_asked"] > 0 and on["spec_used"] + on["replans"] + on["spec_unfit"] > 0


@pytest.mark.parametrize(
    ("args", "say"),
    [
        (["--robots", "6", "--speculative", "maybe"], "--speculative"),
        (["--robots", "0"], "--robots"),
        (["--robots", "999"], "--robots must be below"),
        (["--robots", "6", "--warmup", "0.8", "--tail", "0.5"], "--warmup"),
        (["--robots", "6", "--planner", "fast"], "--planner"),
    ],
)
def test_bad_input_gets_one_line(
    args: list[str], say: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "throughput", "--env", "warehouse", *args])
    err = capsys.readouterr().err
    assert code == 2 and say in err and err.strip().count("\n") == 0


def test_token_busy_counts_grant_to_commit_once() -> None:
    def log(robot: str, kind: str, t: float) -> TokenLog:
        return TokenLog(robot=robot, kind=kind, t=t, epoch=1, seq=1)  # type: ignore[arg-type]

    logs = [log("a", "grant", 0.0), log("a", "release", 1.0), log("a", "commit", 1.5),
            log("b", "grant", 1.2), log("b", "release", 2.0),  # overlaps a's commit
            log("c", "grant", 5.0), log("c", "release", 6.0)]  # fmt: skip
    assert busy_fraction(logs, 0.0, 10.0) == pytest.approx(0.3)
