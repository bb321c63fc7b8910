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
    edge: str = ""
    """One of :data:`EDGES` (a member that is slow, removed, dying...), on robot ``victim``."""
    victim: str = ""
    edge_t: float = 0.0
    """When the edge fault starts (s)."""

    def describe(self) -> str:
        """One line to reproduce it."""
        parts = [f"{self.env} seed={self.seed} robots={self.robots} tasks={self.tasks}"]
        if self.edge:
            parts.append(f"edge={self.edge}:{self.victim}@{self.edge_t:g}")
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
    stalls: int = 0
    """Edge schedules (:data:`EDGES`) in which a member's tasks were not done at the end."""
    removed_grants: int = 0
    """Edge schedules in which a removed robot was granted the token after its removal."""
    removed_departures: int = 0
    """... and departed on a plan after its removal."""
    findings: list[Finding] = field(default_factory=list)
    stuck: list[Finding] = field(default_factory=list)
    """Edge schedules that stalled or served a removed robot (:func:`stuck`)."""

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


def stuck(rep: NetSimReport) -> str | None:
    """Why an edge schedule failed its liveness and membership targets (None: it did
    not): a member's tasks undone at the end, a removed robot granted the token."""
    if rep.removed_grants:
        r, t = rep.removed_grants[0]
        return f"removed {r} was granted the token at t={t:.3f}"
    if rep.stalled:
        return "stall: tasks of " + ",".join(rep.stalled) + " not done"
    return None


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
    if s.edge:
        tally.stalls += 1 if rep.stalled else 0
        tally.removed_grants += 1 if rep.removed_grants else 0
        tally.removed_departures += 1 if rep.removed_departures else 0
        why_stuck = stuck(rep)
        if why_stuck is not None:
            tally.stuck.append(Finding(s, why_stuck))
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
    if s.edge:
        _arm_edge(s, fleet)


EDGES = (
    "slow-acceptor",
    "late-answers",
    "slow-link",
    "dying-link",
    "remove-running",
    "die-in-verdict",
    "holder-roster-kill",
    "lost-handover-restart",
)
"""The membership and slow-member schedules (issue 25): one acceptor answers 1 s late
(0.5 s more each way on its link); one only sends its answers 1 s late; one robot's link
adds 0.3–0.6 s each way; from a time on, one adds 1.5–2.5 s each way (answers come
after every query window: it is as good as gone, but alive); a robot removed by the
operator keeps running;
a robot dies for good while its plan waits for its verdict, and the operator removes it
(saying where its body stopped); a roster change stored by the holder alone, the holder
killed, then another change; a robot restarted, then every handover to it lost for 3 s
(its sender settles it by an election)."""


def _arm_edge(s: Schedule, fleet: Fleet) -> None:
    """Place one edge fault (:data:`EDGES`) on ``s.victim`` from ``s.edge_t`` on."""
    from token_protocol.token_messages import Accept, Handover

    v, t0, net = s.victim, s.edge_t, fleet.net
    rng = random.Random(f"edge-{s.seed}")
    if s.edge == "slow-acceptor":
        net.slow[v] = (0.5, 0.5)  # every answer of it comes 1 s after the query
    elif s.edge == "late-answers":
        net.late[v] = 1.0  # only its answers wait (it hears everything in time)
    elif s.edge == "slow-link":
        net.slow[v] = (0.3, 0.6)
    elif s.edge == "dying-link":
        net.at(t0, None, lambda: net.slow.__setitem__(v, (1.5, 2.5)))
        fleet.out.add(v)  # it cannot commit in time any more: only the others must go on
    elif s.edge == "remove-running":
        net.at(t0, None, partial(fleet.roster, "remove", v))
    elif s.edge == "die-in-verdict":
        armed = [True]

        def dying(src: str, dst: str, msg: object) -> str | None:
            node = fleet.nodes[src].token
            if src == v and armed[0] and net.now >= t0 and isinstance(msg, Accept):
                if node.verdict_pending:
                    armed[0] = False
                    after = rng.uniform(0.0, 0.05)  # some of its accepts leave, some not
                    net.at(net.now + after, None, partial(fleet.inject, "die", v, 0.0))
                    later = net.now + after + rng.uniform(1.0, 5.0)
                    net.at(later, None, lambda: fleet.roster("remove", v, fleet.body_at(v)))
            return None

        fleet.query_filter = dying
    elif s.edge == "holder-roster-kill":
        others = [r for r in fleet.robots if r != v]
        first, second = rng.choice(others), v
        net.at(t0, None, partial(fleet.roster, "remove", first))
        state: dict[str, tuple[str, int]] = {}

        def alone(src: str, dst: str, msg: object) -> str | None:
            if not isinstance(msg, Accept) or net.now < t0:
                return None
            if "op1" not in msg.token.roster_done:
                return None
            if not state:  # the holder proposing the change: it stores it alone
                state["holder"] = (src, fleet.incarnation[src])
                net.at(net.now, None, partial(fleet.inject, "kill", src, rng.uniform(1.0, 6.0)))
                later = net.now + rng.uniform(0.5, 4.0)
                net.at(later, None, partial(fleet.roster, "remove", second))
            return "drop" if state["holder"] == (src, fleet.incarnation[src]) else None

        fleet.query_filter = alone
    elif s.edge == "lost-handover-restart":
        net.at(t0, None, partial(fleet.inject, "kill", v, rng.uniform(0.5, 3.0)))
        lost_from: list[float] = []

        def lost(src: str, dst: str, msg: object) -> str | None:
            if dst != v or fleet.incarnation[v] == 0 or not isinstance(msg, Handover):
                return None
            if not lost_from:
                lost_from.append(net.now)  # the new incarnation's first handover
            return "drop" if net.now < lost_from[0] + 3.0 else None

        fleet.query_filter = lost
    else:
        raise ValueError(f"unknown edge schedule {s.edge!r} (one of {', '.join(EDGES)})")


def edge_schedules(kind: str, n: int = 40, seed: int = 25) -> Iterator[Schedule]:
    """``n`` schedules of the edge fault ``kind`` (:data:`EDGES`): 4–5 robots (5 for the
    acceptor faults), hall or office, 2–3 tasks each, no other fault; the victim and the
    time drawn from ``seed``."""
    if kind not in EDGES:
        raise ValueError(f"unknown edge schedule {kind!r} (one of {', '.join(EDGES)})")
    rng = random.Random(f"{kind}-{seed}")
    for i in range(n):
        robots = (
            5
            if kind in ("slow-acceptor", "late-answers", "holder-roster-kill")
            else rng.randint(4, 5)
        )
        victim = f"r{rng.randrange(robots)}"
        yield Schedule(rng.choice(("hall", "office")), seed * 1_000_003 + i, robots,
                       rng.randint(2, 3), edge=kind, victim=victim,
                       edge_t=rng.uniform(1.0, 15.0), max_time=150.0)  # fmt: skip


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
                 "tasks", "stalls", "removed_grants", "removed_departures"):  # fmt: skip
        setattr(into, name, getattr(into, name) + getattr(part, name))
    into.findings += part.findings
    into.stuck += part.stuck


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
        "stalls": t.stalls,
        "removed_grants": t.removed_grants,
        "removed_departures": t.removed_departures,
        "findings_by_kind": _kinds(t.findings),
        "first_findings": [f"{f.schedule.describe()}: {f.what}" for f in t.findings[:5]],
        "first_stuck": [f"{f.schedule.describe()}: {f.what}" for f in t.stuck[:5]],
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
