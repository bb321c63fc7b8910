"""The monitor's checks, fed by hand."""

from __future__ import annotations

from fleet.messages import Event, Poses, TokenLog, TrajectoryMsg
from simulator.monitor_core import MonitorCore


def core(**kw) -> MonitorCore:
    return MonitorCore(robots=2, longest_path_s=10.0, window=3.0, t0_of=lambda s, g: 4.0, **kw)


def traj(robot, knots, departure, t_commit=0.0):
    return TrajectoryMsg(
        robot=robot, t_commit=t_commit, departure=departure, radius=0.5, knots=knots
    )


def test_colliding_trajectories_are_reported_once():
    m = core()
    assert m.on_trajectory(traj("a", [(0, 0, 0), (10, 10, 0)], 0.0), 0.0) == []
    alerts = m.on_trajectory(traj("b", [(0, 10, 0), (10, 0, 0)], 0.0), 0.0)
    assert [a.kind for a in alerts] == ["collision"]
    assert alerts[0].robots == ["a", "b"] and 4.0 < alerts[0].t < 5.0
    again = m.on_trajectory(traj("b", [(1, 9, 0), (10, 0, 0)], 1.0), 0.5)
    assert [a.kind for a in again] == []  # same pair, not repeated
    assert m.report(20.0)["trajectory_collisions"] == 1


def test_separate_trajectories_and_history():
    m = core()
    m.on_trajectory(traj("a", [(0, 0, 0), (5, 5, 0)], 0.0), 0.0)
    # c passes where a *was* before its new plan started: a's executed motion counts
    m.on_trajectory(traj("a", [(5, 5, 0), (8, 5, 3)], 5.0, t_commit=4.0), 4.0)  # live
    alerts = m.on_trajectory(traj("b", [(0, 8, 9), (2, 8, 9), (4, 8, 7)], 2.0), 1.0)
    assert alerts == []
    hit = m.on_trajectory(traj("c", [(2, 2.5, 0), (3, 2.5, 0)], 2.0), 1.0)
    assert [a.kind for a in hit] == ["collision"] and hit[0].robots == ["a", "c"]


def test_window_violation():
    m = core()
    (a,) = m.on_trajectory(traj("a", [(0, 0, 0), (3, 0, 0), (5, 2, 0)], 3.0, 3.1), 3.2)
    assert a.kind == "window-violation" and "received at 3.200" in a.detail
    assert m.on_trajectory(traj("b", [(0, 9, 9), (3, 9, 9), (5, 9, 7)], 3.0, 2.8), 2.9) == []
    # recovered after an outage: judged by when it was committed
    assert m.on_trajectory(traj("c", [(0, 20, 9), (3, 20, 9), (5, 20, 7)], 3.0, 2.8), 9.0) == []
    (d,) = m.on_trajectory(traj("d", [(0, 30, 9), (3, 30, 9), (5, 30, 7)], 3.0, 3.5), 9.0)
    assert "committed at 3.500" in d.detail
    rep = m.report(10.0)
    assert rep["late_deliveries"] == 2 and rep["window_violations"] == 2
    (miss,) = m.on_missed("cobra/f/robots/a/events", 3, 10.0)
    assert miss.kind == "missed-samples" and m.report(10.0)["missed_samples"] == 3


def test_token_overlap_by_time_not_arrival_order():
    m = core()
    m.on_token_log(TokenLog(robot="a", kind="grant", t=1.0))
    # b's grant reaches the monitor before a's release, but a released first: fine
    assert m.on_token_log(TokenLog(robot="b", kind="grant", t=2.001)) == []
    assert m.on_token_log(TokenLog(robot="a", kind="release", t=2.0)) == []
    assert m.on_token_log(TokenLog(robot="b", kind="release", t=3.0)) == []
    # c really overlaps d
    m.on_token_log(TokenLog(robot="c", kind="grant", t=4.0))
    m.on_token_log(TokenLog(robot="d", kind="grant", t=4.5))
    (o,) = m.on_token_log(TokenLog(robot="c", kind="release", t=5.0))
    assert o.kind == "token-overlap" and set(o.robots) == {"c", "d"}


