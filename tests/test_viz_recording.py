"""Recordings: fast-simulation capture, file round trip, clear errors, the monitor's Recorder."""

from __future__ import annotations

import gzip

import msgpack
import pytest

from cobra_cli.main import main
from evaluation.fastsim import run_cobra
from execution.motion import executed_motion
from fleet.messages import Alert, Event, Poses, TokenLog, TrajectoryMsg
from fleet.recording import (
    VERSION,
    Recorder,
    RecordingError,
    read_recording,
    write_recording,
)
from planner.builtin import builtin
from planner.trajectory import Trajectory
from simulator.runs import SimConfig


@pytest.fixture(scope="module")
def sim():
    env = builtin("warehouse")
    rec = Recorder("warehouse", env.name, "fastsim", {"seed": 3})
    cfg = SimConfig(robots=5, seed=3, tasks_per_robot=2, planning_cost="zero", record=rec)
    res = run_cobra(env, cfg)
    return env, rec, res


def test_fastsim_records_commits_events_and_token(sim):
    env, recorder, res = sim
    rec = recorder.rec
    starts = [c for c in rec.commits if c.task_id is None]
    assert len(starts) == 5 and all(c.t_commit == 0.0 and len(c.knots) == 1 for c in starts)
    commits = [c for c in rec.commits if c.task_id is not None]
    assert len(commits) == len(res.tasks) == 10
    assert sum(e.kind == "arrived" for e in rec.events) == 10
    kinds = [g.kind for g in rec.token]
    assert kinds.count("grant") == kinds.count("release") == res.handovers
    # commits carry the virtual commit time and task of their plan, and joined in order
    # they are the motion whose arrivals the run reports
    for robot in {c.robot for c in starts}:
        mine = [c for c in commits if c.robot == robot]
        planned = [ev for ev in rec.events if ev.robot == robot and ev.kind == "planned"]
        assert [c.t_commit for c in mine] == [ev.t for ev in planned]
        assert [c.task_id for c in mine] == [ev.task_id for ev in planned]
        moved = executed_motion(Trajectory(c.knots) for c in rec.commits_of(robot))
        arrivals = [t["arrival"] for t in res.tasks if t["robot"] == robot]
        assert moved.arrival_time == pytest.approx(max(arrivals))


def test_round_trip_keeps_trajectories_and_events(sim, tmp_path):
    env, recorder, res = sim
    commits = [Trajectory(c.knots) for c in recorder.rec.commits]
    times = [c.t_commit for c in recorder.rec.commits]
    events = [e.model_dump(exclude_none=True) for e in recorder.rec.events]
    rec = recorder.finish(0.0)
    path = write_recording(tmp_path / "run.cobra", rec)
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    back = read_recording(path)
    assert back == rec
    assert back.env == "warehouse" and back.env_name == env.name and back.source == "fastsim"
    assert back.radii == {f"r{i}": env.robot.radius for i in range(5)}
    order = sorted(range(len(times)), key=lambda i: times[i])
    assert [Trajectory(c.knots) for c in back.commits] == [commits[i] for i in order]
    assert [e.model_dump(exclude_none=True) for e in back.events] == events  # already in order
    assert back.t_end == pytest.approx(res.makespan)
    raw = msgpack.unpackb(gzip.decompress(path.read_bytes()))
    assert raw["format"] == "cobra-recording" and raw["version"] == VERSION == 2


def test_version_1_files_still_load(tmp_path):
    """A file as the version-1 writer made it: commits ``{robot, t, knots, ...}``."""
    v1 = {
        "format": "cobra-recording", "version": 1, "env": "hall", "env_name": "hall",
        "source": "fastsim", "created": 1.0, "meta": {"seed": 2}, "radii": {"r0": 0.4},
        "commits": [
            {"robot": "r0", "t": 0.0, "knots": [[0.0, 1.0, 2.0]]},
            {"robot": "r0", "t": 3.0, "knots": [[3.0, 1.0, 2.0], [4.0, 1.0, 2.0],
                                                [6.0, 3.0, 2.0]], "task_id": "a"},
        ],
        "events": [{"robot": "r0", "kind": "planned", "t": 3.0, "task_id": "a"}],
        "token": [{"robot": "r0", "kind": "grant", "t": 2.5}],
        "alerts": [{"kind": "collision", "t": 5.0, "robots": ["r0"], "detail": "d"}],
        "t_end": 6.0, "later_field": 1,
    }  # fmt: skip
    p = tmp_path / "v1.cobra"
    p.write_bytes(gzip.compress(msgpack.packb(v1)))
    back = read_recording(p)
    c = back.commits[1]
    assert (c.robot, c.t_commit, c.departure, c.radius, c.task_id) == ("r0", 3.0, 4.0, 0.4, "a")
    assert back.commits[0].knots == [(0.0, 1.0, 2.0)] and back.t_start == 0.0
    assert back.events[0].kind == "planned" and back.token[0].epoch == 0
    assert back.alerts[0].robots == ["r0"] and back.t_end == 6.0


def test_unknown_entry_keys_are_ignored(tmp_path):
    rec = Recorder("hall", "hall", "fleet", {})
    rec.add(Event(robot="r0", kind="accepted", t=1.0, task_id="a", goal="E1"))
    raw = write_recording(tmp_path / "a.cobra", rec.finish(1.0))
    data = msgpack.unpackb(gzip.decompress(raw.read_bytes()))
    data["events"][0]["added_later"] = "x"  # a later version-2 writer's field
    raw.write_bytes(gzip.compress(msgpack.packb(data)))
    assert read_recording(raw).events[0].goal == "E1"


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
    newer = gzip.compress(msgpack.packb({"format": "cobra-recording", "version": 3}))
    assert "version 3 is newer" in _bad(tmp_path, "d.cobra", newer)
    broken = {"format": "cobra-recording", "version": 1, "env": "hall", "env_name": "hall"}
    broken["commits"] = [{"robot": "r0", "t": 0.0, "knots": []}]
    msg = _bad(tmp_path, "e.cobra", gzip.compress(msgpack.packb(broken)))
    assert "commits.0.knots" in msg
    broken.update(version=2, commits=[{"robot": "r0", "t_commit": 0.0, "knots": [[0, 0, 0]]}])
    msg = _bad(tmp_path, "f.cobra", gzip.compress(msgpack.packb(broken)))
    assert "commits.0.departure" in msg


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
    assert back.commits[0].t_commit == 0.5 and back.commits[0].knots == knots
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
