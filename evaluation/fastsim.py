"""Fast simulation of a COBRA fleet: one process, a virtual clock, discrete events.

It drives the very :class:`agents.agent_core.AgentCore` the Zenoh agents wrap, an in-process
token with FIFO waiting (:class:`evaluation.fifo_token.LocalToken`), TERP, and the thesis task
stream (:mod:`simulator.taskstream`). With ``planning_cost="measured"`` the wall time of each
plan is charged to the virtual clock, so token contention behaves as in real operation;
with ``"zero"`` a run is fully deterministic for a seed.

Every run checks all executed trajectories pairwise with the exact collision check
(:func:`planner.collision.check_all`); a collision fails the run loudly.

``execution``: ``"plan"`` (default) moves every body exactly along its committed trajectory;
``"precedence"`` and ``"timed"`` move bodies with :class:`execution.executor.Executor`
under the run's ``delays`` (late bodies; with or without the precedence graph), judge the
motion actually executed, and report a robot's arrival when its body arrives. With
``planning_view`` a robot plans against Φ plus the late robots' forecast motion
(:mod:`execution.planning_view`); Φ and the precedence graph stay as committed.
"""

from __future__ import annotations

import heapq
import itertools
import time
from typing import Any, Literal

from agents.agent_core import (
    Action,
    AgentConfig,
    AgentCore,
    Commit,
    Emit,
    Plan,
    ReleaseToken,
    RequestToken,
)
from evaluation.fifo_token import LocalToken
from execution.delays import Delays
from execution.executor import Executor, Wait
from execution.planning_view import forecast, late_view
from execution.precedence import PrecedenceGraph
from fleet.messages import Event, TokenLog
from planner.collision import check_all
from planner.environment import Environment
from planner.planners import BestResponsePlanner, Obstacle, make_planner
from planner.terp import TerpParams
from planner.trajectory import Trajectory
from simulator.metrics import RunResult, executed_trajectories, task_rows
from simulator.runs import (
    SimConfig,
    cobra_result,
    collision_error,
)
from simulator.taskstream import ThesisTasks


