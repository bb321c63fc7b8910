"""The robot core without I/O: two :class:`RobotNode` s wired by hand, message by message."""

from __future__ import annotations

import json
from typing import Any

import pytest

from agents.agent_core import Plan
from agents.journal import Journal
from agents.robot import (
    Note,
    Persist,
    Publish,
    RobotConfig,
    RobotNode,
    departure_of,
)
from agents.speculation import Speculated, still_valid
from fleet.messages import Event, Task, TrajectoryMsg
from planner.trajectory import Trajectory
from token_protocol import node as tp
from token_protocol.token_messages import Ballot, Handover, Token, TokenRequest

EP = {"E1": (0.0, 0.0), "E2": (10.0, 0.0), "E3": (0.0, 10.0), "E4": (10.0, 10.0), "E5": (20.0, 0.0)}
CFG = RobotConfig()
"""The default settings (speculative planning on, issue 27)."""
MODES = {
    "plan-on-grant": RobotConfig(speculative=False),
    "speculative": RobotConfig(speculative=True),
}
"""Both planning modes, for tests whose sequence of plan requests depends on the mode."""


class Wire:
    """Two or more nodes; every action is carried out at once (no loss, no delay). A
    speculative plan offered at a grant is answered as the drivers answer it
    (:func:`agents.view.plan_with_view`): with its candidate at once if the exact judge
    finds it still valid (``speculated`` lists them), else it waits for :meth:`answer`."""

    def __init__(self, config: RobotConfig = CFG, **starts: str) -> None:
        names = tuple(starts)
        self.names = names
        self.config = config
        self.nodes = {
            r: RobotNode(r, EP, s, config, 0.0, genesis=i == 0, peers=names, roster=names)
            for i, (r, s) in enumerate(starts.items())
        }
        self.speculated: list[tuple[str, int]] = []  # (robot, request) answered by candidate
        self.stores: dict[str, bytes] = {}
        self.published: list[tuple[str, Any]] = []
        self.plans: dict[str, Plan] = {}
        self.persisted: dict[str, dict] = {}
        self.mute: set[str] = set()  # robots whose answers and broadcasts are lost

    def run(self, robot: str, actions: list, now: float) -> None:
        for a in actions:
            if isinstance(a, Publish):
                self.published.append((robot, a.msg))
                if isinstance(a.msg, TrajectoryMsg):
                    for other, n in self.nodes.items():
                        if other != robot:
                            self.run(other, n.on_trajectory(a.msg, now), now)
            elif isinstance(a, tp.Broadcast):
                if robot in self.mute:
                    continue
                for other, n in self.nodes.items():
                    if other != robot:
                        self.run(other, n.on_broadcast(a.msg, now), now)
            elif isinstance(a, tp.Store):
                self.stores[robot] = a.data
            elif isinstance(a, tp.Send):
                node = self.nodes[a.recipient]
                acts = node.on_query(a.msg, now)
                answer = next((x.msg for x in acts if isinstance(x, tp.Reply)), None)
                self.run(a.recipient, acts, now)  # the stores
                self.run(a.recipient, node.after_query(now), now)  # what follows the answer
                if a.recipient not in self.mute and answer is not None:  # else: lost
                    acts = self.nodes[robot].on_reply(a.recipient, a.msg, answer, now)
                    self.run(robot, acts, now)
            elif isinstance(a, Speculated) and still_valid(a, self.nodes[robot].config.radius):
                assert a.candidate is not None
                self.speculated.append((robot, a.n))
                self.run(robot, self.nodes[robot].on_plan(a.candidate, a.n, now), now)
            elif isinstance(a, Plan):
                self.plans[robot] = a
            elif isinstance(a, Persist):
                self.persisted[robot] = a.data

    def start(self) -> None:
        for r, n in self.nodes.items():
            self.run(r, n.start(0.0), 0.0)

    def tick(self, robot: str, now: float) -> None:
        self.run(robot, self.nodes[robot].handle_timer(now), now)

    def events(self, robot: str, kind: str) -> list[Event]:
        return [
            m for r, m in self.published if r == robot and isinstance(m, Event) and m.kind == kind
        ]

    def trajectories(self, robot: str) -> list[TrajectoryMsg]:
        return [m for r, m in self.published if r == robot and isinstance(m, TrajectoryMsg)]

    def answer(self, robot: str, now: float) -> Trajectory:
        """Answer the robot's plan request with a straight move departing on time."""
        p = self.plans.pop(robot)
        (x0, y0), (x1, y1) = EP[p.start], EP[p.goal]
        traj = Trajectory([(p.t_min, x0, y0), (p.t_depart, x0, y0), (p.t_depart + 10.0, x1, y1)])
        self.run(robot, self.nodes[robot].on_plan(traj, p.n, now), now)
        return traj


