"""The clock check (``agents.clockwatch``) and what the robot does with it: beyond the bound
it says so once, passes grants on without planning, and asks again once back within."""

from __future__ import annotations

import pytest

from agents.clockwatch import CLOCK_BOUND, CLOCK_WINDOW, ClockWatch
from agents.process import AgentProcessConfig
from agents.robot import Publish, RobotConfig, RobotNode
from fleet.messages import Event
from token_protocol import node as tp


def test_the_minimum_over_the_window_is_the_estimate() -> None:
    w = ClockWatch(0.25, window=10.0, min_samples=3)
    # a clock 0.4 s fast, samples delayed by 0.3, 0.01 and 0.2 s: no verdict before 3
    assert w.sample("router", 0.0, 0.7) is None and w.offset is None
    assert w.sample("router", 1.0, 1.41) is None
    assert w.sample("router", 2.0, 2.6) == "beyond" and w.beyond
    assert w.offset == pytest.approx(0.41)
    # the clock is set right: the first sample with a short delay says so (delays only
    # ever add, so the smallest sample wins)
    assert w.sample("router", 3.0, 3.01) == "within" and w.offset == pytest.approx(0.01)
    # a slow clock: its samples stay the estimate until they leave the window
    assert w.sample("router", 4.0, 3.5) == "beyond"
    changes = [w.sample("router", float(t), t + 0.01) for t in range(5, 20)]
    assert changes.index("within") == 14 - 5 and not w.beyond  # 3.5 left at 13.5


def test_a_slow_clock_is_beyond_too() -> None:
    w = ClockWatch(0.25, min_samples=1)
    assert w.sample("router", 10.0, 9.0) == "beyond" and w.offset == pytest.approx(-1.0)


def test_a_majority_of_sources_decides() -> None:
    """A router per host: one host's clock off makes only its own robots beyond."""
    w = ClockWatch(0.25, min_samples=1)
    assert w.sample("a", 0.0, 0.0) is None
    assert w.sample("b", 0.0, 1.0) is None  # one of two sources disagrees: not a majority
    assert w.sample("c", 0.0, 0.0) is None and not w.beyond
    w2 = ClockWatch(0.25, min_samples=1)
    w2.sample("a", 0.0, 1.0)
    w2.sample("b", 0.0, 1.0)
    assert w2.beyond and w2.sample("c", 0.0, 0.0) is None  # two of three


def test_bad_settings() -> None:
    for kw in ({"bound": -1.0}, {"bound": 0.1, "window": 0.0}, {"bound": 0.1, "min_samples": 0}):
        with pytest.raises(ValueError):
            ClockWatch(**kw)


def _events(actions: list) -> list[Event]:
    return [a.msg for a in actions if isinstance(a, Publish) and isinstance(a.msg, Event)]


def test_a_robot_beyond_the_bound_says_so_and_does_not_plan() -> None:
    ends = {"E0": (0.0, 0.0), "E1": (5.0, 0.0)}
    cfg = RobotConfig(clock_bound=0.25, token=tp.TokenConfig(keep=0.25))
    node = RobotNode("r0", ends, "E0", cfg, 0.0, genesis=True, roster=("r0",))
    node.start(0.0)
    for t in range(1, 4):  # joined (alone, it holds the token at once)
        node.handle_timer(float(t))
    assert node.joined
    out = []
    for t in range(4, 8):  # the routers' stamps say it is 1 s ahead
        out += node.on_clock("router", float(t) - 1.0, float(t))
    (ev,) = [e for e in _events(out) if e.kind == "clock"]
    assert "+1.000 s off" in (ev.reason or "") and "no departures" in (ev.reason or "")
    _, acts = node.submit(b'{"goal": "E1", "task_id": "x"}', 8.0)
    assert not any(type(a).__name__ == "Plan" for a in acts)  # no plan: no departure
    for t in range(9, 30):
        acts += node.handle_timer(float(t))
        acts += node.on_clock("router", float(t) - 1.0, float(t))
    assert not any(type(a).__name__ == "Plan" for a in acts)
    # set right: within again, and the waiting task asks for the token (and plans)
    back = []
    for t in range(30, 45):
        back += node.on_clock("router", float(t), float(t) + 0.01)
        back += node.handle_timer(float(t) + 0.01)
    assert [e.kind for e in _events(back) if e.kind == "clock"] == ["clock"]
    assert any(type(a).__name__ == "Plan" for a in back)


def test_the_agent_keeps_the_bound_in_its_departures_and_compaction() -> None:
    cfg = AgentProcessConfig(id="r1", start="E1", speed=4.0)
    assert cfg.clock_bound == CLOCK_BOUND
    rc = cfg.robot_config(0.5)
    assert rc.clock_bound == CLOCK_BOUND * 4.0 and rc.token.keep == CLOCK_BOUND * 4.0
    assert rc.clock_window == CLOCK_WINDOW * 4.0


def test_a_large_fleet_pings_less_but_every_robot_still_hears_enough() -> None:
    """Small fleets ping every CLOCK_PING s (spread by the random factor); with n peers a
    robot hears n / mean interval pings a second: about PINGS_HEARD, never below the
    window's min_samples (3 per CLOCK_WINDOW) even at the slowest factor."""
    from agents.clockwatch import CLOCK_PING, PINGS_HEARD, ping_interval

    assert ping_interval(0) == ping_interval(4) == CLOCK_PING
    assert ping_interval(3, 0.0) == CLOCK_PING / 2 and ping_interval(3, 0.999) < 1.5 * CLOCK_PING
    for n in (5, 49, 999):
        heard = n / ping_interval(n)  # the factor's mean is 1
        assert heard <= max(PINGS_HEARD, n / CLOCK_PING) + 1e-9
        slowest = n / ping_interval(n, 0.999999) * CLOCK_WINDOW
        assert slowest >= 3
    assert 49 / ping_interval(49) == PINGS_HEARD  # 100 deliveries a second at 50 robots
