"""Per-robot precedence graphs under late, lost and reordered messages (issue 26).

With ROS 2 bodies there is no world: each robot keeps its own precedence graph
(:class:`execution.tracking.BodyTracker`), fed with every committed trajectory and every
other body's progress as its network delivers them, and derives its own body's progress
from (noisy) poses. Two robots' graphs differ whenever a message is late: is each
conflicting pair still ordered alike, so that no two bodies are ever in conflicting
occurrences at once? This module searches for a counter-example instead of trusting one.

One *schedule*: a fleet run over the in-memory network (:func:`memnet.netsim.run_netsim`,
planned with ``radius + margin``) records every commit and its virtual time; then every
robot's body is replayed, each with its own tracker, on a 20 Hz step:

* **commits** reach every robot's tracker (its own too) after a random delay, in order
  per sender and receiver (Zenoh's reliable channel), at most ``commit_delay`` late;
* **progress** (the index its body left) goes out when a body leaves an occurrence and
  ``progress_hz`` times a second; each copy to each robot is lost with probability
  ``loss``, late by a random delay, and with probability ``late_p`` late by up to
  ``late_max`` s (so copies overtake each other: reordered);
* **bodies** drive their allowed part, never ahead of its stamps, at a speed factor drawn
  per piece (``slow_p`` of the pieces between ``slow`` and 1), stop at random
  (``stop_rate`` per second, ``stop_len`` s), skip planned waits when late, and report a
  pose with Gaussian noise (σ ``noise``); the tracker sees the noisy pose, the judge the
  true one.

With ``--switch yield`` the trackers switch orders by yields (:mod:`execution.tracking`);
``--switch take`` is the search's control (a waiting robot takes a swap unheard: unsafe).

The judge (:func:`planner.collision.check_all`) checks every pair of executed bodies
exactly, at the radius without the margin (the margin absorbs noise and reach, as on a
real fleet). :func:`tracked_search` runs many schedules; ``python -m memnet.tracked``
prints the tally. Pure: no clock, no I/O.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

from execution.motion import executed_motion
from execution.tracking import BodyTracker, TrackingConfig
from memnet.netsim import Fleet, NetSimConfig, run_netsim
from planner.collision import check_all
from planner.environment import Environment, with_margin
from planner.trajectory import Trajectory

Commit = tuple[float, str, Trajectory]


@dataclass(frozen=True)
class LagFaults:
    """What the network and the bodies do to one replay (seconds, metres)."""

    loss: float = 0.2
    progress_delay: tuple[float, float] = (0.002, 0.15)
    late_p: float = 0.1
    late_max: float = 3.0
    commit_delay: float = 0.3
    """Largest delay of a commit to another robot's graph."""
    own_delay: float = 0.02
    """Largest delay of a commit to its own robot's graph (in process)."""
    slow_p: float = 0.2
    slow: float = 0.3
    slow_robots: tuple[str, ...] = ()
    """Only these robots' bodies are slowed (empty: every robot's)."""
    stop_rate: float = 0.02
    stop_len: tuple[float, float] = (0.5, 6.0)
    stops: tuple[tuple[str, float, float], ...] = ()
    """Scripted stops besides: (robot, from, seconds)."""
    noise: float = 0.02
    progress_hz: float = 2.0
    dt: float = 0.1
    stall: float = 120.0
    """A replay in which no body left an occurrence for this long ends (stuck)."""

    def describe(self) -> str:
        """One line."""
        return (f"loss={self.loss:g} late={self.late_p:g}/{self.late_max:g}s "
                f"commit<={self.commit_delay:g}s slow={self.slow_p:g}x{self.slow:g} "
                f"stops={self.stop_rate:g}/s noise={self.noise:g}")  # fmt: skip


NO_FAULTS = LagFaults(loss=0.0, late_p=0.0, commit_delay=0.02, slow_p=0.0, stop_rate=0.0,
                      noise=0.0)  # fmt: skip
"""Nothing lost, nothing late beyond 20 ms, bodies on time (liveness of the graphs alone)."""


