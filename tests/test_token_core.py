"""Unit tests of the token protocol: messages, every transition of the core, compaction."""

from __future__ import annotations

from collections.abc import Callable

import msgpack
import pytest
from transitions import TABLE, reached

from token_protocol._state import Event, State, StateError, check
from token_protocol.core import (
    Action,
    Broadcast,
    Granted,
    Log,
    Passed,
    Reply,
    SendHandover,
    TokenConfig,
    TokenNode,
    compact,
)
from token_protocol.messages import (
    MAX_MESSAGE_BYTES,
    Handover,
    HandoverAck,
    Message,
    ProtocolError,
    Token,
    TokenRequest,
    TokenSeen,
    decode,
    encode,
)

CFG = TokenConfig()


# -- helpers ----------------------------------------------------------------------------


def of(actions: list[Action], kind: type) -> list:
    return [a for a in actions if isinstance(a, kind)]


def one(actions: list[Action], kind: type):  # type: ignore[no-untyped-def]
    found = of(actions, kind)
    assert len(found) == 1, actions
    return found[0]


def request(robot: str, req_id: int = 1, t: float = 0.0) -> TokenRequest:
    return TokenRequest(robot=robot, epoch=0, req_id=req_id, t=t)


def holder(
    robot: str = "a", now: float = 0.0, phi: dict | None = None, peers: str = ""
) -> TokenNode:
    return TokenNode(robot, CFG, now, genesis=True, phi=phi, peers=tuple(peers))


MANY = "bcdefg"
"""Peers enough that losing one or two keeps a majority (else a holder yields its token)."""


def using(robot: str = "a", queue: str = "", peers: str = "") -> TokenNode:
    node = holder(robot, peers=peers)
    one(node.want(0.0), Granted)
    for r in queue:
        assert node.on_request(request(r), 0.0) == []
    return node


def offer(sender: TokenNode, robot: str, now: float = 0.0, req_id: int = 1) -> Handover:
    """Make idle ``sender`` hand the token to ``robot`` (it heard its request)."""
    msg: Handover = one(sender.on_request(request(robot, req_id, now), now), SendHandover).msg
    return msg


def handover(
    to: str, seq: int = 5, *, queue: tuple[str, ...] = (), epoch: int = 0, sent_at: float = 0.0
) -> Handover:
    """A handover of version ``(epoch, seq)`` from robot ``z`` to ``to``."""
    tok = Token(epoch=epoch, seq=seq, queue=list(queue), holder=to, t=sent_at)
    return Handover(token=tok, sender="z", sent_at=sent_at, take_by=sent_at + CFG.take_window)


def reply(actions: list[Action]) -> HandoverAck:
    assert actions and isinstance(actions[0], Reply), actions
    return actions[0].msg


def ack(ho: Handover, accepted: bool = True, reason: str | None = None) -> HandoverAck:
    v = ho.token.version
    return HandoverAck(
        robot=ho.token.holder, epoch=v[0], seq=v[1], accepted=accepted, reason=reason
    )


def give_up(node: TokenNode, recipient: str, start: float = 0.0) -> list[Action]:
    """Fail every attempt of the handover sent at ``start`` (no replies at all)."""
    out: list[Action] = []
    for i in range(CFG.retries + 1):
        out = node.on_no_reply(recipient, start + (i + 1) * CFG.ack_timeout)
    return out


# -- messages ---------------------------------------------------------------------------


def _samples() -> list[Message]:
    tok = Token(
        epoch=1,
        seq=7,
        phi={"a": [[0.0, 1.0, 2.0], [1.5, 3.0, 4.0]], "b": [[0.0, -1.0, 0.5]]},
        queue=["b", "c"],
        holder="a",
        t=2.5,
        served={"b": 3},
    )
    return [
        TokenRequest(robot="b", epoch=1, req_id=4, t=0.25),
        tok,
        Handover(token=tok.model_copy(update={"holder": "d"}), sender="a", sent_at=1, take_by=2),
        HandoverAck(robot="d", epoch=1, seq=7, accepted=False, reason="expired"),
        HandoverAck(robot="d", epoch=1, seq=7, accepted=True),
    ]


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: type(m).__name__)
def test_messages_round_trip(msg: Message) -> None:
    assert decode(encode(msg)) == msg


