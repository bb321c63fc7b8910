"""A COBRA fleet over the hosts of a namespace test bed (:mod:`deploy.testbed`), with faults.

    python deploy/netns.py run --hosts 3 --robots 9 --tasks 3 --speed 2 \
        --cut h2 --at 10 --for 5 [--blip h1:0.8@20] [--split h0,h1/h2@30+6] [--logdir D]
    python deploy/netns.py measure [--rounds 3]

Each host runs its own Zenoh router (``deploy.router``; host ``i`` links to every host
``j < i`` over their direct link), its share of the agents (robot ``rK`` on host
``K mod hosts``; ``r0`` creates the token) and a dispatcher (``deploy.dispatcher``) for
its own robots with its own goals (no two hosts send robots to the same endpoint). The
five acceptors are spread over the hosts (:func:`spread_acceptors`; ``--acceptors`` that
sit worse get a warning). Host
``h0`` also runs the world and the live monitor, as plain clients of its router: they do
not carry traffic between hosts, so they cannot heal a partition. Every agent writes the
trajectories it departs on to ``LOGDIR/departures/<robot>.jsonl``; after the run
:mod:`deploy.judge` checks them all with the exact collision judge.

Faults (wall seconds after every robot has joined): ``--cut HOST --at T --for D`` (all
of a host's links down for D s), ``--blip HOST:S@T`` (a cut of S s), ``--split
A,B/C@T+D`` (the links between groups down for D s). ``measure`` times how long a cut
between two routers takes to be noticed (a liveliness token behind it vanishes) and how
long a healed link takes to carry it again, with Zenoh's link defaults and with ours.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deploy.dispatcher import JOINED
from deploy.judge import Verdict, judge, load
from deploy.local import PY, Children, agent_args, component_args, genesis_args, router_args
from deploy.router import READY as ROUTER_READY
from deploy.testbed import NetnsError, Testbed
from fleet.bus import PORT
from fleet.links import LEASE_MS
from planner.envjson import load_environment
from simulator.monitor import READY as MONITOR_READY
from simulator.world import READY as WORLD_READY

LOCAL = f"tcp/127.0.0.1:{PORT}"


@dataclass(frozen=True)
class Fault:
    """``kind`` (cut, blip, split) of ``target`` at ``at`` s for ``duration`` s."""

    kind: str
    target: str
    at: float
    duration: float


def parse_faults(a: argparse.Namespace) -> list[Fault]:
    """The faults of the command line; ValueError (one line) on a bad one."""
    out: list[Fault] = []
    if a.cut:
        out.append(Fault("cut", a.cut, a.at, a.for_))
    for text in a.blip or []:
        m = re.fullmatch(r"(h?\d+):([\d.]+)@([\d.]+)", text)
        if not m:
            raise ValueError(f"--blip {text!r}: HOST:SECONDS@T, e.g. h1:0.8@20")
        out.append(Fault("blip", m[1], float(m[3]), float(m[2])))
    for text in a.split or []:
        m = re.fullmatch(r"([\w,/]+)@([\d.]+)\+([\d.]+)", text)
        if not m:
            raise ValueError(f"--split {text!r}: GROUPS@T+D, e.g. h0,h1/h2@30+6")
        out.append(Fault("split", m[1], float(m[2]), float(m[3])))
    return sorted(out, key=lambda f: f.at)


def spread_acceptors(host_of: dict[str, int], k: int = 5) -> list[str]:
    """``k`` acceptors (fewer if there are fewer robots) taken round-robin over the hosts,
    the hosts with the most robots first, each host's robots by name: no host holds a
    majority when that can be helped, and with two hosts the majority is where most
    robots are. (The token's own default, the first five members by name, knows nothing
    of hosts and can put all of them on one, even the smaller.)"""
    hosts: dict[int, list[str]] = {}
    for r in sorted(host_of):
        hosts.setdefault(host_of[r], []).append(r)
    order = sorted(hosts, key=lambda h: (-len(hosts[h]), h))
    out: list[str] = []
    while len(out) < min(k, len(host_of)):
        for h in order:
            if hosts[h] and len(out) < k:
                out.append(hosts[h].pop(0))
    return out


def placement_warning(acceptors: list[str], host_of: dict[str, int]) -> str | None:
    """A one-line warning when ``acceptors`` sit worse than :func:`spread_acceptors` would
    put them: more of them on one host than needed, or their majority on a host with fewer
    robots than another (cut it off and the bigger side stops); None when they do not."""
    on = [host_of[a] for a in acceptors if a in host_of]
    if not on:
        return None
    best = [host_of[a] for a in spread_acceptors(host_of, len(acceptors))]
    worst = max(set(on), key=on.count)
    robots = {h: list(host_of.values()).count(h) for h in set(host_of.values())}
    crowded = on.count(worst) > max(best.count(h) for h in set(best))
    small = on.count(worst) > len(acceptors) // 2 and robots[worst] < max(robots.values())
    if not (crowded or small):
        return None
    return (f"{on.count(worst)} of {len(acceptors)} acceptors are on h{worst} "
            f"({robots[worst]} of {len(host_of)} robots): cut h{worst} off and the fleet "
            "stops committing; leave --acceptors out to spread them over the hosts")  # fmt: skip


@dataclass
class NetFleet:
    """A fleet spread over ``bed``'s hosts (module docstring)."""

    bed: Testbed
    logdir: Path
    env: str = "warehouse"
    robots: int = 6
    tasks: int = 2
    seed: int = 1
    speed: float = 1.0
    fleet: str = "netns"
    lease_ms: int = LEASE_MS
    first_delay: float = 5.0
    duration: float | None = None  # the dispatchers issue tasks this long (wall s)
    timeout: float = 600.0  # the dispatchers give up after this (wall s)
    spy: bool = False  # run the spy (SPY) on h0: :meth:`holder` then knows the holder
    acceptors: list[str] = field(default_factory=list)  # empty: spread over the hosts
    kids: Children = field(init=False)
    host_of: dict[str, int] = field(default_factory=dict)
    starts: dict[str, str] = field(default_factory=dict)
    epoch: float = 0.0

    def __post_init__(self) -> None:
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.kids = Children(self.logdir)
        env = load_environment(self.env)
        names = env.endpoint_names
        if not 1 <= self.robots <= len(names) // 2:
            raise ValueError(f"--robots must be 1..{len(names) // 2} on {env.name}")
        rng = np.random.default_rng(self.seed)
        order = [names[int(k)] for k in rng.permutation(len(names))]
        n = self.bed.hosts
        self.starts = {f"r{i}": order[i] for i in range(self.robots)}
        self.host_of = {f"r{i}": i % n for i in range(self.robots)}
        free = order[self.robots :]  # goals: split between the hosts, none shared
        self.goals = {h: free[h::n] for h in range(n)}
        if not self.acceptors:
            self.acceptors = spread_acceptors(self.host_of)
        elif unknown := sorted(set(self.acceptors) - set(self.starts)):
            raise ValueError(f"--acceptors {', '.join(unknown)}: not robots of this fleet")
        elif why := placement_warning(self.acceptors, self.host_of):
            print(f"netns: warning: {why}", file=sys.stderr, flush=True)

    def robots_on(self, host: int) -> list[str]:
        """The robots host ``host`` runs."""
        return [r for r, h in self.host_of.items() if h == host]

    def _start(self, host: int, name: str, args: list[str], nice: int = 0) -> None:
        self.kids.start(name, self.bed.wrap(host, args), nice=nice)

    def start(self) -> None:
        """Routers, observers on h0, agents (4 starting at a time), dispatchers."""
        from agents.process import ready_line

        for h in range(self.bed.hosts):
            links = [f"tcp/{self.bed.addr(j, h)}:{PORT}" for j in range(h)]
            args = router_args(f"tcp/0.0.0.0:{PORT}", links, self.lease_ms)
            self._start(h, f"router-h{h}", args)
        for h in range(self.bed.hosts):
            self.kids.wait_ready(f"router-h{h}", ROUTER_READY, timeout=30)
        self.epoch = time.time()
        common = component_args(self.fleet, LOCAL, self.epoch, self.speed)
        self._start(0, "world", [PY, "-m", "simulator.world", *common], nice=5)
        monitor = [PY, "-m", "simulator.monitor", *common, "--env", self.env,
                   "--robots", str(self.robots), "--report",
                   str(self.logdir / "monitor-report.json")]  # fmt: skip
        self._start(0, "monitor", monitor, nice=5)
        if self.spy:
            self._start(0, "spy", [PY, "-c", SPY, self.fleet, LOCAL], nice=5)
            self.kids.wait_ready("spy", "spy ready")
        self.kids.wait_ready("world", WORLD_READY)
        self.kids.wait_ready("monitor", MONITOR_READY)
        starting: list[str] = []
        for r in self.starts:
            while len(starting) >= 4:
                first = starting.pop(0)
                self.kids.wait_ready(first, ready_line(first))
            self.start_agent(r, genesis=r == "r0")
            starting.append(r)
        for h in range(self.bed.hosts):
            mine = self.robots_on(h)
            if not mine:
                continue
            args = [PY, "-m", "deploy.dispatcher", *common, "--tasks", str(self.tasks),
                    "--seed", str(self.seed + h), "--first-delay", repr(self.first_delay),
                    "--report", str(self.logdir / f"dispatch-h{h}.json"),
                    *(["--duration", repr(self.duration)] if self.duration else []),
                    "--timeout", repr(self.timeout),
                    *[x for r in mine for x in ("--robot", f"{r}={self.starts[r]}")],
                    *[x for g in self.goals[h] for x in ("--goal", g)]]  # fmt: skip
            self._start(h, f"dispatch-h{h}", args)

    def holder(self) -> str | None:
        """The robot the spy on ``h0`` last saw holding the token (None: none seen)."""
        log = self.logdir / "spy.log"
        lines = log.read_text().split("\n")[:-1] if log.exists() else []  # whole lines only
        seen = [ln.split()[1] for ln in lines if ln.startswith("holder ")]
        return seen[-1] if seen else None

    def start_agent(self, robot: str, genesis: bool = False) -> None:
        """Start (or restart, with its journal and departure log) agent ``robot``."""
        extra = ["--departures-log", str(self.logdir / "departures" / f"{robot}.jsonl"),
                 "--lease-ms", str(self.lease_ms)]  # fmt: skip
        if genesis:  # the acceptors, spread over the hosts unless given
            extra += genesis_args(self.starts, self.acceptors)
        args = agent_args(robot, self.starts[robot], self.env, LOCAL, self.epoch, self.speed,
                          self.fleet, self.logdir / "state", extra)  # fmt: skip
        self._start(self.host_of[robot], robot, args)

    def dispatchers(self) -> list[str]:
        """Names of the dispatcher children."""
        return [n for n in self.kids.procs if n.startswith("dispatch-")]

    def wait_joined(self, timeout: float = 180.0) -> None:
        """Until every dispatcher saw its robots join."""
        for name in self.dispatchers():
            self.kids.wait_ready(name, JOINED, timeout=timeout)

    def wait_done(self, timeout: float) -> bool:
        """Until every dispatcher has finished (True) or ``timeout`` wall s passed."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(self.kids.procs[d].poll() is not None for d in self.dispatchers()):
                return True
            time.sleep(0.5)
        return False

    def inject(self, faults: list[Fault], t0: float, log: list[dict[str, Any]]) -> None:
        """Carry out ``faults`` at their times after ``t0`` (wall), noting each in ``log``."""
        for f in faults:
            time.sleep(max(0.0, t0 + f.at - time.time()))
            t = time.time()
            if f.kind == "split":
                links = self.bed.split(self.bed.parse_groups(f.target))
            else:
                links = self.bed.cut(self.bed.host(f.target))
            time.sleep(f.duration)
            self.bed.restore(links)
            log.append({"kind": f.kind, "target": f.target, "from": self.fleet_time(t),
                        "to": self.fleet_time(time.time()), "links": links})  # fmt: skip
            print(f"  {f.kind} {f.target}: fleet t {log[-1]['from']}-{log[-1]['to']} s", flush=True)

    def fleet_time(self, wall: float) -> float:
        """Fleet time (s, 3 decimals) of the wall time ``wall``."""
        return round((wall - self.epoch) * self.speed, 3)

    def stop(self) -> dict[str, Any]:
        """Stop the monitor (it writes its report), then everything; the monitor report."""
        mon = self.kids.procs.get("monitor")
        report = self.logdir / "monitor-report.json"
        if mon is not None and mon.poll() is None:
            mon.send_signal(signal.SIGTERM)
            try:
                mon.wait(timeout=10)
            except Exception:  # noqa: BLE001 - stop_all kills it
                pass
        self.kids.stop_all()
        return json.loads(report.read_text()) if report.exists() else {}

    def verdict(self) -> Verdict:
        """The after-run judge over every robot's own departure log."""
        return judge(load(self.logdir / "departures"))

    def dispatch_reports(self) -> list[dict[str, Any]]:
        """What each host's dispatcher reported."""
        out = []
        for h in range(self.bed.hosts):
            p = self.logdir / f"dispatch-h{h}.json"
            if p.exists():
                out.append(json.loads(p.read_text()) | {"host": h})
        return out


