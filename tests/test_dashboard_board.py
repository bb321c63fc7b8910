"""The operator console without a browser: the board from payloads, the actions' checks
and answers over a stand-in bus, identities, and the HTTP guard on actions."""

from __future__ import annotations

import asyncio
import json
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fleet.keys import Keys
from planner.builtin import builtin
from viz.board import Board
from viz.console import READ_ONLY, Console
from viz.console_page import install
from viz.live import LiveView

K = Keys("demo")


def ev(robot: str, kind: str, t: float, **more: Any) -> bytes:
    return json.dumps({"robot": robot, "kind": kind, "t": t, **more}).encode()


def status(robot: str, **more: Any) -> bytes:
    base = {"robot": robot, "joined": True, "phase": "idle", "at": "E0", "queue": [],
            "current": None, "paused": False, "holds": [], "position": [0.0, 0.0],
            "roster": {"version": [[1, "r0"], 3], "members": ["r0", "r1", "r2"],
                       "acceptors": ["r0", "r1"], "ends": {}}}  # fmt: skip
    return json.dumps(base | more).encode()


def test_board_follows_task_events_and_keeps_history() -> None:
    b = Board()
    b.on_event(K.events("r1"), ev("r1", "accepted", 1.0, task_id="a", goal="E5"), 10.0)
    b.on_event(K.events("r1"), ev("r1", "planned", 1.5, task_id="a", departure=2.0), 10.1)
    b.on_event(K.events("r1"), ev("r1", "replanned", 1.7, task_id="a"), 10.2)  # plan void
    b.on_event(K.events("r1"), ev("r1", "planned", 2.0, task_id="a"), 10.3)
    b.on_event(K.events("r1"), ev("r1", "departed", 2.5, task_id="a"), 10.4)
    # a second submission with the same id is refused: the live task is not touched
    b.on_event(K.events("r1"), ev("r1", "rejected", 2.6, task_id="a",
                                  reason="duplicate task id a"), 10.5)  # fmt: skip
    queue, history = b.task_lists()
    assert [(t["task_id"], t["state"]) for t in queue] == [("a", "departed")] and not history
    assert queue[0]["times"] == {"accepted": 1.0, "planned": 1.5, "departed": 2.5}
    b.on_event(K.events("r1"), ev("r1", "arrived", 9.0, task_id="a"), 11.0)
    b.on_event(K.events("r1"), ev("r1", "departed", 9.5, task_id="a"), 11.1)  # late, ignored
    b.on_event(K.events("r2"), ev("r2", "accepted", 3.0, task_id="m", goals=["E1", "E3"]), 11)
    b.on_event(K.events("r2"), ev("r2", "reached", 6.0, task_id="m", stop=0, stops=2), 11.2)
    queue, history = b.task_lists()
    assert [(t["task_id"], t["state"], t["t"]) for t in history] == [("a", "arrived", 9.0)]
    assert queue[0]["goal"] == "E1 → E3" and queue[0]["times"]["reached 0"] == 6.0
    assert b.fleet_t == 9.5 and b.bad == 0
    # the robot's own records (robots/<id>/tasks): an older one changes nothing, a newer
    # one (a task the events never showed, or that ended since) is taken
    rec = {"task_id": "a", "robot": "r1", "goal": "E5", "state": "departed", "t": 2.5,
           "times": {"accepted": 1.0}}  # fmt: skip
    b.on_task_record(rec)
    assert b.tasks["a"]["state"] == "arrived"
    b.on_task_record(rec | {"task_id": "old", "state": "cancelled", "t": 0.5,
                            "reason": "cancelled by alice"})  # fmt: skip
    b.on_task_record({"task_id": "x", "robot": "r1", "state": "flying", "t": 1.0})
    queue, history = b.task_lists()
    assert [(t["task_id"], t["state"]) for t in history] == [("a", "arrived"),
                                                              ("old", "cancelled")]  # fmt: skip
    assert history[1]["reason"] == "cancelled by alice" and b.bad == 1