def _env(kind: object, body: object) -> bytes:
    data: bytes = msgpack.packb({"type": kind, "body": body})
    return data


_REQ = {"robot": "b", "epoch": 0, "req_id": 1, "t": 0.0}
_TOK = {"epoch": 0, "seq": 1, "phi": {}, "queue": [], "holder": "a", "t": 0.0, "served": {}}
_GOOD = encode(request("b"))
BAD: dict[str, bytes] = {
    "empty": b"",
    "not msgpack": b"\xc1",
    "truncated": _GOOD[:-3],
    "trailing bytes": _GOOD + b"\x00",
    "not a map": msgpack.packb([1, 2]),
    "int map key": msgpack.packb({1: 2}),
    "no body": msgpack.packb({"type": "TokenRequest"}),
    "extra envelope key": msgpack.packb({"type": "TokenRequest", "body": _REQ, "x": 1}),
    "unknown type": _env("Bogus", {}),
    "type not a string": _env(3, _REQ),
    "body not a map": _env("TokenRequest", [1, 2]),
    "string for int": _env("TokenRequest", {**_REQ, "req_id": "1"}),
    "bool for int": _env("TokenRequest", {**_REQ, "epoch": True}),
    "float for int": _env("TokenRequest", {**_REQ, "req_id": 1.5}),
    "nan time": _env("TokenRequest", {**_REQ, "t": float("nan")}),
    "negative req_id": _env("TokenRequest", {**_REQ, "req_id": -1}),
    "extra field": _env("TokenRequest", {**_REQ, "x": 1}),
    "missing field": _env("TokenRequest", {"robot": "b"}),
    "empty robot id": _env("TokenRequest", {**_REQ, "robot": ""}),
    "knot of two numbers": _env("Token", {**_TOK, "phi": {"a": [[0.0, 1.0]]}}),
    "knot with a string": _env("Token", {**_TOK, "phi": {"a": [[0.0, 1.0, "x"]]}}),
    "empty trajectory": _env("Token", {**_TOK, "phi": {"a": []}}),
    "duplicate in queue": _env("Token", {**_TOK, "queue": ["b", "b"]}),
    "holder in queue": _env("Token", {**_TOK, "queue": ["a"]}),
    "handover to sender": _env(
        "Handover", {"token": _TOK, "sender": "a", "sent_at": 0.0, "take_by": 1.0}
    ),
    "take_by before sent_at": _env(
        "Handover", {"token": _TOK, "sender": "z", "sent_at": 1.0, "take_by": 0.0}
    ),
    "refusal without reason": _env(
        "HandoverAck", {"robot": "a", "epoch": 0, "seq": 1, "accepted": False, "reason": None}
    ),
    "too large": b"\x00" * (MAX_MESSAGE_BYTES + 1),
}


@pytest.mark.parametrize("data", BAD.values(), ids=BAD.keys())
def test_decode_rejects_bad_input_with_a_one_line_reason(data: bytes) -> None:
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) and "\n" not in str(err.value)


def test_decode_reasons_name_the_problem() -> None:
    with pytest.raises(ProtocolError, match="limit"):
        decode(BAD["too large"])
    with pytest.raises(ProtocolError, match="unknown message type"):
        decode(BAD["unknown type"])
    with pytest.raises(ProtocolError, match="req_id"):
        decode(BAD["string for int"])
    with pytest.raises(ProtocolError, match="expected bytes"):
        decode("not bytes")  # type: ignore[arg-type]
    assert issubclass(ProtocolError, ValueError)


def test_encode_refuses_an_oversized_token() -> None:
    knots = [[float(i), 0.0, 0.0] for i in range(60_000)]
    tok = Token(epoch=0, seq=0, phi={"a": knots}, holder="a", t=0.0)
    with pytest.raises(ProtocolError, match="limit"):
        encode(tok)


