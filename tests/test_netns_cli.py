"""The namespace test bed's pure parts and its refusals (no root needed)."""

from __future__ import annotations

import os

import pytest

from deploy import netns
from deploy.testbed import NetnsError, Testbed


def test_names_addresses_and_groups() -> None:
    bed = Testbed(3, "t13")
    assert bed.ns(2) == "t13-h2" and bed.host("h1") == 1 == bed.host("1")
    assert bed.pairs() == [(0, 1), (0, 2), (1, 2)]
    assert (bed.addr(0, 2), bed.addr(2, 0)) == ("10.13.2.1", "10.13.2.2")
    assert bed.parse_groups("h0,h1/h2") == [[0, 1], [2]]
    assert bed.wrap(1, ["true"]) == ["ip", "netns", "exec", "t13-h1", "true"]
    for bad in ("h3", "x"):
        with pytest.raises(NetnsError, match="no host"):
            bed.host(bad)
    with pytest.raises(NetnsError, match="bad split"):
        bed.parse_groups("h0,h1")
    with pytest.raises(NetnsError, match="--hosts"):
        Testbed(1)


def test_without_root_every_command_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert netns.unavailable() == "network namespaces need root"
    assert netns.main(["cut", "h1"]) == 2
    assert capsys.readouterr().err == "netns.py: error: network namespaces need root\n"


def test_acceptors_are_spread_over_the_hosts_by_default(tmp_path) -> None:
    from deploy.netfleet import NetFleet, placement_warning, spread_acceptors

    # five robots on the smaller host come first by name: the token's default (the first
    # five members by name) put every acceptor there, and a cut of it stopped the fleet
    host_of = {f"a{i}": 1 for i in range(5)} | {f"b{i}": 0 for i in range(10)}
    by_name = sorted(host_of)[:5]
    assert {host_of[r] for r in by_name} == {1}
    why = placement_warning(by_name, host_of)
    assert why is not None and "h1" in why and "5 of 5" in why
    spread = spread_acceptors(host_of)
    assert len(spread) == 5 and [host_of[r] for r in spread].count(0) == 3  # the bigger host
    assert placement_warning(spread, host_of) is None
    three = {f"r{i}": i % 3 for i in range(9)}
    counts = [[three[r] for r in spread_acceptors(three)].count(h) for h in range(3)]
    assert sorted(counts) == [1, 2, 2]  # no host holds a majority
    fl = NetFleet(Testbed(3, "t25"), tmp_path, robots=9)
    assert placement_warning(fl.acceptors, fl.host_of) is None
    assert max([fl.host_of[r] for r in fl.acceptors].count(h) for h in range(3)) == 2
