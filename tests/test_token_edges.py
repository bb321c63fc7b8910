"""The token at the fleet's edges (issue 25): removed robots lose their rights at once,
slow members are worked around, restarts and failed roster changes do not starve or
haunt the fleet. Each test failed before its fix."""

from __future__ import annotations

from token_protocol.acceptor import Acceptor
from token_protocol.node import (
    Granted,
    Log,
    RosterApplied,
    Send,
    State,
    TokenConfig,
    TokenNode,
)
from token_protocol.token_messages import (
    Accept,
    Accepted,
    Ballot,
    Handover,
    HandoverAck,
    Prepare,
    RosterChange,
    Token,
    TokenRequest,
    TokenSeen,
)

ROSTER = ["r0", "r1", "r2"]
CFG = TokenConfig(widen=0.0)


def _accepts(actions: list) -> list[Send]:
    return [a for a in actions if isinstance(a, Send) and isinstance(a.msg, Accept)]


def _choose(node: TokenNode, actions: list, now: float) -> list:
    """Answer every accept in ``actions`` ok, as every acceptor would; the node's output."""
    out: list = []
    for s in _accepts(actions):
        tok = s.msg.token
        ok = Accepted(acceptor=s.recipient, ballot=tok.ballot, seq=tok.seq, ok=True,
                      promised=tok.ballot)  # fmt: skip
        out += node.on_reply(s.recipient, ok, now)
    return out


def _holder(robot: str = "r0", roster: list[str] = ROSTER, **kw) -> TokenNode:  # type: ignore[no-untyped-def]
    node = TokenNode(robot, CFG, 0.0, genesis=True, roster=roster, peers=roster, **kw)
    _choose(node, node.boot(), 0.001)
    assert node.state is State.IDLE
    return node


def _given(robot: str, tok: Token, inc: int = 1) -> TokenNode:
    """``robot`` (incarnation ``inc``) handed ``tok`` under its own ballot: a holder."""
    node = TokenNode(robot, CFG, 0.0, roster=tok.members, peers=tok.members, inc=inc)
    node.boot()
    ho = Handover(token=tok, sender="r9", sent_at=0.0)
    acts = node.on_query(ho, 0.01)
    assert any(isinstance(a.msg, HandoverAck) and a.msg.accepted for a in acts if hasattr(a, "msg"))
    return node


# -- resent accepts -----------------------------------------------------------------


def test_a_resent_accept_carrying_a_reservation_is_answered_as_the_first() -> None:
    acc = Acceptor("r1")
    tok = Token(ballot=Ballot(n=1, robot="r0", inc=1), seq=3, holder="r0", t=0.0, members=ROSTER)
    msg = Accept(token=tok, next=Ballot(n=2, robot="r2", inc=1), prior=ROSTER)
    first, _ = acc.on_accept(msg, 0.0)
    again, changed = acc.on_accept(msg, 0.5)  # the holder did not hear the first answer
    assert first is not None and first.ok
    assert again is not None and again.ok and not changed
    assert again.promised == first.promised


# -- restarts -------------------------------------------------------------------------


def test_a_restarted_robot_is_not_held_to_its_old_incarnations_served_requests() -> None:
    tok = Token(ballot=Ballot(n=4, robot="r0", inc=1), seq=7, holder="r0", t=0.0,
                members=ROSTER, acceptors=ROSTER, served={"r1": 17}, incs={"r1": 1})  # fmt: skip
    node = _given("r0", tok)
    acts = node.on_request(TokenRequest(robot="r1", inc=2, req_id=0, t=1.0), 1.0)
    (acc, *_) = _accepts(acts)
    assert acc.msg.next is not None and acc.msg.next.robot == "r1" and acc.msg.next.inc == 2
    # the reservation carries no served request of the old life: if it is lost and an
    # election recovers it, r1's new requests (0, 1, ...) are not taken as served
    assert "r1" not in acc.msg.token.served


def test_a_delayed_request_of_a_dead_incarnation_is_ignored() -> None:
    tok = Token(ballot=Ballot(n=4, robot="r0", inc=1), seq=7, holder="r0", t=0.0,
                members=ROSTER, acceptors=ROSTER, incs={"r1": 5})  # fmt: skip
    node = _given("r0", tok)
    assert node.on_request(TokenRequest(robot="r1", inc=4, req_id=9, t=1.0), 1.0) == []
    assert node.token is not None and node.token.queue == []


# -- requests heard while proposing ---------------------------------------------------


