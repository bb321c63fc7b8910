"""ORCA baseline (RVO2 via pyrvo)."""

from __future__ import annotations

from typing import Any

import numpy as np

from evaluation.orca import OrcaConfig, run_orca
from planner.environment import Environment, RobotSpec, make_roadmap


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


def corridor_room() -> Environment:
    """open_room with a dock C in the middle of the W–E line and a far corner dock F."""
    env = open_room()
    idx = {tuple(p): i for i, p in enumerate(env.roadmap.pos.tolist())}
    env.endpoints.update({"C": idx[(5.0, 3.0)], "F": idx[(10.0, 0.0)]})
    return env


def test_finished_robot_returns_to_its_dock_after_being_pushed():
    env = corridor_room()
    # r0 parks on C (its last task); r1 drives W -> E straight through it, then away to F
    cfg = OrcaConfig(
        robots=2,
        seed=1,
        first_task_max_delay=0.0,
        starts=["N", "W"],
        script={"r0": ["C"], "r1": ["E", "F"]},
    )
    c = np.asarray(env.endpoint_position("C"))
    seen: list[tuple[float, float]] = []  # (t, r0's distance from C)

    def watch(t: float, pos: dict[str, tuple[float, float]]) -> None:
        seen.append((t, float(np.hypot(*(np.asarray(pos["r0"]) - c)))))

    res = run_orca(env, cfg, observer=watch)
    assert res.success
    r0 = next(t for t in res.tasks if t["robot"] == "r0")
    parked = [d for t, d in seen if t > float(r0["arrival"])]
    assert max(parked) > 0.2  # it was pushed off its dock while parked
    assert parked[-1] < 0.06  # and slid back onto it before the run ended


def test_task_destinations_exclude_start_docks(reference):
    from planner.envjson import load_environment
    from planner.icaps import find_instance, load_instances, start_endpoints
    from simulator.taskstream import ThesisTasks, docks_without_starts

    env = load_environment(str(reference / "envs" / "warehouse-r25.xml"))
    inst = find_instance(load_instances(str(reference / "instances" / "warehouse-r25.json")), 30, 1)
    starts = start_endpoints(env, inst)
    docks = docks_without_starts(env, starts)
    assert len(docks) == 130 - 30  # as many as the original instance file lists
    tasks = ThesisTasks(env, 30, 1, tasks_per_robot=4, starts=starts, destinations=docks)
    goals = []
    for _ in range(4):
        for rob in tasks.robots:
            task = tasks.issue(rob, 0.0)
            assert task is not None
            goals.append(task.goal)
    assert not set(goals) & set(starts)
    # without the rule some goal lands on a start dock: the rule is what keeps them out
    free = ThesisTasks(env, 30, 1, tasks_per_robot=4, starts=starts)
    drawn = [free.issue(rob, 0.0) for _ in range(4) for rob in free.robots]
    assert {t.goal for t in drawn if t is not None} & set(starts)


def test_sweep_runs_use_the_destination_rule(reference, monkeypatch):
    import evaluation.orca as orca
    from evaluation.sweep import RunSpec, run_one

    seen = {}

    def fake(env, cfg, observer=None):
        seen["cfg"] = cfg
        raise RuntimeError("stop")

    monkeypatch.setattr(orca, "run_orca", fake)
    spec = RunSpec(
        str(reference / "envs" / "empty-hall-r25.xml"),
        "orca",
        10,
        1,
        0.54,
        str(reference / "instances" / "empty-hall-r25.json"),
    )
    try:
        run_one(spec)
    except RuntimeError:
        pass
    cfg = seen["cfg"]
    assert len(cfg.destinations) == 118 - 10
    assert not set(cfg.destinations) & set(cfg.starts)
    assert cfg.async_steps  # the sweep's default: the study's one thread per robot


def test_sweep_cli_steps_orca_async_unless_told_otherwise():
    from cobra_cli.main import build_parser

    p = build_parser()
    base = ["bench", "sweep", "--env", "hall", "--out", "o"]
    assert p.parse_args(base).orca_async is True
    assert p.parse_args([*base, "--orca-async"]).orca_async is True
    assert p.parse_args([*base, "--no-orca-async"]).orca_async is False


