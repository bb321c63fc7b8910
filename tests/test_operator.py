"""The operator's client library (fleet/operator.py) over a fake bus: rows, task lists,
nearest idle robot, answers; no network."""

from __future__ import annotations

import asyncio
import fnmatch
import json
from collections.abc import Callable
from typing import Any

from fleet.keys import Keys
from fleet.messages import Task, TaskState
from fleet.operator import (
    fleet_command,
    fleet_list,
    nearest_idle,
    put_task,
    robot_command,
    task_list,
)

K = Keys("t")
ROSTER = {"version": [[3, "r1"], 7], "members": ["r1", "r2", "r10", "r3"],
          "acceptors": ["r1", "r2", "r3"], "ends": {"r3": [9.0, 9.0]}}  # fmt: skip


def status(robot: str, phase: str = "idle", **kw: Any) -> dict[str, Any]:
    return {"robot": robot, "joined": True, "phase": phase, "at": "E0", "queue": [],
            "current": None, "roster": ROSTER, "position": [0.0, 0.0], **kw}  # fmt: skip


class FakeBus:
    """Queryables by key pattern; puts recorded."""

    def __init__(self) -> None:
        self.served: list[tuple[str, Callable[[str, bytes | None], list[bytes]]]] = []
        self.puts: list[tuple[str, bytes]] = []

    def serve(self, pattern: str, fn: Callable[[str, bytes | None], list[bytes]]) -> None:
        self.served.append((pattern, fn))

    async def get(
        self, selector: str, payload: bytes | None, timeout: float, first: bool = False
    ) -> list[bytes]:
        out: list[bytes] = []
        for pat, fn in self.served:
            if fnmatch.fnmatch(selector, pat) or fnmatch.fnmatch(pat, selector):
                out += fn(selector, payload)
        return out[:1] if first else out

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key, payload))

    def subscribe(self, key: str, handler: Callable[[str, bytes], None]) -> None:
        pass


def fleet(*sts: dict[str, Any]) -> FakeBus:
    bus = FakeBus()
    for st in sts:
        bus.serve(K.status(st["robot"]), lambda s, p, st=st: [json.dumps(st).encode()])
    return bus


def test_fleet_list_has_every_member_silent_ones_too_in_natural_order() -> None:
    bus = fleet(status("r10", "moving", current="t1", late_s=3.0),
                status("r1", paused=True, holds=["robot"]), status("r2"))  # fmt: skip
    rows = asyncio.run(fleet_list(bus, K, 0.1))
    assert [r.robot for r in rows] == ["r1", "r2", "r3", "r10"]
    by = {r.robot: r for r in rows}
    assert by["r1"].state == "paused" and by["r1"].acceptor and by["r1"].ballot == [3, "r1"]
    assert by["r3"].state == "silent" and not by["r3"].answered and by["r3"].position == (9, 9)
    assert by["r10"].state == "delayed" and not by["r10"].acceptor and by["r10"].task == "t1"


def test_nearest_idle_skips_busy_paused_and_queued_robots() -> None:
    bus = fleet(status("r1", position=[1.0, 0.0], paused=True), status("r2", position=[5.0, 0.0]),
                status("r3", position=[2.0, 0.0], queue=["x"]),
                status("r10", "moving", position=[0.0, 0.0]))  # fmt: skip
    rows = asyncio.run(fleet_list(bus, K, 0.1))
    best = nearest_idle(rows, (0.0, 0.0))
    assert best is not None and best.robot == "r2"
    assert nearest_idle(rows, (0.0, 0.0), exclude=frozenset({"r2"})) is None