def run_fleet(a: argparse.Namespace) -> int:
    """``netns.py run``: a fleet on a fresh bed, faults, the judge. Exit 0 when every task
    finished and the judge found no collision."""
    faults = parse_faults(a)
    logdir = Path(a.logdir or tempfile.mkdtemp(prefix="cobra-netns-"))
    started = time.time()
    with Testbed(a.hosts) as bed:
        fl = NetFleet(bed, logdir, a.env, a.robots, a.tasks, a.seed, a.speed,
                      lease_ms=a.lease_ms, acceptors=a.acceptors or [])  # fmt: skip
        print(f"netns: {a.robots} robots on {a.hosts} hosts ({bed.name}); logs in {logdir}")
        log: list[dict[str, Any]] = []
        try:
            fl.start()
            fl.wait_joined()
            print(f"netns: all joined after {time.time() - started:.1f} s", flush=True)
            fl.inject(faults, time.time(), log)
            done = fl.wait_done(a.timeout)
        finally:
            monitor = fl.stop()
    verdict = fl.verdict()
    reports = fl.dispatch_reports()
    out = {"faults": log, "dispatchers": reports, "finished": done,
           "monitor_collisions": monitor.get("collisions"),
           "regenerations": monitor.get("token_regenerations"),
           "judge": {"robots": verdict.robots, "departures": verdict.departures,
                     "collisions": [c.__dict__ for c in verdict.collisions],
                     "jumps": [j.__dict__ for j in verdict.jumps]},
           "wall_s": round(time.time() - started, 1)}  # fmt: skip
    (logdir / "netns-report.json").write_text(json.dumps(out, indent=1))
    for c in verdict.collisions:
        print(f"  collision {c.a}-{c.b} at t={c.t:.2f} s, overlap up to {c.depth * 100:.1f} cm")
    arrived = sum(int(d["arrived"]) for d in reports)
    total = sum(int(d["total"]) for d in reports)
    print(f"netns: tasks {arrived}/{total}, {verdict.line()}, {out['wall_s']} s "
          f"(report {logdir / 'netns-report.json'})")  # fmt: skip
    safe = not verdict.collisions and not verdict.jumps
    return 0 if done and arrived == total and safe else 1


