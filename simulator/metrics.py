"""Per-task and per-run metrics, with the reference CSV's definitions.

t0 = shortest roadmap path length / v_max (no discretisation); travel prolongation =
arrival at rest − departure − t0 (the reference's ``avgProlongR``); touch prolongation =
the first instant the robot is at its goal − departure − t0 (the reference's
``avgProlongT``, which samples that instant every agent tick, ~100 ms; ours is exact);
total prolongation = arrival − issue − t0; planning window = departure − issue
(``avgPWindow``); token wait = grant − request (``avgWait``).
"""

from __future__ import annotations

import heapq
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.agent_core import TaskRecord
from execution.motion import executed_motion
from planner.environment import Environment
from planner.trajectory import Trajectory

_SP: dict[tuple[int, int], list[float]] = {}


def shortest_lengths(env: Environment, source: int) -> list[float]:
    """Shortest roadmap path lengths (m) from vertex ``source`` (inf: unreachable)."""
    key = (id(env.roadmap), source)
    hit = _SP.get(key)
    if hit is not None:
        return hit
    rm = env.roadmap
    dist = [float("inf")] * rm.n_vertices
    dist[source] = 0.0
    heap = [(0.0, source)]
    lengths = rm.lengths.tolist()
    while heap:
        d, v = heapq.heappop(heap)
        if d > dist[v]:
            continue
        for w, j in rm.adj[v]:
            nd = d + lengths[j]
            if nd < dist[w]:
                dist[w] = nd
                heapq.heappush(heap, (nd, w))
    _SP[key] = dist
    return dist


def base_duration(env: Environment, start: str, goal: str) -> float:
    """t0: shortest path duration from endpoint ``start`` to ``goal`` at v_max (s)."""
    d = shortest_lengths(env, env.endpoint_vertex(start))[env.endpoint_vertex(goal)]
    return d / env.robot.vmax


def first_touch(traj: Trajectory, goal: tuple[float, float], t_from: float) -> float | None:
    """The first instant ≥ ``t_from`` at which ``traj`` is exactly at ``goal`` (1 µm)."""
    g = np.asarray(goal, dtype=float)
    for t0, t1, p0, p1 in traj.pieces(t_from, max(t_from, traj.end_time)):
        a, b = np.asarray(p0), np.asarray(p1)
        d = b - a
        dd = float(d @ d)
        u = 0.0 if dd == 0.0 else min(max(float((g - a) @ d) / dd, 0.0), 1.0)
        if float(np.hypot(*(a + u * d - g))) <= 1e-6:
            return t0 + u * (t1 - t0)
    return traj.end_time if np.hypot(*(np.asarray(traj.goal) - g)) <= 1e-6 else None


def task_rows(
    env: Environment,
    records: Mapping[str, Sequence[TaskRecord]],
    executed: Mapping[str, Trajectory] | None = None,
) -> list[dict[str, Any]]:
    """One row per task (rejected ones included, with their reason; cancelled ones with
    when: ``cancelled``, None for the others).

    With the robots' ``executed`` trajectories, rows also get the first-touch prolongation.
    """
    rows = []
    for robot, recs in sorted(records.items()):
        for r in recs:
            t0 = base_duration(env, r.start, r.goal) if r.start and r.rejected is None else None
            done = r.arrival is not None and r.departure is not None and t0 is not None
            wait = (
                r.token_granted - r.token_requested
                if r.token_granted is not None and r.token_requested is not None
                else None
            )
            touch = travel = total = None
            if r.arrival is not None and r.departure is not None and t0 is not None:
                travel, total = r.arrival - r.departure - t0, r.arrival - r.issued - t0
            if done and executed is not None and robot in executed:
                assert r.departure is not None and r.arrival is not None and t0 is not None
                t_touch = first_touch(executed[robot], env.endpoint_position(r.goal), r.departure)
                if t_touch is not None:
                    touch = min(t_touch, r.arrival) - r.departure - t0
            rows.append(
                {
                    "robot": robot,
                    "task_id": r.task_id,
                    "start": r.start,
                    "goal": r.goal,
                    "issued": r.issued,
                    "token_wait": wait,
                    "plan_ms": r.plan_ms,
                    "replans": r.replans,
                    "window": (r.departure - r.issued) if r.departure is not None else None,
                    "departure": r.departure,
                    "arrival": r.arrival,
                    "t0": t0,
                    "travel_prolongation": travel,
                    "touch_prolongation": touch,
                    "total_prolongation": total,
                    "rejected": r.rejected,
                    "cancelled": r.cancelled,
                }
            )
    return rows


def executed_trajectories(
    final: Mapping[str, Trajectory],
    committed: Mapping[str, Sequence[Trajectory]],
    starts: Mapping[str, tuple[float, float]],
) -> dict[str, Trajectory]:
    """Each robot of ``final`` (its keys): its committed trajectories joined in order
    (:func:`execution.motion.executed_motion`), or parked at its start without any."""
    return {r: executed_motion(committed.get(r, ()), starts.get(r)) for r in final}


def _mean(xs: list[float]) -> float | None:
    return statistics.fmean(xs) if xs else None


def _sd(xs: list[float]) -> float | None:
    return statistics.pstdev(xs) if len(xs) > 1 else (0.0 if xs else None)


@dataclass
class RunResult:
    """One run's outcome and per-task rows."""

    method: str
    env: str
    robots: int
    seed: int
    success: bool
    tasks: list[dict[str, Any]] = field(default_factory=list)
    makespan: float = 0.0
    collisions: int = 0
    near_collisions: int = 0
    wall_s: float = 0.0
    handovers: int = 0
    execution: str = "plan"
    """How bodies moved: "plan" (exactly as committed), "precedence", "switch" or "timed"."""
    deadlocks: int = 0
    injected_delay_s: float = 0.0
    overlap_edges: int = 0
    view_plans: int = 0
    """Plans made against the planning view (late robots as extra obstacles)."""
    view_fallbacks: int = 0
    """Plans for which the planning view left no plan, so Φ alone was used."""
    switches: int = 0
    """Meetings whose order was switched (``execution="switch"``)."""
    executed: dict[str, Trajectory] = field(default_factory=dict, repr=False)

    def column(self, key: str) -> list[float]:
        """Non-missing values of one task metric."""
        return [float(r[key]) for r in self.tasks if r.get(key) is not None]

    def summary(self) -> dict[str, Any]:
        """Per-run averages in the reference CSV's spirit (seconds and ms)."""
        plan = self.column("plan_ms")
        return {
            "method": self.method,
            "env": self.env,
            "robots": self.robots,
            "seed": self.seed,
            "success": self.success,
            "tasks": len(self.tasks),
            "tasks_completed": sum(1 for r in self.tasks if r.get("arrival") is not None),
            "makespan": self.makespan,
            "collisions": self.collisions,
            "near_collisions": self.near_collisions,
            "mean_base_s": _mean(self.column("t0")),
            "mean_token_wait_s": _mean(self.column("token_wait")),
            "mean_plan_ms": _mean(plan),
            "p95_plan_ms": float(np.percentile(plan, 95)) if plan else None,
            "mean_window_s": _mean(self.column("window")),
            "mean_travel_prolongation_s": _mean(self.column("travel_prolongation")),
            "sd_travel_prolongation_s": _sd(self.column("travel_prolongation")),
            "mean_touch_prolongation_s": _mean(self.column("touch_prolongation")),
            "mean_total_prolongation_s": _mean(self.column("total_prolongation")),
            "wall_s": self.wall_s,
        }
