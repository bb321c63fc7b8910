"""ORCA baseline (RVO2 via pyrvo)."""

from __future__ import annotations

from planner.environment import Environment, RobotSpec, make_roadmap
from simulator.orca import OrcaConfig, run_orca


def open_room() -> Environment:
    pts = [(float(x), float(y)) for y in range(0, 7) for x in range(0, 11)]
    idx = {p: i for i, p in enumerate(pts)}
    edges = []
    for (x, y), i in idx.items():
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            j = idx.get((x + dx, y + dy))
            if j is not None:
                edges.append((i, j))
    rm = make_roadmap(pts, edges)
    return Environment(
        name="room",
        boundary=[(-1, -1), (11, -1), (11, 7), (-1, 7)],
        obstacles=[],
        roadmap=rm,
        endpoints={"W": idx[(0.0, 3.0)], "E": idx[(10.0, 3.0)], "N": idx[(5.0, 6.0)]},
        robot=RobotSpec(radius=0.4, vmax=1.0),
    )


def test_two_robot_swap_reaches_both_goals():
    env = open_room()
    cfg = OrcaConfig(
        robots=2,
        seed=1,
        first_task_max_delay=0.0,
        starts=["W", "E"],
        script={"r0": ["E"], "r1": ["W"]},
    )
    res = run_orca(env, cfg)
    assert res.success
    assert {t["goal"] for t in res.tasks} == {"E", "W"}
    for t in res.tasks:
        assert t["arrival"] is not None
        # they had to swerve around each other, but not by much
        assert 0.0 < t["travel_prolongation"] < 5.0
    assert res.near_collisions == 0


def test_unfinished_run_fails():
    env = open_room()
    cfg = OrcaConfig(
        robots=2,
        seed=1,
        first_task_max_delay=0.0,
        starts=["W", "E"],
        script={"r0": ["E"], "r1": ["W"]},
        max_time=3.0,
    )
    res = run_orca(env, cfg)
    assert not res.success
