"""The world process over a real router: body progress survives a router restart (it is
published on advanced publishers, and each message starts where the previous ended)."""

from __future__ import annotations

import asyncio
import sys
import time

import pytest
from fleetutil import unique

from deploy.local import PY, Children, component_args, start_router_on
from fleet.bus import open_bus, zenoh_config
from fleet.keys import Keys
from fleet.messages import Progress, TrajectoryMsg
from fleet.wire import pack, unpack
from simulator.world import READY

pytestmark = pytest.mark.integration


async def test_progress_published_while_the_router_is_down_reaches_the_monitor(tmp_path) -> None:
    kids = Children(tmp_path)
    fleet = unique("world")
    keys = Keys(fleet)
    try:
        ep = start_router_on(kids, "tcp/127.0.0.1:0")
        epoch = time.time()
        kids.start("world", [PY, "-m", "simulator.world", *component_args(fleet, ep, epoch, 1.0)])
        await asyncio.to_thread(kids.wait_ready, "world", READY, 60)
        conf = lambda: zenoh_config("client", connect=[ep], lease_ms=1000)  # noqa: E731
        pub, sub = await open_bus(conf()), await open_bus(conf())
        seen: list[Progress] = []
        sub.subscribe_reliable(keys.all_progress, lambda k, d: seen.append(unpack(d, Progress)))
        put = pub.publisher(keys.trajectory("r1"))
        await asyncio.sleep(0.5)
        t0 = time.time() - epoch
        knots = [(t0, 0.0, 0.0), (t0 + 30.0, 30.0, 0.0)]
        put(pack(TrajectoryMsg(robot="r1", t_commit=t0, departure=t0, radius=0.4, knots=knots)))
        end = time.monotonic() + 20
        while len(seen) < 3 and time.monotonic() < end:
            await asyncio.sleep(0.1)
        assert len(seen) >= 3, seen
        kids.procs["router"].kill()
        kids.procs["router"].wait()
        down = time.time() - epoch
        await asyncio.sleep(2.5)
        up = time.time() - epoch
        start_router_on(kids, ep)
        end = time.monotonic() + 20
        while not [p for p in seen if p.t > up + 2.0] and time.monotonic() < end:
            await asyncio.sleep(0.1)
        print(f"router down {down:.2f}-{up:.2f}", file=sys.stderr)
        mine = [p for p in seen if p.robot == "r1" and p.knots]
        assert [p for p in mine if down + 0.5 < p.t < up - 0.5], "nothing of the outage"
        for a, b in zip(mine, mine[1:], strict=False):  # contiguous: no hole to bridge
            assert b.knots[0][0] == pytest.approx(a.knots[-1][0]), (a.t, b.t)
        for b in (pub, sub):
            b.close()
    finally:
        kids.stop_all()
