"""The monitor with --record: a regeneration reaches its core (and the recording), and
recordings keep the token version (epoch, seq) of token entries and commits."""

from __future__ import annotations

from pathlib import Path

from fleet.messages import TokenLog, TrajectoryMsg
from fleet.recording import Recorder, read_recording, write_recording
from simulator.monitor import take
from simulator.monitor_core import MonitorCore


def _core() -> MonitorCore:
    return MonitorCore(robots=2, longest_path_s=10.0, window=3.0)


def test_a_regeneration_is_counted_and_recorded_with_its_version(tmp_path: Path) -> None:
    core, rec = _core(), Recorder("warehouse", "warehouse", "fleet", {})
    regen = TokenLog(robot="r1", kind="regenerated", t=4.0, epoch=2, seq=0)
    grant = TokenLog(robot="r1", kind="grant", t=4.5, epoch=2, seq=3)
    for log in (regen, grant):
        take(log, core.on_token_log, rec)
    traj = TrajectoryMsg(robot="r1", t_commit=5.0, departure=6.0, radius=0.5,
                         knots=[(5.0, 0.0, 0.0), (7.0, 2.0, 0.0)], epoch=2, seq=3)  # fmt: skip
    take(traj, lambda m: core.on_trajectory(m, 5.0), rec)
    assert core.report(10.0)["token_regenerations"] == 1
    back = read_recording(write_recording(tmp_path / "run.cobra", rec.finish(10.0)))
    assert [(e.kind, e.epoch, e.seq) for e in back.token] == [
        ("regenerated", 2, 0),
        ("grant", 2, 3),
    ]
    assert [(c.epoch, c.seq) for c in back.commits] == [(2, 3)]


def test_the_core_sees_what_the_recording_refuses() -> None:
    class Refusing:
        def add(self, msg: object) -> None:
            raise ValueError("cannot record this")

    core = _core()
    take(TokenLog(robot="r1", kind="regenerated", t=1.0, epoch=1), core.on_token_log, Refusing())
    assert core.regenerations == 1
