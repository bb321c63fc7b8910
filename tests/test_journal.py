"""The robot's task journal: pure state, persisted atomically, survives garbage."""

from __future__ import annotations

import json

from agents.journal import KEEP_FINISHED, Journal, read_journal, write_journal
from agents.slots import SlotFile


def test_round_trip_and_order(tmp_path):
    p = tmp_path / "r1.json"
    assert read_journal(p) is None
    j = Journal()
    j.add("a", {"goal": "E1", "task_id": "a"}, 1.0)
    j.add("b", {"goal": "E2", "task_id": "b"}, 2.0)
    assert j.done("a")
    write_journal(p, j.data())
    again = read_journal(p)
    assert again is not None
    assert [t["task_id"] for t in again.pending()] == ["b"]
    assert again.pending()[0]["task"] == {"goal": "E2", "task_id": "b"}
    assert not again.done("missing")  # harmless
    assert again.done("b")
    write_journal(p, again.data())
    assert read_journal(p).pending() == []


def test_garbage_file_starts_empty(tmp_path):
    p = tmp_path / "r2.json"
    p.write_text("{not json")
    j = read_journal(p)
    assert j is not None and j.pending() == []
    p.write_text('{"tasks": 5}')
    assert read_journal(p).pending() == []


def test_finished_ids_are_bounded_and_rejections_are_not_finished(tmp_path):
    j = Journal()
    for i in range(KEEP_FINISHED + 5):
        j.add(f"t{i}", {"goal": "E1"}, float(i))
        j.done(f"t{i}")
    j.add("bad", {"goal": "E9"}, 0.0)
    j.done("bad", finished=False)  # rejected: not finished
    p = tmp_path / "r3.json"
    write_journal(p, j.data())
    again = read_journal(p)
    assert again.finished[-1] == f"t{KEEP_FINISHED + 4}" and "bad" not in again.finished
    assert len(again.finished) == KEEP_FINISHED and again.pending() == []


def test_slots_win_over_a_legacy_file_and_a_torn_write_keeps_the_previous(tmp_path):
    p = tmp_path / "r4.json"
    old = Journal()
    old.add("legacy", {"goal": "E1", "task_id": "legacy"}, 0.0)
    p.write_text(json.dumps(old.data()))  # a journal written before the slots
    assert [t["task_id"] for t in read_journal(p).pending()] == ["legacy"]
    store = SlotFile(p)
    j = read_journal(store)
    j.add("a", {"goal": "E2", "task_id": "a"}, 1.0)
    write_journal(store, j.data())  # slot 0
    j.add("b", {"goal": "E3", "task_id": "b"}, 2.0)
    write_journal(store, j.data())  # slot 1
    assert [t["task_id"] for t in read_journal(p).pending()] == ["legacy", "a", "b"]
    slot1 = tmp_path / "r4.json.1"
    slot1.write_bytes(slot1.read_bytes()[:30])  # killed in the middle of the second write
    assert [t["task_id"] for t in read_journal(p).pending()] == ["legacy", "a"]
