"""Robots with their own clocks over the in-memory network (issue 26, item 4).

One robot's host clock reads ``true time + offset`` (:attr:`memnet.vnet.Host.offset`): its
node plans, commits and departs by that clock, as a robot on its own computer does. What
its *body* then does is replayed afterwards from every published trajectory, at the
virtual time it was published, through :class:`execution.executor.Executor`, the robot's
body keeping the same offset (:attr:`Executor.clock_offsets`):

* ``clock``: every body runs its plan by its own clock (no precedence): the skewed body
  runs its plan ``offset`` early or late, and may meet someone;
* ``precedence``: the bodies still start no occurrence before their own clock says, but
  enter one only once every conflicting occurrence planned before it has been left.

:func:`skew_run` judges one run: the plans pairwise in their written time (what the
protocol promises), and the executed bodies pairwise (what happened);
:func:`skew_search` counts the unsafe runs over many seeds. Pure: the virtual clock only.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from execution.executor import Executor
from execution.motion import executed_motion
from memnet.netsim import Fleet, NetSimConfig, run_netsim
from planner.collision import check_all
from planner.environment import Environment
from planner.trajectory import Trajectory

Execution = Literal["clock", "precedence"]


@dataclass(frozen=True)
class SkewResult:
    """One run with ``robot``'s clock ``offset`` s off, judged."""

    seed: int
    robot: str
    offset: float
    execution: Execution
    tasks: int
    done: int
    plan_collisions: int
    """Pairs of published trajectories that meet in their written time (0 always)."""
    body_collisions: int
    """Pairs of executed bodies that met."""
    deadlock: bool
    clock_events: int = 0
    """``clock`` events of the skewed robot (with the fleet's clock check on)."""
    moves_after_alert: int = 0
    """Trajectories the skewed robot published after its first ``clock`` event that move."""

    @property
    def safe(self) -> bool:
        """No plan conflict and no body collision."""
        return self.plan_collisions == 0 and self.body_collisions == 0


def replay(
    env: Environment,
    delta: float,
    starts: dict[str, tuple[float, float]],
    commits: Iterable[tuple[float, str, Trajectory]],
    offsets: dict[str, float],
    execution: Execution,
) -> tuple[dict[str, Trajectory], bool]:
    """Every body's executed motion from the commits ``(virtual time, robot, trajectory)``,
    bodies on their own clocks (``offsets``); and whether the bodies deadlocked."""
    ex = Executor(
        env.robot.radius, delta, precedence=execution == "precedence", clock_offsets=offsets
    )
    for r, (x, y) in starts.items():
        ex.start(r, Trajectory.stationary(x, y, 0.0))
    end = 0.0
    for t, r, traj in sorted(commits, key=lambda c: c[0]):
        ex.commit(r, traj, t)
        end = max(end, traj.end_time)
    ex.run_until(end + 600.0)  # a late body catches up; a blocked one stays blocked
    stuck = ex.deadlock() is not None or not all(ex.arrived(r) for r in starts)
    return {r: ex.executed(r) for r in starts}, stuck


def skew_run(
    env: Environment,
    cfg: NetSimConfig,
    robot: str,
    offset: float,
    execution: Execution,
) -> SkewResult:
    """Run the fleet with ``robot``'s clock ``offset`` s off and judge it."""
    commits: list[tuple[float, str, Trajectory]] = []
    starts: dict[str, tuple[float, float]] = {}
    seen: list[Fleet] = []

    def setup(fleet: Fleet) -> None:
        seen.append(fleet)
        fleet.net.hosts[robot].offset = offset
        starts.update(fleet.tasks.start_positions())
        fleet.on_commit = lambda r, t, traj: commits.append((t, r, traj))

    res, _ = run_netsim(env, cfg, setup=setup)
    planned: dict[str, list[Trajectory]] = {r: [] for r in starts}
    for _, r, traj in sorted(commits, key=lambda c: c[0]):
        planned[r].append(traj)
    plans = {r: executed_motion(planned[r], starts[r]) for r in starts}
    bodies, stuck = replay(env, cfg.delta, starts, commits, {robot: offset}, execution)
    alerts = [e.t for e in seen[0].events if e.robot == robot and e.kind == "clock"]
    first = alerts[0] - offset if alerts else float("inf")  # in virtual (true) time
    moves = sum(1 for t, r, tr in commits if r == robot and t > first and len(tr) > 1)
    return SkewResult(
        seed=cfg.seed,
        robot=robot,
        offset=offset,
        execution=execution,
        tasks=len(res.tasks),
        done=sum(1 for t in res.tasks if t["arrival"] is not None),
        plan_collisions=len(check_all(plans, env.robot.radius)),
        body_collisions=len(check_all(bodies, env.robot.radius)),
        deadlock=stuck,
        clock_events=len(alerts),
        moves_after_alert=moves,
    )


def skew_search(
    env: Environment,
    base: NetSimConfig,
    seeds: Iterable[int],
    offset: float,
    execution: Execution,
    robot: str = "r1",
) -> list[SkewResult]:
    """:func:`skew_run` for each seed (the same fleet and stream settings otherwise)."""
    from dataclasses import replace

    return [skew_run(env, replace(base, seed=s), robot, offset, execution) for s in seeds]


def main(argv: list[str] | None = None) -> int:
    """``python -m memnet.clocks``: one line per offset and execution."""
    import argparse

    from planner.envjson import load_environment

    p = argparse.ArgumentParser(prog="python -m memnet.clocks", description=__doc__)
    p.add_argument("--env", default="hall")
    p.add_argument("--robots", type=int, default=6)
    p.add_argument("--tasks", type=int, default=3, help="tasks per robot")
    p.add_argument("--seeds", type=int, default=40, help="schedules: seeds 1..N")
    p.add_argument("--offsets", default="0.1,0.3,1,-0.1,-0.3,-1", help="seconds, comma-separated")
    a = p.parse_args(argv)
    env = load_environment(a.env)
    base = NetSimConfig(robots=a.robots, seed=1, tasks_per_robot=a.tasks,
                        planning_cost="zero", max_time=300.0)  # fmt: skip
    for off in (float(x) for x in a.offsets.split(",")):
        for ex in ("clock", "precedence"):
            rs = skew_search(env, base, range(1, a.seeds + 1), off, ex)
            print(f"offset {off:+.1f} s, {ex:10s}: unsafe {sum(not r.safe for r in rs)}/{len(rs)}, "
                  f"plan conflicts {sum(r.plan_collisions for r in rs)}, body collisions "
                  f"{sum(r.body_collisions for r in rs)}, deadlocked "
                  f"{sum(r.deadlock for r in rs)}, tasks done {sum(r.done for r in rs)}/"
                  f"{sum(r.tasks for r in rs)}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