def test_config_is_validated() -> None:
    assert CFG.take_window == pytest.approx(0.25)
    with pytest.raises(ValueError):
        TokenConfig(ack_timeout=0.5, take_margin=0.5)
    with pytest.raises(ValueError):
        TokenConfig(retries=-1)


# -- requesting -------------------------------------------------------------------------


def test_genesis_node_is_the_idle_holder_of_epoch_0() -> None:
    a = TokenNode("a", CFG, 5.0, genesis=True, phi={"a": [[0.0, 1.0, 1.0]]})
    assert a.state is State.IDLE and a.is_holder and a.get_timer() is None
    assert a.token is not None and a.token.version == (0, 0) and a.token.holder == "a"
    assert a.token.phi == {"a": [[0.0, 1.0, 1.0]]}
    b = TokenNode("b", CFG, 5.0)
    assert b.state is State.NONE and b.token is None and b.get_timer() is None


def test_want_at_the_idle_holder_grants_at_once() -> None:
    a = holder()
    out = a.want(1.0)
    granted = one(out, Granted)
    assert out == [granted] and a.state is State.USING and a.get_timer() is None
    assert granted.token.served["a"] >= 0


def test_want_elsewhere_broadcasts_and_repeats_while_waiting() -> None:
    b = TokenNode("b", CFG, 0.0)
    req = one(b.want(1.0), Broadcast).msg
    assert (req.robot, req.t, req.epoch) == ("b", 1.0, 0)
    assert b.state is State.WAITING and b.get_timer() == 2.0
    assert b.handle_timer(1.9) == []
    again = one(b.handle_timer(2.0), Broadcast).msg
    assert again.req_id == req.req_id and again.t == 2.0 and b.get_timer() == 3.0
    assert b.want(2.5) == []


def test_cancel_stops_waiting() -> None:
    b = TokenNode("b")
    b.want(0.0)
    assert b.cancel(0.5) == [] and b.state is State.NONE and b.get_timer() is None
    assert b.handle_timer(5.0) == [] and b.cancel(6.0) == []


def test_request_ids_grow_and_survive_a_restart_on_the_shared_clock() -> None:
    b = TokenNode("b", CFG, 0.0)
    first = one(b.want(0.0), Broadcast).msg.req_id
    b.cancel(0.1)
    assert one(b.want(0.2), Broadcast).msg.req_id > first
    restarted = TokenNode("b", CFG, 100.0)
    assert one(restarted.want(100.0), Broadcast).msg.req_id > first + 1


def test_non_holders_remember_pending_requests_in_arrival_order() -> None:
    b = TokenNode("b")
    for msg in (request("c"), request("d"), request("c"), request("b")):
        assert b.on_request(msg, 0.0) == []
    assert b.pending == ("c", "d")
    b.on_request(request("c", req_id=2), 0.1)  # a newer want moves to the end
    assert b.pending == ("d", "c") and b.state is State.NONE


def test_idle_holder_hands_over_on_request() -> None:
    a = holder()
    sent = one(a.on_request(request("b", t=1.0), 1.0), SendHandover)
    ho = sent.msg
    assert sent.recipient == "b" and ho.sender == "a" and ho.token.holder == "b"
    assert ho.sent_at == 1.0 and ho.take_by == pytest.approx(1.0 + CFG.take_window)
    assert ho.token.seq == 1 and ho.token.queue == []
    assert a.state is State.HANDING_OVER and not a.is_holder and a.get_timer() == 1.5


def test_holder_queues_requests_fifo_without_duplicates_or_itself() -> None:
    a = using(queue="bcb")
    assert a.on_request(request("a"), 0.1) == []
    assert a.token is not None and a.token.queue == ["b", "c"]


def test_holder_ignores_requests_it_already_served() -> None:
    b = TokenNode("b")
    tok = Token(epoch=0, seq=3, holder="b", t=0.0, served={"c": 5})
    ho = Handover(token=tok, sender="a", sent_at=0.0, take_by=0.25)
    assert reply(b.on_handover(ho, 0.1)).accepted and b.state is State.IDLE
    assert b.on_request(request("c", req_id=5), 0.2) == []
    assert one(b.on_request(request("c", req_id=6), 0.2), SendHandover).recipient == "c"


