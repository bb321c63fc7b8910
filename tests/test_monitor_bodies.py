"""The monitor's judge of executed motion: a hole in a body's reported motion is a hole,
never a straight line (:mod:`simulator.monitor_bodies`)."""

from __future__ import annotations

from fleet.messages import Progress
from simulator.monitor_bodies import BodyJudge
from simulator.monitor_core import MonitorCore


def parked(t0: float, t1: float, x: float, y: float) -> list[tuple[float, float, float]]:
    return [(t0, x, y), (t1, x, y)]


def test_a_gap_is_not_bridged_with_a_straight_line() -> None:
    # a went round b while its progress was lost (2-6 s): the straight line from (0, 0)
    # at 2 s to (4, 4) at 6 s runs through b, parked at (2, 2)
    j = BodyJudge(min_span=0.0)
    for t in range(0, 8, 2):
        j.add("b", parked(t, t + 2, 2.0, 2.0), 0.4)
    j.add("a", parked(0, 2, 0.0, 0.0), 0.4)
    j.add("a", parked(6, 8, 4.0, 4.0), 0.4)  # the messages of 2-6 s never came
    assert j.check() == []
    assert j.unknown == [("a", 2.0, 6.0)]
    assert j.checked == 8.0


def test_contacts_before_and_after_a_gap_are_still_found() -> None:
    j = BodyJudge(min_span=0.0)
    j.add("b", parked(0, 10, 4.0, 4.0), 0.4)
    j.add("a", parked(0, 2, 0.0, 0.0), 0.4)
    j.add("a", [(6.0, 0.0, 4.0), (7.0, 4.0, 4.0), (10.0, 4.0, 4.0)], 0.4)  # hits b at ~7 s
    ((a, b, t, _),) = j.check()
    assert (a, b) == ("a", "b") and 6.5 < t < 7.0
    assert j.unknown == [("a", 2.0, 6.0)]


def test_contiguous_messages_are_no_gap() -> None:
    j = BodyJudge(min_span=0.0)
    j.add("a", [(0.0, 0.0, 0.0), (1.0, 1.0, 0.0)], 0.4)
    j.add("a", [(1.0, 1.0, 0.0), (2.0, 2.0, 0.0)], 0.4)  # starts where the last ended
    j.add("b", parked(0, 2, 1.0, 3.0), 0.4)
    assert j.check() == [] and j.unknown == []


def test_the_monitor_says_which_motion_it_could_not_judge() -> None:
    m = MonitorCore(robots=2, longest_path_s=10.0, window=3.0)
    m.radius = {"a": 0.4, "b": 0.4}
    m.bodies.min_span = 0.0

    def progress(robot: str, knots: list[tuple[float, float, float]]) -> list:
        return m.on_progress(Progress(robot=robot, t=knots[-1][0], left=-1, knots=knots))

    progress("b", parked(0, 8, 2.0, 2.0))
    progress("a", parked(0, 2, 0.0, 0.0))
    out = progress("a", parked(6, 8, 4.0, 4.0))
    assert [x.kind for x in out] == ["body-unknown"] and out[0].robots == ["a"]
    rep = m.report(9.0)
    assert rep["body_collisions"] == 0 and rep["body_unknown_s"] == 4.0


def test_bodies_are_judged_without_the_planning_margin() -> None:
    """With ``--margin`` the published radius includes the margin (0.5 + 0.1 here): plans
    must keep it, but two bodies 1.1 m apart (inside the margins, 2r clear) touch nothing."""

    def run(margin: float) -> dict:
        m = MonitorCore(robots=2, longest_path_s=10.0, window=3.0, margin=margin)
        m.radius = {"a": 0.6, "b": 0.6}
        m.bodies.min_span = 0.0
        for robot, x in (("a", 0.0), ("b", 1.1)):
            m.on_progress(Progress(robot=robot, t=2.0, left=-1, knots=parked(0, 2, x, 0.0)))
        return m.report(3.0)

    assert run(0.1)["body_collisions"] == 0
    assert run(0.0)["body_collisions"] == 1  # the same, judged with the margin: reported