def test_a_request_heard_while_the_genesis_proposal_is_out_is_served_when_it_is_chosen() -> None:
    node = TokenNode("r0", CFG, 0.0, genesis=True, roster=ROSTER, peers=ROSTER)
    boot = node.boot()
    assert node.state is State.PROPOSING
    assert node.on_request(TokenRequest(robot="r1", inc=1, req_id=0, t=0.0), 0.0005) == []
    (acc, *_) = _accepts(_choose(node, boot, 0.001))  # was: idle, r1 served on its repeat
    assert acc.msg.next is not None and acc.msg.next.robot == "r1"


def test_a_request_heard_while_a_release_is_proposed_is_served_when_it_is_chosen() -> None:
    node = _holder()
    assert any(isinstance(a, Granted) for a in node.want(0.01))
    out = node.release({"r0": [(0.02, 1.0, 1.0), (1.0, 2.0, 1.0)]}, 0.02)
    (own, *_) = _accepts(out)
    assert own.msg.next is None and node.state is State.PROPOSING
    assert node.on_request(TokenRequest(robot="r2", inc=1, req_id=0, t=0.02), 0.021) == []
    (acc, *_) = _accepts(_choose(node, out, 0.03))
    assert acc.msg.next is not None and acc.msg.next.robot == "r2"
    assert acc.msg.token.phi["r0"] == own.msg.token.phi["r0"]  # the chosen Φ, unchanged


# -- handovers after a heal ---------------------------------------------------------------