SPY = """
import json, sys, time, zenoh
from fleet.bus import client_config
from fleet.keys import Keys
s = zenoh.open(client_config("monitor", [sys.argv[2]]))
keys = Keys(sys.argv[1])
print("spy ready", flush=True)
while True:
    for reply in s.get(keys.status("*"), timeout=1.0):
        try:
            st = json.loads(reply.ok.payload.to_bytes())
        except (AttributeError, ValueError):
            continue
        if st.get("token") in ("using", "idle-holder", "handing-over"):
            print(f"holder {st.get('robot')} {time.time():.3f} {st.get('token')}", flush=True)
    time.sleep(0.2)
"""
"""Who holds the token, as seen from ``h0`` (a plain client: it carries nothing between
hosts): every 0.2 s it asks every robot's status and prints the holders, so a fault can
aim at the holder."""


# ---------------------------------------------------------------- measure
PROBE = """
import json, sys, time, zenoh
mode, key, conf = sys.argv[1], sys.argv[2], zenoh.Config.from_json5(sys.argv[3])
s = zenoh.open(conf)
if mode == "router":
    print("router listening on (zenoh's own link settings)", flush=True)
elif mode == "hold":
    keep = s.liveliness().declare_token(key)
else:
    def cb(sample):
        print(("alive " if sample.kind == zenoh.SampleKind.PUT else "gone ")
              + repr(time.time()), flush=True)
    keep = s.liveliness().declare_subscriber(key, cb, history=True)
print("probe ready", flush=True)
while True:
    time.sleep(3600)
"""