# -- release ----------------------------------------------------------------------------


def test_release_merges_own_entry_compacts_and_keeps_the_update_pending() -> None:
    a = holder(phi={"a": [[0.0, 0.0, 0.0]], "b": [[0.0, 5.0, 5.0], [2.0, 6.0, 6.0]]})
    a.want(0.0)
    mine = [[3.0, 0.0, 0.0], [9.0, 0.0, 0.0], [10.0, 1.0, 1.0]]  # departs at 9.0
    assert a.release({"a": mine}, 3.0) == []  # no live peer to witness it (yet)
    assert a.state is State.IDLE and a.token is not None and a.token.seq == 1
    assert a.token.phi == {"a": mine, "b": [[2.0, 6.0, 6.0]]}
    assert a.pending_update == mine  # not committed: the robot must not depart on it


def test_release_hands_the_token_to_the_queue_head() -> None:
    a = using(queue="bc")
    sent = one(a.release({}, 1.0), SendHandover)
    assert sent.recipient == "b" and sent.msg.token.queue == ["c"] and sent.msg.token.seq == 2
    assert a.state is State.HANDING_OVER


def test_release_may_only_change_the_own_entry_of_phi() -> None:
    a = using()
    with pytest.raises(ValueError, match="own"):
        a.release({"b": [[0.0, 0.0, 0.0]]}, 1.0)
    for bad in ([[0.0, 1.0]], [], [[0.0, float("inf"), 1.0]]):
        with pytest.raises(ValueError):
            a.release({"a": bad}, 1.0)
    assert a.state is State.USING


def test_release_and_cancel_out_of_turn_raise() -> None:
    with pytest.raises(StateError):
        TokenNode("b").release({}, 0.0)
    with pytest.raises(StateError):
        holder().release({}, 0.0)
    with pytest.raises(StateError):
        using().cancel(0.0)


# -- receiving the token ----------------------------------------------------------------


def test_waiting_recipient_acks_then_gets_the_token() -> None:
    a, b = holder(), TokenNode("b")
    req = one(b.want(1.0), Broadcast).msg
    ho = one(a.on_request(req, 1.0), SendHandover).msg
    out = b.on_handover(ho, 1.1)
    ok = reply(out)
    assert ok.accepted and ok.reason is None and (ok.epoch, ok.seq) == ho.token.version
    granted = one(out, Granted)
    assert out.index(granted) > 0 and b.state is State.USING and b.get_timer() is None
    assert granted.token.served["b"] == req.req_id
    assert a.on_ack(ok, 1.2) == [Passed("b", ho.token.seq)]
    assert a.state is State.NONE and a.token is None and a.last_token == ho.token


def test_recipient_that_does_not_want_it_keeps_it_idle_and_says_so() -> None:
    b = TokenNode("b")
    out = b.on_handover(offer(holder(), "b"), 0.1)
    assert reply(out).accepted and b.state is State.IDLE
    assert isinstance(one(out, Broadcast).msg, TokenSeen)  # the beacon: b holds it now


def test_recipient_that_does_not_want_it_passes_it_on() -> None:
    b = TokenNode("b")
    out = b.on_handover(handover("b", queue=("c",)), 0.1)
    assert reply(out).accepted and one(out, SendHandover).recipient == "c"
    assert b.state is State.HANDING_OVER


def test_duplicate_handover_is_acked_again_but_not_granted_twice() -> None:
    a, b = holder(), TokenNode("b")
    b.want(0.0)
    ho = offer(a, "b")
    one(b.on_handover(ho, 0.1), Granted)
    again = b.on_handover(ho, 0.15)
    assert len(again) == 1 and reply(again).accepted and reply(again).reason == "duplicate"
    b.release({}, 0.2)  # idle now; a retry of the old version is still acked, not taken
    retry = ho.model_copy(update={"sent_at": 0.5, "take_by": 0.75})
    assert reply(b.on_handover(retry, 0.6)).accepted and b.state is State.IDLE


