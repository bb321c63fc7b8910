"""Chaos run: a live fleet while agents are killed or frozen and the router restarts.

    python deploy/chaos.py --env warehouse --robots 20 --duration 300 --kill-every 15 \
        [--freeze] [--restart-router-every 120] --seed 1
    python deploy/chaos.py --netns 3 --robots 9 --duration 120 --kill-every 30 \
        --partition --blip     # over namespace hosts: deploy/netchaos.py

Runs the thesis task stream for ``--duration`` seconds of fleet time, killing (SIGKILL) a
random agent every ``--kill-every`` s — the current token holder half of the time — and
restarting it 2 s later with the same id (the next fault only once it says it is ready:
``restarts_not_ready`` lists those that were not within 120 s); with ``--freeze`` every
other fault is a SIGSTOP of 3 s instead. A killed router is restarted 1 s later and
waited for until it listens. Then stops issuing tasks, lets the accepted ones finish, and
prints: faults injected, regenerations, how long after a fault of the holder the token was
regenerated (fleet s), the longest token wait of any task (request to grant, fleet s: the
longest outage a robot saw, queueing included), tasks accepted / completed / lost, robots
that completed nothing, collisions, and completions whose ``arrived`` event the dispatcher
or the monitor never received (they read events with advanced subscribers, which recover
what was published while the router was down; such a completion is found in the robot's
status instead), with the messages they were told are lost for good. Exit 0 only when
nothing was lost, nothing collided, every robot completed tasks and every restarted
agent was ready in time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.process import ready_line  # noqa: E402
from deploy.dispatcher import Dispatcher  # noqa: E402
from deploy.local import Children, agent_args, spawn_fleet, start_router_on  # noqa: E402
from fleet.acl import operator_name  # noqa: E402
from fleet.bus import Bus, client_config, open_bus  # noqa: E402
from fleet.clock import SharedClock  # noqa: E402
from fleet.keys import Keys  # noqa: E402
from fleet.messages import Event, TokenLog  # noqa: E402
from fleet.wire import WireError, unpack  # noqa: E402
from planner.envjson import load_environment  # noqa: E402


class Watch:
    """What the chaos run observes on the bus: tasks, token waits, regenerations."""

    def __init__(self, clock: SharedClock) -> None:
        self.clock = clock
        self.accepted: set[str] = set()
        self.completed: set[str] = set()
        # accepted, then refused by its robot with a reason (e.g. the goal became another
        # robot's destination): answered, not lost; the dispatcher issues a replacement
        self.refused: dict[str, str] = {}
        self.done_by: dict[str, int] = {}
        self.epochs: set[int] = {0}
        self.longest_wait = 0.0
        self.regenerated: list[float] = []
        self.faults: list[tuple[float, str, str, bool]] = []  # t, kind, victim, was holder
        self.late: list[str] = []  # kinds of task events received > 1 s after they happened

    def on_event(self, ev: Event) -> None:
        tid = f"{ev.robot}/{ev.task_id}"
        if ev.task_id is not None and self.clock.now() - ev.t > 1.0:
            self.late.append(ev.kind)  # delivered > 1 s after it happened: recovered
        if ev.kind == "accepted":
            self.accepted.add(tid)
        elif ev.kind == "rejected" and tid in self.accepted and tid not in self.completed:
            self.accepted.discard(tid)
            self.refused[tid] = ev.reason or ""
        elif ev.kind == "planned" and ev.token_wait is not None:
            self.longest_wait = max(self.longest_wait, ev.token_wait)
        elif ev.kind == "arrived" and tid in self.accepted and tid not in self.completed:
            self.completed.add(tid)
            self.done_by[ev.robot] = self.done_by.get(ev.robot, 0) + 1

    def on_token(self, key: str, data: bytes) -> None:
        try:
            log = unpack(data, TokenLog)
        except WireError:
            return
        self.epochs.add(log.epoch)
        if log.kind == "regenerated":
            self.regenerated.append(log.t)

    def recovery(self) -> list[float]:
        """For each fault of a holder: fleet seconds until the next regeneration."""
        out = []
        for t, _, _, holder in self.faults:
            after = [r - t for r in self.regenerated if r >= t]
            if holder and after:
                out.append(min(after))
        return out


async def _holder(bus: Bus, keys: Keys, robots: list[str]) -> str | None:
    """The robot holding the token (three scans: the token moves while we look)."""
    for _ in range(3):
        found = await _scan(bus, keys, robots)
        if found is not None:
            return found
    return None


async def _finished_unseen(bus: Bus, keys: Keys, watch: Watch) -> list[str]:
    """Accepted tasks whose ``arrived`` we did not see but whose robot reports them
    finished (its events were sent while the router was down); counted as completed."""
    found: list[str] = []
    for robot in sorted({t.split("/", 1)[0] for t in watch.accepted - watch.completed}):
        try:
            replies = await bus.get(keys.status(robot), None, timeout=2.0)
        except Exception:  # noqa: BLE001 - a robot down
            continue
        if not replies:
            continue
        done = set(json.loads(replies[0]).get("finished", []))
        for tid in sorted(watch.accepted - watch.completed):
            if tid.split("/", 1)[0] == robot and tid.split("/", 1)[1] in done:
                watch.completed.add(tid)
                found.append(tid)
    return found


async def _scan(bus: Bus, keys: Keys, robots: list[str]) -> str | None:
    for r in robots:
        try:
            replies = await bus.get(keys.status(r), None, timeout=0.3)
        except Exception:  # noqa: BLE001 - a robot down or frozen
            continue
        holding = ("using", "idle-holder", "handing-over")
        if replies and json.loads(replies[0]).get("token") in holding:
            return r
    return None


async def chaos(a: argparse.Namespace) -> int:
    """Run the fleet under faults; returns the exit status."""
    env = load_environment(a.env)
    rng = random.Random(a.seed)
    names = env.endpoint_names
    starts = dict(zip([f"r{i}" for i in range(a.robots)], rng.sample(names, a.robots), strict=True))
    logdir = Path(a.logdir or tempfile.mkdtemp(prefix="cobra-chaos-"))
    logdir.mkdir(parents=True, exist_ok=True)
    kids = Children(logdir)
    connect = f"tcp/127.0.0.1:{a.port}"
    epoch = time.time()
    clock = SharedClock(epoch, a.speed)
    keys = Keys(a.fleet)
    report_path = logdir / "monitor-report.json"
    state = logdir / "state"
    print(
        f"chaos: {a.robots} robots on {env.name} for {a.duration:g} s, a fault every "
        f"{a.kill_every:g} s; logs in {logdir}",
        flush=True,
    )
    faults = {"kill": 0, "freeze": 0, "router": 0, "holder": 0}
    missed: list[str] = []
    not_ready: list[str] = []  # restarted agents not ready within READY_S
    try:
        spawn_fleet(
            kids, a.env, starts, connect, epoch, a.speed, a.fleet, report_path, state_dir=state
        )
        bus = await open_bus(client_config(operator_name(), [connect]))
        watch = Watch(clock)
        disp = Dispatcher(
            bus,
            keys,
            clock,
            names,
            starts,
            tasks=10**6,
            seed=a.seed,
            first_delay=10.0,
            on_event=watch.on_event,
        )
        disp.start()
        bus.subscribe(keys.token_log, watch.on_token)
        runner = asyncio.ensure_future(disp.run())
        await asyncio.wait_for(disp.all_joined.wait(), timeout=120)
        t_end = clock.now() + a.duration
        next_fault = clock.now() + a.kill_every
        next_router = clock.now() + a.restart_router_every if a.restart_router_every else None
        robots = list(starts)
        n = 0
        while clock.now() < t_end:
            await asyncio.sleep(0.2)
            if clock.now() >= next_fault:
                next_fault += a.kill_every
                n += 1
                victim = await _holder(bus, keys, robots) if rng.random() < 0.5 else None
                if victim is not None:
                    faults["holder"] += 1
                was_holder = victim is not None
                victim = victim or rng.choice(robots)
                proc = kids.procs[victim]
                kind = "freeze" if a.freeze and n % 2 == 0 else "kill"
                watch.faults.append((clock.now(), kind, victim, was_holder))
                if kind == "freeze":
                    faults["freeze"] += 1
                    proc.send_signal(signal.SIGSTOP)
                    await asyncio.sleep(3.0 / a.speed)  # 3 s of fleet time
                    proc.send_signal(signal.SIGCONT)
                else:
                    faults["kill"] += 1
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    await asyncio.sleep(2.0)
                    kids.start(
                        victim,
                        agent_args(
                            victim, starts[victim], a.env, connect, epoch, a.speed, a.fleet, state
                        ),
                    )
                    # the next fault only once the restarted agent is up again
                    if not await _ready(kids, victim, ready_line(victim)):
                        not_ready.append(victim)
                print(
                    f"  t={clock.now():6.1f} s faults {faults} tasks done "
                    f"{len(watch.completed)}/{len(watch.accepted)}",
                    flush=True,
                )
            if next_router is not None and clock.now() >= next_router:
                next_router += a.restart_router_every
                faults["router"] += 1
                kids.procs["router"].send_signal(signal.SIGKILL)
                kids.procs["router"].wait()
                await asyncio.sleep(1.0)
                await asyncio.to_thread(start_router_on, kids, connect)  # until it listens
        disp.dispatch = False  # no new tasks; let the accepted ones finish
        drain_end = time.time() + a.drain
        next_ask = time.time() + 10.0
        while watch.accepted - watch.completed and time.time() < drain_end:
            await asyncio.sleep(0.5)
            if time.time() >= next_ask:  # events sent while the router was down are gone
                next_ask = time.time() + 10.0
                missed += await _finished_unseen(bus, keys, watch)
        missed += await _finished_unseen(bus, keys, watch)
        bus.put(keys.control_by(operator_name()), b'{"cmd": "stop"}')
        for _ in range(100):
            if report_path.exists():
                break
            await asyncio.sleep(0.1)
        runner.cancel()
        bus.close()
    finally:
        kids.stop_all()
    rep: dict[str, Any] = json.loads(report_path.read_text()) if report_path.exists() else {}
    lost = sorted(watch.accepted - watch.completed)
    rec = sorted(watch.recovery())
    idle = sorted(set(starts) - set(watch.done_by))
    arrived_at_monitor = {
        f"{row['robot']}/{row['task_id']}" for row in rep.get("tasks", []) if row["arrival"]
    }
    monitor_missed = sorted(watch.completed - arrived_at_monitor)
    out = {
        "faults": faults,
        "regenerations": len(watch.regenerated),
        "holder_fault_to_regeneration_s": {
            "median": round(rec[len(rec) // 2], 2) if rec else None,
            "max": round(rec[-1], 2) if rec else None,
        },
        "longest_token_wait_s": round(watch.longest_wait, 2),
        "robots_without_a_completed_task": idle,
        "tasks_accepted": len(watch.accepted),
        "tasks_completed": len(watch.completed),
        "tasks_refused_after_accept": len(watch.refused),
        "refused": dict(sorted(watch.refused.items())[:20]),
        "tasks_lost": len(lost),
        "completed_but_event_missed": len(missed),
        "completed_but_event_missed_by_monitor": len(monitor_missed),
        "missed_by_monitor": monitor_missed[:20],
        "lost_messages_reported": {"dispatcher": disp.missed, "monitor": rep.get("missed_samples")},
        "monitor_late_deliveries": rep.get("late_deliveries"),
        "task_events_received_over_1s_late": len(watch.late),
        "arrived_events_received_over_1s_late": watch.late.count("arrived"),
        "lost": lost[:20],
        "collisions": rep.get("collisions"),
        "body_collisions": rep.get("body_collisions"),
        "token_overlaps": rep.get("token_overlaps"),
        "restarts_not_ready": not_ready,
    }
    print(json.dumps(out, indent=1))
    if a.report:
        Path(a.report).write_text(json.dumps(out | {"monitor": rep}, indent=1))
    return 0 if not lost and rep.get("collisions") == 0 and not idle and not not_ready else 1


READY_S = 120.0
"""Wall seconds a restarted agent has to say it is ready (imports, site, router)."""


async def _ready(kids: Children, name: str, marker: str) -> bool:
    """Wait (off the loop) until the restarted child ``name`` printed ``marker``."""
    try:
        await asyncio.to_thread(kids.wait_ready, name, marker, READY_S)
    except RuntimeError as exc:
        print(f"  chaos: {exc}", flush=True)
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(
        prog="python deploy/chaos.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--env", default="warehouse")
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--duration", type=float, default=300.0, help="fleet seconds of faults")
    p.add_argument("--kill-every", type=float, default=15.0)
    p.add_argument("--freeze", action="store_true", help="every other fault is a SIGSTOP")
    p.add_argument("--restart-router-every", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--port", type=int, default=7457)
    p.add_argument("--fleet", default="chaos")
    p.add_argument("--drain", type=float, default=300.0, help="wall s to let tasks finish")
    p.add_argument("--logdir", default=None)
    p.add_argument("--report", default=None)
    p.add_argument(
        "--netns",
        type=int,
        default=0,
        metavar="HOSTS",
        help="run on a namespace test bed of HOSTS hosts (root; deploy/netns.py)",
    )
    p.add_argument("--partition", action="store_true", help="(--netns) split the hosts in two")
    p.add_argument("--blip", action="store_true", help="(--netns) cut a host for 0.3-1.9 s")
    p.add_argument("--partition-s", type=float, default=8.0, help="how long a partition lasts")
    p.add_argument("--no-kill", action="store_true", help="(--netns) partitions and blips only")
    p.add_argument(
        "--aim", action="store_true", help="(--netns) every fault strikes the token holder"
    )
    a = p.parse_args(argv)
    if (a.partition or a.blip or a.no_kill or a.aim) and not a.netns:
        print("chaos.py: error: --partition/--blip/--no-kill/--aim need --netns", file=sys.stderr)
        return 2
    if a.no_kill and not (a.partition or a.blip):
        print("chaos.py: error: --no-kill: add --partition or --blip", file=sys.stderr)
        return 2
    if a.netns:
        from deploy.netchaos import chaos_netns
        from deploy.testbed import NetnsError, unavailable

        why = unavailable()
        if why is not None or a.netns < 2:
            print(f"chaos.py: error: --netns: {why or 'needs at least 2 hosts'}", file=sys.stderr)
            return 2
        try:
            return chaos_netns(a)
        except (NetnsError, RuntimeError, ValueError) as exc:
            print(f"chaos.py: error: {exc}".splitlines()[0], file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("\ninterrupted; children stopped, namespaces deleted", file=sys.stderr)
            return 130
    if a.robots < 2 or a.kill_every <= 0 or a.duration <= 0:
        print(
            "chaos.py: error: need --robots >= 2, --kill-every > 0, --duration > 0", file=sys.stderr
        )
        return 2
    try:
        return asyncio.run(chaos(a))
    except KeyboardInterrupt:
        print("\ninterrupted; children stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
