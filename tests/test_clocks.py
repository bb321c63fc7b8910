"""Robots with their own clocks (issue 26, item 4), over the in-memory network: one
robot's clock is off by up to ±1 s. Bodies that run their plans by their own clocks
collide; bodies that gate on precedence never do; with the fleet's clock check a robot
beyond the bound says so and departs no more."""

from __future__ import annotations

from dataclasses import replace

import pytest

from memnet.clocks import skew_run, skew_search
from memnet.netsim import NetSimConfig
from planner.envjson import load_environment
from token_protocol.node import TokenConfig

BASE = NetSimConfig(robots=6, seed=1, tasks_per_robot=3, planning_cost="zero", max_time=300.0)
SEEDS = range(1, 7)


@pytest.fixture(scope="module")
def hall():
    return load_environment("hall")


def test_own_clock_bodies_collide(hall) -> None:
    """What happens without precedence: the skewed body runs its plan 1 s early or late."""
    unsafe = [r for off in (1.0, -1.0) for r in skew_search(hall, BASE, SEEDS, off, "clock")]
    assert all(r.plan_collisions == 0 for r in unsafe)  # the plans themselves are fine
    assert sum(r.body_collisions > 0 for r in unsafe) >= 2, unsafe


@pytest.mark.parametrize("offset", [1.0, -1.0, 0.3])
def test_precedence_bodies_never_collide(hall, offset: float) -> None:
    for r in skew_search(hall, BASE, SEEDS, offset, "precedence"):
        assert r.safe and not r.deadlock and r.done == r.tasks == 18, r


def test_no_skew_is_the_plan(hall) -> None:
    for r in skew_search(hall, BASE, range(1, 4), 0.0, "clock"):
        assert r.safe and r.done == 18, r


@pytest.mark.parametrize("offset", [1.0, -1.0])
def test_a_robot_beyond_the_bound_stops_departing(hall, offset: float) -> None:
    cfg = replace(BASE, clock_bound=0.25, token=TokenConfig(regen_delay=0.3, keep=0.25),
                  max_time=120.0)  # fmt: skip
    for seed in (1, 2):
        for execution in ("clock", "precedence"):
            r = skew_run(hall, replace(cfg, seed=seed), "r1", offset, execution)
            assert r.clock_events == 1 and r.moves_after_alert == 0, r
            assert r.safe and r.done == r.tasks == 15, r  # r1's 3 tasks wait, the rest run


def test_within_the_bound_nothing_changes(hall) -> None:
    cfg = replace(BASE, clock_bound=0.25, token=TokenConfig(regen_delay=0.3, keep=0.25))
    for seed in (1, 2):
        r = skew_run(hall, replace(cfg, seed=seed), "r1", 0.1, "precedence")
        assert r.clock_events == 0 and r.safe and r.done == 18, r
