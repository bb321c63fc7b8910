"""Unit tests of the fault-tolerance parts of the token core: the commit rule (witnesses,
deadlines, ghosts) and regeneration (quiet period, rounds, votes, announcements, stale
lineages, forks), one test per fault transition, and the completeness of
:data:`token_protocol._state.FAULT_TRANSITIONS`. Fleet-level runs: test_token_regen.py."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from transitions import TABLE, reached

from token_protocol._regen import departure, merge
from token_protocol._state import State
from token_protocol.core import (
    GHOST,
    Action,
    Broadcast,
    Committed,
    Granted,
    Log,
    Passed,
    Reply,
    Revoked,
    SendHandover,
    TokenConfig,
    TokenNode,
    Withdrawn,
)
from token_protocol.messages import (
    Entry,
    Handover,
    HandoverAck,
    ProtocolError,
    Regenerated,
    Snapshot,
    Token,
    TokenRequest,
    TokenSeen,
    decode,
    encode,
)

FT = TokenConfig()
PEERS = ("a", "b", "c", "d", "e")
PREV = [[0.0, 0.0, 0.0]]


# -- helpers ----------------------------------------------------------------------------


def of(actions: list[Action], kind: type) -> list:
    return [a for a in actions if isinstance(a, kind)]


def one(actions: list[Action], kind: type):  # type: ignore[no-untyped-def]
    found = of(actions, kind)
    assert len(found) == 1, actions
    return found[0]


def sent(actions: list[Action], kind: type) -> list:
    """The broadcast messages of type ``kind`` among ``actions``."""
    return [a.msg for a in of(actions, Broadcast) if isinstance(a.msg, kind)]


def traj(t0: float, depart: float, to: tuple[float, float] = (5.0, 5.0)) -> list[list[float]]:
    """Parked at the origin from ``t0``, leaving at ``depart`` for ``to`` (2 s later)."""
    return [[t0, 0.0, 0.0], [depart, 0.0, 0.0], [depart + 2.0, *to]]


def node(robot: str, *, genesis: bool = False, peers: tuple[str, ...] = PEERS, cfg=FT):  # type: ignore[no-untyped-def]
    phi = {r: [[0.0, float(i), 0.0]] for i, r in enumerate(peers)} | {robot: PREV}
    return TokenNode(robot, cfg, 0.0, genesis=genesis, phi=phi if genesis else None, peers=peers)


def request(robot: str, req_id: int = 1, epoch: int = 0, t: float = 0.0) -> TokenRequest:
    return TokenRequest(robot=robot, epoch=epoch, req_id=req_id, t=t)


def using(robot: str = "a", queue: str = "", **kw) -> TokenNode:  # type: ignore[no-untyped-def]
    n = node(robot, genesis=True, **kw)
    one(n.want(0.0), Granted)
    for r in queue:
        n.on_request(request(r), 0.0)
    return n


def handing(robot: str = "a", depart: float = 10.0) -> tuple[TokenNode, Handover]:
    """``robot`` released an update and offers the token to ``b``."""
    n = using(robot, queue="b")
    ho: Handover = one(n.release({robot: traj(0.0, depart)}, 0.0), SendHandover).msg
    return n, ho


def ack(ho: Handover, accepted: bool = True, reason: str | None = None) -> HandoverAck:
    v = ho.token.version
    return HandoverAck(
        robot=ho.token.holder, epoch=v[0], seq=v[1], accepted=accepted, reason=reason
    )


def snap(robot: str, t: float, lin: tuple[int, str] = (0, ""), **kw) -> Snapshot:  # type: ignore[no-untyped-def]
    return Snapshot(robot=robot, epoch=lin[0], origin=lin[1], t=t, **kw)


def offer(to: str, lin: tuple[int, str], seq: int = 1, *, sent_at: float = 0.0, **kw) -> Handover:  # type: ignore[no-untyped-def]
    tok = Token(epoch=lin[0], origin=lin[1], seq=seq, holder=to, t=sent_at, **kw)
    return Handover(token=tok, sender="z", sent_at=sent_at, take_by=sent_at + FT.take_window)


def lost(robot: str = "a", holder: str = "e", now: float = 1.0) -> TokenNode:
    """``robot`` saw ``holder`` with the token, then saw it vanish; not yet declared."""
    n = node(robot)
    n.on_token_seen(holder, 0, 3, now - 0.5)
    n.on_peer_gone(holder, now)
    return n


def ready(robot: str = "a", waiting: str = "", now: float = 1.0) -> TokenNode:
    """A candidate with a fresh vote of every live peer: it regenerates at its next timer."""
    n = lost(robot, now=now)
    assert n.get_timer() == now + FT.regen_delay
    n.handle_timer(now + FT.regen_delay)
    t = now + FT.regen_delay
    for r in sorted(n.live):
        wait = request(r, 7, t=t) if r in waiting else None
        n.on_snapshot(snap(r, t, waiting=wait), t)
    assert n.get_timer() == t
    return n


def regenerated(robot: str = "a", waiting: str = "", wants: bool = False) -> TokenNode:
    n = ready(robot, waiting)
    t = n.get_timer()
    assert t is not None
    if wants:
        n.want(t)
    n.handle_timer(t)
    assert n.state is State.IDLE and n.settling
    return n


# -- messages and config ----------------------------------------------------------------


def test_new_messages_round_trip() -> None:
    entry = Entry(knots=[[0.0, 1.0, 2.0]], epoch=1, origin="b", seq=3)
    msgs = [
        TokenSeen(holder="a", epoch=1, origin="b", seq=4, t=0.5),
        Snapshot(
            robot="a",
            epoch=1,
            origin="b",
            entries={"a": entry},
            held_seq=4,
            queue=["c"],
            served={"c": 2},
            waiting=request("a", 9),
            t=1.0,
        ),  # fmt: skip
        Regenerated(epoch=2, origin="a", phi={"a": [[0.0, 1.0, 2.0]]}, t=1.5),
        Token(epoch=2, seq=0, holder="a", t=1.5, origin="a"),
    ]
    for msg in msgs:
        assert decode(encode(msg)) == msg


@pytest.mark.parametrize(
    "bad",
    [
        {"type": "Regenerated", "body": {"epoch": 0, "origin": "a", "phi": {}, "t": 0.0}},
        {"type": "Regenerated", "body": {"epoch": 1, "origin": "", "phi": {}, "t": 0.0}},
        {"type": "Snapshot", "body": {"robot": "a", "epoch": 0, "t": 0.0, "entries": {"a": {}}}},
        {"type": "TokenSeen", "body": {"holder": "a", "epoch": -1, "seq": 0, "t": 0.0}},
    ],
)
def test_bad_new_messages_are_rejected(bad: dict) -> None:
    import msgpack

    with pytest.raises(ProtocolError):
        decode(msgpack.packb(bad))


def test_config_and_helpers() -> None:
    with pytest.raises(ValueError):
        TokenConfig(regen_delay=0.0)
    assert departure(traj(0.0, 2.0)) == 2.0
    assert departure([[0.0, 1.0, 1.0], [3.0, 1.0, 1.0]]) is None
    assert departure([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]) == 0.0


# -- commit rule ------------------------------------------------------------------------


def test_an_update_commits_when_the_recipient_acks_it() -> None:
    a, ho = handing()
    assert a.pending_update == traj(0.0, 10.0) and ho.token.phi["a"] == traj(0.0, 10.0)
    out = a.on_ack(ack(ho), 0.1)
    assert out == [Passed("b", ho.token.seq), Committed("a", 0, ho.token.seq)]
    assert a.pending_update is None and a.committed["a"].knots == traj(0.0, 10.0)


def test_an_idle_release_hands_the_token_to_a_witness() -> None:
    for robot, witness in (("a", "b"), ("c", "d"), ("e", "a")):
        n = using(robot)
        ho = one(n.release({robot: traj(0.0, 10.0)}, 0.0), SendHandover)
        assert ho.recipient == witness and ho.msg.token.queue == []
        assert of(n.on_ack(ack(ho.msg), 0.1), Committed)


def test_alone_the_update_is_withdrawn_before_its_departure() -> None:
    a = using(peers=())
    assert a.release({"a": traj(0.0, 2.0)}, 0.0) == []
    assert a.state is State.IDLE and a.get_timer() == 2.0 - FT.take_margin
    assert a.handle_timer(1.7) == []
    out = a.handle_timer(1.75)
    w = one(out, Withdrawn)
    assert (w.robot, w.epoch, w.seq, w.trajectory) == ("a", 0, 1, PREV)
    assert a.token is not None and a.token.phi["a"] == PREV and a.pending_update is None
    assert a.get_timer() is None


def test_offers_carrying_the_update_must_be_taken_before_departure() -> None:
    _, late = handing(depart=0.4)
    assert late.take_by == pytest.approx(0.15)
    a, _ = handing(depart=0.4)
    assert a.get_timer() == pytest.approx(0.4)  # the verdict is known by departure
    _, normal = handing(depart=10.0)
    assert normal.take_by == pytest.approx(FT.take_window)


def test_an_offer_too_late_for_the_departure_goes_out_without_the_update() -> None:
    a = using(queue="b")
    out = a.release({"a": traj(0.0, 0.2)}, 0.0)
    assert one(out, Withdrawn).trajectory == PREV
    assert one(out, SendHandover).msg.token.phi["a"] == PREV


def test_a_retry_past_the_deadline_withdraws_the_update() -> None:
    a, ho = handing(depart=0.6)
    assert ho.take_by == pytest.approx(0.25)
    out = a.on_no_reply("b", 0.5)
    assert one(out, Withdrawn) and one(out, SendHandover).msg.token.phi["a"] == PREV


def test_a_verdict_handled_after_departure_is_a_withdrawal() -> None:
    """We were paused: the robot did not leave in time, so it stays; the recipient
    reserves where the update starts until we confirm it (we never will)."""
    a, ho = handing(depart=1.0)
    out = a.on_ack(ack(ho), 1.2)
    assert of(out, Committed) == [] and one(out, Withdrawn).trajectory == PREV
    assert a.committed["a"].knots == PREV and a.state is State.NONE


def test_the_token_coming_back_commits_the_update() -> None:
    a, ho = handing()
    b = node("b")
    b.want(0.0)
    assert reply_ok(b.on_handover(ho, 0.05))
    b.on_request(request("a", 5), 0.1)
    back = one(b.release({}, 0.2), SendHandover).msg
    out = a.on_handover(back, 0.25)
    assert of(out, Committed) == [Committed("a", 0, ho.token.seq)]


def reply_ok(actions: list[Action]) -> bool:
    assert actions and isinstance(actions[0], Reply)
    return actions[0].msg.accepted


def test_granting_again_before_the_commit_withdraws_the_update() -> None:
    a = using(peers=())
    a.release({"a": traj(0.0, 5.0)}, 0.0)
    out = a.want(0.1)
    assert [type(x) for x in out] == [Withdrawn, Log, Granted]
    assert out[-1].token.phi["a"] == PREV


def test_an_explicit_depart_by_overrides_the_trajectory() -> None:
    a = using(peers=())
    a.release({"a": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]}, 0.0, depart_by=3.0)
    assert a.get_timer() == 3.0 - FT.take_margin


def test_a_recipient_reserves_the_start_of_an_unconfirmed_update() -> None:
    _, ho = handing()
    b = node("b")
    assert reply_ok(b.on_handover(ho, 0.05))
    assert b.token is not None and b.token.phi["a" + GHOST] == [traj(0.0, 10.0)[0]]
    b.on_committed("a", traj(0.0, 10.0), 0, ho.token.seq, 0.1)  # its publication
    assert "a" + GHOST not in b.token.phi


def test_a_confirmed_update_gets_no_ghost() -> None:
    _, ho = handing()
    b = node("b")
    b.on_committed("a", traj(0.0, 10.0), 0, ho.token.seq, 0.01)
    b.on_handover(ho, 0.05)
    assert b.token is not None and "a" + GHOST not in b.token.phi


def test_a_grant_puts_back_our_own_entry_and_drops_our_ghost() -> None:
    b = node("b")
    parked = [[0.0, 9.0, 9.0]]
    b.on_handover(offer("b", (0, ""), 3, phi={"b": parked}, queue=["c"]), 0.05)  # on to c
    b.want(0.2)
    withdrawn = {"b": traj(0.0, 1.0), "b" + GHOST: parked}  # its ack to us was lost
    out = b.on_handover(offer("b", (0, ""), 9, phi=withdrawn, sent_at=0.3), 0.35)
    granted = one(out, Granted).token
    assert granted.phi["b"] == parked and "b" + GHOST not in granted.phi


def test_a_release_drops_our_own_ghost() -> None:
    a = node("a")
    a.want(0.0)
    ho = offer("a", (0, ""), 3, phi={"a" + GHOST: [[0.0, 0.0, 0.0]], "a": PREV})
    a.on_handover(ho, 0.05)
    out = a.release({"a": traj(0.0, 10.0)}, 0.1)
    assert "a" + GHOST not in one(out, SendHandover).msg.token.phi


# -- regeneration: suspicion and rounds -------------------------------------------------


def test_the_holder_vanishing_starts_a_quiet_period_then_a_round() -> None:
    b = lost("b")
    assert not b.regenerating and b.get_timer() == 1.5
    out = b.handle_timer(1.5)
    s = sent(out, Snapshot)[0]
    assert (s.robot, s.epoch, s.origin, s.t) == ("b", 0, "", 1.5) and b.regenerating
    assert b.get_timer() == 2.0  # votes repeat every regen_delay
    assert sent(b.handle_timer(2.0), Snapshot)


def test_news_of_the_token_cancels_the_quiet_period() -> None:
    b = lost("b")
    b.on_token_seen("c", 0, 9, 1.2)  # the token moved on before the holder vanished
    assert b.get_timer() is None and b.handle_timer(2.0) == [] and not b.regenerating


def test_the_holder_coming_back_cancels_the_quiet_period() -> None:
    b = lost("b")
    b.on_peer_alive("e", 1.2)
    assert b.get_timer() is None and "e" in b.live


def test_another_peer_vanishing_is_no_reason_to_suspect() -> None:
    b = node("b")
    b.on_token_seen("e", 0, 3, 0.5)
    assert of(b.on_peer_gone("c", 1.0), Log) == [] and b.get_timer() is None


def test_a_snapshot_makes_a_node_join_the_round_and_refuse_that_lineage() -> None:
    c = node("c")
    out = c.on_snapshot(snap("b", 1.0), 1.0)
    assert sent(out, Snapshot)[0].robot == "c" and c.regenerating
    refusal = c.on_handover(offer("c", (0, ""), 50, sent_at=1.1), 1.1)
    assert refusal[0].msg.reason == "stale-epoch"


def test_the_candidate_regenerates_at_its_timer_once_every_fresh_vote_is_in() -> None:
    a = ready("a", waiting="c")
    out = a.handle_timer(a.get_timer() or 0.0)
    ann = sent(out, Regenerated)[0]
    assert (ann.epoch, ann.origin) == (1, "a") and a.lineage == (1, "a")
    assert a.state is State.IDLE and a.settling and a.regenerated == 1
    assert a.token is not None and a.token.seq == 0 and a.token.queue == ["c"]


def test_only_the_smallest_live_robot_regenerates() -> None:
    b = lost("b")
    b.handle_timer(1.5)
    for r in ("a", "c", "d"):
        b.on_snapshot(snap(r, 1.5), 1.5)
    assert b.get_timer() == 2.0 and of(b.handle_timer(2.0), Broadcast)
    assert b.state is State.NONE  # a is alive: a regenerates


def test_votes_must_be_fresh() -> None:
    a = lost("a")
    a.handle_timer(1.5)
    for r in ("b", "c", "d"):
        a.on_snapshot(snap(r, 0.2), 1.5)  # buffered while we were paused
    a.handle_timer(1.5)
    assert a.state is State.NONE


def test_no_regeneration_without_a_majority_of_members() -> None:
    a = lost("a")
    a.handle_timer(1.5)
    for r in ("b", "c", "d"):
        a.on_peer_gone(r, 1.5)
    a.handle_timer(2.0)
    assert a.state is State.NONE and a.regenerating


def test_merge_trusts_self_reports_and_else_the_newest_entry() -> None:
    own = Entry(knots=[[0.0, 1.0, 1.0]], epoch=0, seq=2)
    old = Entry(knots=[[0.0, 2.0, 2.0]], epoch=0, seq=5)
    new = Entry(knots=[[0.0, 3.0, 3.0]], epoch=0, seq=9)
    reports = {
        "b": snap("b", 1.0, entries={"b": own, "e": old}, held_seq=4, queue=["d"]),
        "c": snap("c", 1.0, entries={"b": new, "e": new}, waiting=request("c", t=0.5)),
        "d": snap("d", 1.0, served={"c": 3}, waiting=request("d", t=0.2)),
    }
    phi, queue, served = merge(reports)
    assert phi == {"b": own.knots, "e": new.knots} and queue == ["d", "c"]
    assert served == {"c": 3}


def test_a_regenerated_token_settles_before_serving() -> None:
    a = regenerated(wants=True)
    assert a.want(2.1) == [] and a.state is State.IDLE
    assert one(a.handle_timer(a.get_timer() or 0.0), Granted).token.epoch == 1
    b = regenerated(waiting="c")
    b.want(2.1)
    out = b.handle_timer(b.get_timer() or 0.0)
    assert one(out, SendHandover).recipient == "c" and b.wants


# -- regeneration: yielding stale tokens ------------------------------------------------


def test_a_user_whose_lineage_is_declared_dead_is_revoked() -> None:
    a = using()
    out = a.on_snapshot(snap("b", 0.1), 0.1)
    assert one(out, Revoked) == Revoked(0, 0, "lineage (0, '') declared dead")
    assert a.state is State.WAITING and a.yielded == 1
    assert sent(out, TokenRequest) and sent(out, Snapshot)[0].held_seq == 0


def test_a_sender_whose_lineage_is_declared_dead_withdraws_its_update() -> None:
    a, _ = handing()
    out = a.on_snapshot(snap("c", 0.1), 0.1)
    assert one(out, Withdrawn).trajectory == PREV and a.state is State.NONE


def test_an_announcement_is_adopted_once() -> None:
    c = node("c")
    c.want(0.0)
    ann = Regenerated(epoch=1, origin="b", phi={"x": [[0.0, 1.0, 1.0]]}, t=1.0)
    out = c.on_regenerated(ann, 1.0)
    assert sent(out, TokenRequest)[0].epoch == 1 and c.lineage == (1, "b")
    assert c.committed["x"].knots == [[0.0, 1.0, 1.0]] and c.believed_holder == "b"
    assert c.on_regenerated(ann, 1.1) == []  # duplicate


def test_a_stale_holder_yields_to_an_announcement() -> None:
    ann = Regenerated(epoch=1, origin="b", t=1.0)
    idle = node("a", genesis=True)
    idle.on_regenerated(ann, 1.0)
    assert idle.state is State.NONE and idle.yielded == 1
    user = using()
    assert one(user.on_regenerated(ann, 1.0), Revoked) and user.state is State.WAITING


def test_concurrent_regenerations_the_higher_lineage_wins() -> None:
    a = regenerated("a")
    ann_a = a.recovery.announcement
    out = a.on_regenerated(Regenerated(epoch=1, origin="b", t=2.0), 2.0)
    assert a.state is State.NONE and a.yielded == 1 and a.lineage == (1, "b")
    assert of(out, Log)
    b = node("b")
    b.on_regenerated(Regenerated(epoch=1, origin="b", t=2.0), 2.0)
    assert ann_a is not None and sent(b.on_regenerated(ann_a, 2.1), Regenerated)[0].origin == "b"


def test_a_sibling_lineage_after_ours_is_in_use_kills_both() -> None:
    """Higher wins only over an unused token: once ours served, a concurrent regeneration
    of the same epoch means both branches may hold commits; a new round merges them."""
    a = _settled(regenerated("a", wants=True))
    assert a.state is State.USING
    out = a.on_regenerated(Regenerated(epoch=1, origin="b", t=3.0), 3.0)
    assert a.forks == 1 and one(out, Revoked) and sent(out, Snapshot)[0].origin == "b"
    x = node("x")
    x.on_handover(offer("x", (1, "a"), 2, sent_at=3.0), 3.05)
    assert sent(x.on_token_seen("q", 1, 0, 3.1, origin="b"), Snapshot)
    y = node("y")
    y.on_handover(offer("y", (1, "a"), 2, sent_at=3.0), 3.05)
    y.release({}, 3.06) if y.state is State.USING else None
    refused = y.on_handover(offer("y", (1, "b"), 5, sent_at=3.1), 3.15)
    assert refused[0].msg.reason == "stale-epoch" and sent(refused, Snapshot)


def test_the_winner_answers_the_losers_announcement() -> None:
    b = regenerated("a")  # plays the winner, lineage (1, "a"), against an older one
    out = b.on_regenerated(Regenerated(epoch=1, origin="0", t=2.0), 2.0)
    assert sent(out, Regenerated)[0].origin == "a" and b.state is State.IDLE


def test_a_handover_of_an_older_lineage_is_refused_as_stale() -> None:
    c = node("c")
    c.on_regenerated(Regenerated(epoch=1, origin="b", t=1.0), 1.0)
    assert c.on_handover(offer("c", (0, ""), 90, sent_at=1.1), 1.1)[0].msg.reason == "stale-epoch"
    assert c.on_handover(offer("c", (1, "a"), 2, sent_at=1.1), 1.1)[0].msg.reason == "stale-epoch"
    assert reply_ok(c.on_handover(offer("c", (1, "b"), 2, sent_at=1.1), 1.1))


def test_a_sender_refused_as_stale_yields_and_declares_its_lineage_dead() -> None:
    a, ho = handing()
    out = a.on_ack(ack(ho, False, "stale-epoch"), 0.1)
    assert one(out, Withdrawn) and sent(out, Snapshot) and a.state is State.NONE
    assert a.regenerating and a.yielded == 1


def test_an_old_epoch_request_is_served_and_answered_with_the_announcement() -> None:
    b = regenerated("a", wants=True)
    out = b.on_request(request("c", epoch=0, t=2.0), 2.0)
    assert sent(out, Regenerated) and b.token is not None and b.token.queue == ["c"]
    assert b.on_request(request("d", epoch=0, t=2.1), 2.1) == []  # rate-limited


def test_a_request_of_a_newer_epoch_makes_a_holder_yield() -> None:
    a = using()
    out = a.on_request(request("c", epoch=1), 0.2)
    assert one(out, Revoked) and a.state is State.WAITING and a.newest_epoch == 1


def test_a_snapshot_of_an_older_lineage_is_answered_with_the_announcement() -> None:
    a = regenerated("a")
    out = a.on_snapshot(snap("e", 2.5), 2.5)
    assert sent(out, Regenerated)[0].origin == "a" and a.state is State.IDLE


def test_a_beacon_of_a_newer_lineage_makes_a_holder_yield() -> None:
    a = using()
    assert one(a.on_token_seen("c", 1, 4, 0.2, origin="b"), Revoked)
    assert a.lineage == (1, "b") and a.believed_holder == "c"


def test_a_beacon_of_our_recipient_counts_as_its_ack() -> None:
    a, ho = handing()
    out = a.on_token_seen("b", 0, ho.token.seq, 0.1, origin="")
    assert of(out, Committed) and a.state is State.NONE


def test_a_beacon_of_our_own_version_elsewhere_reveals_a_fork() -> None:
    a = node("a", genesis=True)
    out = a.on_token_seen("c", 0, 0, 0.2)
    assert a.forks == 1 and sent(out, Snapshot) and a.state is State.NONE
    assert node("a", genesis=True).on_token_seen("a", 0, 0, 0.2) == []  # our own beacon


def test_losing_the_majority_makes_a_holder_yield() -> None:
    a = using()
    assert a.on_peer_gone("b", 1.0) == [] and a.on_peer_gone("c", 1.0) == []
    out = a.on_peer_gone("d", 1.0)  # 2 of 5 members left
    assert one(out, Revoked) and sent(out, Snapshot) and a.state is State.WAITING


def test_a_handover_of_a_newer_lineage_replaces_a_stale_token() -> None:
    a = node("a", genesis=True)
    out = a.on_handover(offer("a", (1, "b"), 2, sent_at=0.1), 0.2)
    assert reply_ok(out) and a.yielded == 1 and a.lineage == (1, "b")
    assert a.state is State.IDLE and a.token is not None and a.token.origin == "b"


def test_on_broadcast_dispatches_by_type() -> None:
    c = node("c")
    c.on_broadcast(TokenSeen(holder="d", epoch=0, seq=2, t=0.0), 0.1)
    assert c.believed_holder == "d"
    c.on_broadcast(request("d"), 0.1)
    assert c.pending == ("d",)
    with pytest.raises(TypeError):
        c.on_broadcast(Token(epoch=0, seq=0, holder="c", t=0.0), 0.1)  # type: ignore[arg-type]


def test_on_committed_keeps_the_newest_entry_of_others() -> None:
    c = node("c")
    c.on_committed("d", [[0.0, 1.0, 1.0]], 0, 5, 0.0)
    c.on_committed("d", [[0.0, 2.0, 2.0]], 0, 3, 0.0)  # older news
    c.on_committed("c", [[0.0, 9.0, 9.0]], 0, 9, 0.0)  # about ourselves: we know better
    assert c.committed["d"].knots == [[0.0, 1.0, 1.0]] and "c" not in c.committed
    with pytest.raises(ValueError):
        c.on_committed("d", [[0.0, 1.0]], 0, 6, 0.0)


def test_a_robot_reports_where_it_stands_before_it_ever_held_the_token() -> None:
    c = TokenNode("c", FT, 0.0, peers=PEERS, trajectory=[[0.0, 7.0, 7.0]])
    c.want(0.0)
    out = c.on_peer_gone("a", 1.0)  # a never handed over: c suspects any loss
    assert of(out, Log) and sent(c.handle_timer(1.0), TokenRequest)  # its repeat is due
    assert c.get_timer() == 1.5
    s = sent(c.handle_timer(1.5), Snapshot)[0]
    assert s.entries["c"].knots == [[0.0, 7.0, 7.0]] and s.waiting is not None
    idle = TokenNode("d", FT, 0.0, peers=PEERS)
    assert idle.on_peer_gone("a", 1.0) == [] and idle.get_timer() is None  # no wish, no news


def test_the_genesis_node_believes_it_holds_the_token() -> None:
    assert node("a", genesis=True).believed_holder == "a" and node("b").believed_holder is None
    assert node("a", genesis=True).members == frozenset(PEERS)


# -- every fault transition is reached --------------------------------------------------


Scene = Callable[[], TokenNode]


def _scenes() -> dict[str, Scene]:
    def waiting() -> TokenNode:
        n = node("c")
        n.want(0.0)
        return n

    def handing_wants() -> TokenNode:
        n, _ = handing()
        n.want(0.0)
        return n

    return {
        "none": lambda: node("c"),
        "waiting": waiting,
        "using": using,
        "idle": lambda: node("a", genesis=True),
        "handing": lambda: handing()[0],
        "handing, wants": handing_wants,
        "ready": ready,
        "ready, wants": lambda: _wanting(ready()),
        "settling": regenerated,
        "settling, wants": lambda: regenerated(wants=True),
        "settling, queue": lambda: regenerated(waiting="c"),
        "using, regenerated": lambda: _settled(regenerated(wants=True)),
        "handing, regenerated": lambda: _settled(regenerated(waiting="c")),
    }


def _settled(n: TokenNode) -> TokenNode:
    n.handle_timer(n.get_timer() or 0.0)
    assert n.state in (State.USING, State.HANDING_OVER)
    return n


def _wanting(n: TokenNode) -> TokenNode:
    n.want(n.get_timer() or 0.0)
    return n


Stimulus = Callable[[TokenNode], object]


def _stimuli() -> dict[str, Stimulus]:
    def lineage_dead(n: TokenNode) -> None:
        n.on_snapshot(snap("q", 2.0, n.lineage), 2.0)

    def minority(n: TokenNode) -> None:
        for r in ("e", "d", "c", "b"):  # the recipient (b) last
            n.on_peer_gone(r, 2.0)

    def newer_handover(n: TokenNode, now: float) -> None:
        n.on_handover(offer(n.robot, (5, "q"), 1, sent_at=2.0, queue=["y"]), now)

    return {
        "peer alive": lambda n: n.on_peer_alive("q", 2.0),
        "committed": lambda n: n.on_committed("q", [[0.0, 1.0, 1.0]], 0, 1, 2.0),
        "beacon, newer lineage": lambda n: n.on_token_seen("q", 5, 0, 2.0, origin="q"),
        "beacon, old": lambda n: n.on_token_seen("q", 0, 0, 2.0, origin="!"),
        "lineage declared dead": lineage_dead,
        "old snapshot": lambda n: n.on_snapshot(snap("q", 2.0, (0, "!")), 2.0),
        "announcement": lambda n: n.on_regenerated(Regenerated(epoch=5, origin="q", t=2.0), 2.0),
        "old announcement": lambda n: n.on_regenerated(
            Regenerated(epoch=1, origin="!", t=2.0), 2.0
        ),
        "request, newer epoch": lambda n: n.on_request(request("q", epoch=5, t=2.0), 2.0),
        "request, old epoch": lambda n: n.on_request(request("q", epoch=0, t=2.0), 2.0),
        "majority lost": minority,
        "handover, newer lineage": lambda n: newer_handover(n, 2.1),
        "handover, newer lineage, late": lambda n: newer_handover(n, 9.0),
        "want": lambda n: n.want(2.0),
        "timer": lambda n: n.handle_timer(n.get_timer() or 2.0),
        "timer late": lambda n: n.handle_timer(30.0),
    }


def pairs() -> tuple[list[Callable[[], object]], list[Callable[[object], object]]]:
    """This file's scenes and stimuli for the shared coverage check (test_token_transitions)."""
    return list(_scenes().values()), list(_stimuli().values())  # type: ignore[arg-type]


def test_the_recovery_scenes_stay_inside_the_table() -> None:
    seen = reached(*pairs())
    assert seen <= TABLE and len(seen) > 20
