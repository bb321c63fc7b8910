"""Fault-schedule search over the deployed robot: whole :class:`agents.robot.RobotNode`
fleets on the in-memory network (:mod:`memnet.netsim`), judged after every run.

A *schedule* is a small fleet (robots, site, task stream, seed) plus faults placed either
at a message step (the k-th message sent: drop it, duplicate it, crash its sender or its
recipient, freeze or cut off its recipient, split the fleet) or at random times (rates
of kills with restarts, freezes, blips of 0.3–1.9 s, group partitions, loss,
duplication, reordering, delay), operator roster changes (a robot removed, then added
back) and operator cancels of tasks (each lands while the task waits for the token, is
being planned, or is refused once committed). The *checker* says a schedule is unsafe
when any of these fails:

- **one user per lineage**: no two robots use the token of one lineage (an epoch and the
  robot that won its election) at the same time;
- **no stale departure**: every departure's plan was made against a Φ that held the
  trajectory every other robot was following at that moment;
- **no jump**: every departed trajectory starts where the body stands;
- **no collision**: the motion every body executed, checked pairwise with the exact judge
  (:func:`planner.collision.check_all`); a contact with a body halted by a power cut, of
  a robot on a plan committed before the fleet could know where that body stands, is
  counted apart (``halt_contacts``: a physical stop, which the protocol cannot undo).

:func:`exhaustive` tries every single fault at every step of a short run, and pairs of
faults a few steps apart; :func:`random_search` draws schedules from a seed;
:func:`storage_schedules` draws the storage cases of issue 25 (power cuts, lost disks,
site-wide cuts, torn writes; ``nosync``: the storage as it was before). Both return
:class:`Finding` s (empty: nothing unsafe) and count what they ran.
``cobra bench schedules`` runs them from the command line.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from memnet.netsim import Faults, Fleet, NetSimConfig, NetSimReport, run_netsim
from planner.environment import Environment
from planner.envjson import load_environment
from planner.terp import DELTA, TerpParams, TerpPlanner
from token_protocol.node import TokenConfig

STEP_FAULTS = ("drop", "dup", "crash-src", "crash-dst", "freeze-dst", "blip-dst", "split")
"""What an exhaustive schedule does at a message step."""
SMALL = dict(robots=3, tasks_per_robot=2, planning_cost="zero", max_time=90.0)
"""The exhaustive search's fleet: three robots, two tasks each."""
TOKEN = TokenConfig(regen_delay=0.3, heartbeat=1.0, watchdog=3.0, sticky=1.5)


@dataclass(frozen=True)
class Schedule:
    """One run to judge: the fleet and what goes wrong."""

    env: str
    seed: int
    robots: int
    tasks: int
    faults: str = ""
    steps: tuple[tuple[int, str, float], ...] = ()
    """(message step, fault, duration s)."""
    roster: tuple[tuple[float, str, str], ...] = ()
    """(time, "add"/"remove", robot): the operator's changes."""
    max_time: float = 90.0

    def describe(self) -> str:
        """One line to reproduce it."""
        parts = [f"{self.env} seed={self.seed} robots={self.robots} tasks={self.tasks}"]
        if self.faults:
            parts.append(f"faults={self.faults}")
        if self.steps:
            parts.append("steps=" + ";".join(f"{k}:{f}/{d:g}" for k, f, d in self.steps))
        if self.roster:
            parts.append("roster=" + ";".join(f"{t:g}:{op}:{r}" for t, op, r in self.roster))
        return " ".join(parts)


@dataclass(frozen=True)
class Finding:
    """An unsafe schedule and what the checker saw."""

    schedule: Schedule
    what: str