def test_a_lost_holder_and_the_regenerated_token_do_not_count_as_overlap():
    m = core()
    m.on_token_log(TokenLog(robot="a", kind="grant", t=1.0, epoch=0))
    # a is killed while holding; b is elected (epoch 1) and c uses it
    m.on_token_log(TokenLog(robot="b", kind="regenerated", t=2.0, epoch=1, origin="b"))
    m.on_token_log(TokenLog(robot="c", kind="grant", t=2.5, epoch=1, origin="b"))
    assert m.on_token_log(TokenLog(robot="c", kind="release", t=3.0, epoch=1, origin="b")) == []
    assert m.on_robot_gone("a", 3.5) == []  # its hold closes when liveliness loses it
    assert m.holds == {}
    # a concurrent election of the same epoch by another robot is another lineage
    m.on_token_log(TokenLog(robot="x", kind="grant", t=4.0, epoch=1, origin="x"))
    assert m.on_token_log(TokenLog(robot="x", kind="release", t=4.5, epoch=1, origin="x")) == []
    # but two holders of the same lineage still overlap, gone or not
    m.on_token_log(TokenLog(robot="d", kind="grant", t=4.0, epoch=1, origin="b"))
    m.on_token_log(TokenLog(robot="e", kind="grant", t=4.2, epoch=1, origin="b"))
    (o,) = m.on_robot_gone("d", 5.0)
    assert o.kind == "token-overlap" and "epoch 1" in o.detail
    assert m.report(6.0)["token_regenerations"] == 1


def test_deadlines_default_and_explicit():
    m = core()
    m.on_event(Event(robot="a", kind="accepted", t=0.0, task_id="t1", goal="E1"))
    m.on_event(Event(robot="b", kind="accepted", t=0.0, task_id="t2", goal="E2", deadline=5.0))
    assert m.tasks[("a", "t1")].deadline == 0.0 + 2 * (10.0 + 3.0)
    m.on_event(
        Event(
            robot="a",
            kind="planned",
            t=1.0,
            task_id="t1",
            start="E0",
            departure=4.0,
            token_wait=0.01,
            plan_ms=3.0,
        )
    )
    m.on_event(Event(robot="a", kind="arrived", t=9.0, task_id="t1"))
    (late,) = m.check_deadlines(6.0)
    assert late.kind == "missed-deadline" and late.robots == ["b"]
    rep = m.report(7.0)
    row = next(r for r in rep["tasks"] if r["task_id"] == "t1")
    assert row["travel_prolongation"] == 9.0 - 4.0 - 4.0
    assert row["total_prolongation"] == 9.0 - 0.0 - 4.0
    assert rep["missed_deadlines"] == 1 and rep["tasks_completed"] == 1


def test_pose_overlap():
    m = core()
    m.on_trajectory(traj("a", [(0, 0, 0)], 0.0), 0.0)
    m.on_trajectory(traj("b", [(0, 5, 0)], 0.0), 0.0)
    assert m.on_poses(Poses(t=1.0, poses={"a": (0.0, 0.0), "b": (1.2, 0.0)})) == []
    (p,) = m.on_poses(Poses(t=2.0, poses={"a": (0.0, 0.0), "b": (0.9, 0.0)}))
    assert p.kind == "pose-collision"


def test_handover_figures_after_every_robot_joined_are_reported_apart():
    m = core()  # two robots
    m.on_token_log(TokenLog(robot="a", kind="handover", t=1.0, handover_ms=40.0))
    m.on_event(Event(robot="a", kind="joined", t=1.5))
    m.on_token_log(TokenLog(robot="b", kind="handover", t=2.0, handover_ms=30.0))
    m.on_event(Event(robot="b", kind="joined", t=2.5))  # the fleet is complete from here
    m.on_token_log(TokenLog(robot="a", kind="handover", t=3.0, handover_ms=2.0))
    m.on_token_log(TokenLog(robot="b", kind="handover", t=4.0, handover_ms=4.0))
    m.on_event(Event(robot="b", kind="joined", t=5.0))  # a rejoin changes nothing
    rep = m.report(10.0)
    assert rep["handovers"] == 4 and rep["token_handover_p50_ms"] == 17.0
    assert rep["handovers_after_join"] == 2
    assert rep["token_handover_after_join_p50_ms"] == 3.0
    assert abs(rep["token_handover_after_join_p99_ms"] - 3.98) < 1e-9


def test_a_task_waiting_for_its_goal_gets_its_deadline_when_planned():
    m = core()
    ev = lambda kind, t, tid="w": Event(robot="a", kind=kind, t=t, task_id=tid, goal="E1")  # noqa: E731
    m.on_event(ev("accepted", 0.0))
    m.on_event(ev("queued", 0.0))
    late = m.default_deadline(0.0) + 100
    assert m.check_deadlines(late) == []  # it waits: no bound yet
    m.on_event(ev("planned", late))
    assert m.tasks[("a", "w")].deadline == m.default_deadline(late)
    assert m.check_deadlines(late + 1) == []
    m.on_event(ev("accepted", 0.0, "c"))
    m.on_event(ev("cancelled", 1.0, "c"))
    assert ("a", "c") not in m.tasks


