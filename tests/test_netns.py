"""A fleet over three network-namespace hosts, each with its own router and two agents;
one host is cut off for 4 s (longer than the 2 s lease) and healed; then the after-run
judge checks every robot's own departure log. Needs root and ``ip netns`` (skips
otherwise); about 70 s.

Before the quorum token, a regenerated token could lack the commits of a cut-off side
(issue 13), so the collision check could fail under partitions."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from deploy.netfleet import NetFleet
from deploy.testbed import Testbed, unavailable

WHY = unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"namespace test bed: {WHY}")

CUT_S = 4.0


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    logdir = Path(tmp_path_factory.mktemp("netns"))
    with Testbed(3) as bed:
        fl = NetFleet(bed, logdir, robots=6, tasks=2, seed=3, speed=2.0, first_delay=4.0)
        try:
            fl.start()
            fl.wait_joined(timeout=120)
            links = bed.cut(2)
            time.sleep(CUT_S)
            cut_down = list(bed.down_links)
            bed.restore(links)
            done = fl.wait_done(timeout=120)
        finally:
            monitor = fl.stop()
        names = {bed.ns(i) for i in range(3)}
    return {"fleet": fl, "done": done, "monitor": monitor, "links": links,
            "cut_down": cut_down, "names": names, "verdict": fl.verdict()}  # fmt: skip


def test_the_cut_took_down_both_links_of_the_host_and_the_bed_is_gone(run: dict) -> None:
    assert sorted(run["links"]) == [(0, 2), (1, 2)] == sorted(run["cut_down"])
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in run["names"])


def test_every_host_finished_its_tasks_after_the_heal(run: dict) -> None:
    reports = run["fleet"].dispatch_reports()
    assert run["done"] and len(reports) == 3
    assert [(d["arrived"], d["total"]) for d in reports] == [(4, 4)] * 3


def test_the_judge_read_every_robots_own_log(run: dict) -> None:
    v = run["verdict"]
    assert v.robots == 6
    assert v.departures >= 6 + 12  # a start line and a departure per task, at least


def test_no_collision_by_the_after_run_judge(run: dict) -> None:
    assert run["verdict"].collisions == []
    assert run["verdict"].jumps == []  # every departure starts where the body stands