def test_handover_after_take_by_is_refused_and_the_refusal_sticks() -> None:
    b = TokenNode("b")
    b.want(0.0)
    ho = offer(holder(), "b", now=1.0)
    late = reply(b.on_handover(ho, 1.3))
    assert not late.accepted and late.reason == "expired" and b.state is State.WAITING
    retry = ho.model_copy(update={"sent_at": 1.5, "take_by": 1.75})
    assert reply(b.on_handover(retry, 1.6)).reason == "expired"


def test_take_by_itself_is_still_in_time() -> None:
    b = TokenNode("b")
    ho = handover("b", sent_at=1.0)
    assert reply(b.on_handover(ho, ho.take_by)).accepted


def test_stale_epoch_and_older_versions_are_refused() -> None:
    b = TokenNode("b")
    assert reply(b.on_handover(handover("b", seq=5, epoch=1), 0.0)).accepted
    assert b.newest_epoch == 1
    b.on_handover(handover("b", seq=9, epoch=0), 0.0)
    assert reply(b.on_handover(handover("b", seq=9, epoch=0), 0.0)).reason == "stale-epoch"
    c = TokenNode("c")
    assert reply(c.on_handover(handover("c", seq=5, queue=("d",)), 0.0)).accepted
    assert reply(c.on_handover(handover("c", seq=4), 0.0)).reason == "stale-seq"


def test_misaddressed_handover_is_refused() -> None:
    b = TokenNode("b")
    assert reply(b.on_handover(handover("c"), 0.0)).reason == "misaddressed"
    assert b.state is State.NONE


def test_a_holder_refuses_a_second_token() -> None:
    a = holder()
    out = a.on_handover(handover("a", seq=9), 0.0)
    assert reply(out).reason == "busy" and a.state is State.IDLE and a.token is not None
    assert a.token.version == (0, 0)


def test_requests_seen_before_the_token_arrives_are_queued_on_accept() -> None:
    b = TokenNode("b")
    for msg in (request("c"), request("d"), request("e", req_id=2), request("x")):
        b.on_request(msg, 0.0)
    tok = Token(epoch=0, seq=5, queue=["x"], holder="b", t=0.0, served={"e": 2})
    out = b.on_handover(Handover(token=tok, sender="z", sent_at=0.0, take_by=0.25), 0.1)
    sent = one(out, SendHandover)
    assert sent.recipient == "x" and sent.msg.token.queue == ["c", "d"] and b.pending == ()


# -- acks and refusals ------------------------------------------------------------------


def test_expired_refusal_requeues_up_to_retries_then_suspects() -> None:
    a = holder()
    ho = offer(a, "b")
    for _ in range(CFG.retries):
        out = a.on_ack(ack(ho, False, "expired"), 0.1)
        nxt = one(out, SendHandover).msg
        assert nxt.token.holder == "b" and nxt.token.seq > ho.token.seq
        ho = nxt
    out = a.on_ack(ack(ho, False, "expired"), 0.2)
    assert of(out, SendHandover) == [] and a.state is State.IDLE and "b" in a.suspects
    assert one(a.on_request(request("b"), 0.3), SendHandover).recipient == "b"
    assert "b" not in a.suspects


def test_other_refusals_drop_the_recipient_and_serve_the_next() -> None:
    a = using(queue="bc")
    ho = one(a.release({}, 0.0), SendHandover).msg
    sent = one(a.on_ack(ack(ho, False, "busy"), 0.1), SendHandover)
    assert sent.recipient == "c" and sent.msg.token.queue == [] and "b" in a.suspects


def test_unrelated_acks_are_ignored() -> None:
    a = holder()
    ho = offer(a, "b")
    other = ack(ho).model_copy(update={"seq": ho.token.seq + 7})
    assert a.on_ack(other, 0.1) == []
    assert a.on_ack(ack(ho).model_copy(update={"robot": "c"}), 0.1) == []
    assert a.state is State.HANDING_OVER
    assert TokenNode("c").on_ack(ack(ho), 0.1) == []


# -- no reply, timers, peers gone -------------------------------------------------------


