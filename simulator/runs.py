"""A simulated run's configuration and result, shared by the fast simulation
(:mod:`evaluation.fastsim`) and the RobotNode fleets over the in-memory network
(:mod:`memnet.netsim`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

from execution.delays import DelayConfig
from fleet.recording import Recorder
from planner.environment import Environment
from planner.planners import PLANNING_WINDOW
from planner.terp import DELTA
from simulator.metrics import RunResult
from simulator.taskstream import StreamConfig


class CollisionError(AssertionError):
    """Executed trajectories collide: a defect, never an acceptable outcome."""


@dataclass
class SimConfig(StreamConfig):
    """One simulated COBRA run (the task stream, then COBRA's own settings). Times in s."""

    delta: float = DELTA
    window: float = PLANNING_WINDOW
    adaptive: bool = False
    planning_cost: Literal["measured", "zero"] = "measured"
    check_collisions: bool = True
    execution: Literal["plan", "precedence", "switch", "timed"] = "plan"
    """``switch``: by precedence, with switchable order (:mod:`execution.precedence`)."""
    delays: DelayConfig = field(default_factory=DelayConfig)
    planning_view: bool = False
    """With precedence or timed execution: a robot plans against Φ plus every late robot's
    predicted remaining motion as extra obstacles (:mod:`execution.planning_view`); Φ and
    the precedence graph stay as committed. No plan against the view: plan against Φ."""
    view_late_s: float = 0.2
    """A robot predicted to end its remaining motion this much later than planned (s) is in
    the planning view (a follower lagging by one piece, δ/3 ≈ 0.22 s, is)."""
    view_knock_on: bool = True
    """Predict late robots with the precedence graph executed forward (who waits for whom,
    :func:`execution.planning_view.forecast`); False: each robot alone."""
    view_stop_ends: bool = False
    """The view also knows when a stopped body goes on (its ``delayed`` event's duration;
    False: only its progress, so a stop is seen to last until now)."""
    fail_on_collision: bool = True
    """False: report collisions in the result instead of raising (timed execution)."""
    record: Recorder | None = field(default=None, repr=False)
    """If given: every robot's parked start (a commit at t = 0), commits, events and token
    grants and releases go to it as the run goes (virtual times)."""


def cobra_result(
    env: Environment,
    cfg: SimConfig,
    rows: list[dict[str, Any]],
    collisions: int,
    success: bool,
    wall0: float,
    handovers: int,
) -> RunResult:
    """The :class:`RunResult` of one COBRA run (fast or over the in-memory network)."""
    return RunResult(
        method="cobra-adaptive" if cfg.adaptive else "cobra",
        env=env.name,
        robots=cfg.robots,
        seed=cfg.seed,
        success=success,
        tasks=rows,
        makespan=max((r["arrival"] for r in rows if r["arrival"] is not None), default=0.0),
        collisions=collisions,
        near_collisions=0,
        wall_s=time.perf_counter() - wall0,
        handovers=handovers,
    )


def collision_error(
    env: Environment, cfg: SimConfig, collisions: list[tuple[str, str, float, float]], how: str = ""
) -> CollisionError:
    """The error of a run whose executed trajectories collide (``how``: e.g. over memnet)."""
    a, b, t, d = collisions[0]
    return CollisionError(
        f"{len(collisions)} collisions in {env.name} with {cfg.robots} robots, seed "
        f"{cfg.seed}{how}: first {a} and {b} at t={t:.3f} s, distance {d:.3f} m"
    )