def _client_json(lease_ms: int) -> str:
    return json.dumps({
        "mode": "client", "connect": {"endpoints": [LOCAL]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": {"enabled": False}},
    })  # fmt: skip


def _zenoh_default_router(links: list[str]) -> list[str]:
    """A router with Zenoh's own link settings (what a hand-written --config gave)."""
    conf = {"mode": "router", "listen": {"endpoints": [f"tcp/0.0.0.0:{PORT}"]},
            "connect": {"endpoints": links}, "scouting": {"multicast": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}}}  # fmt: skip
    return [PY, "-c", PROBE, "router", "-", json.dumps(conf)]


def _wait_line(log: Path, word: str, after: int, timeout: float) -> float | None:
    """Wall time printed on the ``after``-th-or-later line starting with ``word``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        hits = [ln for ln in log.read_text().splitlines() if ln.startswith(word)]
        if len(hits) > after:
            return float(hits[after].split()[1])
        time.sleep(0.02)
    return None


def measure(a: argparse.Namespace) -> int:
    """``netns.py measure``: cut-noticed and heal-reconnect times, two routers."""
    logdir = Path(a.logdir or tempfile.mkdtemp(prefix="cobra-netns-measure-"))
    logdir.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    for setting in ("zenoh-defaults", "project"):
        with Testbed(2) as bed:
            kids = Children(logdir / setting)
            (logdir / setting).mkdir(exist_ok=True)
            try:
                links = [f"tcp/{bed.addr(0, 1)}:{PORT}"]
                if setting == "project":
                    r0 = router_args(f"tcp/0.0.0.0:{PORT}", [], a.lease_ms)
                    r1 = router_args(f"tcp/0.0.0.0:{PORT}", links, a.lease_ms)
                else:
                    r0, r1 = _zenoh_default_router([]), _zenoh_default_router(links)
                kids.start("router-h0", bed.wrap(0, r0))
                kids.start("router-h1", bed.wrap(1, r1))
                for h in (0, 1):
                    kids.wait_ready(f"router-h{h}", ROUTER_READY, timeout=30)
                key = "cobra/measure/alive/probe"
                client = _client_json(LEASE_MS)
                kids.start("hold", bed.wrap(0, [PY, "-c", PROBE, "hold", key, client]))
                kids.start("watch", bed.wrap(1, [PY, "-c", PROBE, "watch", key, client]))
                watch = kids.logdir / "watch.log"
                noticed, healed = [], []
                if _wait_line(watch, "alive", 0, 30) is None:
                    raise NetnsError("the probe never saw the token across the routers")
                for k in range(a.rounds):
                    time.sleep(1.0)
                    t_cut = time.time()
                    cut = bed.cut(1)
                    t_gone = _wait_line(watch, "gone", k, 30)
                    time.sleep(max(0.0, (t_gone or t_cut) + a.down - time.time()))
                    t_heal = time.time()
                    bed.restore(cut)
                    t_back = _wait_line(watch, "alive", k + 1, 30)
                    noticed.append(None if t_gone is None else round(t_gone - t_cut, 2))
                    healed.append(None if t_back is None else round(t_back - t_heal, 2))
                    print(f"  {setting}: cut noticed after {noticed[-1]} s, healed link "
                          f"carries the token after {healed[-1]} s", flush=True)  # fmt: skip
                results[setting] = {"cut_noticed_s": noticed, "heal_reconnect_s": healed}
            finally:
                kids.stop_all()
    print(json.dumps(results, indent=1))
    return 0


def add_commands(sub: Any) -> None:
    """The ``run`` and ``measure`` commands of ``deploy/netns.py``."""
    r = sub.add_parser("run", help="a fleet over a fresh test bed, with faults")
    r.add_argument("--hosts", type=int, default=3)
    r.add_argument("--robots", type=int, default=6)
    r.add_argument("--tasks", type=int, default=2, help="tasks per robot")
    r.add_argument("--env", default="warehouse")
    r.add_argument("--seed", type=int, default=1)
    r.add_argument("--speed", type=float, default=1.0)
    r.add_argument("--lease-ms", type=int, default=LEASE_MS)
    r.add_argument("--cut", default=None, help="cut this host (with --at, --for)")
    r.add_argument("--at", type=float, default=5.0, help="wall s after all joined")
    r.add_argument("--for", dest="for_", type=float, default=5.0, help="wall s")
    r.add_argument("--blip", action="append", help="HOST:SECONDS@T (repeatable)")
    r.add_argument("--split", action="append", help="GROUPS@T+D, e.g. h0,h1/h2@30+6")
    r.add_argument("--timeout", type=float, default=300.0, help="wall s for the tasks")
    r.add_argument("--logdir", default=None)
    r.add_argument(
        "--acceptors",
        action="append",
        metavar="ROBOT",
        help="an acceptor (repeatable; default: five spread over the hosts, most robots first)",
    )
    r.set_defaults(func=run_fleet)
    m = sub.add_parser("measure", help="how fast a cut and a heal between routers are seen")
    m.add_argument("--rounds", type=int, default=3)
    m.add_argument("--down", type=float, default=3.0, help="s the link stays cut after noticed")
    m.add_argument("--lease-ms", type=int, default=LEASE_MS)
    m.add_argument("--logdir", default=None)
    m.set_defaults(func=measure)


__all__ = ["Fault", "NetFleet", "add_commands", "measure", "parse_faults", "run_fleet"]


if __name__ == "__main__":
    sys.exit("run it as: python deploy/netns.py run|measure ...")
