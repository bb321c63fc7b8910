"""ORCA baseline with RVO2 (PyPI ``pyrvo``), under the same robots, tasks and timing rules.

Parameters as in the original study: neighbour distance 10 m, at most 50 neighbours, time
horizon 5 s (agents) and 1 s (obstacles), agent radius r + 2 cm, goal tolerance 6 cm,
control step 0.1 s. The preferred velocity points, at v_max, along the shortest roadmap
path from the robot's current position to its goal, recomputed every control step: the
robot heads for the visible roadmap vertex near it that minimises (distance to it + roadmap
distance from it to the goal), or straight for the goal when that is visible and closer.
A run fails when some robot has not finished after ``max_time`` (10 min) of simulated time.
Near-collisions (centre distance < 2r at a control step) are counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pyrvo
from shapely.geometry import Polygon, polygon

from planner.environment import Environment
from simulator.metrics import RunResult, base_duration, shortest_lengths
from simulator.tasks import StreamConfig, ThesisTasks


@dataclass
class OrcaConfig(StreamConfig):
    """One ORCA run (the task stream, then RVO2's settings; s and m)."""

    step: float = 0.1
    neighbor_dist: float = 10.0
    max_neighbors: int = 50
    time_horizon: float = 5.0
    time_horizon_obst: float = 1.0
    radius_margin: float = 0.02
    goal_tolerance: float = 0.06
    lookaround: float = 2.5


def _ring(points: list[tuple[float, float]], ccw: bool) -> list[list[float]]:
    ring = polygon.orient(Polygon(points), sign=1.0 if ccw else -1.0).exterior.coords[:-1]
    return [[float(x), float(y)] for x, y in ring]


class _Guide:
    """Preferred-velocity guidance along the roadmap towards a goal vertex."""

    def __init__(self, env: Environment, cell: float) -> None:
        self.env = env
        self.pos = env.roadmap.pos
        self.cell = cell
        self.buckets: dict[tuple[int, int], list[int]] = {}
        for i, (x, y) in enumerate(self.pos.tolist()):
            self.buckets.setdefault((int(x // cell), int(y // cell)), []).append(i)

    def near(self, p: np.ndarray) -> np.ndarray:
        cx, cy = int(p[0] // self.cell), int(p[1] // self.cell)
        out: list[int] = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                out += self.buckets.get((cx + dx, cy + dy), [])
        return np.asarray(out, dtype=np.int64)


def run_orca(env: Environment, cfg: OrcaConfig) -> RunResult:
    """Simulate one ORCA run with the thesis task stream."""
    wall0 = time.perf_counter()
    r = env.robot.radius
    vmax = env.robot.vmax
    tasks = ThesisTasks.from_config(env, cfg)
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(cfg.step)
    sim.set_agent_defaults(
        cfg.neighbor_dist,
        cfg.max_neighbors,
        cfg.time_horizon,
        cfg.time_horizon_obst,
        r + cfg.radius_margin,
        vmax,
    )
    for ob in env.obstacles:
        sim.add_obstacle(_ring(ob, ccw=True))
    sim.add_obstacle(_ring(env.boundary, ccw=False))  # clockwise: robots stay inside
    sim.process_obstacles()
    ids = {}
    for rob in tasks.robots:
        x, y = env.endpoint_position(tasks.start_of(rob))
        ids[rob] = sim.add_agent([x, y])
    guide = _Guide(env, cfg.lookaround)
    pending = sorted((t, rob) for t, rob in tasks.first_issues())
    goal_of: dict[str, str | None] = {rob: None for rob in tasks.robots}
    rows: list[dict[str, object]] = []
    current: dict[str, dict[str, object]] = {}
    near_pairs: set[tuple[int, int, int]] = set()
    near = 0
    t = 0.0
    steps = 0
    while t <= cfg.max_time and not tasks.all_done():
        while pending and pending[0][0] <= t + 1e-9:
            _, rob = pending.pop(0)
            task = tasks.issue(rob, t)
            if task is None:
                continue
            start = tasks.destination_before(rob)
            goal_of[rob] = task.goal
            current[rob] = {
                "robot": rob,
                "task_id": task.task_id,
                "start": start,
                "goal": task.goal,
                "issued": t,
                "token_wait": 0.0,
                "plan_ms": 0.0,
                "replans": 0,
                "window": 0.0,
                "departure": t,
                "arrival": None,
                "t0": base_duration(env, start, task.goal),
                "travel_prolongation": None,
                "total_prolongation": None,
                "rejected": None,
            }
        positions = np.array([sim.get_agent_position(ids[rob]).to_tuple() for rob in tasks.robots])
        for k, rob in enumerate(tasks.robots):
            g = goal_of[rob]
            aid = ids[rob]
            if g is None:
                sim.set_agent_pref_velocity(aid, [0.0, 0.0])
                continue
            gp = np.asarray(env.endpoint_position(g))
            p = positions[k]
            dist = float(np.hypot(*(gp - p)))
            if dist < cfg.goal_tolerance:
                row = current.pop(rob)
                arr = t
                row["arrival"] = arr
                row["travel_prolongation"] = arr - float(row["departure"]) - float(row["t0"])
                row["touch_prolongation"] = row["travel_prolongation"]  # ORCA: one instant
                row["total_prolongation"] = arr - float(row["issued"]) - float(row["t0"])
                rows.append(row)
                goal_of[rob] = None
                sim.set_agent_pref_velocity(aid, [0.0, 0.0])
                if tasks.on_arrival(rob, t):
                    pending.append((t + cfg.step, rob))
                    pending.sort()
                continue
            sim.set_agent_pref_velocity(aid, _pref(sim, guide, env, p, gp, g, r, vmax, cfg))
        # near-collisions at this control step
        if len(positions) > 1:
            d = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
            iu = np.triu_indices(len(positions), 1)
            close = np.flatnonzero(d[iu] < 2 * r - 1e-9)
            for c in close.tolist():
                pair = (int(iu[0][c]), int(iu[1][c]), 0)
                if pair not in near_pairs:
                    near += 1
                near_pairs.add(pair)
            near_pairs &= {(int(iu[0][c]), int(iu[1][c]), 0) for c in close.tolist()}
        sim.do_step()
        t = round(t + cfg.step, 9)
        steps += 1
    rows.extend(current.values())
    done = tasks.all_done()
    return RunResult(
        method="orca",
        env=env.name,
        robots=cfg.robots,
        seed=cfg.seed,
        success=done,
        tasks=rows,  # type: ignore[arg-type]
        makespan=max((float(x["arrival"]) for x in rows if x["arrival"] is not None), default=0.0),
        collisions=0,
        near_collisions=near,
        wall_s=time.perf_counter() - wall0,
    )


def _pref(
    sim: pyrvo.RVOSimulator,
    guide: _Guide,
    env: Environment,
    p: np.ndarray,
    gp: np.ndarray,
    goal: str,
    r: float,
    vmax: float,
    cfg: OrcaConfig,
) -> list[float]:
    """Preferred velocity towards the goal along the roadmap (see module docstring)."""
    to_goal = gp - p
    dist = float(math.hypot(*to_goal))
    if dist <= vmax * cfg.step:
        v = to_goal / cfg.step
        return [float(v[0]), float(v[1])]
    D = shortest_lengths(env, env.endpoint_vertex(goal))
    cand = guide.near(p)
    best = None
    if dist < cfg.lookaround and sim.query_visibility(list(p), list(gp), r):
        best = gp
    else:
        if len(cand):
            dv = np.hypot(*(guide.pos[cand] - p).T)
            score = dv + np.asarray([D[c] for c in cand.tolist()])
            for c in cand[np.argsort(score, kind="stable")].tolist():
                q = guide.pos[c]
                if float(np.hypot(*(q - p))) < 0.05:
                    continue  # on the vertex: aim at the next one
                if sim.query_visibility(list(p), list(q), r):
                    best = q
                    break
    if best is None:
        best = gp
    dvec = best - p
    n = float(math.hypot(*dvec)) or 1.0
    v = dvec / n * vmax
    return [float(v[0]), float(v[1])]