def test_both_robots_join_with_their_parked_positions_in_phi() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    for r in "ab":
        assert w.nodes[r].joined and w.events(r, "joined")
    assert w.events("b", "joined")[0].goal == "E2"
    tok = next(n.token.token for n in w.nodes.values() if n.token.token is not None)
    assert tok.phi["a"][-1][1:] == [0.0, 0.0] and tok.phi["b"][-1][1:] == [10.0, 0.0]
    assert w.trajectories("a") == w.trajectories("b") == []  # nothing new to tell


def test_a_plan_is_published_only_once_a_majority_of_acceptors_stored_it() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    b = w.nodes["b"]
    answer, acts = b.submit(b'{"goal": "E4", "task_id": "t1"}', 1.0)
    assert answer == {"accepted": True, "task_id": "t1"}
    w.run("b", acts, 1.0)
    assert "b" in w.plans and w.plans["b"].t_depart >= 1.0 + CFG.agent.planning_window - 1e-9
    before = len(w.trajectories("b"))
    w.mute.add("a")  # a stores b's proposal but its answers are lost: no majority yet
    traj = w.answer("b", 1.5)
    assert len(w.trajectories("b")) == before  # released, not committed: nothing published
    w.mute.clear()
    for t in (2.0, 2.5, 3.0):  # the proposal is sent again and a's answer now arrives
        w.tick("b", t)
    (msg,) = w.trajectories("b")[before:]
    assert msg.knots[-1][1:] == (10.0, 10.0) and msg.task_id == "t1"
    assert msg.departure == departure_of(traj) and msg.seq > 0
    assert w.events("b", "planned") and b.status()["phase"] == "moving"


def test_a_withdrawn_plan_leaves_the_robot_where_it_was_and_plans_again() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    b = w.nodes["b"]
    w.run("b", b.submit(Task(goal="E3", task_id="t2"), 1.0)[1], 1.0)
    w.mute.add("a")  # every answer lost: b never learns that a took its update
    w.answer("b", 1.5)
    t = 1.5
    while t < 5.0:  # past the departure (4.55): the verdict comes too late
        t += 0.25
        w.tick("b", t)
    assert [e.reason for e in w.events("b", "replanned")][-1].startswith("withdrawn")
    assert b.core.at == "E2" and b.core.phase in ("waiting", "planning")
    assert not [m for m in w.trajectories("b") if m.task_id == "t2"]


def test_strangers_are_ignored_and_their_handovers_refused() -> None:
    w = Wire(a="E1", b="E2")
    a = w.nodes["a"]
    assert a.on_broadcast(TokenRequest(robot="zz", inc=1, req_id=1, t=0.0), 0.0) == []
    w.start()
    b = Ballot(n=99, robot="b", inc=w.nodes["b"].token.inc)
    tok = Token(ballot=b, seq=50, phi={}, holder="b", t=1.0)
    forged = Handover(token=tok, sender="zz", sent_at=1.0)
    assert w.nodes["b"].on_query(forged, 1.0) == []  # no answer to a stranger