def run_cobra(
    env: Environment,
    cfg: SimConfig,
    planner: BestResponsePlanner | None = None,
    wait_log: list[Wait] | None = None,
    switch_extend: float = 0.0,
) -> RunResult:
    """Simulate one COBRA run (``planner``: TERP if none is given); raises
    :class:`CollisionError` if trajectories collide. ``wait_log``: filled with every wait
    by precedence (:attr:`execution.executor.Executor.wait_log`); ``switch_extend``: with
    ``execution="switch"``, :attr:`execution.executor.Executor.switch_extend`."""
    wall0 = time.perf_counter()
    params = TerpParams(delta=cfg.delta, radius=env.robot.radius, vmax=env.robot.vmax)
    if planner is None or planner.params != params:
        planner = make_planner("terp", env.roadmap, params, clock=time.monotonic)
    tasks = ThesisTasks.from_config(env, cfg)
    ep_pos = {n: env.endpoint_position(n) for n in env.endpoint_names}
    acfg = AgentConfig(planning_window=cfg.window, adaptive=cfg.adaptive, delta=cfg.delta)
    agents = {r: AgentCore(r, ep_pos, tasks.start_of(r), acfg) for r in tasks.robots}
    token = LocalToken({r: a.trajectory for r, a in agents.items()})
    committed: dict[str, list[Trajectory]] = {r: [] for r in agents}
    events: list[Event] = []
    seq = itertools.count()
    heap: list[tuple[float, int, str, str, Any]] = []

    def push(t: float, kind: str, robot: str, data: Any = None) -> None:
        heapq.heappush(heap, (t, next(seq), kind, robot, data))

    recorder = cfg.record

    def token_log(kind: Literal["grant", "release"], robot: str, now: float) -> None:
        if recorder is not None:
            recorder.add(TokenLog(robot=robot, kind=kind, t=now))

    ex: Executor | None = None
    view = cfg.planning_view and cfg.execution != "plan"
    stats = {"view_plans": 0, "view_fallbacks": 0}
    if cfg.execution != "plan":
        ex = Executor(
            env.robot.radius,
            cfg.delta,
            Delays(cfg.delays),
            cfg.execution in ("precedence", "switch"),
            switching=cfg.execution == "switch",
            horizon=cfg.window,
            wait_log=wait_log,
            switch_extend=switch_extend,
        )
    for robot_id, agent in agents.items():
        if recorder is not None:
            recorder.commit(robot_id, 0.0, agent.trajectory.to_wire(), env.robot.radius)
        if ex is not None:
            ex.start(robot_id, agent.trajectory)

    for t, r in tasks.first_issues():
        push(t, "issue", r)

    def run_actions(robot: str, actions: list[Action], now: float) -> None:
        core = agents[robot]
        for act in actions:
            if isinstance(act, Emit):
                events.append(act.event)
                if recorder is not None:
                    recorder.add(act.event)
                if act.event.kind == "arrived":
                    nxt = tasks.on_arrival(robot, now)
                    if nxt is not None:
                        push(now, "issue", robot)
            elif isinstance(act, RequestToken):
                if token.request(robot, now):
                    token_log("grant", robot, now)
                    push(now, "grant", robot)
            elif isinstance(act, ReleaseToken):
                nxt_holder = token.release(robot, act.phi, now)
                token_log("release", robot, now)
                if nxt_holder is not None:
                    token_log("grant", nxt_holder, now)
                    push(now, "grant", nxt_holder)
            elif isinstance(act, Commit):
                committed[robot].append(act.trajectory)
                if ex is not None:
                    ex.commit(robot, act.trajectory, now)
                    if core.current is not None:
                        core.current.arrival = None  # set when the body arrives
                if recorder is not None:
                    tid = core.current.task_id if core.current is not None else None
                    recorder.commit(robot, now, act.trajectory.to_wire(), env.robot.radius, tid)
            elif isinstance(act, Plan):
                s, g = env.endpoint_vertex(act.start), env.endpoint_vertex(act.goal)
                budget = max(0.05, act.t_depart - now)
                t0 = time.perf_counter()
                extra = late_obstacles(ex, planner, token.phi, robot, now, cfg) if view else []
                dl = time.monotonic() + budget
                traj = None
                if extra:
                    stats["view_plans"] += 1
                    traj = planner.plan(s, g, act.t_min, act.t_depart, act.reserved, dl, extra)
                    stats["view_fallbacks"] += traj is None
                if traj is None:
                    traj = planner.plan(s, g, act.t_min, act.t_depart, act.reserved, dl)
                cost = time.perf_counter() - t0 if cfg.planning_cost == "measured" else 0.0
                push(now + cost, "plan", robot, traj)
        nt = core.next_timer()
        if nt is not None:
            push(max(nt, now), "timer", robot)

    def body_late(robot: str, now: float) -> bool:
        """The core would report arrival, but the body has not arrived yet."""
        core = agents[robot]
        due = core.phase == "moving" and now >= core.trajectory.arrival_time - 1e-9
        return ex is not None and due and not ex.arrived(robot)

    def drain(ex: Executor, now: float) -> None:
        """Bodies that arrived: their robots report it (at the body's arrival)."""
        for r, ta in ex.arrivals:
            rec = agents[r].current
            if rec is not None and agents[r].phase == "moving":
                rec.arrival = ta  # the body's arrival, not the plan's
                push(max(ta, now), "timer", r)
        ex.arrivals.clear()
        ex.notes.clear()

    now = 0.0
    while heap or (ex is not None and ex.next_time() is not None):
        if ex is not None:
            te = ex.next_time()
            if te is not None and (not heap or te <= heap[0][0]):
                if te > cfg.max_time:
                    break
                ex.run_until(te)
                drain(ex, te)
                continue
        now, _, kind, robot, data = heapq.heappop(heap)
        if now > cfg.max_time:
            break
        core = agents[robot]
        if kind == "timer" and body_late(robot, now):
            continue  # drain() pushes this timer again when the body arrives
        if kind == "issue":
            task = tasks.issue(robot, now)
            if task is not None:
                run_actions(robot, core.handle_task(task, now), now)
        elif kind == "grant":
            run_actions(robot, core.handle_token(token.phi, now), now)
        elif kind == "plan":
            run_actions(robot, core.handle_plan(data, now), now)
        elif kind == "timer":
            run_actions(robot, core.handle_timer(now), now)
        if ex is not None:
            drain(ex, now)
        if tasks.all_done():
            break

    records = {r: a.records for r, a in agents.items()}
    if ex is not None:
        ex.run_until(now)
        executed = {r: ex.executed(r) for r in agents}
    else:
        executed = executed_trajectories(
            {r: a.trajectory for r, a in agents.items()}, committed, tasks.start_positions()
        )
    rows = task_rows(env, records, executed)
    collisions = check_all(executed, env.robot.radius) if cfg.check_collisions else []
    done = tasks.all_done() and all(r["arrival"] is not None for r in rows)
    result = cobra_result(env, cfg, rows, len(collisions), done, wall0, token.handovers)
    if ex is not None:
        result.execution = cfg.execution
        result.deadlocks = 0 if ex.deadlock() is None else 1
        result.injected_delay_s = sum(ex.injected(r) for r in agents)
        result.overlap_edges = ex.graph.overlaps
        result.view_plans, result.view_fallbacks = stats["view_plans"], stats["view_fallbacks"]
        result.switches = ex.graph.switches
        result.executed = executed
    if collisions and cfg.fail_on_collision:
        raise collision_error(env, cfg, collisions)
    return result


def late_obstacles(
    ex: Executor | None,
    planner: BestResponsePlanner,
    phi: dict[str, Trajectory],
    robot: str,
    now: float,
    cfg: SimConfig,
) -> list[Obstacle]:
    """The planning view for ``robot`` planning at ``now``: every other late robot's
    predicted remaining motion (from its progress) as an extra obstacle."""
    if ex is None:
        return []
    g: PrecedenceGraph = ex.graph
    out: list[Obstacle] = []
    resume = {}
    if cfg.view_stop_ends:  # what the bodies' ``delayed`` events said
        resume = {r: t for r in ex.bodies if (t := ex.resume_at(r, now)) is not None}
    fc = forecast(g, ex.entered, now, resume) if cfg.view_knock_on else {}
    for r, traj in sorted(phi.items()):
        if r == robot or r not in g.seq:
            continue
        out += late_view(
            planner, traj, g.seq[r], g.cur[r], ex.entered[r], now, cfg.view_late_s, fc.get(r)
        )
    return out