def draw_faults(rng: random.Random, commit_delay: float = 0.3) -> LagFaults:
    """A random mix of faults (the search's schedules)."""
    return LagFaults(
        loss=rng.choice((0.0, 0.2, 0.5, 0.8)),
        late_p=rng.choice((0.0, 0.1, 0.3)),
        late_max=rng.choice((1.0, 3.0, 8.0)),
        commit_delay=rng.uniform(0.0, commit_delay),
        slow_p=rng.choice((0.0, 0.2, 0.5)),
        slow=rng.uniform(0.1, 0.8),
        stop_rate=rng.choice((0.0, 0.02, 0.1)),
        noise=rng.choice((0.0, 0.02)),
    )


@dataclass
class _Body:
    tracker: BodyTracker
    x: float
    y: float
    tau: float = -math.inf
    """Planned time the body has reached along its own occurrences."""
    speed: float = 1.0
    piece: int = -1
    stop_until: float = -math.inf
    next_progress: float = 0.0
    ahead: tuple[int, int, float, int] | None = None
    """The occurrence the body was in at the last step, its end and what came after it."""
    knots: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class TrackedResult:
    """One replay, judged."""

    seed: int
    faults: LagFaults
    body_collisions: list[tuple[str, str, float, float]]
    plan_collisions: int
    stuck: list[str]
    """Robots whose bodies did not reach the end of their last plan (liveness)."""
    messages: int
    lost: int
    commit_lead: float
    """The shortest time from a commit to its trajectory's start (s)."""
    prolongation: dict[str, float] = field(default_factory=dict)
    """Per robot that finished: when its body reached its last park, less when its plan
    did (s)."""
    switches: int = 0
    """Meetings turned round in the robots' graphs (by their yielders, or taken)."""
    heard: int = 0
    """Yields applied to other robots' graphs."""

    @property
    def safe(self) -> bool:
        """No two executed bodies met, no two plans conflict."""
        return not self.body_collisions and self.plan_collisions == 0

    def describe(self) -> str:
        """One line to reproduce and read it."""
        c = self.body_collisions[0] if self.body_collisions else None
        hit = f" first contact {c[0]}-{c[1]} at {c[2]:.2f} s, {c[3]:.3f} m" if c else ""
        return f"seed={self.seed} {self.faults.describe()}{hit}"


def _position(t: BodyTracker, tau: float) -> tuple[float, float] | None:
    """Where the own plan is at planned time ``tau`` (None: no plan yet)."""
    seq = t.graph.seq.get(t.robot)
    if not seq:
        return None
    i = max(0, t.graph.cur[t.robot] - 2)
    while i + 1 < len(seq) and seq[i + 1].t0 <= tau:
        i += 1
    o = seq[i]
    if not o.moving or o.t1 <= o.t0:
        return o.b if tau >= o.t1 else o.a
    u = min(1.0, max(0.0, (tau - o.t0) / (o.t1 - o.t0)))
    return (o.a[0] + u * (o.b[0] - o.a[0]), o.a[1] + u * (o.b[1] - o.a[1]))


