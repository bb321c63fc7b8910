"""Advanced publishers and subscribers over a real router (:mod:`fleet.bus`): what is
published while the router is down arrives once it is back, a late subscriber gets the
cached history, and a gap larger than the cache is reported, not silent."""

from __future__ import annotations

import asyncio
import time

import pytest
from fleetutil import unique

from deploy.local import Children, start_router_on
from fleet.bus import open_bus, zenoh_config

pytestmark = pytest.mark.integration


class Seen:
    """Payloads received (and misses reported) on the loop."""

    def __init__(self) -> None:
        self.data: list[bytes] = []
        self.misses: list[tuple[str, int]] = []

    def __call__(self, key: str, data: bytes) -> None:
        self.data.append(data)

    def miss(self, source: str, n: int) -> None:
        self.misses.append((source, n))

    async def until(self, pred, timeout: float) -> None:
        end = time.monotonic() + timeout
        while not pred() and time.monotonic() < end:
            await asyncio.sleep(0.05)
        assert pred(), (self.data, self.misses)


async def test_router_restart_late_subscriber_and_miss(tmp_path) -> None:
    kids = Children(tmp_path)
    root = unique("bus")
    try:
        ep = start_router_on(kids, "tcp/127.0.0.1:0")
        conf = lambda: zenoh_config("client", connect=[ep], lease_ms=1000)  # noqa: E731
        pub_bus, sub_bus = await open_bus(conf()), await open_bus(conf())
        events = pub_bus.publisher(f"{root}/robots/r1/events", cache=8)
        small = pub_bus.publisher(f"{root}/robots/r2/events", cache=2)
        seen = Seen()
        plain = Seen()
        sub_bus.subscribe_reliable(f"{root}/robots/*/events", seen, history=8, on_miss=seen.miss)
        sub_bus.subscribe(f"{root}/robots/*/events", plain)
        await asyncio.sleep(0.5)
        events(b"before")
        small(b"small-before")
        await seen.until(lambda: b"before" in seen.data and b"small-before" in seen.data, 5)

        kids.procs["router"].kill()
        kids.procs["router"].wait()
        await asyncio.sleep(1.0)
        events(b"while-down")
        for i in range(5):
            small(f"small{i}".encode())
        await asyncio.sleep(0.5)
        start_router_on(kids, ep)
        # the advanced subscriber gets what it missed; the gap of 5 in a cache of 2
        # loses 3, and that is reported (a publisher it never heard of before would
        # just give its cache: a late joiner is owed no more)
        await seen.until(lambda: b"while-down" in seen.data and b"small4" in seen.data, 20)
        await seen.until(lambda: seen.misses, 5)
        assert seen.misses == [(f"{root}/robots/r2/events", 3)]
        assert b"small0" not in seen.data and b"small3" in seen.data
        assert seen.data.count(b"before") == 1  # history after the restart is no repeat
        assert b"while-down" not in plain.data  # a plain subscriber lost it

        late_bus = await open_bus(conf())
        late = Seen()
        late_bus.subscribe_reliable(f"{root}/robots/*/events", late, history=8)
        await late.until(lambda: b"small4" in late.data and b"while-down" in late.data, 10)
        assert late.data.index(b"before") < late.data.index(b"while-down")  # in order
        for b in (late_bus, sub_bus, pub_bus):
            b.close()
    finally:
        kids.stop_all()