def test_put_task_to_any_goes_to_the_nearest_idle_robot() -> None:
    bus = fleet(status("r1", position=[9.0, 0.0]), status("r2", position=[1.0, 0.0]))
    got: list[tuple[str, dict[str, Any]]] = []

    def answer(sel: str, payload: bytes | None) -> list[bytes]:
        task = json.loads(payload or b"{}")
        got.append((sel, task))
        return [json.dumps({"accepted": True, "task_id": task["task_id"]}).encode()]

    bus.serve(K.task("*", "op"), answer)
    task = Task.model_validate({"goals": ["E1", "E2"], "dwell_s": 2})
    ans = asyncio.run(put_task(bus, K, None, task, "op", 0.1, {"E1": (0.0, 0.0), "E2": (5, 5)}))
    assert ans.accepted and ans.robot == "r2" and ans.task_id is not None
    assert got[0][0] == K.task("r2", "op") and got[0][1]["goals"] == ["E1", "E2"]
    none = asyncio.run(put_task(bus, K, None, task, "op", 0.1, {"E9": (0.0, 0.0)}))
    assert not none.accepted and "not an endpoint" in (none.reason or "")


def test_task_list_reads_lists_and_single_records_and_filters() -> None:
    bus = FakeBus()
    a = TaskState(task_id="a", robot="r1", state="arrived", times={"accepted": 1.0})
    b = TaskState(task_id="b", robot="r2", state="queued", times={"accepted": 0.5})
    bus.serve(K.all_task_lists, lambda s, p: [json.dumps([a.model_dump()]).encode(),
                                                b.model_dump_json().encode(), b"junk"])  # fmt: skip
    assert [t.task_id for t in asyncio.run(task_list(bus, K, timeout=0.1))] == ["b", "a"]
    assert [t.task_id for t in asyncio.run(task_list(bus, K, robot="r1", timeout=0.1))] == ["a"]
    assert asyncio.run(task_list(bus, K, state="queued", timeout=0.1))[0].robot == "r2"


def test_commands_report_answers_and_silent_members() -> None:
    bus = fleet(status("r1"), status("r2"))
    bus.serve(K.task("r1", "op"), lambda s, p: [json.dumps(
        {"robot": "r1", "ok": True, "paused": json.loads(p or b"{}")["command"] == "pause",
         "holds": ["fleet"]}).encode()])  # fmt: skip
    one = asyncio.run(robot_command(bus, K, "r1", "pause", "op", 0.1))
    assert one.ok and one.paused
    res = asyncio.run(fleet_command(bus, K, "stop", "op", 0.1))
    assert [a.robot for a in res.answers] == ["r1"] and res.silent == ["r2", "r3", "r10"]
    none = asyncio.run(robot_command(bus, K, "r9", "pause", "op", 0.1))
    assert not none.ok and "did not answer" in (none.reason or "")


def test_one_task_model_for_one_goal_or_several_stops() -> None:
    import pytest
    from pydantic import ValidationError

    old = Task.model_validate({"goal": "E17"})
    assert old.stops == ["E17"] and old.dwell(0) == 0.0 and old.goals is None
    many = Task.model_validate({"goals": ["E5", "E17"], "dwell_s": [5, 0], "wait_timeout_s": 9})
    assert many.goal == "E17" and many.stops == ["E5", "E17"] and many.dwell(0) == 5.0
    assert Task.model_validate(many.model_dump()) == many  # its dump reads back
    for bad in (
        {"goals": ["E5", "E17"], "goal": "E5"},
        {"goals": []},
        {"goal": "E1", "task_id": "x/y*z"},
        {"goals": ["E1"], "dwell_s": [1, 2]},
        {"goal": "E1", "dwell_s": -1},
        {"goal": "E1", "wait_timeout_s": 0},
    ):
        with pytest.raises(ValidationError):
            Task.model_validate(bad)


def test_journals_keep_holds_and_stops_and_old_ones_still_load() -> None:
    from agents.journal import Journal

    old = Journal({"tasks": [{"task_id": "a", "task": {"goal": "E1"}, "issued": 1.0}],
                   "finished": ["z"]})  # fmt: skip
    assert old.holds == [] and not old.body_held and old.pending()[0]["task_id"] == "a"
    j = Journal()
    j.add("m", {"goals": ["E1", "E2"], "task_id": "m"}, 0.0)
    j.reach("m", 1)
    j.holds, j.body_held = ["fleet"], True
    back = Journal(j.data())
    assert back.holds == ["fleet"] and back.body_held and back.pending()[0]["stop"] == 1
    assert "holds" not in Journal().data()  # unpaused journals are as before
