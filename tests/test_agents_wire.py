"""Keys, shared clock and wire encoding of the agents' messages."""

from __future__ import annotations

import math

import msgpack
import pytest

from fleet.clock import SharedClock
from fleet.keys import Keys, check_name, robot_of, sender_of
from fleet.messages import Event, Task, TrajectoryMsg
from fleet.wire import MAX_PAYLOAD, WireError, from_json, pack, to_json, unpack
from planner.trajectory import Trajectory
from simulator.world import World


def test_keys_are_under_the_fleet_root():
    k = Keys("site1")
    assert k.task("r3", "alice") == "cobra/site1/robots/r3/task/alice"
    assert k.task("r3") == "cobra/site1/robots/r3/task/*"  # what the robot serves
    assert k.token_query("r3", "r1") == "cobra/site1/token/query/r3/r1"
    assert sender_of(k.token_query("r3", "r1")) == "r1" and sender_of(k.roster_by("bob")) == "bob"
    assert robot_of(k.task("r3", "alice")) == "r3"
    assert k.alive("r3") == "cobra/site1/alive/r3"
    assert robot_of(k.events("r7")) == "r7" and robot_of(k.alive("r2")) == "r2"
    with pytest.raises(ValueError, match="fleet name"):
        Keys("a/b")
    with pytest.raises(ValueError, match="robot name"):
        check_name("robot", "r*")


def test_shared_clock_speed():
    c = SharedClock(epoch=1000.0, speed=4.0)
    assert c.to_wall(8.0) == pytest.approx(1002.0)
    assert c.wall_delay(c.now() + 4.0) == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b'{"goal": "E1",', "malformed JSON"),
        (b'{"goal": 5}', "goal: Input should be a valid string"),
        (b'{"goal": "E1", "colour": "red"}', "colour: Extra inputs are not permitted"),
        (b'{"goal": "E1", "deadline_s": NaN}', "deadline_s"),
        (b'{"goal": "E1", "deadline_s": -1}', "deadline_s: Input should be greater than 0"),
        (b'{"goal": "E1", "deadline_s": 1e999}', "deadline_s"),
        (b"[]", "Input should be an object"),
    ],
)
def test_bad_tasks_give_one_line_reasons(data, reason):
    with pytest.raises(WireError) as exc:
        from_json(data, Task)
    assert reason in str(exc.value) and "\n" not in str(exc.value)


def test_huge_payload_is_refused():
    big = b'{"goal": "' + b"E" * (MAX_PAYLOAD + 10) + b'"}'
    with pytest.raises(WireError, match="larger than"):
        from_json(big, Task)


def test_json_and_msgpack_round_trip():
    ev = Event(robot="r1", kind="planned", t=3.0, task_id="t", departure=6.0, plan_ms=1.5)
    assert from_json(to_json(ev), Event) == ev
    msg = TrajectoryMsg(
        robot="r1",
        t_commit=1.0,
        departure=2.0,
        radius=0.5,
        knots=[(1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (3.0, 1.0, 0.0)],
    )
    assert unpack(pack(msg), TrajectoryMsg) == msg
    with pytest.raises(WireError, match="not msgpack"):
        unpack(b"\xc1", TrajectoryMsg)
    with pytest.raises(WireError):
        unpack(msgpack.packb({"robot": "r1"}), TrajectoryMsg)


def test_world_poses_follow_committed_trajectories():
    w = World()
    w.commit("a", Trajectory([(0.0, 0.0, 0.0), (10.0, 10.0, 0.0)]))
    w.commit("b", Trajectory.stationary(5.0, 5.0, 0.0))
    p = w.poses(5.0)
    assert p.poses["a"] == pytest.approx((5.0, 0.0)) and p.poses["b"] == (5.0, 5.0)
    w.commit("a", Trajectory([(5.0, 5.0, 0.0), (8.0, 5.0, 3.0)]))
    assert w.poses(20.0).poses["a"] == pytest.approx((5.0, 3.0))
    assert math.isclose(w.poses(20.0).t, 20.0)