def test_board_drops_what_names_another_robot_and_reads_wildcard_status_answers() -> None:
    b = Board()
    b.on_event(K.events("r1"), ev("r2", "accepted", 1.0, task_id="x"), 1.0)  # forged
    b.on_event(K.events("r1"), b"\xff not json", 1.0)
    b.on_status(K.status("r1"), status("r2"), 1.0)  # names another robot
    assert b.bad == 3 and not b.tasks and not b.status
    b.on_status(K.status("*"), status("r1"), 2.0)  # an answer to a query on robots/*/status
    b.on_status(K.status("r0"), status("r0", current="t9", phase="moving"), 2.0)
    assert set(b.status) == {"r0", "r1"}
    assert b.roster() == {"members": ["r0", "r1", "r2"], "acceptors": ["r0", "r1"]}
    rows = {r["id"]: r for r in b.robots(5.0, {"r1": (3.0, 4.0)}, {"r0": "stop"})}
    assert rows["r1"]["x"] == 3.0 and rows["r1"]["heard_s"] == 3.0 and not rows["r1"]["stale"]
    assert rows["r0"]["task"] == "t9" and rows["r0"]["late"] == "stop"
    assert rows["r2"]["state"] == "silent" and rows["r2"]["heard_s"] is None  # never answered
    assert b.idle_robots() == ["r1"]


class FakeBus:
    """Answers task-key queries like a robot would; records what was sent."""

    def __init__(self, answers: dict[str, dict[str, Any]]) -> None:
        self.answers = answers
        self.sent: list[tuple[str, dict[str, Any]]] = []

    async def get(self, selector: str, payload: bytes | None, timeout: float,
                  first: bool = False) -> list[bytes]:  # fmt: skip
        req = json.loads(payload) if payload else {}
        self.sent.append((selector, req))
        robot = selector.split("/")[3]
        ans = self.answers.get(robot)
        return [json.dumps(ans).encode()] if ans is not None else []

    def put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, {}))

    def subscribe(self, key: str, handler: Any) -> None:
        pass


@pytest.fixture
def loop() -> Iterator[asyncio.AbstractEventLoop]:
    lp = asyncio.new_event_loop()
    t = threading.Thread(target=lp.run_forever, daemon=True)
    t.start()
    yield lp
    lp.call_soon_threadsafe(lp.stop)
    t.join(5)
    lp.close()


def console(loop: asyncio.AbstractEventLoop, bus: FakeBus, **kw: Any) -> Console:
    c = Console(K, ["tcp/127.0.0.1:1"], builtin("warehouse"), **kw)
    c.loop = loop
    c.buses[c.operator if c.certs is None else "alice"] = bus  # type: ignore[assignment]
    return c


def test_actions_answer_in_one_line_and_send_nothing_on_bad_input(loop) -> None:
    bus = FakeBus({"r1": {"accepted": True, "task_id": "r1-x"},
                   "r2": {"accepted": False, "reason": "goal E5 is r9's destination"}})  # fmt: skip
    c = console(loop, bus)
    for st in (status("r1", position=[10.0, 3.0]), status("r2", position=[30.0, 3.0])):
        c.board.on_status(K.status("*"), st, 1.0)

    def act(**req: Any) -> tuple[int, dict[str, Any]]:
        return c.handle(req)

    code, a = act(op="task", robot="r1", goals="E5 E17")
    assert (code, a["ok"], a["text"]) == (200, True, "r1 accepted task r1-x to E5 → E17")
    key, task = bus.sent[-1]
    assert key == K.task("r1", "operator") and task["goals"] == ["E5", "E17"]
    assert task["goal"] == "E17"
    code, a = act(op="task", robot="r2", goals=["E5"])
    assert a == {"ok": False, "as": "operator",
                 "text": "r2 rejected the task to E5: goal E5 is r9's destination"}  # fmt: skip
    # any idle robot: the nearest to the first goal (E0 is at x 10.8)
    assert act(op="task", robot="any", goals=["E0"])[1]["text"].startswith("r1 accepted")
    n = len(bus.sent)
    warehouse = "is not an endpoint of warehouse"
    bad = [
        ({"op": "task", "robot": "r1", "goals": "E999"}, f"goal 'E999' {warehouse}"),
        ({"op": "task", "robot": "r 1", "goals": "E5"},
         "robot name 'r 1' must be 1-64 letters, digits, '-' or '_'"),
        ({"op": "task", "robot": "r1", "goals": ""},
         "goals: give at least one endpoint (type it, or click one on the map)"),
        ({"op": "task", "robot": "r1", "goals": "E5", "if_busy": "x"},
         "if_busy must be 'wait' or 'reject'"),
        ({"op": "cancel", "task_id": "a/b"}, "task_id: give the id of a task"),
        ({"op": "add", "robot": "r7"}, "add: say at which endpoint the robot stands"),
        ({"op": "add", "robot": "r1", "at": "E9"},
         "add r1: r1 is already a member of the fleet (3 members); nothing sent"),
        ({"op": "remove", "robot": "r7"},
         "remove r7: r7 is not a member of the fleet (members: r0, r1, r2); nothing sent"),
    ]  # fmt: skip
    for req, text in bad:
        code, a = c.handle(req)
        assert (code, a["ok"], a["text"]) == (200, False, text), req
    assert len(bus.sent) == n  # none of them was sent
    assert c.handle({"op": "explode"})[0] == 400
    assert c.handle(["not", "a", "dict"])[0] == 400
    # a robot that does not answer: said so, in one line
    silent = "r5 did not pause: r5 did not answer within 3 s"
    assert act(op="pause", robot="r5")[1]["text"] == silent
    assert c.snapshot()["log"][0]["text"].startswith("r5 did not pause")