def test_no_reply_retries_the_same_version_then_gives_up_keeping_the_token() -> None:
    a = holder()
    ho0 = offer(a, "b", now=0.0)
    ho1 = one(a.on_no_reply("b", 0.5, sent_at=0.0), SendHandover).msg
    ho2 = one(a.on_no_reply("b", 1.0, sent_at=0.5), SendHandover).msg
    assert ho0.token == ho1.token == ho2.token
    assert (ho1.sent_at, ho1.take_by, ho2.sent_at) == (0.5, 0.75, 1.0)
    out = a.on_no_reply("b", 1.5, sent_at=1.0)
    assert of(out, SendHandover) == [] and of(out, Log)
    assert a.state is State.IDLE and "b" in a.suspects
    assert a.token is not None and a.token.holder == "a" and a.token.queue == []


def test_an_early_final_no_reply_waits_for_the_deadline() -> None:
    a = holder()
    offer(a, "b", now=0.0)
    a.on_no_reply("b", 0.5)
    a.on_no_reply("b", 1.0)
    assert a.on_no_reply("b", 1.2) == [] and a.state is State.HANDING_OVER
    assert a.get_timer() == 1.5 and a.handle_timer(1.49) == []
    a.handle_timer(1.5)
    assert a.state is State.IDLE


def test_stale_no_reply_reports_are_ignored() -> None:
    a = holder()
    offer(a, "b", now=0.0)
    one(a.handle_timer(0.5), SendHandover)
    assert a.on_no_reply("b", 0.5, sent_at=0.0) == []
    assert a.on_no_reply("c", 0.6) == [] and TokenNode("c").on_no_reply("b", 0.6) == []


def test_timers_alone_drive_retries_and_the_give_up() -> None:
    a = using(queue="bc")
    one(a.release({}, 0.0), SendHandover)
    assert one(a.handle_timer(0.5), SendHandover).recipient == "b"
    assert one(a.handle_timer(1.0), SendHandover).recipient == "b"
    sent = one(a.handle_timer(1.5), SendHandover)
    assert sent.recipient == "c" and "b" not in sent.msg.token.queue


def test_an_ack_for_an_earlier_attempt_still_counts() -> None:
    a = holder()
    ho = offer(a, "b", now=0.0)
    one(a.on_no_reply("b", 0.5), SendHandover)
    assert a.on_ack(ack(ho), 0.6) == [Passed("b", ho.token.seq)] and a.state is State.NONE


def test_peer_gone_drops_it_from_the_queue() -> None:
    a = using(queue="bc", peers=MANY)
    assert a.on_peer_gone("b", 0.1) == [] and a.token is not None and a.token.queue == ["c"]
    assert one(a.release({}, 0.2), SendHandover).recipient == "c"
    b = TokenNode("b")
    b.on_request(request("c"), 0.0)
    b.on_peer_gone("c", 0.1)
    assert b.pending == () and b.on_peer_gone("b", 0.1) == []


def test_peer_gone_during_handover_stops_retries_and_takes_the_token_back() -> None:
    a = using(queue="bc", peers=MANY)
    one(a.release({}, 0.0), SendHandover)
    assert of(a.on_peer_gone("b", 0.1), SendHandover) == []
    assert a.state is State.HANDING_OVER  # an ack already on its way is still honoured
    sent = one(a.handle_timer(0.5), SendHandover)
    assert sent.recipient == "c" and "b" in a.suspects


def test_peer_gone_after_the_deadline_gives_up_at_once() -> None:
    a = holder(peers=MANY)
    offer(a, "b", now=0.0)
    a.on_peer_gone("b", 0.7)
    assert a.state is State.IDLE


def test_an_ack_after_peer_gone_is_still_honoured() -> None:
    a = holder(peers=MANY)
    ho = offer(a, "b")
    a.on_peer_gone("b", 0.1)
    assert a.on_ack(ack(ho), 0.2) == [Passed("b", ho.token.seq)]


