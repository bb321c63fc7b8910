"""SIPP trajectories (arbitrary knot times) cross the wire and the token unchanged."""

from __future__ import annotations

import time

import numpy as np
from test_sipp import _grid, _token

from fleet.messages import TrajectoryMsg
from fleet.wire import pack, unpack
from planner.sipp import SippPlanner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from token_protocol.token_messages import Ballot, Handover, Token, decode, encode


def _sipp_phi() -> dict[str, Trajectory]:
    rm = _grid(6)
    trajs, _, _ = _token(rm, np.random.default_rng(7), 8, SippPlanner(rm, TerpParams(0.5, 0.4)))
    # knot times are off any grid (SIPP) -- the point of this test
    assert any(abs(t / 0.5 - round(t / 0.5)) > 1e-6 for tr in trajs.values() for t in tr.t)
    return {f"r{i}": tr for i, tr in trajs.items()}


def test_token_carries_sipp_knots_bit_for_bit():
    phi = _sipp_phi()
    b = Ballot(n=2, robot="r0", inc=1)
    tok = Token(ballot=b, seq=3, phi={r: t.to_wire() for r, t in phi.items()}, holder="r0", t=1.0)
    msg = decode(encode(Handover(token=tok, sender="r1", sent_at=1.0)))
    assert isinstance(msg, Handover)
    for r, tr in phi.items():
        assert Trajectory.from_wire(msg.token.phi[r]) == tr  # exact float equality


def test_trajectory_message_keeps_knot_times():
    for r, tr in _sipp_phi().items():
        m = TrajectoryMsg(
            robot=r, t_commit=0.0, departure=tr.start_time, radius=0.4,
            knots=[tuple(k) for k in tr.to_wire()],
        )  # fmt: skip
        back = unpack(pack(m), TrajectoryMsg)
        assert Trajectory.from_wire([list(k) for k in back.knots]) == tr


def test_recording_keeps_sipp_knots(tmp_path):
    """cobra sim --planner sipp --record: the replayed commits are the planned knots."""
    from evaluation.fastsim import run_cobra
    from fleet.recording import Recorder, read_recording, write_recording
    from planner.envjson import load_environment
    from planner.planners import make_planner
    from simulator.runs import SimConfig

    env = load_environment("hall")
    rec = Recorder("hall", env.name, "fastsim", {})
    cfg = SimConfig(robots=3, seed=2, tasks_per_robot=2, planning_cost="zero", record=rec)
    params = TerpParams(cfg.delta, env.robot.radius, env.robot.vmax)
    run_cobra(env, cfg, make_planner("sipp", env.roadmap, params, clock=time.monotonic))
    planned = [[list(k) for k in c.knots] for c in rec.rec.commits if c.task_id is not None]
    assert planned
    path = write_recording(tmp_path / "r.cobra", rec.finish(0.0))
    replayed = [[list(k) for k in c.knots] for c in read_recording(path).commits]
    # the recording also holds each robot's start as a one-knot commit
    assert [k for k in replayed if len(k) > 1] == [k for k in planned if len(k) > 1]
    assert any(abs(k[0] / cfg.delta - round(k[0] / cfg.delta)) > 1e-6 for p in planned for k in p)