def replay(
    starts: dict[str, tuple[float, float]],
    commits: Iterable[Commit],
    radius: float,
    delta: float,
    faults: LagFaults,
    seed: int,
    tracking: TrackingConfig | None = None,
    until: float | None = None,
    arrivals: dict[str, float] | None = None,
    counts: dict[str, int] | None = None,
) -> tuple[dict[str, Trajectory], list[str], int, int]:
    """Every body's executed motion, each robot on its own graph (see the module
    docstring); also the robots that did not finish, messages sent and lost.
    ``arrivals`` (if given) gets when each body last reached the park of its plan,
    ``counts`` the meetings turned round (``switches``) and yields heard (``heard``)."""
    rng = random.Random(seed)
    cfg = tracking or TrackingConfig()
    f = faults
    bodies = {
        r: _Body(BodyTracker(r, radius, delta, cfg), x, y, knots=[(0.0, x, y)])
        for r, (x, y) in starts.items()
    }
    queue: list[tuple[float, int, str, str, object]] = []
    n = 0
    fifo: dict[tuple[str, str], float] = {}
    end = 0.0
    for t, r, traj in sorted(commits, key=lambda c: c[0]):
        end = max(end, traj.end_time)
        for dst in bodies:
            late = f.own_delay if dst == r else f.commit_delay
            at = max(fifo.get((r, dst), 0.0), t + rng.uniform(0.0, late))
            fifo[(r, dst)] = at
            heapq.heappush(queue, (at, n, dst, r, traj))
            n += 1
    sent = lost = 0

    def progress(src: str, now: float) -> None:
        nonlocal n, sent, lost
        tr = bodies[src].tracker
        left = tr.left()
        ys = tr.yields_out()
        for dst in bodies:
            if dst == src:
                continue
            sent += 1
            if rng.random() < f.loss:
                lost += 1
                continue
            d = rng.uniform(*f.progress_delay)
            if rng.random() < f.late_p:
                d += rng.uniform(0.0, f.late_max)
            heapq.heappush(queue, (now + d, n, dst, src, (left, tr.seen.get(dst), ys)))
            n += 1

    stop = (until if until is not None else end + 900.0) + 1e-9
    switch = cfg.switching != "off"
    arrived: dict[str, float] = {} if arrivals is None else arrivals
    now = 0.0
    steps = 0
    moved = 0.0
    while now <= stop and now - max(moved, end) <= f.stall:
        while queue and queue[0][0] <= now:
            _, _, dst, src, what = heapq.heappop(queue)
            tr = bodies[dst].tracker
            if isinstance(what, Trajectory):
                tr.commit(src, what)
                if src != dst:
                    progress(dst, now)  # its acknowledgement, at once (as ros2_edge.body)
            else:
                assert isinstance(what, tuple)
                tr.reported(src, what[0], what[1], what[2])
        for r, b in bodies.items():
            if switch:
                b.tracker.consider_yields(now)
            _drive(b, now, f, rng)
            nx = b.x + (rng.gauss(0.0, f.noise) if f.noise else 0.0)
            ny = b.y + (rng.gauss(0.0, f.noise) if f.noise else 0.0)
            left = b.tracker.pose(now, nx, ny)
            moved = now if left else moved
            if left and _parked(b):
                arrived[r] = now
            if left or now >= b.next_progress:
                b.next_progress = now + 1.0 / f.progress_hz
                progress(r, now)
        steps += 1
        now = steps * f.dt
        if now > end and not queue and all(_parked(b) for b in bodies.values()):
            break
    stuck = sorted(r for r, b in bodies.items() if not _parked(b))
    executed = {r: Trajectory(b.knots).simplified() for r, b in bodies.items()}
    if counts is not None:
        counts["switches"] = sum(b.tracker.graph.switches for b in bodies.values())
        counts["heard"] = sum(len(b.tracker.heard) for b in bodies.values())
    return executed, stuck, sent, lost


def _parked(b: _Body) -> bool:
    """Has the body reached (and its tracker entered) the park of its last plan?"""
    t = b.tracker
    seq = t.graph.seq.get(t.robot)
    return not seq or t.graph.cur[t.robot] == len(seq) - 1


