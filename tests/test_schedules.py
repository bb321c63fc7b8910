"""Fault-schedule search over whole robots on memnet (issue 13): nothing unsafe, and the
checker does catch a broken protocol. The long searches (the full exhaustive set and
10 000 random schedules) are benchmarks: ``cobra bench schedules`` (BENCHMARKS.md)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from itertools import islice

import pytest

from memnet import schedules as sch
from token_protocol import acceptor as acceptor_mod
from token_protocol.token_messages import Accepted

WORKERS = min(2, os.cpu_count() or 1)


def search_until(
    schedules: Iterable[sch.Schedule], enough: Callable[[sch.Tally], bool]
) -> sch.Tally:
    """Run schedules in this process (a monkeypatch does not reach worker processes) until
    ``enough`` holds or they run out: the checker tests need only to see it catch."""
    tally = sch.Tally()
    for s in schedules:
        sch.run(s, tally)
        if enough(tally):
            break
    return tally


def test_every_single_step_fault_of_a_small_run_is_safe() -> None:
    """Three robots, two tasks each: at every message step, drop it, duplicate it, crash
    its sender or its recipient (restarted with journal and acceptor state), freeze or
    cut off its recipient, or split the fleet."""
    singles = [s for s in sch.exhaustive_schedules(tasks=1) if len(s.steps) == 1]
    assert len(singles) >= 7 * 100  # every fault kind at every one of 100+ steps
    tally = sch.search(singles, workers=WORKERS)
    assert tally.findings == []
    assert tally.kills > 100 and tally.freezes > 50 and tally.blips > 50 and tally.splits > 50
    assert tally.elections > 100  # the crashes hit holders, senders and recipients


def test_pairs_of_faults_close_together_are_safe() -> None:
    every = sch.exhaustive_schedules(tasks=1, pair_stride=12, pairs_within=2)
    pairs = [s for s in every if len(s.steps) == 2]
    tally = sch.search(pairs, workers=WORKERS)
    assert tally.runs >= 400 and tally.findings == []


def test_random_schedules_with_partitions_restarts_and_roster_changes_are_safe() -> None:
    tally = sch.search(sch.random_schedules(200, seed=13), workers=WORKERS)
    assert tally.findings == []
    assert tally.splits > 300 and tally.kills > 1000 and tally.roster_changes > 40
    assert tally.tasks_done > 0.9 * tally.tasks  # and the fleets kept working


def test_the_checker_catches_acceptors_that_ignore_their_promises(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A test that can fail: with acceptors that accept below their promise (Paxos
    broken), the same search finds stale departures or collisions."""

    def careless(self, msg, now):  # type: ignore[no-untyped-def]
        tok = msg.token
        if self.accepted is None or tok.version > self.accepted.token.version:
            self.accepted = msg
        ok = Accepted(acceptor=self.robot, ballot=tok.ballot, seq=tok.seq, ok=True,
                      promised=self.promised)  # fmt: skip
        return ok, True

    monkeypatch.setattr(acceptor_mod.Acceptor, "on_accept", careless)
    tally = search_until(
        sch.random_schedules(150, seed=7),
        lambda t: any("did not see" in f.what or "collide" in f.what for f in t.findings),
    )
    assert tally.findings, "a broken quorum went unnoticed"
    whats = " ".join(f.what for f in tally.findings)
    assert "did not see" in whats or "collide" in whats


def test_the_checker_catches_elections_that_forget_what_was_stored(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from token_protocol.node import TokenNode

    monkeypatch.setattr(TokenNode, "_pmax", lambda self, e: None)
    tally = search_until(sch.random_schedules(60, seed=7), lambda t: len(t.findings) > 10)
    assert len(tally.findings) > 10


def test_a_schedule_describes_itself_on_one_line() -> None:
    s = next(iter(sch.random_schedules(1, seed=3)))
    line = s.describe()
    assert "\n" not in line and f"seed={s.seed}" in line


@pytest.mark.parametrize("seed", [2026006528, 2026006538])
def test_the_schedules_that_found_bugs_stay_safe(seed: int) -> None:
    """Found by the 10 000-schedule benchmark: a verdict that came after the departure
    time was neither a commit nor a withdrawal (the robot believed it moved, its body
    stayed: a 48 m jump later); a release its own acceptor refused at once."""
    (s,) = [s for s in sch.random_schedules(700, seed=2026) if s.seed == seed]
    tally = sch.Tally()
    assert sch.run(s, tally) is None


def test_an_idle_holder_whose_roster_proposal_its_own_acceptor_refuses_yields() -> None:
    """Found by the benchmark: an idle holder proposing a roster change, refused at once by
    its own acceptor, yielded through a transition the table did not allow (a crash)."""
    (s,) = [s for s in sch.random_schedules(3217, seed=2026) if s.seed == 2026009294]
    assert sch.run(s, sch.Tally()) is None


@pytest.mark.parametrize("kind", sch.EDGES)
def test_a_slow_removed_or_dying_member_stalls_nothing(kind: str) -> None:
    """Issue 25's membership and slow-member schedules (10 seeds each here; 40 in
    BENCHMARKS.md): no member's tasks left waiting, no removed robot served, nothing unsafe."""
    tally = sch.search(sch.edge_schedules(kind, 10), workers=WORKERS)
    assert tally.findings == [] and tally.stuck == []
    assert tally.stalls == 0 and tally.removed_grants == 0


def test_the_stall_count_catches_a_starved_restart(monkeypatch: pytest.MonkeyPatch) -> None:
    """A test that can fail: with the old incarnation's served requests kept (the defect
    of issue 25), the lost-handover schedules starve the restarted robot."""
    from token_protocol import node as node_mod

    def keep_served(tok, robot, inc):  # type: ignore[no-untyped-def]
        incs = {**tok.incs, robot: inc}
        return tok.model_copy(update={"queue": [*tok.queue, robot], "incs": incs})

    monkeypatch.setattr(node_mod, "_queued", keep_served)
    tally = sch.search(sch.edge_schedules("lost-handover-restart", 10))
    assert tally.stalls >= 3 and tally.findings == []


def test_the_stall_count_catches_late_answers_thrown_away(monkeypatch: pytest.MonkeyPatch) -> None:
    """With queries closed after ``ack_timeout`` (before issue 25), a robot whose link
    adds 0.3–0.6 s each way never hears a quorum: the whole fleet stops."""
    from token_protocol.actions import TokenConfig

    monkeypatch.setattr(TokenConfig, "query_timeout", property(lambda self: self.ack_timeout))
    tally = sch.search(islice(sch.edge_schedules("slow-link", 40), 5))
    assert tally.stalls >= 4 and tally.findings == []


def test_power_cuts_lost_disks_and_torn_writes_are_safe_and_were_not_before() -> None:
    for case in sch.STORAGE_CASES:
        tally = sch.search(sch.storage_schedules(8, case, seed=5), workers=WORKERS)
        assert tally.findings == [], (case, tally.findings[:1])
        assert tally.powercuts > 8 * 3
    before = sch.search(sch.storage_schedules(8, "powercut", seed=5, nosync=True))
    assert len(before.findings) >= 4  # unsynced, undetected: the restart trusts its journal
    with pytest.raises(ValueError):
        next(sch.storage_schedules(1, "flood"))


def test_the_storage_schedules_that_found_bugs_stay_safe() -> None:
    # a robot cut before its departure rejoined on that departure, which its body never made
    s = sch.Schedule("hall", 1000019, 3, 2, "lostdisk:1.33/0.66,loss:0.01,reorder:0.28",
                     max_time=120.0)  # fmt: skip
    assert sch.run(s, sch.Tally()) is None
