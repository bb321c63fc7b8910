"""The after-run judge over the robots' own departure logs (fleet/departures.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy import judge
from fleet.departures import DepartureLog, read_departures
from fleet.messages import TrajectoryMsg


def _msg(robot: str, knots: list[tuple[float, float, float]], seq: int = 1) -> TrajectoryMsg:
    return TrajectoryMsg(robot=robot, t_commit=knots[0][0], departure=knots[0][0], radius=0.5,
                         knots=knots, epoch=0, seq=seq)  # fmt: skip


def _logs(tmp_path: Path, crossing: bool) -> Path:
    a = DepartureLog(tmp_path / "d" / "a.jsonl")
    b = DepartureLog(tmp_path / "d" / "b.jsonl")
    a.start("a", 0.0, 0.0, 0.0, 0.5)
    b.start("b", 5.0, 5.0, 0.0, 0.5)
    a.append(_msg("a", [(1.0, 0.0, 0.0), (11.0, 10.0, 0.0)]))
    # b goes down to the line a drives on: at t=6 both are at (5, 0) when crossing
    y = 0.0 if crossing else 3.0
    b.append(_msg("b", [(1.0, 5.0, 5.0), (6.0, 5.0, y)], seq=2))
    return tmp_path / "d"


def test_crossing_robots_collide_and_depth_is_reported(tmp_path: Path) -> None:
    v = judge.judge(judge.load(_logs(tmp_path, crossing=True)))
    assert (v.robots, v.departures) == (2, 4)
    [c] = v.collisions
    assert (c.a, c.b) == ("a", "b") and 4.0 < c.t < 6.0
    assert c.depth == pytest.approx(1.0)
    assert c.versions[1] == "0.2"


def test_apart_robots_do_not(tmp_path: Path) -> None:
    assert judge.judge(judge.load(_logs(tmp_path, crossing=False))).collisions == []


def test_a_parked_robot_that_never_departs_is_judged(tmp_path: Path) -> None:
    a = DepartureLog(tmp_path / "a.jsonl")
    b = DepartureLog(tmp_path / "b.jsonl")
    a.start("a", 0.0, 0.0, 0.0, 0.5)
    b.start("b", 5.0, 0.0, 0.5, 0.5)  # started later, never departs
    a.append(_msg("a", [(2.0, 0.0, 0.0), (12.0, 10.0, 0.0)]))
    [c] = judge.judge(judge.load(tmp_path)).collisions
    assert c.depth == pytest.approx(1.0)


def test_restart_keeps_the_log_and_a_torn_line_is_skipped(tmp_path: Path) -> None:
    log = DepartureLog(tmp_path / "a.jsonl")
    log.start("a", 0.0, 0.0, 0.0, 0.5)
    log.start("a", 9.0, 9.0, 5.0, 0.5)  # restarted agent: no second start line
    with (tmp_path / "a.jsonl").open("a") as f:
        f.write('{"robot": "a", "t_com')
    assert [m.origin for m in read_departures(tmp_path / "a.jsonl")] == ["start"]


def test_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _logs(tmp_path, crossing=True)
    assert judge.main([str(d)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("collision a-b at t=") and "1 collisions (0 across a jump)" in out[-1]
    assert judge.main([str(d), "--json"]) == 1
    assert len(json.loads(capsys.readouterr().out)["collisions"]) == 1
    assert judge.main([str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_departure_away_from_the_body_is_a_jump(tmp_path: Path) -> None:
    log = DepartureLog(tmp_path / "a.jsonl")
    log.start("a", 0.0, 0.0, 0.0, 0.5)
    log.append(_msg("a", [(1.0, 0.0, 0.0), (11.0, 10.0, 0.0)]))
    # restarted at t=20, it plans from (0, 5), not from (10, 0) where it stands
    log.append(_msg("a", [(20.0, 0.0, 5.0), (25.0, 0.0, 10.0)], seq=7))
    other = DepartureLog(tmp_path / "b.jsonl")
    other.start("b", 5.0, 2.5, 0.0, 0.5)  # parked on the stretch the joined motion sweeps
    v = judge.judge(judge.load(tmp_path))
    [j] = v.jumps
    assert (j.robot, j.t, j.version, j.since) == ("a", 20.0, "0.7", 11.0)
    assert j.distance == pytest.approx(125**0.5)
    [c] = v.collisions
    assert c.across_jump == "a" and 11.0 < c.t < 20.0
    assert "1 jumps" in v.line()
