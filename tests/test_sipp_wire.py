"""SIPP trajectories (arbitrary knot times) cross the wire and the token unchanged."""

from __future__ import annotations

import numpy as np
from test_sipp import _grid, _token

from agents.messages import TrajectoryMsg
from agents.wire import pack, unpack
from planner.sipp import SippPlanner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from token_protocol.messages import Handover, Token, decode, encode


def _sipp_phi() -> dict[str, Trajectory]:
    rm = _grid(6)
    trajs, _, _ = _token(rm, np.random.default_rng(7), 8, SippPlanner(rm, TerpParams(0.5, 0.4)))
    # knot times are off any grid (SIPP) -- the point of this test
    assert any(abs(t / 0.5 - round(t / 0.5)) > 1e-6 for tr in trajs.values() for t in tr.t)
    return {f"r{i}": tr for i, tr in trajs.items()}


def test_token_carries_sipp_knots_bit_for_bit():
    phi = _sipp_phi()
    tok = Token(epoch=1, seq=3, phi={r: t.to_wire() for r, t in phi.items()}, holder="r0", t=1.0)
    msg = decode(encode(Handover(token=tok, sender="r1", sent_at=1.0, take_by=2.0)))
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
