"""Recordings: fast-simulation capture, file round trip, clear errors, the monitor's Recorder."""

from __future__ import annotations

import gzip

import msgpack
import pytest

from cobra_cli.main import main
from evaluation.fastsim import run_cobra
from fleet.messages import Alert, Event, Poses, TokenLog, TrajectoryMsg
from planner.builtin import builtin
from planner.trajectory import Trajectory
from simulator.runs import SimConfig
from viz.recording import (
    Recorder,
    RecordingError,
    from_fastsim,
    read_recording,
    write_recording,
)


@pytest.fixture(scope="module")
def sim():
    env = builtin("warehouse")
    entries: list[dict] = []
    cfg = SimConfig(robots=5, seed=3, tasks_per_robot=2, planning_cost="zero", record=entries)
    res = run_cobra(env, cfg)
    return env, entries, res


def test_fastsim_records_commits_events_and_token(sim):
    env, entries, res = sim
    kinds = [e["kind"] for e in entries]
    assert kinds.count("start") == 5 and kinds.count("trajectories") == 5
    assert kinds.count("commit") == len(res.tasks) == 10
    events = [e["event"] for e in entries if e["kind"] == "event"]
    assert sum(e["kind"] == "arrived" for e in events) == 10
    assert kinds.count("grant") == kinds.count("release") == res.handovers
    # commit entries carry the virtual commit time and match the final per-robot lists
    final = {e["robot"]: e["trajectories"] for e in entries if e["kind"] == "trajectories"}
    for robot, trajs in final.items():
        mine = [e for e in entries if e["kind"] == "commit" and e["robot"] == robot]
        assert [e["knots"] for e in mine] == trajs
        planned = [ev["t"] for ev in events if ev["robot"] == robot and ev["kind"] == "planned"]
        assert [e["t"] for e in mine] == planned


def test_round_trip_keeps_trajectories_and_events(sim, tmp_path):
    env, entries, res = sim
    rec = from_fastsim(entries, "warehouse", env.name, env.robot.radius, {"seed": 3})
    path = write_recording(tmp_path / "run.cobra", rec)
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    back = read_recording(path)
    assert back == rec
    assert back.env == "warehouse" and back.env_name == env.name and back.source == "fastsim"
    assert back.radii == {f"r{i}": env.robot.radius for i in range(5)}
    committed = [e for e in entries if e["kind"] in ("start", "commit")]
    assert [Trajectory(c.knots) for c in back.commits] == [
        Trajectory(e["knots"]) for e in sorted(committed, key=lambda e: e["t"])
    ]
    events = [e["event"] for e in entries if e["kind"] == "event"]
    assert [e.model_dump(exclude_none=True) for e in back.events] == events
    assert back.t_end == pytest.approx(res.makespan)
    raw = msgpack.unpackb(gzip.decompress(path.read_bytes()))
    assert raw["format"] == "cobra-recording" and raw["version"] == 1


def _bad(tmp_path, name: str, data: bytes) -> str:
    p = tmp_path / name
    p.write_bytes(data)
    with pytest.raises(RecordingError) as exc:
        read_recording(p)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(p))
    return msg


def test_bad_files_give_one_line_reasons(tmp_path):
    assert "no such file" in str(pytest.raises(RecordingError, read_recording, tmp_path / "x"))
    assert "not gzip" in _bad(tmp_path, "a.cobra", b"hello world")
    assert "corrupt" in _bad(tmp_path, "b.cobra", gzip.compress(b"0123456789")[:12])
    foreign = gzip.compress(msgpack.packb({"format": "something-else", "version": 1}))
    assert "format 'something-else'" in _bad(tmp_path, "c.cobra", foreign)
    newer = gzip.compress(msgpack.packb({"format": "cobra-recording", "version": 2}))
    assert "version 2 is newer" in _bad(tmp_path, "d.cobra", newer)
    broken = {"format": "cobra-recording", "version": 1, "env": "hall", "env_name": "hall"}
    broken["commits"] = [{"robot": "r0", "t": 0.0, "knots": []}]
    msg = _bad(tmp_path, "e.cobra", gzip.compress(msgpack.packb(broken)))
    assert "commits.0.knots" in msg


def test_recorder_takes_the_monitor_messages(tmp_path):
    rec = Recorder("warehouse", "warehouse", "fleet", {"fleet": "demo"})
    knots = [(1.0, 0.0, 0.0), (3.0, 2.0, 0.0)]
    rec.add(TrajectoryMsg(robot="r1", t_commit=0.5, departure=1.0, radius=0.4, knots=knots))
    rec.add(Event(robot="r1", kind="accepted", t=0.2, task_id="a", goal="E3"))
    rec.add(TokenLog(robot="r1", kind="grant", t=0.3, seq=4))
    rec.add(Poses(t=1.0, poses={"r1": (0.0, 0.0)}))  # ignored
    rec.add(Alert(kind="collision", t=2.0, robots=["r1", "r2"], detail="close"))
    out = rec.finish(t_end=2.5)
    write_recording(tmp_path / "f.cobra", out)
    back = read_recording(tmp_path / "f.cobra")
    assert back.radii == {"r1": 0.4} and back.t_end == 3.0
    assert back.commits[0].t == 0.5 and back.commits[0].knots == knots
    assert back.events[0].goal == "E3" and back.token[0].kind == "grant"
    assert back.alerts[0].robots == ["r1", "r2"]


def test_sim_command_records_and_summarises(tmp_path, capsys):
    run, png = tmp_path / "run.cobra", tmp_path / "sum.png"
    argv = ["sim", "--env", "hall", "--robots", "4", "--tasks", "1", "--seed", "2"]
    code = main([*argv, "--planning-cost", "zero", "--record", str(run), "--summary-png", str(png)])
    assert code == 0, capsys.readouterr()
    rec = read_recording(run)
    assert rec.meta["robots"] == 4 and len(rec.commits) == 8 and not rec.alerts
    assert png.stat().st_size > 10_000
    assert main(["replay", str(png), "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not gzip-compressed" in err