def test_bad_tasks_get_a_one_line_reason_and_nothing_is_queued() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    for data, why in ((b"{nope", "malformed JSON"), (b'{"goal": "E9"}', "not an endpoint")):
        answer, acts = w.nodes["b"].submit(data, 1.0)
        assert not answer["accepted"] and why in answer["reason"]
        assert "\n" not in answer["reason"]
        assert [a.msg.kind for a in acts if isinstance(a, Publish)] == ["rejected"]
    assert w.nodes["b"].status()["queue"] == []


def test_accepted_tasks_are_persisted_and_replayed_after_a_restart() -> None:
    w = Wire(a="E1", b="E2")
    w.nodes["b"] = RobotNode("b", EP, "E2", CFG, 0.0, journal=Journal(), peers=("a", "b"))
    w.start()
    w.run("b", w.nodes["b"].submit(b'{"goal": "E4", "task_id": "k1"}', 1.0)[1], 1.0)
    w.run("b", w.nodes["b"].submit(b'{"goal": "E3", "task_id": "k2"}', 1.0)[1], 1.0)
    saved = w.persisted["b"]
    assert [t["task_id"] for t in saved["tasks"]] == ["k1", "k2"]
    w.answer("b", 1.5)
    for t in (2.0, 2.5):
        w.tick("b", t)
    assert w.trajectories("b")[-1].task_id == "k1"
    assert w.persisted["b"]["trajectory"][-1][1:] == [10.0, 10.0]  # journaled before departing
    saved = w.persisted["b"]
    # b dies after departing; its journal says it ends at E4. A new b with the journal
    # and its acceptor state:
    nb = RobotNode(
        "b", EP, "E2", CFG, 30.0, journal=Journal(saved), restarted=True, peers=("a", "b"),
        stored=w.stores["b"],
    )  # fmt: skip
    w.nodes["b"] = nb
    w.run("b", nb.start(30.0), 30.0)
    for t in (31.0, 32.0, 33.0, 34.0, 35.0):  # the old b's token is found by an election
        w.tick("a", t)
        w.tick("b", t)
    assert nb.joined and nb.core.at == "E4"
    done = [e for e in w.events("b", "arrived") if e.task_id == "k1"]
    assert done and done[0].reason == "finished while the agent was down"
    assert [t["task_id"] for t in w.persisted["b"]["tasks"]] == ["k2"]
    assert w.persisted["b"]["finished"] == ["k1"] and nb.status()["current"] == "k2"


def test_a_slow_planner_holds_the_grant_until_its_thinking_time_is_over() -> None:
    slow = RobotConfig(think=2.0)
    w = Wire(a="E1", b="E2")
    w.nodes["b"] = RobotNode("b", EP, "E2", slow, 0.0, peers=("a", "b"))
    w.start()
    w.run("b", w.nodes["b"].submit(b'{"goal": "E4"}', 1.0)[1], 1.0)
    assert "b" not in w.plans and w.nodes["b"].next_timer() <= 3.0
    w.tick("b", 2.9)
    assert "b" not in w.plans
    w.tick("b", 3.0)
    assert "b" in w.plans


def test_status_and_notes() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    st = w.nodes["a"].status()
    assert st["robot"] == "a" and st["joined"] and st["at"] == "E1" and st["epoch"] == 0
    assert set(st) >= {"phase", "queue", "current", "finished", "token", "regenerated"}
    assert all(isinstance(n.text, str) for n in (Note("x"),))


def test_a_task_accepted_before_joining_is_not_replayed_as_a_duplicate() -> None:
    w = Wire(a="E1", b="E2")
    w.nodes["b"] = RobotNode("b", EP, "E2", CFG, 0.0, journal=Journal(), peers=("a", "b"))
    w.run("b", w.nodes["b"].submit(b'{"goal": "E4", "task_id": "early"}', 0.0)[1], 0.0)
    w.start()  # b joins with the task in its journal and in its queue
    assert w.events("b", "rejected") == []
    assert [t["task_id"] for t in w.persisted["b"]["tasks"]] == ["early"]
    assert w.nodes["b"].status()["current"] == "early"


