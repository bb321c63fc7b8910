"""The thesis task stream, seeded.

N robots at distinct endpoints; each is assigned ``tasks_per_robot`` relocation tasks in
turn, each to a random endpoint that is nobody's current destination. The first task comes
after a random delay in [0, 30 s]; the next one when the previous destination is reached.
``destinations`` limits the endpoints a task may go to; the 2015 study's instances draw them
from the docks that are no robot's start (see :func:`docks_without_starts`).
A ``script`` (robot → list of goals) replaces the random goals, for scenario tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.messages import Task
from planner.environment import Environment


@dataclass
class StreamConfig:
    """The task stream and run limits shared by every simulated method (times in s)."""

    robots: int
    seed: int = 1
    tasks_per_robot: int = 4
    max_time: float = 600.0
    first_task_max_delay: float = 30.0
    starts: list[str] | None = None
    script: dict[str, list[str]] | None = None
    destinations: list[str] | None = None
    first_issue_at: dict[str, float] | None = None
    """Scenario tests: when these robots get their first task (instead of the random
    delay)."""


def docks_without_starts(env: Environment, starts: list[str]) -> list[str]:
    """The original instances' task docks: every endpoint except the robots' starts."""
    taken = set(starts)
    return [n for n in env.endpoint_names if n not in taken]


class ThesisTasks:
    """Task generator and bookkeeping for one run."""

    def __init__(
        self,
        env: Environment,
        robots: int,
        seed: int,
        tasks_per_robot: int = 4,
        first_max_delay: float = 30.0,
        starts: list[str] | None = None,
        script: dict[str, list[str]] | None = None,
        destinations: list[str] | None = None,
    ) -> None:
        names = env.endpoint_names
        if robots > len(names):
            raise ValueError(
                f"{robots} robots need {robots} endpoints; {env.name} has {len(names)}"
            )
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.robots = [f"r{i}" for i in range(robots)]
        if starts is None:
            idx = self.rng.choice(len(names), size=robots, replace=False)
            starts = [names[int(i)] for i in idx]
        if len(starts) != robots or len(set(starts)) != robots:
            raise ValueError("need one distinct start endpoint per robot")
        self._start = dict(zip(self.robots, starts, strict=True))
        self.destination = dict(self._start)
        self.delays = {r: float(self.rng.uniform(0, first_max_delay)) for r in self.robots}
        self.script = {r: list(g) for r, g in (script or {}).items()}
        unknown = set(self.script) - set(self.robots)
        if unknown:
            raise ValueError(f"script names unknown robots: {sorted(unknown)}")
        self.remaining = {
            r: len(self.script[r]) if script is not None else tasks_per_robot for r in self.robots
        }
        self.completed = 0
        self.total = sum(self.remaining.values())
        if destinations is not None:
            unknown_d = sorted(set(destinations) - set(names))
            if unknown_d:
                raise ValueError(f"unknown destination endpoint {unknown_d[0]!r}")
            if len(set(destinations)) < robots:
                raise ValueError(
                    f"{robots} robots need {robots} destinations; {len(set(destinations))} given"
                )
            names = list(dict.fromkeys(destinations))
        self._names = names
        self._before = dict(self._start)
        self._reissued: dict[str, int] = {}

    @classmethod
    def from_config(cls, env: Environment, cfg: StreamConfig) -> ThesisTasks:
        """The stream a :class:`StreamConfig` describes."""
        out = cls(
            env,
            cfg.robots,
            cfg.seed,
            cfg.tasks_per_robot,
            cfg.first_task_max_delay,
            cfg.starts,
            cfg.script,
            cfg.destinations,
        )
        for r, t in (cfg.first_issue_at or {}).items():
            if r not in out.delays:
                raise ValueError(f"first_issue_at names unknown robot {r!r}")
            out.delays[r] = t
        return out

    def start_of(self, robot: str) -> str:
        """The endpoint where ``robot`` starts."""
        return self._start[robot]

    def start_positions(self) -> dict[str, tuple[float, float]]:
        """Start coordinates of every robot."""
        return {r: self.env.endpoint_position(s) for r, s in self._start.items()}

    def first_issues(self) -> list[tuple[float, str]]:
        """(time, robot) of every robot's first task."""
        return sorted((t, r) for r, t in self.delays.items())

    def issue(self, robot: str, now: float) -> Task | None:
        """The next task for ``robot`` (None when it has had all of its tasks)."""
        if self.remaining[robot] <= 0:
            return None
        if robot in self.script:
            goal = self.script[robot].pop(0)
        else:
            taken = set(self.destination.values())
            free = [n for n in self._names if n not in taken]
            goal = free[int(self.rng.integers(len(free)))]
        self._before[robot] = self.destination[robot]
        self.destination[robot] = goal
        k = self.remaining[robot]
        self.remaining[robot] -= 1
        again = self._reissued.get(robot)
        tid = f"{robot}-t{k}" + (f"-r{again}" if again else "")
        # the thesis's stream replaces a refused task (reissue) rather than wait for it
        return Task(goal=goal, task_id=tid, if_busy="reject")

    def destination_before(self, robot: str) -> str:
        """Where ``robot`` was headed before its latest task (the task's start)."""
        return self._before[robot]

    def reissue(self, robot: str) -> None:
        """``robot`` refused its latest task (a stale view of the destinations, after a
        fault): it is owed another one, as a dispatcher would replace it."""
        self.destination[robot] = self._before[robot]
        self.remaining[robot] += 1
        self._reissued[robot] = self._reissued.get(robot, 0) + 1

    def on_arrival(self, robot: str, now: float) -> bool | None:
        """A task was completed; True if ``robot`` gets another one now."""
        self.completed += 1
        return True if self.remaining[robot] > 0 else None

    def all_done(self) -> bool:
        """Have all tasks been completed?"""
        return self.completed >= self.total