def _drive(b: _Body, now: float, f: LagFaults, rng: random.Random) -> None:
    """One step of the body: along its plan by planned time, never past the end of its
    allowed part nor ahead of the clock; slower on some pieces, stopped at times."""
    t = b.tracker
    if t.robot not in t.graph.seq:
        b.knots.append((now, b.x, b.y))
        return
    if f.stop_rate and now >= b.stop_until and rng.random() < f.stop_rate * f.dt:
        b.stop_until = now + rng.uniform(*f.stop_len)
    for who, t0, d in f.stops:
        if who == t.robot and t0 <= now < t0 + d:
            b.stop_until = max(b.stop_until, t0 + d)
    seq, c = t.graph.seq[t.robot], t.graph.cur[t.robot]
    if b.tau == -math.inf:
        b.tau = seq[c].t0
    # the body is in occurrence c: if a new trajectory (acknowledged late) made c end
    # before the planned time it has reached, or replaced what came after c, it goes on
    # from c's end, late, not from where the plan is by then (it would jump there); else
    # it may be a little into c + 1 before its tracker sees it leave c
    ahead = (c, id(seq[c]), seq[c].t1, id(seq[c + 1]) if c + 1 < len(seq) else 0)
    if b.ahead is not None and b.ahead[0] == c and b.ahead != ahead:
        b.tau = min(b.tau, seq[c].t1)
    b.ahead = ahead
    if now >= b.stop_until:
        end = c if t.hold(now) is not None else t.allowed_end(now)
        t_end = seq[end].t1
        i = c
        while i + 1 < len(seq) and seq[i + 1].t0 <= b.tau:
            i += 1
        if i != b.piece:
            b.piece = i
            slowed = not f.slow_robots or t.robot in f.slow_robots
            b.speed = rng.uniform(f.slow, 1.0) if slowed and rng.random() < f.slow_p else 1.0
        o = seq[i]
        if o.moving:
            tau = b.tau + b.speed * f.dt
        else:  # a late body cuts its planned waits short, never the pieces after them
            tau = min(o.t1, b.tau + b.speed * f.dt) if o.t1 > o.t0 else o.t1
            tau = max(tau, min(o.t1, now))
        b.tau = max(b.tau, min(tau, now, t_end))
    p = _position(t, b.tau)
    if p is not None:
        b.x, b.y = p
    b.knots.append((now, b.x, b.y))


def tracked_run(
    env: Environment,
    cfg: NetSimConfig,
    faults: LagFaults,
    margin: float = 0.1,
    tracking: TrackingConfig | None = None,
) -> TrackedResult:
    """Plan a fleet with ``radius + margin`` over the in-memory network, replay it on
    per-robot graphs under ``faults`` and judge it at the radius."""
    commits: list[Commit] = []
    starts: dict[str, tuple[float, float]] = {}

    def setup(fleet: Fleet) -> None:
        starts.update(fleet.tasks.start_positions())
        fleet.on_commit = lambda r, t, traj: commits.append((t, r, traj))

    wide = with_margin(env, margin)
    run_netsim(wide, cfg, setup=setup)
    planned: dict[str, list[Trajectory]] = {r: [] for r in starts}
    for _, r, traj in sorted(commits, key=lambda c: c[0]):
        planned[r].append(traj)
    plans = {r: executed_motion(planned[r], starts[r]) for r in starts}
    full = [(0.0, r, Trajectory.stationary(x, y, 0.0)) for r, (x, y) in starts.items()]
    arrivals: dict[str, float] = {}
    counts: dict[str, int] = {}
    bodies, stuck, sent, lost = replay(
        starts, full + commits, wide.robot.radius, cfg.delta, faults, cfg.seed, tracking,
        arrivals=arrivals, counts=counts,
    )  # fmt: skip
    lead = min((tr.start_time - t for t, _, tr in commits if len(tr) > 1), default=math.inf)
    return TrackedResult(
        seed=cfg.seed,
        faults=faults,
        body_collisions=check_all(bodies, env.robot.radius),
        plan_collisions=len(check_all(plans, wide.robot.radius)),
        stuck=stuck,
        messages=sent,
        lost=lost,
        commit_lead=lead,
        prolongation={r: t - plans[r].end_time for r, t in arrivals.items() if r not in stuck},
        switches=counts["switches"],
        heard=counts["heard"],
    )


@dataclass
class TrackedTally:
    """What :func:`tracked_search` ran."""

    runs: int = 0
    unsafe: list[TrackedResult] = field(default_factory=list)
    stuck: list[TrackedResult] = field(default_factory=list)
    messages: int = 0
    lost: int = 0
    commit_lead: float = math.inf
    results: list[TrackedResult] = field(default_factory=list)


def tracked_search(
    env: Environment,
    base: NetSimConfig,
    seeds: Iterable[int],
    margin: float = 0.1,
    commit_delay: float = 0.3,
    acks: bool = True,
    faults: LagFaults | None = None,
    switching: str = "off",
) -> TrackedTally:
    """:func:`tracked_run` for each seed, faults drawn from the seed (:func:`draw_faults`)
    unless ``faults`` are given; ``switching`` as :attr:`TrackingConfig.switching`."""
    tally = TrackedTally()
    for s in seeds:
        if faults is None:
            f = draw_faults(random.Random(10_000 + s), commit_delay)
        else:
            f = faults
        tc = TrackingConfig(acks=acks, switching=switching)
        res = tracked_run(env, replace(base, seed=s), f, margin, tc)
        tally.results.append(res)
        tally.runs += 1
        tally.messages += res.messages
        tally.lost += res.lost
        tally.commit_lead = min(tally.commit_lead, res.commit_lead)
        if not res.safe:
            tally.unsafe.append(res)
        if res.stuck:
            tally.stuck.append(res)
    return tally


