"""What one commit costs on this machine, part by part, in one process (issue 27, item 5).

``python -m evaluation.commit_parts --robots 50 --knots 12 --samples 300 [--dir D]``
times, with a Φ of ``robots`` trajectories of ``knots`` knots of which one changes per
commit (as :mod:`evaluation.handover_bench` does), each step an agent takes for one
accept, with the agent's own code:

- the holder: ``encode(Accept)`` (once for all acceptors), and ``decode`` of each answer;
- an acceptor: ``decode(Accept)``, the acceptor's step (:meth:`TokenNode.on_query`, which
  makes the state to store, :meth:`Acceptor.dump`), the synced store
  (:meth:`agents.slots.SlotFile.write` into a folder on the agents' disk), the store
  without ``fdatasync`` (what the sync itself costs), and ``encode(Accepted)``;
- the holder's journal write on the commit (:func:`agents.journal.write_journal`, a
  journal of a few tasks and the departed trajectory: after the commit, not inside it).

It prints medians and p90 in ms and the bytes stored. The Zenoh round and the thread hops
are what ``cobra bench handover`` calls the bare round; the sum of the acceptor's parts
above is what an acceptor adds to it (its answer waits for them).

``--gil``: an acceptor answers on Zenoh's thread, which needs the interpreter lock; while
the agent plans in its worker thread (speculative planning: while it waits for the
token) a thread that holds the lock hands it over at the latest every
:func:`sys.getswitchinterval` (5 ms by default). This part times that wait: another
process writes its clock into a pipe every 4 ms, a thread of this one
reads it (the wake-up an answer waits for), while the default planner plans the built-in
warehouse's tasks in a loop in another thread; per switch interval it prints the wake-up
p50 / p90 and the plans per second the busy thread made (what the shorter interval costs).
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from agents.journal import Journal, write_journal
from agents.slots import SlotFile
from planner.terp import DELTA
from token_protocol import node as tp
from token_protocol.token_messages import Accept, Ballot, Token, decode, encode

PARTS = (
    "holder: encode Accept",
    "acceptor: decode Accept",
    "acceptor: step and dump",
    "acceptor: synced store",
    "acceptor: store, no sync",
    "acceptor: encode Accepted",
    "holder: decode Accepted",
    "holder: journal (after)",
)
"""The parts timed, in the order one commit goes through them."""


def _traj(knots: int, rng: random.Random) -> list[list[float]]:
    t0 = rng.uniform(0, 100)
    return [[t0 + DELTA * k, rng.uniform(0, 50), rng.uniform(0, 50)] for k in range(knots)]


def _stats(ms: list[float]) -> tuple[float, float]:
    return statistics.median(ms), statistics.quantiles(ms, n=10)[8]


def measure(robots: int, knots: int, samples: int, folder: Path) -> dict[str, Any]:
    """Each part's (p50, p90) in ms over ``samples`` commits, and the sizes in bytes."""
    rng = random.Random(1)
    names = [f"r{i}" for i in range(robots)]
    phi = {r: _traj(knots, rng) for r in names}
    holder = names[0]
    members = names
    acc = names[1]
    node = tp.TokenNode(acc, tp.TokenConfig(), 0.0, peers=tuple(names), roster=tuple(names))
    synced, unsynced = SlotFile(folder / "acc"), SlotFile(folder / "nosync", durable=False)
    jfile = SlotFile(folder / "journal")
    journal = Journal()
    for i in range(3):
        journal.add(f"t{i}", {"goal": "E1", "task_id": f"t{i}"}, 0.0)
    parts: dict[str, list[float]] = {}
    sizes: dict[str, int] = {}
    tok = Token(ballot=Ballot(n=1, robot=holder, inc=1), seq=0, phi=phi, holder=holder,
                t=0.0, members=members, acceptors=names[:5])  # fmt: skip
    for i in range(samples + 20):
        new = {**tok.phi, names[i % robots]: _traj(knots, rng)}
        tok = tok.model_copy(update={"phi": new, "seq": i + 1})
        journal.depart(_traj(knots, rng))
        t = [time.perf_counter()]
        data = encode(Accept(token=tok))
        t.append(time.perf_counter())
        msg = decode(data)
        t.append(time.perf_counter())
        assert isinstance(msg, Accept)
        acts = node.on_query(msg, float(i))
        t.append(time.perf_counter())
        store = next(a.data for a in acts if isinstance(a, tp.Store))
        reply = next(a.msg for a in acts if isinstance(a, tp.Reply))
        assert getattr(reply, "ok", False), "the acceptor refused the accept"
        synced.write(store)
        t.append(time.perf_counter())
        unsynced.write(store)
        t.append(time.perf_counter())
        answer = encode(reply)
        t.append(time.perf_counter())
        decode(answer)
        t.append(time.perf_counter())
        write_journal(jfile, journal.data())
        t.append(time.perf_counter())
        sizes = {"accept": len(data), "store": len(store)}
        if i >= 20:  # the first 20 warm up
            for name, a, b in zip(PARTS, t, t[1:], strict=False):
                parts.setdefault(name, []).append((b - a) * 1000)
    out: dict[str, Any] = {k: _stats(v) for k, v in parts.items()}
    out["sizes"] = sizes
    return out


