"""The agent's task journal survives a restart and an unreadable file."""

from __future__ import annotations

from agents.journal import Journal


def test_round_trip_and_order(tmp_path):
    j = Journal(tmp_path / "r1.json")
    j.add("a", {"goal": "E1", "task_id": "a"}, 1.0)
    j.add("b", {"goal": "E2", "task_id": "b"}, 2.0)
    j.done("a")
    again = Journal(tmp_path / "r1.json")
    assert [t["task_id"] for t in again.pending()] == ["b"]
    assert again.pending()[0]["task"] == {"goal": "E2", "task_id": "b"}
    again.done("missing")  # harmless
    again.done("b")
    assert Journal(tmp_path / "r1.json").pending() == []


def test_garbage_file_starts_empty(tmp_path):
    p = tmp_path / "r2.json"
    p.write_text("{not json")
    j = Journal(p)
    assert j.pending() == []
    j.add("x", {"goal": "E3"}, 0.0)
    assert [t["task_id"] for t in Journal(p).pending()] == ["x"]


def test_finished_ids_survive_a_restart_and_are_bounded(tmp_path):
    from agents.journal import KEEP_FINISHED

    p = tmp_path / "r3.json"
    j = Journal(p)
    for i in range(KEEP_FINISHED + 5):
        j.add(f"t{i}", {"goal": "E1"}, float(i))
        j.done(f"t{i}")
    j.add("bad", {"goal": "E9"}, 0.0)
    j.done("bad", finished=False)  # rejected: not finished
    again = Journal(p)
    assert again.finished[-1] == f"t{KEEP_FINISHED + 4}" and "bad" not in again.finished
    assert len(again.finished) == KEEP_FINISHED and again.pending() == []
