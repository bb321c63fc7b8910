"""The clock check over Zenoh (issue 26, item 4): a robot restarted with a clock 0.5 s
ahead (``--clock-offset 0.5``) reads the router's time stamps, says so with a ``clock``
event, and plans no departure; the others, on the right clock, say nothing and go on."""

from __future__ import annotations

import asyncio
import signal

import pytest
from fleetutil import SPEED, Events, Fleet, fleet_fixture, submit

from fleet.bus import open_bus, zenoh_config

pytestmark = pytest.mark.integration

fleet = pytest.fixture(scope="module")(fleet_fixture)


async def test_a_robot_with_a_fast_clock_stops_departing(fleet: Fleet) -> None:
    bus = await open_bus(zenoh_config("client", connect=[fleet.connect]))
    ev = Events()
    bus.subscribe(fleet.keys.all_events, ev)
    try:
        await asyncio.sleep(0.3)
        # the token away from r4 first (the last to join holds it): r2 then heartbeats
        await submit(bus, fleet, "r2", b'{"goal": "E70", "task_id": "token-away"}')
        await ev.wait_for(lambda e: e.task_id == "token-away" and e.kind == "planned", 60)
        old = fleet.kids.procs["r4"]
        old.send_signal(signal.SIGTERM)
        old.wait(timeout=15)
        fleet.restart("r4", "--clock-offset", "0.5")  # its wall clock 0.5 s ahead
        alert = await ev.wait_for(lambda e: e.robot == "r4" and e.kind == "clock", 60)
        assert "no departures" in (alert.reason or "")
        off = float((alert.reason or "").split()[1])
        assert 0.5 * SPEED - 0.2 < off < 0.5 * SPEED + 0.4, alert.reason  # fleet s
        await submit(bus, fleet, "r4", b'{"goal": "E99", "task_id": "skewed"}')
        await submit(bus, fleet, "r3", b'{"goal": "E95", "task_id": "fine"}')
        await ev.wait_for(lambda e: e.task_id == "fine" and e.kind == "arrived", 90)
        assert not [e for e in ev.items if e.task_id == "skewed" and e.kind != "accepted"]
        assert [e.robot for e in ev.items if e.kind == "clock"] == ["r4"]
    finally:
        bus.close()
