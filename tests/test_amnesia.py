"""Issue 25: an acceptor in doubt answers nothing until it has recovered from a quorum
of the others, and the doubt lasts over restarts until then."""

from __future__ import annotations

from token_protocol.acceptor import Acceptor
from token_protocol.node import Send, Store, TokenConfig, TokenNode
from token_protocol.token_messages import Accept, Accepted, Ballot, Prepare, Promise

ROSTER = ["r0", "r1", "r2", "r3", "r4"]


def _chosen_fleet() -> tuple[TokenNode, dict[str, TokenNode], Accept]:
    """r0 holds; r1..r4 are acceptors that stored its genesis proposal and one more."""
    nodes = {r: TokenNode(r, TokenConfig(widen=0.0), 0.0, roster=ROSTER, peers=ROSTER)
             for r in ROSTER[1:]}  # fmt: skip
    g = TokenNode("r0", TokenConfig(widen=0.0), 0.0, genesis=True, roster=ROSTER, peers=ROSTER)
    last = None

    def deliver(actions: list) -> None:
        nonlocal last
        for a in [a for a in actions if isinstance(a, Send)]:
            if isinstance(a.msg, Accept):
                last = a.msg
            ans = [x for x in nodes[a.recipient].on_query(a.msg, 0.01) if not isinstance(x, Store)]
            for reply in ans:
                g.on_reply(a.recipient, reply.msg, 0.02)  # type: ignore[attr-defined]

    deliver(g.boot())
    g.want(0.03)
    deliver(g.release({"r0": [[0.03, 1.0, 1.0]]}, 0.04))  # a proposal beyond genesis
    assert g.is_holder and last is not None and last.token.seq == 1
    return g, nodes, last


def _probes(actions: list) -> list[Send]:
    return [a for a in actions if isinstance(a, Send) and isinstance(a.msg, Prepare)
            and a.msg.ballot.n == 0]  # fmt: skip


def test_an_amnesiac_acceptor_is_silent_and_its_flag_survives_a_restart() -> None:
    acc = Acceptor("r1", amnesiac=True)
    b = Ballot(n=5, robot="r2", inc=1)
    assert acc.on_prepare(Prepare(ballot=b, t=0.0), 0.0) == (None, False)
    again = Acceptor("r1", acc.dump())  # restarted once more, before it recovered
    assert again.amnesiac
    assert again.on_prepare(Prepare(ballot=b, t=0.0), 0.0) == (None, False)
    probe = Prepare(ballot=Ballot(n=0, robot="r3", inc=1), t=0.0)
    ans, changed = again.on_prepare(probe, 0.0)
    assert ans is not None and not ans.ok and ans.reason == "amnesiac" and not changed
    assert Acceptor("r1").on_prepare(probe, 0.0)[0].reason == "probe"  # type: ignore[union-attr]


def test_recovery_takes_the_floor_and_newest_proposal_of_a_quorum_of_the_others() -> None:
    g, nodes, last = _chosen_fleet()
    r1 = TokenNode("r1", TokenConfig(widen=0.0), 1.0, roster=ROSTER, peers=ROSTER, amnesiac=True)
    assert r1.amnesiac
    boot = r1.boot()
    assert Acceptor("r1", next(a.data for a in boot if isinstance(a, Store))).amnesiac
    probes = _probes(boot)
    assert sorted(p.recipient for p in probes) == ["r0", "r2", "r3", "r4"]
    # it answers no accept meanwhile
    assert [a for a in r1.on_query(last, 1.0) if not isinstance(a, Store)] == []
    answers = {}
    for p in probes:
        node = g if p.recipient == "r0" else nodes[p.recipient]
        (reply,) = [a for a in node.on_query(p.msg, 1.0) if not isinstance(a, Store)]
        answers[p.recipient] = reply.msg  # type: ignore[attr-defined]
    # two of the other four are not a majority of five
    assert r1.on_reply("r2", answers["r2"], 1.1) == []
    assert r1.on_reply("r3", answers["r3"], 1.1) == []
    assert r1.amnesiac
    out = r1.on_reply("r4", answers["r4"], 1.1)
    assert not r1.amnesiac and any(isinstance(a, Store) for a in out)
    stored = Acceptor("r1", next(a.data for a in out if isinstance(a, Store)))
    assert not stored.amnesiac
    assert stored.accepted is not None and stored.accepted.token.version == last.token.version
    ans, _ = r1.acceptor.on_accept(last, 1.2)
    assert ans is not None and ans.ok  # it answers again


