"""The token protocol's wire format: Φ entries of a token travel as packed float64."""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from token_protocol.token_messages import (
    Accept,
    Ballot,
    Handover,
    Promise,
    ProtocolError,
    Token,
    decode,
    encode,
    pack_knots,
    unpack_knots,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
knots = st.lists(st.lists(finite, min_size=3, max_size=3), min_size=1, max_size=20)


def handover(phi: dict[str, list[list[float]]]) -> Handover:
    b = Ballot(n=3, robot="a", inc=2)
    tok = Token(ballot=b, seq=7, epoch=2, phi=phi, queue=["b"], holder="a", t=1.0,
                served={"b": 3}, members=["a", "b", "c"], acceptors=["a", "b", "c"])  # fmt: skip
    return Handover(token=tok, sender="c", sent_at=1.0)


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.sampled_from(["a", "b", "c", "r1@start"]), knots, max_size=4))
def test_round_trip_is_exact(phi: dict[str, list[list[float]]]) -> None:
    ho = handover(phi)
    back = decode(encode(ho))
    assert back == ho  # every float bit for bit, and every other field
    assert decode(encode(ho.token)) == ho.token
    acc = Accept(token=ho.token, next=Ballot(n=4, robot="b", inc=1), prior=["a", "b", "c"])
    assert decode(encode(acc)) == acc  # the token inside accepts and promises too
    prom = Promise(acceptor="b", ballot=acc.next, ok=True, promised=acc.next, accepted=acc)
    assert decode(encode(prom)) == prom


def test_entries_travel_as_24_bytes_a_knot() -> None:
    ho = handover({"a": [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]})
    env = msgpack.unpackb(encode(ho))
    raw = env["body"]["token"]["phi"]["a"]
    assert isinstance(raw, bytes) and len(raw) == 48
    assert struct.unpack("<6d", raw) == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)


def test_nested_lists_are_still_accepted() -> None:
    ho = handover({"a": [[0.0, 1.0, 2.0]]})
    env = msgpack.unpackb(encode(ho))
    env["body"]["token"]["phi"]["a"] = [[0.0, 1.0, 2.0]]
    assert decode(msgpack.packb(env)) == ho


def mangle(value: object) -> bytes:
    env = msgpack.unpackb(encode(handover({"a": [[0.0, 1.0, 2.0]]})))
    env["body"]["token"]["phi"]["a"] = value
    return msgpack.packb(env)


@pytest.mark.parametrize(
    ("value", "why"),
    [
        (b"", "no whole number of knots"),
        (b"\x00" * 25, "no whole number of knots"),
        (struct.pack("<3d", 0.0, math.nan, 1.0), "not finite"),
        (struct.pack("<3d", 0.0, math.inf, 1.0), "not finite"),
        ([[0.0, 1.0]], "phi.a"),
        ("text", "phi.a"),
    ],
)
def test_bad_entries_get_a_one_line_reason(value: object, why: str) -> None:
    with pytest.raises(ProtocolError, match=why) as err:
        decode(mangle(value))
    assert "\n" not in str(err.value)


def test_a_bad_key_is_refused() -> None:
    env = msgpack.unpackb(encode(handover({"a": [[0.0, 1.0, 2.0]]})))
    env["body"]["token"]["phi"] = {"": env["body"]["token"]["phi"]["a"]}
    with pytest.raises(ProtocolError, match="phi key"):
        decode(msgpack.packb(env))


def test_equal_entries_decode_to_one_object_and_pack_from_the_cache() -> None:
    k = [[0.5, 1.0, 2.0], [1.5, 2.0, 2.0]]
    data = pack_knots(k)
    first, second = unpack_knots(data, "x"), unpack_knots(bytes(data), "x")
    assert first == k and first is second  # unchanged entries are not decoded twice
    assert pack_knots(first) == data


def test_the_wire_caches_hold_the_last_whole_phi_only() -> None:
    from token_protocol import token_messages as m

    a, b, c = ([[float(i), 1.0, 2.0], [i + 1.0, 2.0, 2.0]] for i in range(3))
    first = decode(encode(handover({"a": a, "b": b})))
    assert isinstance(first, Handover)
    # a token leaves an agent by ``model_copy``, which keeps the entries' objects
    tok = first.token.model_copy(update={"phi": {"b": first.token.phi["b"], "c": c}})
    second = decode(encode(first.model_copy(update={"token": tok})))
    assert isinstance(second, Handover)
    assert second.token.phi["b"] is first.token.phi["b"]  # unchanged: not decoded again
    assert sorted(map(sorted, m._unpacked.values())) == sorted(
        map(sorted, second.token.phi.values())
    )
    assert len(m._packed) == len(m._unpacked) == 2  # "a" is gone from both caches


def test_a_remembered_entry_is_decoded_from_the_cache_and_bad_ones_are_not() -> None:
    from token_protocol.token_messages import remember_knots

    k = [[0.25, 3.0, 4.0], [1.25, 3.0, 5.0]]
    from token_protocol import token_messages as m

    data = encode(handover({"a": [list(x) for x in k]}))  # the sender, elsewhere:
    m._packed.clear()  # this process (the recipient) has not seen the entry
    m._unpacked.clear()
    remember_knots(k)  # e.g. from its owner's trajectory publication
    got = decode(data)
    assert isinstance(got, Handover) and got.token.phi["a"] is k
    bad = [[0.0, float("nan"), 1.0]]
    remember_knots(bad)  # never served: a token carrying NaN is still refused
    env = msgpack.unpackb(encode(handover({"a": [[0.0, 0.0, 1.0]]})))
    env["body"]["token"]["phi"]["a"] = np.asarray(bad, dtype="<f8").tobytes()
    with pytest.raises(ProtocolError, match="not finite"):
        decode(msgpack.packb(env))
    remember_knots([[1.0, 2.0]])  # wrong shape: ignored, no error
