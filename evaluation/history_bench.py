"""A subscriber that starts late: does it get every robot's last events?

    python evaluation/history_bench.py [--robots 20] [--late 60] [--listen 5] [--history 1]

Starts a fleet (router, world, monitor, ``--robots`` agents) and the dispatcher's endless
thesis task stream at real time. A subscriber of the whole run records every event and
trajectory (their payload sizes too). ``--late`` seconds after every robot joined, a
fresh session declares an advanced subscriber on every robot's events (``--history``
samples per robot, :mod:`fleet.bus`) and listens ``--listen`` s. Printed: for how many
robots the late subscriber received the last event that robot published before it
started, how long after its start it had them all, and the payload sizes (so the caches'
bytes per agent: the last ``CACHE`` events and trajectories of a robot).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.dispatcher import Dispatcher  # noqa: E402
from deploy.local import Children, spawn_fleet  # noqa: E402
from fleet.bus import CACHE, client_config, open_bus  # noqa: E402
from fleet.clock import SharedClock  # noqa: E402
from fleet.keys import Keys, robot_of  # noqa: E402
from planner.envjson import load_environment  # noqa: E402


async def bench(a: argparse.Namespace) -> dict[str, object]:
    env = load_environment(a.env)
    names = env.endpoint_names
    starts = {f"r{i}": names[(i * 7) % len(names)] for i in range(a.robots)}
    logdir = Path(tempfile.mkdtemp(prefix="cobra-history-"))
    kids = Children(logdir)
    epoch = time.time()
    clock = SharedClock(epoch, 1.0)
    keys = Keys(a.fleet)
    out: dict[str, object] = {}
    try:
        report = logdir / "report.json"
        connect = spawn_fleet(kids, a.env, starts, f"tcp/127.0.0.1:{a.port}", epoch, 1.0,
                              a.fleet, report, state_dir=logdir / "state")  # fmt: skip
        bus = await open_bus(client_config("operator", [connect]))
        events: dict[str, list[bytes]] = {r: [] for r in starts}
        trajs: dict[str, list[int]] = {r: [] for r in starts}

        def on_event(key: str, data: bytes) -> None:
            r = robot_of(key)
            if r in events:
                events[r].append(data)

        def on_traj(key: str, data: bytes) -> None:
            r = robot_of(key)
            if r in trajs:
                trajs[r].append(len(data))

        bus.subscribe_reliable(keys.all_events, on_event)
        bus.subscribe_reliable(keys.all_trajectories, on_traj)
        disp = Dispatcher(bus, keys, clock, names, starts, tasks=10**6, first_delay=10.0)
        disp.start()
        runner = asyncio.ensure_future(disp.run())
        await asyncio.wait_for(disp.all_joined.wait(), timeout=180)
        print(f"history_bench: {a.robots} robots joined; late subscriber in {a.late:g} s",
              flush=True)  # fmt: skip
        await asyncio.sleep(a.late)
        last = {r: evs[-1] for r, evs in events.items() if evs}
        late = await open_bus(client_config("operator", [connect]))
        got: dict[str, list[tuple[float, bytes]]] = {r: [] for r in starts}
        t0 = time.monotonic()

        def on_late(key: str, data: bytes) -> None:
            r = robot_of(key)
            if r in got:
                got[r].append((time.monotonic() - t0, data))

        late.subscribe_reliable(keys.all_events, on_late, history=a.history)
        await asyncio.sleep(a.listen)
        late.close()
        have = {r: next((t for t, d in got[r] if d == last[r]), None) for r in last}
        ok = [t for t in have.values() if t is not None]
        runner.cancel()
        ev_sizes = [len(d) for evs in events.values() for d in evs]
        tr_sizes = [n for ts in trajs.values() for n in ts]
        cached = [sum(len(d) for d in events[r][-CACHE:]) + sum(trajs[r][-CACHE:]) for r in starts]
        out = {
            "robots": a.robots,
            "late_s": a.late,
            "history": a.history,
            "robots_with_events_before": len(last),
            "robots_whose_last_event_the_late_subscriber_got": len(ok),
            "missing": sorted(r for r, t in have.items() if t is None),
            "all_last_events_after_s": round(max(ok), 3) if ok else None,
            "events_received_by_late_subscriber": sum(len(v) for v in got.values()),
            "event_bytes_median": statistics.median(ev_sizes) if ev_sizes else None,
            "trajectory_bytes_median": statistics.median(tr_sizes) if tr_sizes else None,
            "events_per_robot": round(len(ev_sizes) / a.robots, 1),
            "trajectories_per_robot": round(len(tr_sizes) / a.robots, 1),
            "cached_payload_bytes_per_agent_median": statistics.median(cached),
            "cache": CACHE,
            "agents": kids.usage("r"),
        }
        bus.close()
    finally:
        kids.stop_all()
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="python evaluation/history_bench.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--env", default="warehouse")
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--late", type=float, default=60.0, help="s after the joins (wall)")
    p.add_argument("--listen", type=float, default=5.0, help="s the late subscriber listens")
    p.add_argument("--history", type=int, default=1, help="cached events asked per robot")
    p.add_argument("--port", type=int, default=7641)
    p.add_argument("--fleet", default="history")
    a = p.parse_args(argv)
    if a.robots < 1 or a.late < 0 or a.listen <= 0 or a.history < 1:
        print("history_bench.py: error: need --robots >= 1, --late >= 0, --listen > 0, "
              "--history >= 1", file=sys.stderr)  # fmt: skip
        return 2
    print(json.dumps(asyncio.run(bench(a)), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