def test_the_token_coming_back_counts_as_the_missing_ack() -> None:
    a, b = holder(), TokenNode("b")
    b.want(0.0)
    ho1 = offer(a, "b", now=0.0)
    ok = reply(b.on_handover(ho1, 0.05))  # this ack is slow to reach a
    req = one(a.want(0.1), Broadcast).msg
    assert a.state is State.HANDING_OVER
    b.on_request(req, 0.15)
    ho2 = one(b.release({}, 0.2), SendHandover).msg
    out = a.on_handover(ho2, 0.25)
    assert reply(out).accepted and of(out, Passed) == [Passed("b", ho1.token.seq)]
    assert one(out, Granted) and a.state is State.USING
    assert a.on_ack(ok, 0.3) == [] and a.state is State.USING


# -- precondition broken: forks are noticed ---------------------------------------------


def test_a_late_ack_after_a_give_up_makes_an_idle_sender_yield() -> None:
    a, b = holder(), TokenNode("b")
    ho = offer(a, "b")
    ok = reply(b.on_handover(ho, 0.1))  # accepted, but every ack gets lost...
    give_up(a, "b")
    assert a.state is State.IDLE and b.state is State.IDLE  # two holders: a fork
    out = a.on_ack(ok, 1.6)
    assert of(out, Log) and a.state is State.NONE and a.forks == 1


def test_a_late_ack_after_the_token_moved_on_is_logged() -> None:
    a = using(queue="bc")
    ho = one(a.release({}, 0.0), SendHandover).msg
    assert one(give_up(a, "b"), SendHandover).recipient == "c"
    assert of(a.on_ack(ack(ho), 1.6), Log) and a.forks == 1
    assert a.state is State.HANDING_OVER


# -- wanting while handing over ---------------------------------------------------------


def test_want_while_handing_over_then_a_failed_handover_grants_locally() -> None:
    a = holder()
    offer(a, "b")
    one(a.want(0.1), Broadcast)
    assert one(give_up(a, "b"), Granted) and a.state is State.USING


def test_want_while_handing_over_queues_itself_behind_the_others() -> None:
    a = using(queue="bc")
    one(a.release({}, 0.0), SendHandover)
    a.want(0.1)
    sent = one(give_up(a, "b"), SendHandover)
    assert sent.recipient == "c" and sent.msg.token.queue == ["a"]


def test_want_while_handing_over_then_ack_leaves_it_waiting() -> None:
    a = holder()
    ho = offer(a, "b")
    a.want(0.1)
    a.on_ack(ack(ho), 0.2)
    assert a.state is State.WAITING and a.get_timer() == pytest.approx(1.1)


# -- compaction -------------------------------------------------------------------------


def test_compact_parks_finished_trajectories_only() -> None:
    phi = {
        "a": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
        "b": [[0.0, 0.0, 0.0], [5.0, 2.0, 2.0]],
        "c": [[0.5, 3.0, 3.0]],
    }
    tok = Token(epoch=0, seq=0, phi=phi, holder="a", t=0.0)
    out = compact(tok, 2.0)
    assert out.phi == {"a": [[1.0, 1.0, 1.0]], "b": phi["b"], "c": phi["c"]}
    assert tok.phi["a"] == phi["a"]  # the input is not modified
    assert compact(tok, 2.0, keep=1.5) is tok  # nothing ended before 0.5


def test_release_compacts_with_the_configured_keep() -> None:
    phi = {"a": [[0.0, 0.0, 0.0]], "b": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]}
    node = TokenNode("a", TokenConfig(keep=5.0), 0.0, genesis=True, phi=phi)
    node.want(0.0)
    node.release({}, 3.0)
    assert node.token is not None and len(node.token.phi["b"]) == 2
    node.want(6.5)
    node.release({}, 6.5)
    assert node.token is not None and node.token.phi["b"] == [[1.0, 1.0, 1.0]]


# -- the transition table ---------------------------------------------------------------


def test_check_rejects_transitions_outside_the_table() -> None:
    with pytest.raises(StateError):
        check(State.NONE, Event.RELEASE, State.IDLE)
    with pytest.raises(StateError):
        check(State.NONE, Event.WANT, State.USING)
    check(State.NONE, Event.WANT, State.WAITING)


Scene = Callable[[], tuple[TokenNode, Handover | None]]


