"""What an advanced publisher (:mod:`fleet.bus`) costs: memory per cached sample and
bytes on the wire per event, against a plain ``put``.

    python evaluation/cache_bench.py [--samples 20000] [--events 2000]

Memory: one process opens a client session, fills an advanced publisher's cache with
``--samples`` events of a typical size (an ``arrived`` event as the agents send it) and
reports the growth of its RSS per cached sample. Wire: the publisher's session reaches
the router through a counting TCP relay; ``--events`` events are published plainly, then
as many on an advanced publisher, and the relay's byte counts are compared (per event;
the sporadic heartbeat and the publisher's liveliness token included).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import sys
import threading
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy.local import Children, start_router_on  # noqa: E402
from fleet.bus import HEARTBEAT_S, Bus, zenoh_config  # noqa: E402
from fleet.messages import Event  # noqa: E402
from fleet.wire import to_json  # noqa: E402


def rss_kb() -> int:
    """Resident set size of this process (kB)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS"):
            return int(line.split()[1])
    return 0


def sample_event(i: int) -> bytes:
    """A typical event: an ``arrived`` as an agent publishes it."""
    ev = Event(robot="r12", kind="arrived", t=1234.5 + i, task_id=f"r12-t{i}", goal="E17",
               departure=1210.0, arrival=1234.5, start="E3", issued=1200.25)  # fmt: skip
    return to_json(ev)


class Relay:
    """A TCP relay on a free port counting the bytes client → router."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.up = 0
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            c, _ = self.srv.accept()
            r = socket.create_connection(self.target)
            threading.Thread(target=self._pipe, args=(c, r, True), daemon=True).start()
            threading.Thread(target=self._pipe, args=(r, c, False), daemon=True).start()

    def _pipe(self, a: socket.socket, b: socket.socket, up: bool) -> None:
        try:
            while data := a.recv(65536):
                if up:
                    self.up += len(data)
                b.sendall(data)
        except OSError:
            pass


async def bench(a: argparse.Namespace) -> dict[str, object]:
    import tempfile

    import zenoh

    kids = Children(Path(tempfile.mkdtemp(prefix="cobra-cache-bench-")))
    try:
        ep = start_router_on(kids, "tcp/127.0.0.1:0")
        host, port = ep.split("/")[1].rsplit(":", 1)
        relay = Relay((host, int(port)))
        loop = asyncio.get_running_loop()
        bus = Bus(zenoh.open(zenoh_config("client", connect=[f"tcp/127.0.0.1:{relay.port}"])), loop)
        reader = Bus(zenoh.open(zenoh_config("client", connect=[ep])), loop)
        got: list[bytes] = []
        reader.subscribe_reliable("bench/**", lambda k, d: got.append(d))
        await asyncio.sleep(1.0)
        size = len(sample_event(0))

        base = relay.up
        for i in range(a.events):
            bus.put("bench/plain", sample_event(i))
        await asyncio.sleep(2 * HEARTBEAT_S + 1)
        plain = relay.up - base

        base = relay.up
        put = bus.publisher("bench/adv", cache=a.events)
        for i in range(a.events):
            put(sample_event(i))
        await asyncio.sleep(2 * HEARTBEAT_S + 1)
        adv = relay.up - base
        assert len(got) == 2 * a.events, f"the reader got {len(got)} of {2 * a.events}"

        grown = {}
        for name, payload in (("event", None), ("1kB", b"x" * 1024)):
            before = rss_kb()
            big = bus.publisher(f"bench/cache/{name}", cache=a.samples)
            for i in range(a.samples):
                big(payload or sample_event(i))
            await asyncio.sleep(1.0)
            grown[name] = rss_kb() - before
        reader.close()
        bus.close()
    finally:
        kids.stop_all()
    return {
        "event_json_bytes": size,
        "wire_bytes_per_event_plain": round(plain / a.events, 1),
        "wire_bytes_per_event_advanced": round(adv / a.events, 1),
        "cache_samples": a.samples,
        "rss_growth_kb": grown,
        "memory_bytes_per_cached_event": round(grown["event"] * 1024 / a.samples, 1),
        "memory_bytes_per_cached_1kB_sample": round(grown["1kB"] * 1024 / a.samples, 1),
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(prog="python evaluation/cache_bench.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument(
        "--samples", type=int, default=20000, help="samples cached for the memory figure"
    )
    p.add_argument("--events", type=int, default=2000, help="events sent for the wire figure")
    a = p.parse_args(argv)
    if a.samples < 1 or a.events < 1:
        print("cache_bench.py: error: --samples and --events must be positive", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    out = asyncio.run(bench(a))
    print(json.dumps(out | {"wall_s": round(time.perf_counter() - t0, 1)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
