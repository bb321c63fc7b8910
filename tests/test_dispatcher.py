"""The dispatcher's bookkeeping, with a recording bus (no Zenoh)."""

from __future__ import annotations

import json

from deploy.dispatcher import Dispatcher
from fleet.clock import SharedClock
from fleet.keys import Keys
from fleet.messages import Event
from fleet.wire import to_json


class Bus:
    def __init__(self) -> None:
        self.puts: list[tuple[str, dict]] = []
        self.handler = None

    def subscribe_reliable(self, key, handler, on_miss=None) -> None:  # noqa: ANN001
        self.handler = handler

    def put(self, key: str, data: bytes) -> None:
        self.puts.append((key, json.loads(data)))


def make() -> tuple[Dispatcher, Bus]:
    bus = Bus()
    d = Dispatcher(bus, Keys("t"), SharedClock(0.0, 1.0), ["E0", "E1", "E2", "E3", "E4"],
                   {"a": "E0", "b": "E1"}, tasks=5)  # fmt: skip
    d.start()
    for r in ("a", "b"):
        d._on_event(
            d.keys.events(r), to_json(Event(robot=r, kind="joined", t=0.0, goal=d.starts[r]))
        )
    return d, bus


def ev(d: Dispatcher, robot: str, kind: str, tid: str, reason: str | None = None) -> None:
    e = Event(robot=robot, kind=kind, t=1.0, task_id=tid, reason=reason)  # type: ignore[arg-type]
    d._on_event(d.keys.events(e.robot), to_json(e))


def test_a_restarted_robot_with_accepted_tasks_gets_no_extra_task() -> None:
    d, bus = make()
    d.issue("a")
    ev(d, "a", "accepted", "a-t1")
    n = len(bus.puts)
    ev(d, "a", "joined", "")  # restarted: its journal still has a-t1
    assert len(bus.puts) == n
    ev(d, "a", "arrived", "a-t1")
    assert bus.puts[-1][1]["task_id"] == "a-t2"  # the next one on arrival
    ev(d, "a", "arrived", "a-t1")  # a repeated report issues nothing more
    assert bus.puts[-1][1]["task_id"] == "a-t2" and d.arrived == 1


def test_a_task_sent_while_the_robot_was_down_is_sent_again() -> None:
    d, bus = make()
    d.issue("b")  # b is down: nobody accepts it
    ev(d, "b", "joined", "")
    assert [p[1]["task_id"] for p in bus.puts] == ["b-t1", "b-t1"]
    ev(d, "b", "rejected", "b-t1", reason="duplicate task id 'b-t1'")  # it had it after all
    assert d.rejected == 0


def test_a_restarted_robot_without_tasks_gets_a_new_one() -> None:
    d, bus = make()
    ev(d, "a", "joined", "")
    assert [p[1]["task_id"] for p in bus.puts] == ["a-t1"]


def test_a_rejected_task_is_replaced_and_its_goal_freed() -> None:
    d, bus = make()
    d.issue("a")
    first = bus.puts[-1][1]
    ev(d, "a", "rejected", first["task_id"], reason="goal is the destination of robot b")
    again = bus.puts[-1][1]
    assert again["task_id"] == "a-t2" and d.remaining["a"] == 4  # still 5 tasks for a
    assert d.destination["a"] == again["goal"]
    # the rejected goal is not blocked for the others any more (unless it is a's new one)
    assert first["goal"] not in set(d.destination.values()) - {again["goal"]}


def test_a_queued_task_rejected_at_its_grant_is_replaced_too() -> None:
    d, bus = make()
    d.issue("a")
    tid = bus.puts[-1][1]["task_id"]
    ev(d, "a", "accepted", tid)
    ev(d, "a", "rejected", tid, reason="goal E3 is the destination of robot b")
    assert bus.puts[-1][1]["task_id"] == "a-t2" and d.remaining["a"] == 4


def test_where_a_robot_stands_is_not_given_away_before_it_departs() -> None:
    d, bus = make()  # a stands at E0, b at E1
    d.issue("a")
    ev(d, "a", "accepted", "a-t1")
    goal = bus.puts[-1][1]["goal"]
    d._on_event(
        d.keys.events("a"), to_json(Event(robot="a", kind="arrived", t=2.0, task_id="a-t1"))
    )
    second = bus.puts[-1][1]["goal"]  # a's next task, while a still stands at ``goal``
    assert goal in d.previous.values()
    d.issue("b")
    assert bus.puts[-1][1]["goal"] not in {goal, second}
    ev(d, "a", "departed", "a-t2")
    assert goal not in d.previous.values()


async def test_robots_that_joined_before_the_dispatcher_listened_are_found_by_status() -> None:
    import asyncio

    bus = Bus()
    d = Dispatcher(bus, Keys("t"), SharedClock(0.0, 1.0), ["E0", "E1", "E2", "E3", "E4"],
                   {"a": "E0", "b": "E1"}, tasks=5)  # fmt: skip
    d.start()  # no joined event arrives: both joined before it listened
    status = {"a": {"joined": True, "at": "E3"}, "b": {"joined": False}}

    async def get(key: str, payload: object, timeout: float) -> list[bytes]:
        robot = key.split("/")[-2]
        return [json.dumps(status[robot]).encode()]

    bus.get = get  # type: ignore[attr-defined]
    poll = asyncio.ensure_future(d.poll_joins(period=0.01))
    await asyncio.sleep(0.1)
    assert d.joined == {"a"} and d.destination["a"] == "E3" and not d.all_joined.is_set()
    status["b"] = {"joined": True, "at": "E4"}
    await asyncio.wait_for(d.all_joined.wait(), timeout=5)
    await asyncio.wait_for(poll, timeout=5)  # it stops by itself
    assert d.joined == {"a", "b"} and d.destination["b"] == "E4"


def test_an_unanswered_task_is_sent_again_until_the_robot_answers() -> None:
    d, bus = make()
    t = [100.0]
    d.wall = lambda: t[0]
    d.issue("a")  # put while the link was cut: nobody got it
    assert d.resend() == 0  # not yet due
    t[0] += d.resend_after
    assert d.resend() == 1 and bus.puts[-1][1]["task_id"] == "a-t1"
    t[0] += d.resend_after
    ev(d, "a", "rejected", "a-t1", reason="duplicate task id 'a-t1'")  # it had it after all
    assert d.resend() == 0 and "a-t1" in d.open["a"] and d.rejected == 0
    d.issue("b")
    ev(d, "b", "arrived", "b-t1")  # its "accepted" event was lost: the arrival still counts
    assert d.arrived == 1 and bus.puts[-1][1]["task_id"] == "b-t2"
    t[0] += d.resend_after
    assert d.resend() == 1 and bus.puts[-1][1]["task_id"] == "b-t2"  # b-t1 is done


def test_an_event_that_names_another_robot_than_its_key_is_dropped():
    bus = Bus()
    d = Dispatcher(bus, Keys("t"), SharedClock(0.0, 1.0), ["E0", "E1"], {"a": "E0"}, tasks=1)
    d.start()
    forged = to_json(Event(robot="a", kind="joined", t=0.0, goal="E0"))
    d._on_event(d.keys.events("b"), forged)  # b's key carrying a's event
    assert "a" not in d.joined
    d._on_event(d.keys.events("a"), forged)
    assert "a" in d.joined