def test_secure_console_is_read_only_until_an_operator_with_a_certificate_is_named(loop):
    bus = FakeBus({"r1": {"accepted": True, "task_id": "r1-x"}})
    c = console(loop, bus, certs=Path("/nonexistent"), operators=["alice"])
    task = {"op": "task", "robot": "r1", "goals": ["E5"]}
    for who in ({}, {"as": ""}, {"as": "viewer"}, {"as": "monitor"}):
        assert c.handle(task | who) == (403, {"ok": False, "text": READ_ONLY})
    code, a = c.handle(task | {"as": "mallory"})
    assert (
        code == 403
        and a["text"] == "'mallory' is not an operator with a certificate here (operators: alice)"
    )
    assert bus.sent == []
    code, a = c.handle(task | {"as": "alice"})
    assert (code, a["ok"]) == (200, True) and bus.sent[0][0] == K.task("r1", "alice")
    assert c.snapshot()["mode"] == {"secure": True, "operator": None, "operators": ["alice"]}


def post(url: str, body: bytes, headers: dict[str, str]) -> tuple[int, dict[str, Any]]:
    req = urllib.request.Request(url, body, headers, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_http_actions_need_json_from_the_page_itself(loop) -> None:
    view = LiveView(builtin("warehouse"))
    c = console(loop, FakeBus({}))
    install(view, c)
    url = view.start(0)
    try:
        act = url + "api/action"
        js = {"Content-Type": "application/json"}
        body = json.dumps({"op": "task", "robot": "r1", "goals": "E999"}).encode()
        code, a = post(act, body, js)
        assert (code, a["ok"], a["text"]) == (
            200,
            False,
            "goal 'E999' is not an endpoint of warehouse",
        )
        assert post(act, body, js | {"Origin": "http://evil.example"})[0] == 403
        assert post(act, body, {"Content-Type": "text/plain"})[0] == 415
        assert post(act, b"{not json", js)[0] == 400
        assert post(url + "api/other", body, js)[0] == 404
        with urllib.request.urlopen(url + "board.json", timeout=5) as r:
            board = json.loads(r.read())
        assert board["mode"]["secure"] is False and "E17" in board["endpoints"]
        with urllib.request.urlopen(url, timeout=5) as r:
            page = r.read().decode()
        assert 'id="task-submit"' in page and "FleetView" in page
    finally:
        view.stop()


def test_a_read_only_view_does_not_act() -> None:
    view = LiveView(builtin("warehouse"))  # cobra view --read-only: no console installed
    url = view.start(0)
    try:
        body = json.dumps({"op": "task", "robot": "r1", "goals": "E5"}).encode()
        code, a = post(url + "api/action", body, {"Content-Type": "application/json"})
        assert (code, a) == (404, {"ok": False, "text": "this view does not act"})
        with urllib.request.urlopen(url, timeout=5) as r:
            assert b"task-submit" not in r.read()
    finally:
        view.stop()
