"""Thrifty accepts: a proposal goes first to just a quorum, the rest only when needed."""

from __future__ import annotations

from token_protocol.node import Send, Store, TokenConfig, TokenNode
from token_protocol.token_messages import Accept, Accepted

ROSTER = ["r0", "r1", "r2", "r3", "r4"]


def _accept_targets(actions: list) -> list[str]:
    return sorted(a.recipient for a in actions if isinstance(a, Send) and isinstance(a.msg, Accept))


def _genesis(widen: float) -> tuple[TokenNode, list]:
    node = TokenNode("r0", TokenConfig(widen=widen), 0.0, genesis=True, roster=ROSTER,
                     peers=ROSTER)  # fmt: skip
    return node, node.boot()


def test_a_quorum_first_then_the_others_after_the_widen_time() -> None:
    node, boot = _genesis(0.03)
    first = _accept_targets(boot)
    assert len(first) == 2 and "r0" not in first  # its own acceptor + 2 = 3 of 5
    assert any(isinstance(a, Store) for a in boot)  # its own acceptor stored it first
    assert node.get_timer() is not None and node.get_timer() <= 0.03
    assert _accept_targets(node.handle_timer(0.01)) == []
    rest = _accept_targets(node.handle_timer(0.031))
    assert sorted(first + rest) == ["r1", "r2", "r3", "r4"]
    assert _accept_targets(node.handle_timer(0.1)) == []  # asked once; resends come later


def test_a_refusal_asks_the_others_at_once() -> None:
    node, boot = _genesis(10.0)
    first = _accept_targets(boot)
    msg = next(a.msg for a in boot if isinstance(a, Send))
    tok = msg.token
    no = Accepted(acceptor=first[0], ballot=tok.ballot, seq=tok.seq, ok=False,
                  promised=tok.ballot)  # fmt: skip
    rest = _accept_targets(node.on_reply(first[0], no, 0.001))
    assert sorted(first + rest) == ["r1", "r2", "r3", "r4"]


def test_a_quorum_of_the_first_is_chosen_without_the_others() -> None:
    node, boot = _genesis(10.0)
    msg = next(a.msg for a in boot if isinstance(a, Send))
    tok = msg.token
    for a in _accept_targets(boot):
        ok = Accepted(acceptor=a, ballot=tok.ballot, seq=tok.seq, ok=True, promised=tok.ballot)
        node.on_reply(a, ok, 0.002)
    assert node.is_holder and node.get_timer() is not None
    assert _accept_targets(node.handle_timer(20.0)) == []  # nothing is pending any more


def test_widen_zero_asks_every_acceptor_at_once() -> None:
    _, boot = _genesis(0.0)
    assert _accept_targets(boot) == ["r1", "r2", "r3", "r4"]