@pytest.mark.parametrize("mode", MODES)
def test_a_task_waiting_for_a_goal_goes_once_its_owner_leaves_it(mode: str) -> None:
    """``goal_moved`` is the node's business: the other robot's trajectory is the input.
    Speculative: a's one plan request is made ahead (n < 0), and its grant commits that
    plan without planning again; plan-on-grant: the grant's request is the one planned."""
    w = Wire(MODES[mode], a="E1", b="E2")
    w.start()
    b = w.nodes["b"]
    w.run("b", b.submit(Task(goal="E1", task_id="w1"), 1.0)[1], 1.0)
    (q,) = w.events("b", "queued")
    assert q.reason == "goal E1 is the destination of robot a" and "b" not in w.plans
    w.run("a", w.nodes["a"].submit(Task(goal="E3", task_id="m1"), 1.2)[1], 1.2)
    assert (w.plans["a"].n < 0) == (mode == "speculative")
    w.answer("a", 1.4)  # a commits a move away from E1: b hears of it, with no tick of its own
    assert "a" not in w.plans  # nothing more to plan: the grant took the plan made ahead
    assert (len(w.speculated) == 1) == (mode == "speculative")
    assert w.trajectories("a") and "b" in w.plans and w.plans["b"].goal == "E1"
    assert b.next_timer() is None or b.next_timer() > 1.4  # no poll left to wait for


def test_a_query_is_answered_after_its_stores_and_before_anything_else() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    b = w.nodes["b"]
    tok = next(n.token.token for n in w.nodes.values() if n.token.token is not None)
    gift = tok.model_copy(update={"holder": "b", "ballot": Ballot(n=5, robot="b", inc=b.token.inc)})
    acts = b.on_query(Handover(token=gift, sender="a", sent_at=2.0), 2.0)
    kinds = [type(a).__name__ for a in acts]
    assert kinds[-1] == "Reply" and set(kinds[:-1]) <= {"Store"}, kinds  # the answer alone
    rest = b.after_query(2.0)  # taking the token: after the answer has gone
    assert any(isinstance(x, tp.Broadcast) for x in rest) and b.token.is_holder
    assert b.after_query(2.0) == []  # once


def test_an_accepted_handover_is_logged_with_the_drivers_measure() -> None:
    from token_protocol.token_messages import HandoverAck

    w = Wire(a="E1", b="E2")
    w.start()
    a = w.nodes["a"]
    tok = next(n.token.token for n in w.nodes.values() if n.token.token is not None)
    offer = Handover(token=tok, sender="a", sent_at=3.0)
    ack = HandoverAck(robot="b", ballot=tok.ballot, seq=tok.seq, accepted=True)
    logs = [x.msg for x in a.on_reply("b", offer, ack, 3.0, 12.5) if isinstance(x, Publish)]
    assert [(g.kind, g.handover_ms, g.seq) for g in logs] == [("handover", 12.5, tok.seq)]
    no = ack.model_copy(update={"accepted": False, "reason": "stale-ballot"})
    assert not [x for x in a.on_reply("b", offer, no, 3.1, 1.0) if isinstance(x, Publish)]


def test_a_roster_change_that_changes_nothing_is_refused_as_an_event() -> None:
    """Issue 25: `cobra fleet add` of a member gets an explicit refusal at once (before:
    no answer, the CLI timed out after 10 s with a misleading message)."""
    from token_protocol.token_messages import RosterChange

    w = Wire(a="E1", b="E2")
    w.start()
    change = RosterChange(op="add", robot="b", change_id="c1", t=1.0)
    for r, n in w.nodes.items():
        w.run(r, n.on_broadcast(change, 1.0), 1.0)
    (ev,) = [e for r in "ab" for e in w.events(r, "roster")]
    assert ev.refused is True and ev.task_id == "c1"
    assert ev.reason == "add b refused: b is already a member"


