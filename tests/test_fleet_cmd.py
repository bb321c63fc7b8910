"""``cobra fleet add/remove`` checks a change against the newest roster the robots report
before sending it (it used to wait 10 s and blame the network)."""

from __future__ import annotations

from cobra_cli.fleet_cmd import check_change

OLD = {"version": [[1, "r0", 1], 4], "members": ["r0", "r1"], "acceptors": ["r0", "r1"],
       "ends": {"r0": [0.0, 0.0], "r1": [5.0, 0.0], "r2": [9.0, 9.0]}}  # fmt: skip
NEW = {"version": [[2, "r1", 3], 1], "members": ["r0", "r1", "r2"], "acceptors": ["r0", "r1"],
       "ends": {"r0": [0.0, 0.0], "r1": [5.0, 0.0], "r2@start": [20.0, 0.0]}}  # fmt: skip
ALSO = {**NEW, "ends": {"r2": [30.0, 0.0]}}  # the same version seen by another robot


def test_adding_a_member_or_removing_a_stranger_is_refused_at_once() -> None:
    why = check_change("add", "r1", None, [OLD, NEW], 0.4)
    assert why is not None and "r1 is already a member" in why
    assert check_change("remove", "r7", None, [NEW, OLD], 0.4) is not None
    assert "not a member" in (check_change("remove", "r7", None, [NEW], 0.4) or "")
    # judged by the newest roster: r2 was added since OLD
    assert check_change("remove", "r2", None, [OLD, NEW], 0.4) is None
    assert check_change("add", "r2", None, [OLD, NEW], 0.4) is not None
    assert check_change("add", "r9", None, [OLD, NEW], 0.4) is None
    assert check_change("add", "r9", None, [], 0.4) is None  # nobody answered: unchecked


def test_adding_at_an_occupied_endpoint_is_refused() -> None:
    why = check_change("add", "r9", (5.3, 0.0), [OLD, NEW], 0.4)  # r1 ends at (5, 0)
    assert why is not None and "r1" in why
    ghost = check_change("add", "r9", (20.0, 0.0), [NEW], 0.4)  # r2's ghost reservation
    assert ghost is not None and "r2" in ghost
    assert check_change("add", "r9", (30.0, 0.0), [NEW, ALSO], 0.4) is not None
    assert check_change("add", "r9", (9.0, 9.0), [OLD, NEW], 0.4) is None  # stale: OLD's
    assert check_change("add", "r9", (5.9, 0.0), [NEW], 0.4) is None  # 0.9 m: clear