@dataclass
class Tally:
    """What a search ran."""

    runs: int = 0
    kills: int = 0
    freezes: int = 0
    blips: int = 0
    splits: int = 0
    roster_changes: int = 0
    elections: int = 0
    cancels: int = 0
    cancelled: int = 0
    powercuts: int = 0
    interlocks: int = 0
    halt_contacts: int = 0
    """Runs with a contact against a body halted by a power cut (not unsafe: see
    :attr:`memnet.netsim.NetSimReport.halt_contacts`)."""
    tasks_done: int = 0
    tasks: int = 0
    findings: list[Finding] = field(default_factory=list)

    def add(self, rep: NetSimReport, done: int, total: int) -> None:
        """Count one run."""
        self.runs += 1
        self.kills += rep.kills
        self.freezes += rep.freezes
        self.blips += rep.blips
        self.splits += rep.splits
        self.roster_changes += rep.roster_changes
        self.elections += rep.elections
        self.cancels += rep.cancels
        self.cancelled += rep.cancelled
        self.powercuts += rep.powercuts
        self.interlocks += rep.interlocks
        self.halt_contacts += bool(rep.halt_contacts)
        self.tasks_done += done
        self.tasks += total


def verdict(rep: NetSimReport) -> str | None:
    """Why a run is unsafe (None: it is not)."""
    if rep.overlaps:
        a, b, lin, t = rep.overlaps[0]
        return f"{a} and {b} both used lineage {lin} at t={t:.3f}"
    if rep.stale:
        r, other, t = rep.stale[0]
        return f"{r} departed at t={t:.3f} on a plan that did not see {other}'s trajectory"
    if rep.jumps:
        r, t, m = rep.jumps[0]
        return f"{r}'s trajectory at t={t:.3f} starts {m:.2f} m from its body"
    if rep.collisions:
        a, b, t, d = rep.collisions[0]
        return f"{a} and {b} collide at t={t:.3f}"
    return None


_ENVS: dict[str, tuple[Environment, TerpPlanner]] = {}


def _env(name: str) -> tuple[Environment, TerpPlanner]:
    """The site and its planner, built once per process."""
    if name not in _ENVS:
        env = load_environment(name)
        params = TerpParams(delta=DELTA, radius=env.robot.radius, vmax=env.robot.vmax)
        _ENVS[name] = (env, TerpPlanner(env.roadmap, params, clock=time.monotonic))
    return _ENVS[name]


def run(s: Schedule, tally: Tally) -> Finding | None:
    """Run one schedule; count it in ``tally``; its finding, if unsafe."""
    cfg = NetSimConfig(robots=s.robots, seed=s.seed, tasks_per_robot=s.tasks,
                       planning_cost="zero", max_time=s.max_time,
                       faults=Faults.parse(s.faults), token=TOKEN)  # fmt: skip
    env, planner = _env(s.env)
    try:
        res, rep = run_netsim(env, cfg, planner, setup=partial(_arm, s))
    except RuntimeError as exc:  # a livelock: not unsafe, but a finding all the same
        tally.runs += 1
        f = Finding(s, f"livelock: {exc}")
        tally.findings.append(f)
        return f
    done = sum(1 for t in res.tasks if t["arrival"] is not None)
    tally.add(rep, done, s.robots * s.tasks)
    why = verdict(rep)
    if why is None:
        return None
    f = Finding(s, why)
    tally.findings.append(f)
    return f


def _arm(s: Schedule, fleet: Fleet) -> None:
    """Place the schedule's faults and roster changes on the fleet."""
    by_step: dict[int, list[tuple[str, float]]] = {}
    for k, kind, d in s.steps:
        by_step.setdefault(k, []).append((kind, d))

    def tap(step: int, src: str, dst: str) -> str | None:
        out = None
        for kind, d in by_step.get(step, []):
            if kind in ("drop", "dup"):
                out = kind
            elif kind == "crash-src":
                fleet.net.at(fleet.net.now, None, partial(fleet.inject, "kill", src, d))
            elif kind == "crash-dst":
                fleet.net.at(fleet.net.now, None, partial(fleet.inject, "kill", dst, d))
            elif kind == "freeze-dst":
                fleet.net.at(fleet.net.now, None, partial(fleet.inject, "freeze", dst, d))
            elif kind == "blip-dst":
                fleet.net.at(fleet.net.now, None, partial(fleet.inject, "blip", dst, d))
            elif kind == "split":
                fleet.net.at(fleet.net.now, None, partial(fleet.inject, "split", src, d))
        return out

    if by_step:
        fleet.net.tap = tap
    for t, op, robot in s.roster:
        fleet.net.at(t, None, partial(fleet.roster, op, robot))