def test_the_status_tells_the_newest_roster_and_where_phi_has_each_robot_end() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    rosters = [w.nodes[r].status()["roster"] for r in "ab"]
    for ros in rosters:  # what `cobra fleet add/remove` checks a change against
        assert ros["members"] == ["a", "b"] and set(ros["acceptors"]) == {"a", "b"}
    holder = next(r for r in "ab" if w.nodes[r].token.token is not None)
    ends = w.nodes[holder].status()["roster"]["ends"]
    assert ends["a"] == [0.0, 0.0] and ends["b"] == [10.0, 0.0]
    json.dumps(w.nodes["a"].status())  # the status query's answer is JSON


def _restart_b(w: Wire, now: float, saved: dict, **kw: Any) -> RobotNode:
    nb = RobotNode("b", EP, "E2", w.config, now, journal=Journal(saved), restarted=True,
                   peers=w.names, stored=w.stores["b"], **kw)  # fmt: skip
    w.nodes["b"] = nb
    return nb


def _departed_b(w: Wire) -> dict:
    """b departs from E2 to E4 (t 4.55..14.55) and journals it, in either planning mode:
    one plan request, answered at 1.5 (speculative, when b waits for the token: made
    ahead, and the grant takes it)."""
    w.nodes["b"] = RobotNode("b", EP, "E2", w.config, 0.0, journal=Journal(), peers=w.names)
    w.start()
    w.run("b", w.nodes["b"].submit(b'{"goal": "E4", "task_id": "k1"}', 1.0)[1], 1.0)
    w.answer("b", 1.5)
    for t in (2.0, 2.5):
        w.tick("b", t)
    assert w.trajectories("b")[-1].task_id == "k1"
    return w.persisted["b"]


def _pose(robot: str, t: float, x: float, y: float) -> Any:
    from fleet.messages import Progress

    return Progress(robot=robot, t=t, left=-1, stopped=True, knots=[(t, x, y)])


def test_a_body_halted_by_a_power_cut_is_joined_where_it_stands_and_said_so() -> None:
    w = Wire(a="E1", b="E2")
    saved = _departed_b(w)
    # the power goes at t=9.55, halfway: the body halts at (5, 5); the journal says E4
    nb = _restart_b(w, 30.0, saved, await_pose=True)
    w.run("b", nb.start(30.0), 30.0)
    assert not w.nodes["b"].joined  # no pose yet: it asks for nothing
    w.run("b", nb.on_progress(_pose("b", 30.0, 5.0, 5.0), 30.0), 30.0)
    for t in (31.0, 32.0, 33.0, 34.0, 35.0):
        w.tick("a", t)
        w.tick("b", t)
    assert nb.joined and w.events("b", "interlock")
    assert "from its trajectory" in (w.events("b", "interlock")[0].reason or "")
    joined = w.trajectories("b")[-1]
    assert joined.knots[0][1:] == (5.0, 5.0) and joined.knots[-1][1:] == (5.0, 5.0)
    assert nb.stranded  # (5, 5) is no endpoint: it takes no task
    answer, _ = nb.submit(b'{"goal": "E1", "task_id": "k3"}', 36.0)
    assert not answer["accepted"] and "interlock" in answer["reason"]
    assert not any(e.task_id == "k1" for e in w.events("b", "arrived"))  # not "finished"


def test_no_plan_leaves_while_the_body_is_not_where_its_trajectory_says() -> None:
    w = Wire(a="E1", b="E2")
    w.start()
    b = w.nodes["b"]
    w.run("b", b.on_progress(_pose("b", 0.5, 7.0, 0.0), 0.5), 0.5)  # pushed 3 m off E2
    w.plans.clear()
    w.run("b", b.submit(b'{"goal": "E4", "task_id": "t9"}', 1.0)[1], 1.0)
    assert "b" not in w.plans  # no plan asked for
    (ev,) = w.events("b", "interlock")
    assert "3.00 m" in (ev.reason or "")
    assert not [m for m in w.trajectories("b") if m.task_id == "t9"]
    w.run("b", b.on_progress(_pose("b", 20.0, 10.0, 0.0), 20.0), 20.0)  # back at E2
    for t in (21.0, 22.0, 23.0, 24.0, 25.0, 26.0):
        w.tick("a", t)
        w.tick("b", t)
    assert "b" in w.plans  # it plans again


