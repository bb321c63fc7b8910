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
