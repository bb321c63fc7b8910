"""ORCA baseline with RVO2 (PyPI ``pyrvo``), as the 2015 study ran it.

The rules follow ``ORCAAgent.java`` of mcapino/cobra-icaps2015 and
``util.GraphBasedOptimalPolicyController`` of mcapino/orca (quoted in docs/EVALUATION.md):

- RVO2 settings: neighbour distance 10 m, at most 50 neighbours, time horizon 5 s (agents)
  and 1 s (obstacles), agent radius r + 2 cm, goal tolerance 6 cm, control step 0.1 s.
- Guidance (preferred velocity): among the roadmap vertices v with 0.1 du < d(p, v) ≤
  longest edge + 1 du (1 du = 2 cm) that are visible from p with clearance r − 1 du, the one
  with the lowest d(p, v) + D(v) (D: roadmap distance from v to the goal) gives the
  direction, at v_max; none visible: straight at the goal. When the goal is nearer than one
  step at that speed, the speed is scaled to dist/dt (the last step lands on the goal).
- A robot keeps steering to its last goal after its last task (it stays an RVO agent and
  slides back onto its dock after being pushed); before its first task it wants to stand.
- Visibility (``visibility``): ``"rvo"`` (default) asks RVO2's ``queryVisibility`` with
  radius r − 1 du; ``"java"`` follows the Java more closely: obstacles buffered by r − 1 du
  with 3 segments a quarter circle (JTS ``buffer(d, 3)`` in trajectorytools), visible = the
  segment crosses no buffered outline; the boundary never blocks. It frees the robots that
  the default rule leaves oscillating by a vertex, but in crowds it does far worse than the
  reference (docs/EVALUATION.md), so it is not the default.
- Stepping: by default all agents step together every 0.1 s. ``async_steps`` emulates the
  original's one thread per agent (sleep 100 ms, then step over the measured dt): each agent
  ticks on its own clock, dt = step + U(0, async_jitter), first tick at U(0, step), on a
  grid of ``async_slot``; an agent reads the others' positions as they were at their last
  tick (up to one tick stale). The jitter is seeded (the run's seed), so runs repeat.

A run fails when some robot has not finished after ``max_time`` (10 min) of simulated time.
Near-collisions (centre distance < 2r at a control step) are counted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyrvo
from shapely.geometry import LineString, MultiLineString, Polygon, polygon
from shapely.prepared import prep

from planner.environment import Environment
from simulator.metrics import RunResult, base_duration, shortest_lengths
from simulator.taskstream import StreamConfig, ThesisTasks

DU = 0.02  # the original's distance unit, m

Observer = Callable[[float, dict[str, tuple[float, float]]], None]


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
    async_steps: bool = False
    async_jitter: float = 0.02
    async_slot: float = 0.02
    visibility: str = "rvo"  # "rvo": RVO2's queryVisibility; "java": the Java's buffered polygons


def _ring(points: list[tuple[float, float]], ccw: bool) -> list[list[float]]:
    ring = polygon.orient(Polygon(points), sign=1.0 if ccw else -1.0).exterior.coords[:-1]
    return [[float(x), float(y)] for x, y in ring]


class _Guide:
    """The original's graph-based policy: the best visible vertex within the search radius."""

    def __init__(self, env: Environment, sim: pyrvo.RVOSimulator, visibility: str = "rvo") -> None:
        self.env = env
        self.sim = sim
        self._rings = None
        if visibility == "java":
            # the Java: obstacles JTS-buffered by r - 1 du with 3 segments a quarter circle,
            # visible = the segment crosses no buffered outline (the boundary, buffered
            # outwards, never blocks)
            inflate = max(env.robot.radius - DU, 0.0)
            outlines = [
                list(Polygon(ob).buffer(inflate, quad_segs=3).exterior.coords)
                for ob in env.obstacles
            ]
            self._rings = prep(MultiLineString(outlines)) if outlines else None
            self._java = True
        elif visibility != "rvo":
            raise ValueError(f"unknown ORCA visibility rule {visibility!r}")
        else:
            self._java = False
        self.pos = env.roadmap.pos
        self.radius = float(env.roadmap.lengths.max(initial=0.0)) + DU
        self.clearance = max(env.robot.radius - DU, 0.0)
        self.buckets: dict[tuple[int, int], list[int]] = {}
        for i, (x, y) in enumerate(self.pos.tolist()):
            self.buckets.setdefault(self._cell(x, y), []).append(i)
        self._values: dict[str, np.ndarray] = {}
        self._cells: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._scores: dict[
            tuple[tuple[int, int], str], tuple[np.ndarray, np.ndarray, np.ndarray]
        ] = {}
        self._goals: dict[str, tuple[float, float]] = {}

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return int(math.floor(x / self.radius)), int(math.floor(y / self.radius))

    def values(self, goal: str) -> np.ndarray:
        """D(v): roadmap distance between every vertex and the goal (inf: unreachable)."""
        hit = self._values.get(goal)
        if hit is None:
            hit = np.asarray(shortest_lengths(self.env, self.env.endpoint_vertex(goal)))
            self._values[goal] = hit
        return hit

    def _near(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertex ids and positions in the 3×3 cells around (x, y) (cached per cell)."""
        c = self._cell(x, y)
        hit = self._cells.get(c)
        if hit is None:
            ids: list[int] = []
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    ids += self.buckets.get((c[0] + dx, c[1] + dy), [])
            idx = np.asarray(ids, dtype=np.int64)
            hit = (idx, self.pos[idx])
            self._cells[c] = hit
        return hit

    def _visible(self, a: list[float], b: list[float]) -> bool:
        if self._java:
            return self._rings is None or not self._rings.intersects(LineString([a, b]))
        return bool(self.sim.query_visibility(a, b, self.clearance))

    def goal_position(self, goal: str) -> tuple[float, float]:
        """The goal endpoint's position (cached)."""
        hit = self._goals.get(goal)
        if hit is None:
            x, y = self.env.endpoint_position(goal)
            hit = self._goals[goal] = (float(x), float(y))
        return hit

    def _scored(self, x: float, y: float, goal: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Near vertices' x, y and D(v) for one cell and goal (cached)."""
        key = (self._cell(x, y), goal)
        hit = self._scores.get(key)
        if hit is None:
            idx, q = self._near(x, y)
            hit = (q[:, 0].copy(), q[:, 1].copy(), self.values(goal)[idx])
            self._scores[key] = hit
        return hit

    def direction(self, px: float, py: float, goal: str) -> tuple[float, float]:
        """Unit direction towards the best vertex (or straight at the goal)."""
        qx, qy, value = self._scored(px, py, goal)
        if len(qx):
            d = np.hypot(qx - px, qy - py)
            # score inf: out of range or no path to the goal
            score = np.where((d > 0.1 * DU) & (d <= self.radius), d + value, np.inf)
            pl = [px, py]
            # the lowest score first (ties: the lower vertex index, as a stable sort); it
            # is nearly always visible, so the full order is built only when it is not
            best = int(score.argmin())
            if score[best] < np.inf and self._visible(pl, [float(qx[best]), float(qy[best])]):
                return _unit(qx[best], qy[best], px, py, d[best])
            keep = np.flatnonzero(score < np.inf)
            for k in keep[np.argsort(score[keep], kind="stable")].tolist():
                if k != best and self._visible(pl, [float(qx[k]), float(qy[k])]):
                    return _unit(qx[k], qy[k], px, py, d[k])
        gx, gy = self.goal_position(goal)
        vx, vy = gx - px, gy - py
        n = float(math.hypot(vx, vy))
        return (vx / n, vy / n) if n > 0 else (0.0, 0.0)


def _unit(qx: float, qy: float, px: float, py: float, d: float) -> tuple[float, float]:
    return float((qx - px) / d), float((qy - py) / d)


def run_orca(env: Environment, cfg: OrcaConfig, observer: Observer | None = None) -> RunResult:
    """Simulate one ORCA run with the thesis task stream.

    ``observer(t, positions)`` is called at every tick (tests use it to follow robots).
    """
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
    robots = tasks.robots
    k_of = {rob: k for k, rob in enumerate(robots)}
    aids = []
    for rob in robots:
        x, y = env.endpoint_position(tasks.start_of(rob))
        aids.append(sim.add_agent([x, y]))
    slot = _slot(cfg)
    stepper = _Stepper(sim, aids, cfg.max_neighbors, slot)
    guide = _Guide(env, sim, cfg.visibility)
    pending = sorted((t, rob) for t, rob in tasks.first_issues())
    steer: list[str | None] = [None] * len(robots)  # the goal a robot steers to
    busy = [False] * len(robots)
    rows: list[dict[str, Any]] = []
    current: dict[str, dict[str, Any]] = {}
    near_pairs: set[tuple[int, int]] = set()
    near = 0
    # tick clocks: synchronous, or one per agent (the original's threads)
    rng = np.random.default_rng([cfg.seed, 0x0CA])
    if cfg.async_steps:
        next_tick = [_on_grid(float(rng.uniform(0, cfg.step)), slot) for _ in robots]
    else:
        next_tick = [0.0] * len(robots)
    last_tick: list[float | None] = [None] * len(robots)
    t = 0.0
    while t <= cfg.max_time and not tasks.all_done():
        while pending and pending[0][0] <= t + 1e-9:
            _, rob = pending.pop(0)
            task = tasks.issue(rob, t)
            if task is None:
                continue
            start = tasks.destination_before(rob)
            steer[k_of[rob]] = task.goal
            busy[k_of[rob]] = True
            current[rob] = _row(env, rob, task.task_id, start, task.goal, t)
        positions = stepper.positions()
        dts: dict[int, float] = {}
        for k in [k for k, nt in enumerate(next_tick) if nt <= t + 1e-9]:
            px, py = float(positions[k, 0]), float(positions[k, 1])
            g = steer[k]
            if busy[k] and g is not None:
                gx, gy = guide.goal_position(g)
                if float(np.hypot(gx - px, gy - py)) < cfg.goal_tolerance:
                    rob = robots[k]
                    row = current.pop(rob)
                    row["arrival"] = t
                    row["travel_prolongation"] = t - float(row["departure"]) - float(row["t0"])
                    row["touch_prolongation"] = row["travel_prolongation"]  # ORCA: one instant
                    row["total_prolongation"] = t - float(row["issued"]) - float(row["t0"])
                    rows.append(row)
                    busy[k] = False
                    if tasks.on_arrival(rob, t):
                        pending.append((t + cfg.step, rob))
                        pending.sort()
            lt = last_tick[k]
            last_tick[k] = t
            if cfg.async_steps:
                dt_next = cfg.step + float(rng.uniform(0, cfg.async_jitter))
                next_tick[k] = _on_grid(t + dt_next, slot)
            else:
                next_tick[k] = round(t + cfg.step, 9)
            if lt is None:
                continue  # the original's first tick only notes the time
            dt = t - lt
            dts[k] = dt
            sim.set_agent_pref_velocity(aids[k], _pref(guide, px, py, g, vmax, dt))
        if observer is not None:
            observer(
                t,
                {rob: (float(p[0]), float(p[1])) for rob, p in zip(robots, positions, strict=True)},
            )
        if not cfg.async_steps or abs(t / cfg.step - round(t / cfg.step)) < 1e-6:
            near += _count_near(positions, r, near_pairs)  # at every control step
        if dts:
            stepper.advance(dts)
        t = round(t + slot, 9)
    rows.extend(current.values())
    done = tasks.all_done()
    return RunResult(
        method="orca",
        env=env.name,
        robots=cfg.robots,
        seed=cfg.seed,
        success=done,
        tasks=rows,
        makespan=max((float(x["arrival"]) for x in rows if x["arrival"] is not None), default=0.0),
        collisions=0,
        near_collisions=near,
        wall_s=time.perf_counter() - wall0,
    )


def _on_grid(t: float, slot: float) -> float:
    return round(math.ceil(t / slot - 1e-9) * slot, 9)


def _row(
    env: Environment, rob: str, task_id: str | None, start: str, goal: str, t: float
) -> dict[str, Any]:
    return {
        "robot": rob,
        "task_id": task_id,
        "start": start,
        "goal": goal,
        "issued": t,
        "token_wait": 0.0,
        "plan_ms": 0.0,
        "replans": 0,
        "window": 0.0,
        "departure": t,
        "arrival": None,
        "t0": base_duration(env, start, goal),
        "travel_prolongation": None,
        "total_prolongation": None,
        "rejected": None,
    }


def _count_near(positions: np.ndarray, r: float, pairs: set[tuple[int, int]]) -> int:
    """New pairs closer than 2r (a pair counts again only after it separated)."""
    if len(positions) < 2:
        return 0
    d = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
    iu = np.triu_indices(len(positions), 1)
    close = {(int(iu[0][c]), int(iu[1][c])) for c in np.flatnonzero(d[iu] < 2 * r - 1e-9)}
    new = len(close - pairs)
    pairs.clear()
    pairs |= close
    return new


def _slot(cfg: OrcaConfig) -> float:
    """The simulation's time grid: the control step, or the async grid."""
    return cfg.async_slot if cfg.async_steps else cfg.step


class _Stepper:
    """Steps the ticking agents over their own dt; the others stay where they were.

    RVO2 steps every agent; a resting agent is put back where it was with its old velocity.
    Its own neighbour search is switched off (``max_neighbors`` 0) while it rests: an agent's
    new velocity depends only on its own neighbour list, and a resting agent's is discarded.
    After a partial step every position and velocity is one this class wrote into RVO2, so
    they are remembered here instead of read back (RVO2 stores floats: positions are
    rounded to float32 as RVO2 rounds them; velocities read back are put back unchanged).
    """

    def __init__(self, sim: pyrvo.RVOSimulator, aids: list[int], max_neighbors: int, slot: float):
        self.sim, self.aids, self.slot = sim, aids, slot
        self.max_neighbors = max_neighbors
        self.searching = [True] * len(aids)
        self.vel: list[tuple[float, float]] = []  # empty: read them from RVO2
        self.pos: list[tuple[float, float]] = []  # empty: read them from RVO2

    def positions(self) -> np.ndarray:
        """Every agent's position, as RVO2 holds it."""
        if not self.pos:
            self.pos = [self.sim.get_agent_position(a).to_tuple() for a in self.aids]
        return np.array(self.pos)

    def advance(self, dts: dict[int, float]) -> None:
        sim, aids = self.sim, self.aids
        full = len(dts) == len(aids) and all(abs(dt - self.slot) < 1e-9 for dt in dts.values())
        if not full and not self.vel:
            self.vel = [sim.get_agent_velocity(a).to_tuple() for a in aids]
        searching = self.searching
        for k, aid in enumerate(aids):
            on = k in dts
            if searching[k] != on:
                sim.set_agent_max_neighbors(aid, self.max_neighbors if on else 0)
                searching[k] = on
        if full:
            sim.set_time_step(self.slot)
            sim.do_step()
            self.vel, self.pos = [], []
            return
        pos = self.positions().tolist() if not self.pos else self.pos
        sim.set_time_step(float(np.mean(list(dts.values()))))
        sim.do_step()
        vel = self.vel
        f32 = np.float32
        for k, aid in enumerate(aids):
            dt = dts.get(k)
            x, y = pos[k]
            if dt is None:
                sim.set_agent_position(aid, [x, y])
                sim.set_agent_velocity(aid, list(vel[k]))
            else:
                v = vel[k] = sim.get_agent_velocity(aid).to_tuple()
                x, y = x + v[0] * dt, y + v[1] * dt
                sim.set_agent_position(aid, [x, y])
                pos[k] = (float(f32(x)), float(f32(y)))
        self.pos = pos


def _pref(
    guide: _Guide, px: float, py: float, goal: str | None, vmax: float, dt: float
) -> list[float]:
    """Preferred velocity (see the module docstring)."""
    if goal is None:
        return [0.0, 0.0]
    ux, uy = guide.direction(px, py, goal)
    vx, vy = ux * vmax, uy * vmax
    gx, gy = guide.goal_position(goal)
    dist = float(math.hypot(gx - px, gy - py))
    if dt > 0 and dist <= dt * vmax:
        f = dist / dt
        vx, vy = vx / vmax * f, vy / vmax * f
    return [float(vx), float(vy)]
