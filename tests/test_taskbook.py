"""The robot's task book without I/O: task records (:class:`fleet.messages.TaskState`) from
events, cancels and status as inputs of the node, and records that survive a restart
through the journal."""

from __future__ import annotations

import json

import pytest

from agents import taskbook as tasks
from agents.journal import Journal
from agents.robot import Persist, Publish, RobotConfig, RobotNode
from agents.taskbook import TaskBook, cancel_of
from fleet.messages import Event, TaskState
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
    assert b.get("t1").state == "accepted"  # the plan was void
    b.apply(ev("planned", 8.0, departure=11.0, arrival=16.0))
    b.apply(ev("departed", 11.0, departure=11.0, arrival=16.0))
    assert b.apply(ev("arrived", 16.2))
    r = b.get("t1")
    assert r.state == "arrived" and r.replans == 1
    assert r.times == {"accepted": 1.0, "queued": 1.5, "planned": 7.0, "departed": 11.0,
                          "arrived": 16.2}  # fmt: skip
    assert (r.departure, r.arrival) == (11.0, 16.2)
    assert not b.apply(ev("departed", 17.0))  # nothing after the end
    assert not b.apply(ev("joined", 0.0, tid=None))


def test_duplicates_reuse_and_unknown_tasks() -> None:
    b = TaskBook("r1")
    b.apply(ev("accepted", 1.0))
    assert not b.apply(ev("rejected", 2.0, reason="duplicate task id 't1'"))
    assert b.get("t1").state == "accepted"
    b.apply(ev("cancelled", 3.0))
    assert b.apply(ev("accepted", 4.0))  # the id used again: a new record
    assert b.get("t1").times == {"accepted": 4.0}
    assert b.apply(ev("rejected", 5.0, tid="t9", reason="goal 'X' is not an endpoint"))
    assert b.get("t9").state == "rejected"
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


def test_cancel_and_status_survive_a_restart() -> None:
    node = RobotNode("r1", EP, "E1", RobotConfig(), 0.0, journal=Journal())
    answer, acts = node.on_task_message(b'{"goal": "E2", "task_id": "t1"}', 1.0)
    assert answer == {"accepted": True, "task_id": "t1"}
    (saved,) = [a.data for a in acts if isinstance(a, Persist)]  # one write, with t1's record
    assert saved["states"]["t1"]["state"] == "accepted" and isinstance(acts[0], Persist)
    node.submit(b'{"goal": "E2", "task_id": "t2"}', 1.5)
    assert node.task_status("t1").state == "accepted"
    answer, acts = node.on_task_message(b'{"cancel": "t1"}', 2.0)
    assert answer == {"cancelled": True, "task_id": "t1"}
    assert [a.msg.kind for a in acts if isinstance(a, Publish)] == ["cancelled"]
    (saved,) = [a.data for a in acts if isinstance(a, Persist)]
    assert isinstance(acts[0], Persist)  # before the event: the cancel is on disk first
    assert [t["task_id"] for t in saved["tasks"]] == ["t2"]  # a cancelled task is not replayed
    assert node.cancel("t1", 2.5) == (
        {"cancelled": False, "task_id": "t1", "reason": "task t1 is cancelled already"}, [],
    )  # fmt: skip
    assert node.on_task_message(b'{"cancel": 5}', 2.6)[0]["reason"].startswith("bad cancel:")
    # the robot restarts from what was persisted: it still knows how t1 ended
    journal = Journal(json.loads(json.dumps(saved)))
    again = RobotNode("r1", EP, "E1", RobotConfig(), 9.0, journal=journal, restarted=True)
    r = again.task_status("t1")
    assert r.state == "cancelled" and r.times == {"accepted": 1.0, "cancelled": 2.0}
    assert again.task_status("nope") is None


def test_an_old_journal_without_states_still_reads() -> None:
    j = Journal({"tasks": [{"task_id": "a", "task": {"goal": "E2"}, "issued": 0.0}],
                 "finished": ["z"]})  # fmt: skip
    assert j.states == {} and [t["task_id"] for t in j.pending()] == ["a"]
    old = Journal({"tasks": [], "states": {"x": 5, "y": {"state": "arrived"}, "z": {}}})
    assert old.states == {"y": TaskState(task_id="y", state="arrived")}
    # a record as the dict-keeping book wrote it (with its restart count) reads as it was
    rec = {"task_id": "t1", "robot": "r1", "goal": "E2", "state": "queued", "t": 2.0,
           "times": {"accepted": 1.0, "queued": 2.0}, "reason": "goal E2 is the destination "
           "of robot r2", "deadline": None, "departure": None, "arrival": None, "replans": 0,
           "restarts": 1}  # fmt: skip
    read = Journal({"tasks": [], "states": {"t1": rec}})
    assert read.states["t1"].restarts == 1 and read.data()["states"]["t1"] == rec


def test_short_lived_states_are_written_with_the_next_write() -> None:
    node = RobotNode("r1", EP, "E1", RobotConfig(), 0.0, journal=Journal())
    node.submit(b'{"goal": "E2", "task_id": "t1"}', 1.0)
    planned = [Publish("events", ev("planned", 2.0, departure=3.0, arrival=9.0))]
    assert node._out(planned) == planned  # no write of its own
    assert node.task_status("t1").state == "planned"
    assert RobotNode("r1", EP, "E1", RobotConfig(), 0.0)._out(planned) == planned


def test_the_status_answer_is_the_models_json_with_the_old_field_names() -> None:
    b = TaskBook("r1")
    b.apply(ev("accepted", 44.4))
    b.apply(ev("queued", 44.5, reason="goal E2 is the destination of robot r3"))
    got = json.dumps(b.get("t1").model_dump())
    assert got == (
        '{"task_id": "t1", "robot": "r1", "goal": "E2", "state": "queued", "t": 44.5, '
        '"times": {"accepted": 44.4, "queued": 44.5}, "reason": "goal E2 is the destination '
        'of robot r3", "deadline": null, "departure": null, "arrival": null, "replans": 0}'
    )
    first = b.get("t1")
    b.apply(ev("cancelled", 45.0))
    assert first.state == "queued" and b.get("t1").state == "cancelled"  # answers stay as given
