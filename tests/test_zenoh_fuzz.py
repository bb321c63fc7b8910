"""Hostile input against live agents over Zenoh: 600+ generated bad messages.

Afterwards every agent is still alive, valid tasks still complete and the monitor reports
no collision.
"""

from __future__ import annotations

import asyncio
import json
import math
import time

import msgpack
import pytest
import zenoh
from fleetutil import STARTS, Events, Fleet, fleet_fixture
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleet.bus import open_bus, zenoh_config

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)
ROBOTS = sorted(STARTS)
SENT = {"task": 0, "token": 0}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=10,
)
bad_tasks = st.one_of(
    st.binary(max_size=200),  # not JSON at all
    st.builds(lambda v: json.dumps(v).encode(), json_values),  # JSON of the wrong shape
    st.builds(
        lambda g: json.dumps({"goal": g}).encode(),
        st.one_of(
            st.integers(),
            st.none(),
            st.text(max_size=70).filter(lambda s: not (s.startswith("E") and s[1:].isdigit())),
        ),
    ),
    st.builds(
        lambda d: json.dumps({"goal": "E3", "deadline_s": d}).encode(),
        st.one_of(st.just(math.nan), st.just(math.inf), st.floats(max_value=0)),
    ),
    st.builds(
        lambda k: json.dumps({"goal": "E3", k: 1}).encode(),
        st.text(min_size=1, max_size=10).filter(
            lambda k: k not in ("goal", "task_id", "deadline_s", "if_busy")
        ),
    ),
    st.just(b'{"goal": "' + b"E" * 70000 + b'"}'),  # > 64 KiB
    # r0 stands at E0: for every other robot a goal that is its destination (refused on
    # request; by default such a task would wait for r0 to leave)
    st.just(json.dumps({"goal": "E0", "if_busy": "reject"}).encode()),
    # duplicate ids (E90 becomes the destination of the first robot to take it)
    st.just(json.dumps({"goal": "E90", "task_id": "dup", "if_busy": "reject"}).encode()),
)
bad_token = st.one_of(
    st.binary(max_size=300),
    st.builds(
        lambda t, b: msgpack.packb({"type": t, "body": b}),
        st.sampled_from(["TokenRequest", "Token", "Handover", "HandoverAck", "X"]),
        st.dictionaries(
            st.text(max_size=6), st.integers(-(2**63), 2**63 - 1) | st.text(max_size=6), max_size=4
        ),
    ),
    st.builds(
        lambda e: msgpack.packb(
            {"type": "TokenRequest", "body": {"robot": "ghost", "epoch": e, "req_id": 1, "t": 0.0}}
        ),
        st.integers(-5, 10**6),
    ),
)


@settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
@given(robot=st.sampled_from(ROBOTS + ["nobody", "r9"]), payload=bad_tasks)
def test_bad_tasks_over_zenoh(fleet: Fleet, session_for, robot: str, payload: bytes) -> None:
    session_for(fleet).put(fleet.keys.task(robot), payload)
    SENT["task"] += 1


@settings(max_examples=250, deadline=None, suppress_health_check=list(HealthCheck))
@given(robot=st.sampled_from(ROBOTS), payload=bad_token)
def test_bad_token_messages_over_zenoh(
    fleet: Fleet, session_for, robot: str, payload: bytes
) -> None:
    s = session_for(fleet)
    s.put(fleet.keys.token_request, payload)
    # a forged handover straight to the robot's queryable: must be refused, never taken
    for reply in s.get(fleet.keys.token_query(robot), payload=payload, timeout=2.0):
        if reply.ok is not None:
            ack = msgpack.unpackb(reply.ok.payload.to_bytes())
            assert ack["body"]["accepted"] is False
    SENT["token"] += 1


def test_a_payload_that_names_another_robot_than_its_key_is_dropped(
    fleet: Fleet, session_for
) -> None:
    """Without access control anyone may write any key: receivers still check the
    payload's robot against the key's, drop a forged trajectory (r2 teleported, on r1's
    key) and the monitor alerts (checked in the report below)."""
    from fleet.messages import TrajectoryMsg
    from fleet.wire import pack

    s = session_for(fleet)
    forged = TrajectoryMsg(robot="r2", t_commit=0.0, departure=0.0, radius=0.4,
                           knots=[(0.0, 1.0, 1.0), (1e6, 1.0, 1.0)])  # fmt: skip
    for _ in range(3):
        s.put(fleet.keys.trajectory("r1"), pack(forged))
    SENT["forged"] = 3


async def test_fleet_survives_and_still_works(fleet: Fleet) -> None:
    assert SENT["task"] + SENT["token"] >= 500, SENT
    assert not fleet.kids.dead(), f"agents died: {fleet.kids.dead()}"
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        goals = {"r1": "E7", "r3": "E50"}
        for r, g in goals.items():
            (reply,) = await bus.get(
                fleet.keys.task(r),
                json.dumps({"goal": g, "task_id": f"after-{r}"}).encode(),
                timeout=5.0,
            )
            assert json.loads(reply)["accepted"] is True, reply
        for r in goals:
            await ev.wait_for(
                lambda e, r=r: e.task_id == f"after-{r}" and e.kind == "arrived", timeout=120
            )
        bus.put(fleet.keys.control, b'{"cmd": "stop"}')
        end = time.time() + 20
        while not fleet.report.exists() and time.time() < end:
            await asyncio.sleep(0.2)
        rep = json.loads(fleet.report.read_text())
        assert rep["collisions"] == 0 and rep["token_overlaps"] == 0
        assert rep["rejected_tasks"] > 300  # the agents (and the monitor) said no, loudly
        forged = [a for a in rep["alerts"] if a["kind"] == "forged-message"]
        assert SENT.get("forged") and forged and forged[0]["robots"] == ["r1", "r2"]
    finally:
        bus.close()


_SESSIONS: dict[str, zenoh.Session] = {}


@pytest.fixture(scope="module")
def session_for():
    def get(f: Fleet) -> zenoh.Session:
        s = _SESSIONS.get(f.connect)
        if s is None:
            s = zenoh.open(zenoh_config("client", connect=[f.connect]))
            _SESSIONS[f.connect] = s
        return s

    yield get
    for s in _SESSIONS.values():
        s.close()
    _SESSIONS.clear()