def main(argv: list[str] | None = None) -> int:
    """``python -m memnet.tracked``: the search's tally, one line per unsafe schedule."""
    import argparse

    from planner.envjson import load_environment

    p = argparse.ArgumentParser(prog="python -m memnet.tracked", description=__doc__)
    p.add_argument("--env", default="warehouse")
    p.add_argument("--robots", type=int, default=6)
    p.add_argument("--tasks", type=int, default=3, help="tasks per robot")
    p.add_argument("--seeds", type=int, default=20, help="schedules: seeds FIRST..FIRST+N-1")
    p.add_argument("--first", type=int, default=1)
    p.add_argument("--margin", type=float, default=0.1)
    p.add_argument("--commit-delay", type=float, default=0.3, help="largest commit delay (s)")
    p.add_argument("--no-acks", action="store_true", help="the trackers' old rule (control)")
    p.add_argument(
        "--no-faults",
        action="store_true",
        help="nothing lost or late, bodies on time (liveness of the graphs alone)",
    )
    p.add_argument(
        "--switch",
        choices=("off", "yield", "take"),
        default="off",
        help="switchable order: yield (a robot lets a waiting one pass first and says so), "
        "take (control: the waiting robot takes the swap unheard), off",
    )
    a = p.parse_args(argv)
    env = load_environment(a.env)
    base = NetSimConfig(robots=a.robots, seed=1, tasks_per_robot=a.tasks,
                        planning_cost="zero", max_time=300.0)  # fmt: skip
    tally = TrackedTally()
    for seed in range(a.first, a.first + a.seeds):  # one line per schedule, as it goes
        one = tracked_search(env, base, [seed], a.margin, a.commit_delay, not a.no_acks,
                             NO_FAULTS if a.no_faults else None, a.switch)  # fmt: skip
        res = one.results[0]
        pro = sorted(res.prolongation.values())
        extra = (f" (prolongation mean {sum(pro) / len(pro):.2f} s, max {pro[-1]:.2f} s, "
                 f"switched {res.switches}, yields heard {res.heard})") if pro else ""  # fmt: skip
        for r in one.unsafe:
            print(f"UNSAFE {r.describe()}{extra}", flush=True)
        for r in one.stuck:
            print(f"stuck {r.stuck}: {r.describe()}{extra}", flush=True)
        if not one.unsafe and not one.stuck:
            print(f"ok seed={seed}{extra}", flush=True)
        tally.results += one.results
        tally.runs += one.runs
        tally.unsafe += one.unsafe
        tally.stuck += one.stuck
        tally.messages += one.messages
        tally.lost += one.lost
        tally.commit_lead = min(tally.commit_lead, one.commit_lead)
    print(f"{a.env}, {a.robots} robots x {a.tasks} tasks, margin {a.margin:g} m: "
          f"{'no acks, ' if a.no_acks else ''}switch {a.switch}, {tally.runs} schedules, "
          f"unsafe {len(tally.unsafe)}, stuck {len(tally.stuck)}, "
          f"progress copies {tally.messages} ({tally.lost} lost), shortest commit lead "
          f"{tally.commit_lead:.2f} s")  # fmt: skip
    done = [r for r in tally.results if not r.stuck]
    pro = sorted(v for r in done for v in r.prolongation.values())
    if pro:
        print(f"finished schedules {len(done)}: prolongation per robot median "
              f"{pro[len(pro) // 2]:.2f} s, mean {sum(pro) / len(pro):.2f} s; meetings "
              f"switched {sum(r.switches for r in tally.results)}")  # fmt: skip
    return 1 if tally.unsafe else 0


if __name__ == "__main__":
    raise SystemExit(main())
