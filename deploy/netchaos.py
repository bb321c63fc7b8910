"""The chaos run on the namespace test bed: partitions, blips and kills across hosts.

    python deploy/chaos.py --netns 3 --robots 9 --duration 120 --kill-every 30 \
        --partition --blip [--partition-s 8] --seed 1

A fleet over ``--netns`` hosts (:mod:`deploy.netfleet`: a router, a dispatcher and a share
of the agents per host) issues tasks for ``--duration`` wall seconds while, every
``--kill-every`` s (or as soon as the previous fault is over), one fault strikes, in turn
among those asked for: ``--partition`` (the hosts split at random into two groups for
``--partition-s`` s), ``--blip`` (a random host cut for 0.3-1.9 s, below the 2 s lease),
and a kill (SIGKILL of a random agent, restarted with its journal 2 s later and waited
for until it says it is ready; not with ``--no-kill``). Then the accepted tasks finish,
and the after-run judge checks every robot's own departure log.
Output: the faults, tasks issued / finished / unfinished per host, and the judge's
collisions and jumps (:mod:`deploy.judge`); exit 0 only with no unfinished task, no
collision and no jump.

The driver runs outside the hosts and sees the fleet only through files (logs, reports).
With ``--aim`` every fault strikes the token holder as last seen by a spy on ``h0`` (it
asks every robot's status 5 times a second): its host alone is partitioned off or
blipped, or it is killed.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

from agents.process import ready_line
from deploy.netfleet import NetFleet
from deploy.testbed import Testbed


def _fault(fl: NetFleet, kind: str, rng: random.Random, a: argparse.Namespace) -> dict[str, Any]:
    """Carry out one fault of ``kind``; what was done."""
    bed = fl.bed
    t = fl.fleet_time(time.time())
    holder = fl.holder() if a.aim else None
    aimed = fl.host_of[holder] if holder is not None else None
    if kind == "partition":
        hosts = list(range(bed.hosts))
        rng.shuffle(hosts)
        k = rng.randint(1, bed.hosts - 1)
        groups = [sorted(hosts[:k]), sorted(hosts[k:])]
        if aimed is not None:  # the holder's host alone: the holder in the minority
            groups = [[aimed], [h for h in range(bed.hosts) if h != aimed]]
        links = bed.split(groups)
        time.sleep(a.partition_s)
        bed.restore(links)
        what = "/".join(",".join(f"h{h}" for h in g) for g in groups)
    elif kind == "blip":
        host = aimed if aimed is not None else rng.randrange(bed.hosts)
        secs = round(rng.uniform(0.3, 1.9), 2)
        links = bed.cut(host)
        time.sleep(secs)
        bed.restore(links)
        what = f"h{host} for {secs} s"
    else:
        robot = holder or rng.choice(sorted(fl.starts))
        proc = fl.kids.procs[robot]
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        time.sleep(2.0)
        fl.start_agent(robot)
        what = f"{robot} (on h{fl.host_of[robot]})"
        try:  # the next fault only once the restarted agent is up again
            fl.kids.wait_ready(robot, ready_line(robot), timeout=120)
        except RuntimeError as exc:
            what += f", not ready: {exc}"
    return {"kind": kind, "what": what, "from": t, "to": fl.fleet_time(time.time()),
            "holder": holder}  # fmt: skip


def chaos_netns(a: argparse.Namespace) -> int:
    """Run the fleet on a fresh bed under faults; returns the exit status."""
    rng = random.Random(a.seed)
    asked = (("partition", a.partition), ("blip", a.blip), ("kill", not a.no_kill))
    kinds = [k for k, on in asked if on]
    logdir = Path(a.logdir or tempfile.mkdtemp(prefix="cobra-netchaos-"))
    started = time.time()
    faults: list[dict[str, Any]] = []
    with Testbed(a.netns) as bed:
        fl = NetFleet(bed, logdir, a.env, a.robots, tasks=10**6, seed=a.seed, speed=a.speed,
                      first_delay=10.0, duration=a.duration,
                      timeout=a.duration + a.drain + 120, spy=a.aim)  # fmt: skip
        print(f"chaos: {a.robots} robots on {a.netns} hosts ({bed.name}) for {a.duration:g} s, "
              f"a fault every {a.kill_every:g} s ({', '.join(kinds)}); logs in {logdir}",
              flush=True)  # fmt: skip
        try:
            fl.start()
            fl.wait_joined()
            t0 = time.time()
            t_end = t0 + a.duration
            n = 0
            while t0 + (n + 1) * a.kill_every < t_end:
                time.sleep(max(0.0, t0 + (n + 1) * a.kill_every - time.time()))
                faults.append(_fault(fl, kinds[n % len(kinds)], rng, a))
                n += 1
                print(f"  t={faults[-1]['from']:7.1f} s {faults[-1]['kind']} "
                      f"{faults[-1]['what']}", flush=True)  # fmt: skip
            fl.wait_done(a.duration + a.drain)
        finally:
            # a second Ctrl-C must not cut the clean-up short (namespaces would be left)
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)
            monitor = fl.stop()
            signal.signal(signal.SIGINT, old)
    verdict = fl.verdict()
    reports = fl.dispatch_reports()
    unfinished = [t for d in reports for t in d.get("unfinished", [])]
    out = {
        "faults": faults,
        "tasks_issued": sum(d["issued"] for d in reports),
        "tasks_completed": sum(d["arrived"] for d in reports),
        "tasks_unfinished": len(unfinished),
        "unfinished": unfinished[:20],
        "per_host": [
            {k: d[k] for k in ("host", "issued", "arrived", "rejected", "status")} for d in reports
        ],  # fmt: skip
        "regenerations_seen_by_h0_monitor": monitor.get("token_regenerations"),
        "monitor_collisions_h0_view": monitor.get("collisions"),
        "judge_collisions": [c.__dict__ for c in verdict.collisions],
        "judge_jumps": [j.__dict__ for j in verdict.jumps],
        "judge_departures": verdict.departures,
        "wall_s": round(time.time() - started, 1),
    }
    print(json.dumps(out, indent=1))
    print(verdict.line())
    if a.report:
        Path(a.report).write_text(json.dumps(out | {"monitor": monitor}, indent=1))
    safe = not verdict.collisions and not verdict.jumps
    return 0 if not unfinished and safe and len(reports) == a.netns else 1
