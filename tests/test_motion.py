"""The one executed motion (execution.motion): what the monitor, the metrics, memnet and the
judge all compute from committed trajectories."""

from __future__ import annotations

import pytest

from execution.motion import executed_motion, join, jump
from planner.trajectory import Trajectory


def test_join_follows_the_old_trajectory_up_to_the_new_start() -> None:
    old = Trajectory([(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)])
    new = Trajectory([(4.0, 4.0, 0.0), (6.0, 4.0, 2.0)])
    out = join(old, new)
    assert out.to_wire() == [[0.0, 0.0, 0.0], [4.0, 4.0, 0.0], [6.0, 4.0, 2.0]]
    assert jump(old, new).distance == 0.0


def test_a_parked_robot_waits_at_its_end_until_it_departs_again() -> None:
    start = Trajectory.stationary(1.0, 2.0)
    first = Trajectory([(3.0, 1.0, 2.0), (5.0, 3.0, 2.0)])
    second = Trajectory([(9.0, 3.0, 2.0), (10.0, 3.0, 3.0)])
    out = executed_motion([start, first, second])
    assert out.position(2.0) == (1.0, 2.0) and out.position(7.0) == (3.0, 2.0)
    assert out.arrival_time == 10.0 and out.goal == (3.0, 3.0)
    assert executed_motion([], (4.0, 5.0)) == Trajectory.stationary(4.0, 5.0)
    with pytest.raises(ValueError):
        executed_motion([])


def test_a_start_away_from_the_body_is_a_jump_joined_straight() -> None:
    old = Trajectory([(0.0, 0.0, 0.0), (2.0, 2.0, 0.0)])  # parked at (2, 0) from t = 2
    new = Trajectory([(5.0, 2.0, 3.0), (6.0, 3.0, 3.0)])  # but departs from (2, 3) at 5
    j = jump(old, new)
    assert (j.t, j.distance, j.body, j.start, j.since) == (5.0, 3.0, (2.0, 0.0), (2.0, 3.0), 2.0)
    out = join(old, new)  # from the body's last knot straight to the new start
    assert out.to_wire() == [[0.0, 0.0, 0.0], [2.0, 2.0, 0.0], [5.0, 2.0, 3.0], [6.0, 3.0, 3.0]]