def messages_of(s: Schedule) -> int:
    """How many messages the schedule's run sends without its step faults."""
    seen = [0]

    def count(fleet: Fleet) -> None:
        def tap(step: int, src: str, dst: str) -> None:
            seen[0] = step + 1

        fleet.net.tap = tap

    cfg = NetSimConfig(robots=s.robots, seed=s.seed, tasks_per_robot=s.tasks,
                       planning_cost="zero", max_time=s.max_time, token=TOKEN)  # fmt: skip
    env, planner = _env(s.env)
    run_netsim(env, cfg, planner, setup=count)
    return seen[0]


DURATION = {"crash-src": 2.0, "crash-dst": 2.0, "freeze-dst": 3.0, "blip-dst": 1.2, "split": 4.0}
"""How long each step fault lasts (s): longer than the lease for a freeze and a split, so
liveliness changes too; a blip shorter, so it does not."""


def exhaustive_schedules(
    env: str = "hall",
    seed: int = 0,
    pairs_within: int = 4,
    pair_stride: int = 3,
    tasks: int = SMALL["tasks_per_robot"],  # type: ignore[assignment]
) -> Iterator[Schedule]:
    """Every single step fault at every step of the small run, then every pair of faults
    (of the kinds that lose or break something) ``1..pairs_within`` steps apart, the
    first at every ``pair_stride``-th step."""
    base = Schedule(env, seed, SMALL["robots"], tasks)  # type: ignore[arg-type]
    m = messages_of(base)
    for k in range(m):
        for kind in STEP_FAULTS:
            yield Schedule(base.env, seed, base.robots, base.tasks,
                           steps=((k, kind, DURATION.get(kind, 0.0)),))  # fmt: skip
    hard = ("drop", "crash-src", "crash-dst", "freeze-dst", "blip-dst")
    for k in range(0, m, pair_stride):
        for gap in range(1, pairs_within + 1):
            for a in hard:
                for b in hard:
                    steps = ((k, a, DURATION.get(a, 0.0)), (k + gap, b, DURATION.get(b, 0.0)))
                    yield Schedule(base.env, seed, base.robots, base.tasks, steps=steps)


def random_schedules(n: int, seed: int = 0) -> Iterator[Schedule]:
    """``n`` schedules drawn from ``seed``: 3–5 robots, hall or office, a random mix of
    kills with restarts, freezes, blips of 0.3–1.9 s, group partitions, message faults
    (at high rates: every robot meets several faults, often two at once), in one of
    four a robot removed from the roster and added back, and in one of three the
    operator cancelling tasks (drawn apart, so the other faults of schedule ``i`` stay
    what they were before cancels were added)."""
    rng = random.Random(seed)
    for i in range(n):
        crng = random.Random(f"cancel-{seed}-{i}")
        robots = rng.randint(3, 5)
        parts = []
        if rng.random() < 0.7:
            parts.append(f"kill:{rng.uniform(0.5, 3):.2f}/{rng.uniform(0.5, 4):.2f}")
        if rng.random() < 0.5:
            parts.append(f"freeze:{rng.uniform(0.5, 3):.2f}/{rng.uniform(0.5, 4):.2f}")
        if rng.random() < 0.7:
            parts.append(f"blip:{rng.uniform(0.3, 1.9):.2f}s@{rng.uniform(0.5, 4):.2f}")
        if rng.random() < 0.5:
            parts.append(f"split:{rng.uniform(0.3, 6):.2f}s@{rng.uniform(0.5, 4):.2f}")
        for name, top in (("loss", 0.3), ("dup", 0.3), ("reorder", 0.5)):
            if rng.random() < 0.5:
                parts.append(f"{name}:{rng.uniform(0, top):.2f}")
        if rng.random() < 0.3:
            parts.append(f"delay:1-{rng.randint(5, 300)}ms")
        if crng.random() < 1 / 3:
            parts.append(f"cancel:{crng.uniform(0.1, 0.5):.2f}/{crng.choice((0.02, 0.2, 2)):g}")
        roster: tuple[tuple[float, str, str], ...] = ()
        if rng.random() < 0.25:
            victim = f"r{rng.randrange(robots)}"
            t = rng.uniform(2, 30)
            roster = ((t, "remove", victim), (t + rng.uniform(1, 20), "add", victim))
        yield Schedule(rng.choice(("hall", "office")), seed * 1_000_003 + i, robots,
                       rng.randint(1, 3), ",".join(parts), roster=roster,
                       max_time=120.0)  # fmt: skip


