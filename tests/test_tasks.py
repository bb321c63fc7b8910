"""The task desk without I/O: task records from events, cancels, and records that survive
a restart through the journal."""

from __future__ import annotations

import json

import pytest

from agents import taskbook as tasks
from agents.journal import Journal
from agents.robot import Persist, Publish, RobotConfig, RobotNode
from agents.taskbook import TaskBook, TaskDesk, cancel_of
from fleet.messages import Event
from fleet.wire import WireError

EP = {"E1": (0.0, 0.0), "E2": (10.0, 0.0)}


def ev(kind: str, t: float, tid: str | None = "t1", **kw) -> Event:
    return Event(robot="r1", kind=kind, t=t, task_id=tid, goal="E2", **kw)


def test_a_task_goes_through_its_states_with_times() -> None:
    b = TaskBook("r1")
    assert b.apply(ev("accepted", 1.0))
    assert b.apply(ev("queued", 1.5, reason="goal E2 is the destination of robot r2"))
    assert b.apply(ev("planned", 7.0, departure=10.0, arrival=15.0))
    assert b.apply(ev("replanned", 7.5, reason="withdrawn: no live peer"))
    assert b.get("t1")["state"] == "accepted"  # the plan was void
    b.apply(ev("planned", 8.0, departure=11.0, arrival=16.0))
    b.apply(ev("departed", 11.0, departure=11.0, arrival=16.0))
    assert b.apply(ev("arrived", 16.2))
    r = b.get("t1")
    assert r["state"] == "arrived" and r["replans"] == 1
    assert r["times"] == {"accepted": 1.0, "queued": 1.5, "planned": 7.0, "departed": 11.0,
                          "arrived": 16.2}  # fmt: skip
    assert (r["departure"], r["arrival"]) == (11.0, 16.2)
    assert not b.apply(ev("departed", 17.0))  # nothing after the end
    assert not b.apply(ev("joined", 0.0, tid=None))


def test_duplicates_reuse_and_unknown_tasks() -> None:
    b = TaskBook("r1")
    b.apply(ev("accepted", 1.0))
    assert not b.apply(ev("rejected", 2.0, reason="duplicate task id 't1'"))
    assert b.get("t1")["state"] == "accepted"
    b.apply(ev("cancelled", 3.0))
    assert b.apply(ev("accepted", 4.0))  # the id used again: a new record
    assert b.get("t1")["times"] == {"accepted": 4.0}
    assert b.apply(ev("rejected", 5.0, tid="t9", reason="goal 'X' is not an endpoint"))
    assert b.get("t9")["state"] == "rejected"
    assert not b.apply(ev("planned", 5.0, tid="t8"))  # never accepted here
    assert b.get("t8") is None


def test_the_book_keeps_the_newest_records(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tasks, "KEEP", 3)
    b = TaskBook("r1")
    b.apply(ev("accepted", 0.0, tid="live"))
    for i in range(4):
        b.apply(ev("accepted", i, tid=f"d{i}"))
        b.apply(ev("arrived", i + 0.5, tid=f"d{i}"))
    assert set(b.records) == {"live", "d2", "d3"}  # finished ones go first


@pytest.mark.parametrize(
    ("data", "expected"),
    [(b'{"goal": "E1"}', None), (b'{"cancel": "t1"}', "t1"), (b"not json", None),
     (b'["cancel"]', None)],
)  # fmt: skip
def test_cancel_requests_are_told_from_tasks(data: bytes, expected: str | None) -> None:
    assert cancel_of(data) == expected


def test_a_malformed_cancel_is_one_line() -> None:
    with pytest.raises(WireError, match="cancel: Input should be a valid string"):
        cancel_of(b'{"cancel": 5}')
    with pytest.raises(WireError, match="extra: Extra inputs are not permitted"):
        cancel_of(b'{"cancel": "t1", "extra": 1}')


def run(desk: TaskDesk, actions: list) -> list:
    """The actions as the agent process carries them out."""
    return desk.observe(actions)


def test_cancel_and_status_survive_a_restart() -> None:
    node = RobotNode("r1", EP, "E1", RobotConfig(), 0.0, journal=Journal())
    desk = TaskDesk(node)
    answer, acts = node.submit(b'{"goal": "E2", "task_id": "t1"}', 1.0)
    assert answer == {"accepted": True, "task_id": "t1"}
    acts = run(desk, acts)
    (saved,) = [a.data for a in acts if isinstance(a, Persist)]  # one write, with t1's record
    assert saved["states"]["t1"]["state"] == "accepted" and isinstance(acts[0], Persist)
    run(desk, node.submit(b'{"goal": "E2", "task_id": "t2"}', 1.5)[1])
    assert desk.status("t1")["state"] == "accepted"
    answer, acts = desk.cancel("t1", 2.0)
    assert answer == {"cancelled": True, "task_id": "t1"}
    acts = run(desk, acts)
    assert [a.msg.kind for a in acts if isinstance(a, Publish)] == ["cancelled"]
    (saved,) = [a.data for a in acts if isinstance(a, Persist)]
    assert [t["task_id"] for t in saved["tasks"]] == ["t2"]  # a cancelled task is not replayed
    assert desk.cancel("t1", 2.5)[0] == {
        "cancelled": False, "task_id": "t1", "reason": "task t1 is cancelled already",
    }  # fmt: skip
    # the robot restarts from what was persisted: it still knows how t1 ended
    journal = Journal(json.loads(json.dumps(saved)))
    again = TaskDesk(RobotNode("r1", EP, "E1", RobotConfig(), 9.0, journal=journal, restarted=True))
    r = again.status("t1")
    assert r["state"] == "cancelled" and r["times"] == {"accepted": 1.0, "cancelled": 2.0}
    assert again.status("nope") is None


def test_an_old_journal_without_states_still_reads() -> None:
    j = Journal({"tasks": [{"task_id": "a", "task": {"goal": "E2"}, "issued": 0.0}],
                 "finished": ["z"]})  # fmt: skip
    assert j.states == {} and [t["task_id"] for t in j.pending()] == ["a"]
    assert Journal({"tasks": [], "states": {"x": 5, "y": {"state": "arrived"}}}).states == {
        "y": {"state": "arrived"}
    }


def test_short_lived_states_are_written_with_the_next_write() -> None:
    node = RobotNode("r1", EP, "E1", RobotConfig(), 0.0, journal=Journal())
    desk = TaskDesk(node)
    run(desk, node.submit(b'{"goal": "E2", "task_id": "t1"}', 1.0)[1])
    planned = [Publish("events", ev("planned", 2.0, departure=3.0, arrival=9.0))]
    assert run(desk, planned) == planned  # no write of its own
    assert desk.status("t1")["state"] == "planned"
    assert TaskDesk(RobotNode("r1", EP, "E1", RobotConfig(), 0.0)).observe(planned) == planned