def _scenes() -> dict[str, Scene]:
    def none() -> tuple[TokenNode, Handover | None]:
        return TokenNode("a"), None

    def waiting() -> tuple[TokenNode, Handover | None]:
        node = TokenNode("a")
        node.want(0.0)
        return node, None

    def handing(
        wants: bool = False, queue: str = "", peers: str = ""
    ) -> tuple[TokenNode, Handover | None]:
        node = using(queue="b" + queue, peers=peers)
        ho = one(node.release({}, 0.0), SendHandover).msg
        if wants:
            node.want(0.0)
        return node, ho

    def gave_up() -> tuple[TokenNode, Handover | None]:
        node, ho = handing()
        give_up(node, "b")
        return node, ho

    return {
        "none": none,
        "waiting": waiting,
        "using": lambda: (using(), None),
        "idle": lambda: (holder(), None),
        "idle after give-up": gave_up,
        "handing": handing,
        "handing, wants": lambda: handing(wants=True),
        "handing, queue": lambda: handing(queue="c"),
        "handing, many peers": lambda: handing(peers=MANY),
        "handing, wants, many peers": lambda: handing(wants=True, peers=MANY),
    }


Stimulus = Callable[[TokenNode, Handover | None], object]


def _stimuli() -> dict[str, Stimulus]:
    def fresh(node: TokenNode, queue: tuple[str, ...] = (), now: float = 0.1) -> None:
        node.on_handover(handover(node.robot, seq=50, queue=queue), now)

    def ack_as(accepted: bool, reason: str | None) -> Stimulus:
        def stim(node: TokenNode, ho: Handover | None) -> None:
            node.on_ack(ack(ho or handover("b"), accepted, reason), 1.6)

        return stim

    def fail_all(node: TokenNode, ho: Handover | None) -> None:
        give_up(node, "b")

    def timers_until_give_up(node: TokenNode, ho: Handover | None) -> None:
        for i in range(CFG.retries + 1):
            node.handle_timer((i + 1) * CFG.ack_timeout)

    def request_release(node: TokenNode, ho: Handover | None) -> None:
        node.on_request(request("q"), 0.1)
        node.release({}, 0.2)

    return {
        "want": lambda n, h: n.want(0.1),
        "cancel": lambda n, h: n.cancel(0.1),
        "request": lambda n, h: n.on_request(request("q"), 0.1),
        "own request": lambda n, h: n.on_request(request(n.robot), 0.1),
        "release": lambda n, h: n.release({}, 0.1),
        "request, release": request_release,
        "fresh handover": lambda n, h: fresh(n),
        "fresh handover with queue": lambda n, h: fresh(n, ("y",)),
        "late handover": lambda n, h: fresh(n, now=1.0),
        "old handover": lambda n, h: n.on_handover(handover(n.robot, seq=0), 0.1),
        "ack ok": ack_as(True, None),
        "ack expired": ack_as(False, "expired"),
        "ack busy": ack_as(False, "busy"),
        "ack other version": lambda n, h: n.on_ack(ack(handover("b", seq=99)), 0.1),
        "no reply": lambda n, h: n.on_no_reply("b", 0.5),
        "no reply until give-up": fail_all,
        "peer gone early": lambda n, h: n.on_peer_gone("b", 0.1),
        "peer gone late": lambda n, h: n.on_peer_gone("b", 9.0),
        "other peer gone": lambda n, h: n.on_peer_gone("q", 0.1),
        "timer early": lambda n, h: n.handle_timer(0.05),
        "timer late": lambda n, h: n.handle_timer(9.0),
        "timers until give-up": timers_until_give_up,
    }


def pairs() -> tuple[list[Callable[[], object]], list[Callable[[object], object]]]:
    """This file's scenes and stimuli for the shared coverage check (test_token_transitions)."""
    scenes = [lambda s=s: s() for s in _scenes().values()]
    stimuli = [lambda x, st=st: st(*x) for st in _stimuli().values()]  # type: ignore[misc]
    return scenes, stimuli  # type: ignore[return-value]


def test_the_handover_scenes_stay_inside_the_table() -> None:
    seen = reached(*pairs())
    assert seen <= TABLE and len(seen) > 40