def test_blank_answers_count_only_while_the_fleet_has_chosen_nothing_but_genesis() -> None:
    blank = Acceptor("r2", blank=True)
    probe = Prepare(ballot=Ballot(n=0, robot="r1", inc=7), t=0.0)
    ans, _ = blank.on_prepare(probe, 0.0)
    assert ans is not None and ans.reason == "blank"
    # a first start: everyone blank but the genesis robot, whose proposal has seq 0
    g = TokenNode("r0", TokenConfig(widen=0.0), 0.0, genesis=True, roster=ROSTER, peers=ROSTER)
    g.boot()
    r1 = TokenNode("r1", TokenConfig(widen=0.0), 0.0, roster=ROSTER, peers=ROSTER, blank=True)
    p = _probes(r1.boot())[0].msg
    from_g = [a for a in g.on_query(p, 0.1) if not isinstance(a, Store)][0].msg  # type: ignore[attr-defined]
    r1.on_reply("r0", from_g, 0.1)
    assert r1.amnesiac  # r0 and itself: two of five
    r1.on_reply("r2", Acceptor("r2", blank=True).on_prepare(p, 0.1)[0], 0.1)  # type: ignore[arg-type]
    assert not r1.amnesiac  # r0, r2 and itself, all with nothing beyond genesis
    # a live fleet (a proposal beyond genesis chosen): a blank answer counts for nothing
    _, nodes, last = _chosen_fleet()
    assert last.token.seq > 0
    r4 = TokenNode("r4", TokenConfig(widen=0.0), 2.0, roster=ROSTER, peers=ROSTER, blank=True)
    q = _probes(r4.boot())[0].msg
    live = [a for a in nodes["r1"].on_query(q, 2.0) if not isinstance(a, Store)][0].msg  # type: ignore[attr-defined]
    r4.on_reply("r1", live, 2.0)
    for r in ("r2", "r3"):
        r4.on_reply(r, Acceptor(r, blank=True).on_prepare(q, 2.0)[0], 2.0)  # type: ignore[arg-type]
    assert r4.amnesiac  # one remembering answer, two blank ones: not a quorum


def test_an_unanswered_probe_is_sent_again() -> None:
    r1 = TokenNode("r1", TokenConfig(widen=0.0, ack_timeout=0.5), 0.0, roster=ROSTER,
                   peers=ROSTER, amnesiac=True)  # fmt: skip
    assert len(_probes(r1.boot())) == 4
    t = r1.get_timer()
    assert t is not None and t <= 0.5
    assert len(_probes(r1.handle_timer(0.5))) == 4


def test_a_refused_accept_carries_no_state_from_an_amnesiac() -> None:
    acc = Acceptor("r1", amnesiac=True)
    _, _, last = _chosen_fleet()
    assert acc.on_accept(last, 0.0) == (None, False)
    assert isinstance(Accepted, type) and isinstance(Promise, type)


def test_a_blank_robot_of_a_new_two_robot_fleet_recovers_with_the_genesis_answer() -> None:
    pair = ["r0", "r1"]
    g = TokenNode("r0", TokenConfig(widen=0.0), 0.0, genesis=True, roster=pair, peers=pair)
    g.boot()
    r1 = TokenNode("r1", TokenConfig(widen=0.0), 0.0, roster=pair, peers=pair, blank=True)
    (probe,) = _probes(r1.boot())
    (ans,) = [a for a in g.on_query(probe.msg, 0.1) if not isinstance(a, Store)]
    r1.on_reply("r0", ans.msg, 0.1)  # type: ignore[attr-defined]
    assert not r1.amnesiac
    # an amnesiac (not blank) one of two never counts itself: it waits for the operator
    r1b = TokenNode("r1", TokenConfig(widen=0.0), 0.0, roster=pair, peers=pair, amnesiac=True)
    (probe,) = _probes(r1b.boot())
    (ans,) = [a for a in g.on_query(probe.msg, 0.1) if not isinstance(a, Store)]
    r1b.on_reply("r0", ans.msg, 0.1)  # type: ignore[attr-defined]
    assert r1b.amnesiac