STORAGE_CASES = ("powercut", "lostdisk", "sitecut", "torn")
"""The storage faults of :func:`storage_schedules` (:mod:`memnet.netsim`)."""


def storage_schedules(n: int, case: str, seed: int = 0, nosync: bool = False) -> Iterator[Schedule]:
    """``n`` schedules of storage fault ``case`` (one of :data:`STORAGE_CASES`) drawn from
    ``seed``: 3–5 robots, hall or office, 1–3 tasks each, cuts at 1–3 per robot and
    minute (site-wide: 0.5–2 per minute) lasting 0.5–4 s, with light message loss and
    reordering in half of them; ``nosync`` runs each as the storage was before issue 25
    (the same draws)."""
    if case not in STORAGE_CASES:
        raise ValueError(f"unknown storage case {case!r} ({', '.join(STORAGE_CASES)})")
    rng = random.Random(f"storage-{case}-{seed}")
    for i in range(n):
        robots = rng.randint(3, 5)
        lo, hi = (0.5, 2.0) if case == "sitecut" else (1.0, 3.0)
        parts = [f"{case}:{rng.uniform(lo, hi):.2f}/{rng.uniform(0.5, 4):.2f}"]
        if rng.random() < 0.5:
            parts += [f"loss:{rng.uniform(0, 0.1):.2f}", f"reorder:{rng.uniform(0, 0.3):.2f}"]
        if nosync:
            parts.append("nosync")
        yield Schedule(rng.choice(("hall", "office")), seed * 1_000_003 + i, robots,
                       rng.randint(1, 3), ",".join(parts), max_time=120.0)  # fmt: skip


def search(
    schedules: Iterable[Schedule],
    progress: Callable[[Tally], None] | None = None,
    every: int = 500,
    workers: int = 1,
) -> Tally:
    """Run every schedule (in ``workers`` processes); ``progress`` every ``every`` runs."""
    tally = Tally()
    if workers <= 1:
        for s in schedules:
            run(s, tally)
            if progress is not None and tally.runs % every == 0:
                progress(tally)
        return tally
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers) as pool:
        for part in pool.map(_run_one, schedules, chunksize=16):
            _merge(tally, part)
            if progress is not None and tally.runs % every == 0:
                progress(tally)
    return tally


def _run_one(s: Schedule) -> Tally:
    t = Tally()
    run(s, t)
    return t


def _merge(into: Tally, part: Tally) -> None:
    for name in ("runs", "kills", "freezes", "blips", "splits", "roster_changes", "elections",
                 "cancels", "cancelled", "powercuts", "interlocks", "halt_contacts", "tasks_done",
                 "tasks"):  # fmt: skip
        setattr(into, name, getattr(into, name) + getattr(part, name))
    into.findings += part.findings


def summary(t: Tally) -> dict[str, Any]:
    """The figures of a search, for people and for BENCHMARKS.md."""
    return {
        "schedules": t.runs,
        "unsafe": len(t.findings),
        "kills": t.kills,
        "freezes": t.freezes,
        "blips": t.blips,
        "splits": t.splits,
        "roster_changes": t.roster_changes,
        "elections": t.elections,
        "cancels": t.cancels,
        "cancelled": t.cancelled,
        "powercuts": t.powercuts,
        "interlocks": t.interlocks,
        "halt_contact_runs": t.halt_contacts,
        "tasks_done": t.tasks_done,
        "tasks": t.tasks,
        "findings_by_kind": _kinds(t.findings),
        "first_findings": [f"{f.schedule.describe()}: {f.what}" for f in t.findings[:5]],
    }


def _kinds(findings: list[Finding]) -> dict[str, int]:
    """How many findings of each kind (the checker's first complaint per schedule)."""
    words = (("both used", "overlap"), ("did not see", "stale"), ("starts", "jump"),
             ("collide", "collision"), ("livelock", "livelock"))  # fmt: skip
    out: dict[str, int] = {}
    for f in findings:
        kind = next((k for w, k in words if w in f.what), "other")
        out[kind] = out.get(kind, 0) + 1
    return out
