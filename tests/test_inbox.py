"""The inbox that lets an idle robot handle beacons and trajectories late."""

from __future__ import annotations

import threading

from agents.inbox import Inbox, deferrable
from token_protocol.token_messages import (
    Accept,
    Ballot,
    RosterChange,
    Token,
    TokenRequest,
    TokenSeen,
    encode,
    peek_type,
)

B = Ballot(n=1, robot="r1", inc=1)


def _seen() -> bytes:
    return encode(TokenSeen(holder="r1", ballot=B, seq=3, t=1.0))


def _request() -> bytes:
    return encode(TokenRequest(robot="r2", inc=1, req_id=1, t=1.0))


def test_peek_type_reads_the_envelope_only() -> None:
    assert peek_type(_seen()) == "TokenSeen"
    assert peek_type(_request()) == "TokenRequest"
    assert peek_type(b"") is None
    assert peek_type(b"\x93\x01\x02\x03") is None  # a list, not an envelope
    assert peek_type(b"\x81\xa4type\x05") is None  # type is not a name


def test_only_beacons_requests_and_trajectories_may_wait() -> None:
    assert deferrable("broadcast", _seen())
    assert deferrable("broadcast", _request())
    assert deferrable("trajectory", b"anything: it is decoded later")
    roster = encode(RosterChange(op="add", robot="r9", change_id="c1", t=1.0))
    assert not deferrable("broadcast", roster)  # the operator's word is handled at once
    assert not deferrable("broadcast", b"\xc1garbage")  # unreadable: handled (and refused) now


def test_an_idle_robot_is_not_woken_and_drains_in_arrival_order() -> None:
    box = Inbox()
    box.urgent = False
    assert not box.push("broadcast", "k", _seen(), 1.0)
    assert not box.push("trajectory", "t", b"x", 2.0)
    tok = Token(ballot=B, seq=1, holder="r1", t=3.0)
    other = encode(Accept(token=tok))  # anything not deferrable
    assert box.push("broadcast", "k", other, 3.0)  # wakes the loop: drains everything
    items = box.drain()
    assert [(i.kind, i.now) for i in items] == [
        ("broadcast", 1.0),
        ("trajectory", 2.0),
        ("broadcast", 3.0),
    ]
    assert len(box) == 0 and box.drain() == []


def test_an_urgent_robot_is_woken_for_everything() -> None:
    box = Inbox()
    box.urgent = True
    assert box.push("broadcast", "k", _seen(), 1.0)
    assert box.push("trajectory", "t", b"x", 2.0)


def test_concurrent_pushes_are_neither_lost_nor_reordered() -> None:
    box = Inbox()
    box.urgent = False
    n = 5000

    def writer() -> None:
        for i in range(n):
            box.push("trajectory", "t", b"x", float(i))

    th = threading.Thread(target=writer)
    th.start()
    got = []
    while th.is_alive() or len(box):
        got.extend(box.drain())
    th.join()
    got.extend(box.drain())
    assert [i.now for i in got] == [float(i) for i in range(n)]