@pytest.mark.parametrize("mode", MODES)
def test_an_amnesiac_robot_asks_for_nothing_until_its_acceptor_recovered(mode: str) -> None:
    # three acceptors: b needs both others to recover
    w = Wire(MODES[mode], a="E1", b="E2", c="E3")
    saved = _departed_b(w)
    w.mute.add("a")  # a's answers are lost: b cannot recover yet
    nb = _restart_b(w, 30.0, saved, amnesiac=True)
    w.run("b", nb.start(30.0), 30.0)
    for t in (30.5, 31.0, 31.5):
        w.tick("b", t)
    assert nb.token.amnesiac and not nb.joined
    asked = [m for r, m in w.published if r == "b" and getattr(m, "t", 0.0) >= 30.0]
    assert not [m for m in asked if isinstance(m, Event) and m.kind == "joined"]
    assert nb.token.own is None  # the journal in doubt is not where it stands
    w.mute.clear()
    for t in (32.0, 33.0, 34.0, 35.0, 36.0, 37.0, 38.0):
        for r in "abc":
            w.tick(r, t)
    assert not nb.token.amnesiac and nb.joined
    assert nb.core.at == "E4"  # learned from the chosen Φ


@pytest.mark.parametrize("mode", MODES)
def test_a_body_halted_before_its_departure_does_not_rejoin_on_that_departure(mode: str) -> None:
    w = Wire(MODES[mode], a="E1", b="E2", c="E3")
    saved = _departed_b(w)  # committed at 2.0, departs E2 at 4.55
    nb = _restart_b(w, 3.0, saved, await_pose=True)  # cut at 2.8, still at E2
    w.run("b", nb.start(3.0), 3.0)
    w.run("b", nb.on_progress(_pose("b", 3.0, 10.0, 0.0), 3.0), 3.0)
    for t in (3.2, 3.4, 3.6, 3.8, 4.0, 4.2, 4.4, 4.6, 5.0, 6.0, 7.0, 8.0):
        for r in "abc":
            w.tick(r, t)
    assert nb.joined and w.events("b", "interlock")  # its journal's move would not happen
    assert nb.core.at == "E2" and not nb.stranded
    w.answer("b", 8.5)  # the replayed task is planned again, from where the body stands
    for t in (9.0, 9.5, 10.0):
        for r in "abc":
            w.tick(r, t)
    again = w.trajectories("b")[-1]
    assert again.task_id == "k1" and again.knots[0][0] >= 7.0
    assert again.knots[0][1:] == (10.0, 0.0)


def test_a_speculative_plan_that_finds_none_is_not_asked_again_until_the_view_changes() -> None:
    """Asked again at once, the same view gave none again, for ever (a livelock the fault
    schedules found: thousands of plans at one instant); a commit heard changes the view."""
    w = Wire(MODES["speculative"], a="E1", b="E2", c="E3")
    w.start()
    w.run("c", w.nodes["c"].submit(Task(goal="E4", task_id="s1"), 1.0)[1], 1.0)
    assert w.nodes["c"].token.state is tp.State.USING  # c holds the token and plans
    b = w.nodes["b"]
    w.run("b", b.submit(Task(goal="E5", task_id="s2"), 1.1)[1], 1.1)
    p = w.plans.pop("b")
    assert p.n < 0 and b.token.state is tp.State.WAITING  # planned ahead while waiting
    w.run("b", b.on_plan(None, p.n, 1.2), 1.2)  # the planner found none
    assert "b" not in w.plans and b.spec is not None and b.spec.counts["asked"] == 1
    w.tick("b", 1.25)
    assert "b" not in w.plans
    w.answer("c", 1.3)  # c's plan: committed, and b hears of it
    for t in (1.4, 1.6, 1.8, 2.0):
        w.tick("c", t)
        w.tick("b", t)
    assert "b" in w.plans  # planned again: ahead (the view changed) or at its grant