def _planning(stop: threading.Event, done: list[int]) -> None:
    """Plan warehouse tasks in a loop until ``stop`` (``done[0]``: plans made)."""
    from planner.envjson import load_environment
    from planner.planners import DEFAULT_PLANNER, make_planner
    from planner.terp import TerpParams

    env = load_environment("warehouse")
    planner = make_planner(
        DEFAULT_PLANNER, env.roadmap, TerpParams(DELTA, env.robot.radius, env.robot.vmax)
    )
    rng = random.Random(3)
    ends = [env.endpoint_vertex(n) for n in env.endpoint_names]
    while not stop.is_set():
        a, b = rng.sample(ends, 2)
        planner.plan(a, b, 0.0, 3.0, ())
        done[0] += 1


def gil_wait(interval: float, samples: int = 250) -> tuple[float, float, float]:
    """(wake-up p50 ms, p90 ms, plans/s) with a planning thread, at switch ``interval``."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(interval)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the "network": a timestamp every 4 ms
        os.close(r)
        time.sleep(0.5)  # the planner warms up
        for _ in range(samples):
            time.sleep(0.004)
            os.write(w, struct.pack("d", time.perf_counter()))
        os._exit(0)
    os.close(w)
    stop, done = threading.Event(), [0]
    busy = threading.Thread(target=_planning, args=(stop, done), daemon=True)
    busy.start()
    lat: list[float] = []
    t0 = time.perf_counter()
    for _ in range(samples):
        sent = struct.unpack("d", os.read(r, 8))[0]
        lat.append((time.perf_counter() - sent) * 1000)
    wall = time.perf_counter() - t0
    stop.set()
    busy.join()
    os.waitpid(pid, 0)
    os.close(r)
    sys.setswitchinterval(old)
    p50, p90 = _stats(lat)
    return p50, p90, done[0] / wall


def main(argv: list[str] | None = None) -> int:
    """Print the parts of one commit."""
    p = argparse.ArgumentParser(prog="python -m evaluation.commit_parts", description=__doc__)
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--knots", type=int, default=12)
    p.add_argument("--samples", type=int, default=300)
    p.add_argument("--dir", default=None, help="folder for the stores (default: a temp one)")
    p.add_argument("--gil", action="store_true", help="also time the wake-up beside a planner")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=a.dir) as d:
        res = measure(a.robots, a.knots, a.samples, Path(d))
    sizes = res.pop("sizes")
    print(f"{a.robots} robots x {a.knots} knots: Accept {sizes['accept']} B, store "
          f"{sizes['store']} B; ms p50 / p90")  # fmt: skip
    acc = 0.0
    for name, (p50, p90) in res.items():
        print(f"  {name:28s} {p50:7.3f} / {p90:7.3f}")
        if name.startswith("acceptor") and "no sync" not in name:
            acc += p50
    print(f"  acceptor's answer waits for (sum of p50s): {acc:.3f} ms")
    if a.gil:
        print("wake-up of a waiting thread while another plans: ms p50 / p90, plans/s")
        for interval in (0.005, 0.001, 0.0005, 0.0002):
            p50, p90, rate = gil_wait(interval)
            print(f"  switch interval {interval * 1000:4.1f} ms: {p50:7.3f} / {p90:7.3f}, "
                  f"{rate:6.1f} plans/s")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