def test_a_forged_message_is_alerted_once_per_key_and_name():
    c = core()
    (a,) = c.on_forged("cobra/d/robots/r1/trajectory", "r1", "r2", 1.0)
    assert a.kind == "forged-message" and a.robots == ["r1", "r2"]
    assert c.on_forged("cobra/d/robots/r1/trajectory", "r1", "r2", 2.0) == []
    assert len(c.on_forged("cobra/d/robots/r1/trajectory", "r1", "r3", 2.0)) == 1
    assert c.forged == 3


def test_two_live_processes_of_one_robot_are_alerted():
    c = core()
    assert c.on_incarnation("r2", "aa", True, 1.0) == []
    (a,) = c.on_incarnation("r2", "bb", True, 2.0)
    assert a.kind == "duplicate-robot" and a.robots == ["r2"] and "aa, bb" in a.detail
    assert c.on_incarnation("r2", "bb", False, 3.0) == []
    assert c.on_incarnation("r2", "cc", True, 4.0) != []  # aa is still there
    assert c.on_incarnation("r3", "dd", True, 4.0) == []


def _cut_off_then_replayed(m: MonitorCore, b_leaves: bool, liveliness: bool = True) -> list:
    """a parks at (0, 0), b at (5, 0); the monitor is cut off at t=1; meanwhile b leaves
    (or not) and a, planned after b's commit, drives through b's old spot at t≈10; after
    the heal at t=20 the trajectories are replayed, a's first."""
    out = m.on_trajectory(traj("a", [(0, 0, 0), (1, 0, 0)], 0.0), 0.0)
    out += m.on_trajectory(traj("b", [(0, 5, 0), (1, 5, 0)], 0.0), 0.0)
    if liveliness:
        m.on_robot_gone("a", 1.0)
        m.on_robot_gone("b", 1.0)
    b_to = (5, 10) if b_leaves else (5, 0)
    b1 = traj("b", [(3, 5, 0), (8, *b_to)], 3.0, t_commit=2.0)
    a1 = traj("a", [(5, 0, 0), (15, 10, 0)], 5.0, t_commit=4.0)
    if liveliness:
        m.on_robot_alive("a", 20.0)
        m.on_robot_alive("b", 20.0)
    out += m.on_trajectory(a1, 20.2)
    out += m.on_trajectory(b1, 20.3)
    return out


def test_replayed_trajectories_are_not_judged_against_stale_ones():
    m = core()
    assert _cut_off_then_replayed(m, b_leaves=True) == []  # a1 vs b parked: was a false alert
    assert m.flush(21.0) == []  # b still settling
    assert m.flush(30.0) == []
    assert m.report(30.0)["trajectory_collisions"] == 0


def test_replays_without_a_liveliness_loss_are_held_too():
    m = core()  # a cut shorter than the lease: only the late deliveries tell
    assert _cut_off_then_replayed(m, b_leaves=True, liveliness=False) == []
    assert m.flush(30.0) == [] and m.report(30.0)["trajectory_collisions"] == 0


def test_a_real_conflict_in_replayed_trajectories_is_still_reported():
    m = core()
    assert _cut_off_then_replayed(m, b_leaves=False) == []  # held, not dropped
    (hit,) = m.flush(30.0)
    assert hit.kind == "collision" and hit.robots == ["a", "b"] and 8.5 < hit.t < 10.0
    assert m.report(31.0)["trajectory_collisions"] == 1


def test_a_robot_gone_for_good_is_judged_by_what_is_known_of_it():
    m = core()
    m.on_trajectory(traj("b", [(0, 5, 0), (1, 5, 0)], 0.0), 0.0)
    m.on_robot_gone("b", 1.0)  # killed, never back
    assert m.on_trajectory(traj("a", [(2, 0, 0), (12, 10, 0)], 2.0, t_commit=2.0), 2.0) == []
    assert m.flush(10.0) == []  # it may still come back with news
    (hit,) = m.flush(1.0 + m.max_hold + 0.1)
    assert hit.robots == ["a", "b"]


def test_without_an_outage_conflicts_are_reported_at_once():
    m = core()
    m.on_robot_gone("c", 1.0)  # another robot's outage holds nothing between a and b
    m.on_trajectory(traj("a", [(0, 0, 0), (10, 10, 0)], 0.0), 0.0)
    (hit,) = m.on_trajectory(traj("b", [(0, 10, 0), (10, 0, 0)], 1.0), 0.5)
    assert hit.kind == "collision"


def test_an_interlock_is_an_alert():
    m = core()
    why = "body at (5.00, 5.00), 4.29 m from its trajectory: not moving it"
    (alert,) = m.on_event(Event(robot="a", kind="interlock", t=3.0, reason=why))
    assert alert.kind == "interlock" and alert.robots == ["a"] and alert.detail == why
