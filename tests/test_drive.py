"""The test robot's body: its limits, never ahead of the stamps (ros2_edge/drive.py)."""

from __future__ import annotations

import math

import pytest

from ros2_edge.drive import DiffDrive, Limits, Tracker


def test_the_body_keeps_its_limits_and_its_plan_and_stops_at_the_end() -> None:
    lim = Limits(1.0, 0.75, 0.6, 2.0)
    body, tr = DiffDrive(0, 0, 0, lim), Tracker()
    path = [(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (3.0, 2.0, 2.0)]
    tr.follow(path, 0, 0)
    dt, v0, w0 = 0.02, 0.0, 0.0
    for n in range(600):
        t = n * dt
        body.step(*tr.command(body, t), dt)
        assert body.v <= lim.v_max + 1e-9 and abs(body.w) <= lim.w_max + 1e-9
        assert abs(body.v - v0) <= lim.a_max * dt + 1e-9
        assert abs(body.w - w0) <= lim.aw_max * dt + 1e-9
        assert tr.at <= tr._reference(t) + 0.05  # never ahead of the plan
        v0, w0 = body.v, body.w
    assert math.dist((body.x, body.y), (2.0, 2.0)) < 0.03 and body.v == pytest.approx(0, abs=1e-6)


def test_without_a_path_the_body_stands() -> None:
    body = DiffDrive(1, 1)
    body.step(*Tracker().command(body, 5.0), 0.1)
    assert (body.x, body.y, body.v) == (1, 1, 0)


def test_limits_must_be_positive() -> None:
    with pytest.raises(ValueError):
        Limits(v_max=0)
