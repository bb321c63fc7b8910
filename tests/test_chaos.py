"""The chaos run's bookkeeping of tasks (the run itself is a benchmark: docs/BENCHMARKS.md)."""

from __future__ import annotations

from deploy.chaos import Watch
from fleet.clock import SharedClock
from fleet.messages import Event


def test_a_task_refused_after_acceptance_is_answered_not_lost() -> None:
    w = Watch(SharedClock(0.0, 1.0))
    w.on_event(Event(robot="r9", kind="accepted", t=1.0, task_id="r9-t5", goal="E59"))
    w.on_event(Event(robot="r9", kind="accepted", t=1.0, task_id="r9-t6", goal="E30"))
    why = "goal E59 is the destination of robot r0"
    w.on_event(Event(robot="r9", kind="rejected", t=2.0, task_id="r9-t5", reason=why))
    w.on_event(Event(robot="r9", kind="arrived", t=9.0, task_id="r9-t6"))
    assert w.accepted - w.completed == set()  # nothing lost
    assert w.refused == {"r9/r9-t5": why}
    assert w.completed == {"r9/r9-t6"} and w.done_by == {"r9": 1}


def test_an_accepted_task_that_never_arrives_is_lost() -> None:
    w = Watch(SharedClock(0.0, 1.0))
    w.on_event(Event(robot="r1", kind="accepted", t=1.0, task_id="r1-t1", goal="E3"))
    w.on_event(Event(robot="r1", kind="rejected", t=2.0, task_id="other", reason="x"))
    assert w.accepted - w.completed == {"r1/r1-t1"} and w.refused == {}


def test_a_restarted_child_is_ready_only_once_its_new_incarnation_says_so(tmp_path) -> None:
    """A restarted child's log keeps its predecessor's lines: the old ready line must not
    count (chaos runs wait for the restarted agent before the next fault)."""
    import sys
    import time

    from deploy.local import Children

    kids = Children(tmp_path)
    say = "print('agent x: ready', flush=True)"
    kids.start("x", [sys.executable, "-c", say])
    kids.wait_ready("x", "agent x: ready", timeout=30)
    kids.procs["x"].wait()
    kids.start("x", [sys.executable, "-c", f"import time; time.sleep(1.0); {say}; time.sleep(30)"])
    try:
        t = time.monotonic()
        kids.wait_ready("x", "agent x: ready", timeout=30)
        assert time.monotonic() - t > 0.8
        assert (tmp_path / "x.log").read_text().count("agent x: ready") == 2
    finally:
        kids.stop_all()