def test_a_handover_is_taken_although_a_failed_election_used_a_higher_ballot() -> None:
    node = TokenNode("r1", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    node.on_query(Prepare(ballot=Ballot(n=9, robot="r2", inc=1), t=0.0), 0.1)  # parked side
    tok = Token(ballot=Ballot(n=3, robot="r1", inc=1), seq=5, holder="r1", t=0.0,
                members=ROSTER, acceptors=ROSTER)  # fmt: skip
    acts = node.on_query(Handover(token=tok, sender="r0", sent_at=0.2), 0.2)
    (ack,) = [a.msg for a in acts if hasattr(a, "msg") and isinstance(a.msg, HandoverAck)]
    assert ack.accepted and ack.reason is None
    assert node.is_holder


def test_a_handover_below_a_ballot_that_holds_the_token_is_refused() -> None:
    node = TokenNode("r1", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    newer = Token(ballot=Ballot(n=9, robot="r2", inc=1), seq=1, holder="r2", t=0.0,
                  members=ROSTER, acceptors=ROSTER)  # fmt: skip
    node.on_query(Accept(token=newer, prior=ROSTER), 0.1)  # r2 proposes under 9: it holds
    tok = Token(ballot=Ballot(n=3, robot="r1", inc=1), seq=5, holder="r1", t=0.0,
                members=ROSTER, acceptors=ROSTER)  # fmt: skip
    acts = node.on_query(Handover(token=tok, sender="r0", sent_at=0.2), 0.2)
    (ack,) = [a.msg for a in acts if hasattr(a, "msg") and isinstance(a.msg, HandoverAck)]
    assert not ack.accepted and ack.reason == "stale-ballot"


# -- removed robots ---------------------------------------------------------------------


def _removal(robot: str, t: float = 1.0, cid: str = "c1", at: list[float] | None = None):  # type: ignore[no-untyped-def]
    return RosterChange(op="remove", robot=robot, change_id=cid, t=t, at=at)


def test_a_holder_that_removes_itself_hands_the_token_over_in_the_same_proposal() -> None:
    node = _holder("r0")
    acts = node.on_roster(_removal("r0"), 1.0)
    (acc, *_) = _accepts(acts)
    assert "r0" not in acc.msg.token.members
    assert acc.msg.next is not None and acc.msg.next.robot in ("r1", "r2")
    out = _choose(node, acts, 1.01)
    assert any(isinstance(a, RosterApplied) and a.refused is None for a in out)
    assert node.state is State.HANDING_OVER
    assert not any(isinstance(a, Granted) for a in node.want(1.02))  # never itself again


def test_acceptors_refuse_a_removed_robots_election_and_proposals() -> None:
    acc = Acceptor("r1")
    tok = Token(ballot=Ballot(n=3, robot="r1", inc=1), seq=4, holder="r1", t=0.0,
                members=["r1", "r2"], acceptors=["r1", "r2"])  # fmt: skip
    acc.on_accept(Accept(token=tok, prior=["r1", "r2"]), 0.0)
    promise, _ = acc.on_prepare(Prepare(ballot=Ballot(n=7, robot="r0", inc=1), t=1.0), 1.0)
    assert promise is not None and not promise.ok and promise.reason == "not a member"
    old = tok.model_copy(update={"ballot": Ballot(n=8, robot="r0", inc=1), "holder": "r0"})
    ans, _ = acc.on_accept(Accept(token=old, prior=["r1", "r2"]), 1.0)
    assert ans is not None and not ans.ok
    hand = Accept(token=old.model_copy(update={"seq": 5}), next=Ballot(n=9, robot="r2", inc=1),
                  prior=["r1", "r2"])  # fmt: skip
    ans, _ = acc.on_accept(hand, 1.0)  # its one right left: hand its token to a member
    assert ans is not None and ans.ok


def test_a_removed_robots_beacons_keep_no_member_from_electing() -> None:
    """r0 removed itself (stored here) and keeps running: its beacons must not make r2
    believe it holds the token (before, r2 waited for r0 for ever)."""
    node = TokenNode("r2", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    gone = Token(ballot=Ballot(n=5, robot="r0", inc=1), seq=9, holder="r0", t=0.0,
                 members=["r1", "r2"], acceptors=["r1", "r2"])  # fmt: skip
    node.on_query(Accept(token=gone, next=Ballot(n=6, robot="r1", inc=1), prior=ROSTER), 0.1)
    node.want(0.2)
    sent: list = []
    t = 0.5
    while t < 12.0:
        beacon = TokenSeen(holder="r0", ballot=gone.ballot, seq=9, epoch=0, t=t)
        sent += node.on_token_seen(beacon, t)
        due = node.get_timer()
        while due is not None and due <= t + 0.5:
            sent += node.handle_timer(due)
            due = node.get_timer()
        t += 0.5
    assert any(isinstance(a, Send) and isinstance(a.msg, Prepare) for a in sent)


def test_a_removal_with_where_the_body_stopped_keeps_only_the_trajectory_ending_there() -> None:
    taken = [[0.0, 1.0, 1.0], [5.0, 5.0, 5.0]]  # released, never departed on (it died)
    followed = [[0.0, 1.0, 1.0]]  # its ghost: where it stands
    phi = {"r0": [[0.0, 0.0, 0.0]], "r2": taken, "r2@start": followed}
    node = _holder("r0", phi=phi)
    acts = node.on_roster(_removal("r2", at=[1.0, 1.0]), 1.0)
    (acc, *_) = _accepts(acts)
    assert acc.msg.token.phi["r2"] == followed and "r2@start" not in acc.msg.token.phi
    for at in (None, [3.0, 3.0]):  # no word from the operator, or one that fits neither
        node2 = _holder("r0", phi=phi)
        (acc2, *_) = _accepts(node2.on_roster(_removal("r2", at=at), 1.0))
        assert acc2.msg.token.phi["r2"] == taken and acc2.msg.token.phi["r2@start"] == followed
    # removed without --at: the operator can still say later where the body ended up
    _choose(node2, [acc2], 1.01)
    acts = node2.on_roster(_removal("r2", t=2.0, cid="c2", at=[1.0, 1.0]), 2.0)
    (acc3, *_) = _accepts(acts)
    assert acc3.msg.token.phi["r2"] == followed and "r2@start" not in acc3.msg.token.phi


# -- roster changes that fail ---------------------------------------------------------------


def test_adding_a_member_or_removing_a_stranger_is_refused_at_once() -> None:
    node = _holder("r0")
    add = RosterChange(op="add", robot="r1", change_id="a1", t=1.0)
    (ref,) = [a for a in node.on_roster(add, 1.0) if isinstance(a, RosterApplied)]
    assert ref.refused == "r1 is already a member" and ref.change.change_id == "a1"
    acts = node.on_roster(_removal("r7", cid="x1"), 1.1)
    (ref,) = [a for a in acts if isinstance(a, RosterApplied)]
    assert ref.refused == "r7 is not a member"
    assert node.state is State.IDLE


def test_a_change_not_applied_in_time_is_dropped_not_applied_later() -> None:
    node = TokenNode("r1", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    node.on_roster(RosterChange(op="add", robot="r9", change_id="late", t=0.0), 0.0)
    tok = Token(ballot=Ballot(n=3, robot="r1", inc=1), seq=5, holder="r1", t=0.0,
                members=ROSTER, acceptors=ROSTER)  # fmt: skip
    acts = node.on_query(Handover(token=tok, sender="r0", sent_at=11.0), 11.0)
    assert not any("r9" in s.msg.token.members for s in _accepts(acts))
    assert node.token is not None and "r9" not in node.token.members
    assert any(isinstance(a, Log) and "dropped" in a.text for a in acts)


def test_a_newer_change_of_the_same_robot_supersedes_a_pending_one() -> None:
    node = TokenNode("r1", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    node.on_roster(RosterChange(op="add", robot="r9", change_id="a", t=1.0), 1.0)
    node.on_roster(RosterChange(op="remove", robot="r9", change_id="b", t=2.0), 2.0)
    tok = Token(ballot=Ballot(n=3, robot="r1", inc=1), seq=5, holder="r1", t=0.0,
                members=ROSTER, acceptors=ROSTER)  # fmt: skip
    acts = node.on_query(Handover(token=tok, sender="r0", sent_at=3.0), 3.0)
    assert not any("r9" in s.msg.token.members for s in _accepts(acts))


def test_a_roster_change_with_no_holder_heard_of_starts_an_election() -> None:
    node = TokenNode("r1", CFG, 0.0, roster=ROSTER, peers=ROSTER, inc=1)
    node.boot()
    node.on_roster(_removal("r2"), 1.0)
    due = node.get_timer()
    assert due is not None and due < 1.0 + CFG.roster_ttl
    acts = node.handle_timer(due)
    assert any(isinstance(a, Send) and isinstance(a.msg, Prepare) for a in acts)


def test_late_answers_still_count_for_a_while() -> None:
    assert TokenConfig().query_timeout == 4 * TokenConfig().ack_timeout
    assert TokenConfig(reply_window=3.0).query_timeout == 3.0


def test_a_holder_that_hears_no_quorum_stops_its_heartbeats() -> None:
    """A dying link: its proposal finds no quorum within the query window, so its
    heartbeats pause and the others' watchdog can elect (before, they waited for ever)."""
    from token_protocol.node import Broadcast

    node = _holder("r0")
    node.want(1.0)
    node.release({"r0": [[1.0, 0.0, 0.0], [9.0, 4.0, 0.0]]}, 1.0)  # no answer ever comes
    beacons: list[float] = []
    t = 1.0
    while t < 8.0:
        due = node.get_timer()
        assert due is not None
        t = max(t, due)
        for a in node.handle_timer(t):
            if isinstance(a, Broadcast) and isinstance(a.msg, TokenSeen):
                beacons.append(t)
        t += 1e-3
    assert beacons and max(beacons) <= 1.0 + 4 * CFG.ack_timeout + CFG.heartbeat  # the window


def test_a_member_that_never_answered_its_handover_is_passed_over_for_a_while() -> None:
    """A dying link: the handover to r1 goes unanswered and its sender elects; r1's
    next request waits a back-off, so the fleet is not handed to it again at once."""
    from token_protocol.token_messages import Promise

    node = _holder("r0")
    acts = node.on_request(TokenRequest(robot="r1", inc=1, req_id=0, t=1.0), 1.0)
    acts = _choose(node, acts, 1.01)
    assert any(isinstance(a, Send) and isinstance(a.msg, Handover) for a in acts)
    t, sent = 1.01, []
    while not any(isinstance(a, Send) and isinstance(a.msg, Prepare) for a in sent):
        t = node.get_timer() or t + 0.1
        sent = node.handle_timer(t)  # r1 never answers: retries, then an election
    prep = next(a.msg for a in sent if isinstance(a, Send) and isinstance(a.msg, Prepare))
    ok = Promise(acceptor="r2", ballot=prep.ballot, ok=True, promised=prep.ballot, accepted=None)
    _choose(node, node.on_reply("r2", ok, t + 0.01), t + 0.02)
    assert node.state is State.IDLE
    again = node.on_request(TokenRequest(robot="r1", inc=1, req_id=1, t=t + 0.1), t + 0.1)
    assert not _accepts(again)  # passed over for now
    t0, later = t, []
    while not _accepts(later):
        t = node.get_timer() or t + 0.1
        assert t <= t0 + 5.2  # its back-off: 5 s after the first unanswered handover
        later = node.handle_timer(t)
    acc = _accepts(later)[0]
    assert t >= t0 + 3.0 and acc.msg.next is not None and acc.msg.next.robot == "r1"