def test_async_stepping_is_seeded_and_reaches_goals():
    env = open_room()
    cfg = OrcaConfig(
        robots=2,
        seed=3,
        first_task_max_delay=0.0,
        starts=["W", "E"],
        script={"r0": ["E"], "r1": ["W"]},
        async_steps=True,
    )
    a, b = run_orca(env, cfg), run_orca(env, cfg)
    assert a.success and b.success
    assert [t["arrival"] for t in a.tasks] == [t["arrival"] for t in b.tasks]
    sync = run_orca(env, OrcaConfig(**{**cfg.__dict__, "async_steps": False}))
    assert [t["arrival"] for t in a.tasks] != [t["arrival"] for t in sync.tasks]


def test_java_visibility_tests_only_crossings_of_the_buffered_outline():
    import pyrvo

    from evaluation.orca import _Guide, _ring

    env = open_room()
    env.obstacles.append([(4.0, 1.0), (6.0, 1.0), (6.0, 2.0), (4.0, 2.0)])
    sim = pyrvo.RVOSimulator()
    sim.add_obstacle(_ring(env.obstacles[-1], ccw=True))
    sim.process_obstacles()
    rvo, java = _Guide(env, sim, "rvo"), _Guide(env, sim, "java")
    through, clear = ([3.0, 1.5], [7.0, 1.5]), ([3.0, 4.0], [7.0, 4.0])
    inside = ([5.0, 2.2], [5.1, 2.25])  # 0.2 m above the side: within r - 1 du, crosses nothing
    for g in (rvo, java):
        assert not g._visible(*through)
        assert g._visible(*clear)
    assert java._visible(*inside)  # the Java's test: no crossing, no block


def _crowd() -> tuple[Any, list[int]]:
    import pyrvo

    sim = pyrvo.RVOSimulator()
    sim.set_agent_defaults(10.0, 50, 5.0, 1.0, 0.42, 1.0)
    aids = [sim.add_agent([float(x), float(y)]) for x, y in ((0, 0), (3, 0.1), (1.5, 2), (1.4, -2))]
    for a, (vx, vy) in zip(aids, ((1, 0), (-1, 0), (0, -1), (0, 1)), strict=True):
        sim.set_agent_pref_velocity(a, [float(vx), float(vy)])
    return sim, aids


def test_stepper_matches_stepping_everyone_and_reading_back():
    """The fast partial step (neighbour search off for resting agents, state remembered)
    leaves RVO2 in exactly the state of the plain one: step all, put the resting back."""
    from evaluation.orca import _Stepper

    fast, aids = _crowd()
    plain, _ = _crowd()
    stepper = _Stepper(fast, aids, 50, 0.02)
    schedule = [
        {0: 0.1, 2: 0.12},
        {1: 0.1},
        {0: 0.02, 1: 0.02, 2: 0.02, 3: 0.02},
        {3: 0.1, 1: 0.08},
    ]
    for dts in schedule * 6:
        stepper.advance(dts)
        pos = [plain.get_agent_position(a).to_tuple() for a in aids]
        vel = [plain.get_agent_velocity(a).to_tuple() for a in aids]
        plain.set_time_step(float(np.mean(list(dts.values()))))
        plain.do_step()
        for k, a in enumerate(aids):
            if k not in dts:
                plain.set_agent_position(a, list(pos[k]))
                plain.set_agent_velocity(a, list(vel[k]))
            elif len(dts) < len(aids):
                v = plain.get_agent_velocity(a).to_tuple()
                xy = [pos[k][0] + v[0] * dts[k], pos[k][1] + v[1] * dts[k]]
                plain.set_agent_position(a, xy)
        want = [plain.get_agent_position(a).to_tuple() for a in aids]
        assert stepper.positions().tolist() == [list(p) for p in want]
        assert [fast.get_agent_position(a).to_tuple() for a in aids] == want
        assert [fast.get_agent_velocity(a).to_tuple() for a in aids] == [
            plain.get_agent_velocity(a).to_tuple() for a in aids
        ]
    assert stepper.positions().tolist() != [[0, 0], [3, 0.1], [1.5, 2], [1.4, -2]]


def test_sweep_groups_keep_orca_steppings_apart():
    from evaluation.sweep import group

    def run(orca_async: bool) -> dict[str, Any]:
        spec = {"method": "orca", "robots": 3, "orca_async": orca_async, "orca_visibility": "rvo"}
        return {"spec": spec, "summary": {"env": "room", "success": orca_async}, "tasks": []}

    groups = group([run(True), run(False), run(True)])
    assert [(g["planner"], g["runs"], g["success_rate"]) for g in groups] == [
        ("async", 2, 1.0),
        ("sync", 1, 0.0),
    ]
