"""Fleet-level tests of regeneration and the commit rule on the in-memory network (seeded).

Setting: ``regenerate`` and ``commit_rule`` on, liveliness lost ``LEASE`` (2 s) after a
crash, freeze or cut, agents whose trajectories wait ``lead`` (1 s) at their start (the
commit window) and who ask again only once arrived, like ``AgentCore``. Preconditions
A-D of :mod:`token_protocol.core` hold as in test_token_memnet.py (acks never dropped,
``delay + 2 skew < take_margin``) except where a test cuts links on purpose.

Checked after every run (``assert_safe``): no two *using* nodes of one lineage, and the
collision oracle of :mod:`tokennet`: whenever an update commits, the robot
planned against what every other robot follows (or is about to commit).
"""

from __future__ import annotations

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tokennet import AgentPlan, MemNet, NetConfig

from token_protocol.core import State, TokenConfig
from token_protocol.messages import Handover, Regenerated, TokenRequest

CFG = TokenConfig()
AGENT = AgentPlan(lead=1.0)
LEASE = 2.0
STOP = 12.0  # robots keep asking until then
END = 70.0
PROPERTY = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def fleet(n: int, net: NetConfig, agent: AgentPlan = AGENT) -> MemNet:
    m = MemNet([f"r{i}" for i in range(n)], config=CFG, net=net, agent=agent)
    starts = random.Random(net.seed)
    for robot in m.hosts:
        m.auto(robot, start=starts.uniform(0.0, 2.0), until=STOP)
    return m


def first(m: MemNet, states: tuple[State, ...], after: float) -> str:
    """Run until some node is in one of ``states`` (from ``after`` on); return it."""
    t = after
    m.run_until(t)
    while t < after + 20.0:
        found = [r for r, h in m.hosts.items() if not h.crashed and h.node.state in states]
        if found:
            return found[0]
        t += 0.001
        m.run_until(t)
    raise AssertionError(f"nobody {states} after {after}")


def assert_safe(m: MemNet, cut: frozenset[str] = frozenset()) -> None:
    """No collision can follow; two users of a lineage only if one was cut off (a cut
    that swallows an ack breaks precondition A: the cut-off copy is used, never committed)."""
    doubled = [v for v in m.epoch_violations if not cut & set(v[2])]
    assert doubled == [], f"two users of a lineage: {doubled[:3]}"
    assert m.stale_commits == [], f"planned against stale entries: {m.stale_commits[:3]}"
    assert m.gaps == []


def assert_live(m: MemNet, since: float) -> None:
    """Every live robot's wish is granted and each was granted after ``since``."""
    assert m.outstanding() == []
    live = {r for r, h in m.hosts.items() if not h.crashed}
    assert live <= {g.robot for g in m.grants if g.t > since}
    assert len(m.lineages()) == 1


def epochs_granted(m: MemNet, robot: str, after: float) -> set[int]:
    return {g.seq for g in m.grants if g.robot == robot and g.t > after}


# -- holder crash -----------------------------------------------------------------------


def test_killing_the_holder_while_it_uses_the_token() -> None:
    for seed in range(6):
        m = fleet(6, NetConfig(seed=seed, delay=(0.001, 0.05)))
        dead = first(m, (State.USING,), after=3.0)
        t_kill = m.now
        m.crash(dead, at=t_kill, gone_after=LEASE)
        m.run_until(END)
        assert m.regenerations == 1
        (lineage,) = m.lineages()
        candidate = min(r for r in m.hosts if r != dead)
        assert lineage == (1, candidate)  # epoch + 1, by the smallest live robot
        assert_safe(m)
        assert_live(m, since=t_kill + LEASE)
        regen = [t for t, r, text in m.logs if "regenerated" in text]
        assert t_kill + LEASE + CFG.regen_delay <= regen[0] < t_kill + LEASE + 1.0


def test_the_dead_holders_trajectory_stays_in_phi() -> None:
    m = fleet(5, NetConfig(seed=3))
    dead = first(m, (State.USING,), after=3.0)
    parked = m.hosts[dead].physical
    m.crash(dead, at=m.now, gone_after=LEASE)
    m.run_until(END)
    holder = next(h.node for h in m.hosts.values() if not h.crashed and h.node.token)
    assert holder.token is not None and parked is not None
    assert holder.token.phi[dead][-1] == parked[-1]  # parked where it stops


def test_killing_the_recipient_before_it_accepts_needs_no_regeneration() -> None:
    m = fleet(6, NetConfig(seed=4, delay=(0.001, 0.05)))
    crashed: list[str] = []

    def hook(net: MemNet, sender: str, recipient: str, ho: Handover) -> None:
        if not crashed and net.now > 3.0:
            crashed.append(recipient)
            net.crash(recipient, at=net.now, gone_after=LEASE)  # before it gets the offer

    m.send_hooks.append(hook)
    m.run_until(END)
    assert crashed and m.regenerations == 0
    assert_safe(m)
    assert_live(m, since=8.0)


def crash_wanting_recipient(after: float, delay: float, crashed: list[str]):  # type: ignore[no-untyped-def]
    """A send hook killing, ``delay`` s after the offer, the first recipient (after
    ``after``) that wants the token: it accepts, acks and dies while using it."""

    def hook(net: MemNet, sender: str, recipient: str, ho: Handover) -> None:
        if not crashed and net.now > after and net.hosts[recipient].node.wants:
            crashed.append(recipient)
            net.crash(recipient, at=net.now + delay, gone_after=LEASE)

    return hook


def test_killing_the_recipient_after_it_accepts() -> None:
    for seed in range(4):
        agent = AgentPlan(lead=1.0, hold=(0.3, 0.5))
        m = fleet(6, NetConfig(seed=seed, delay=(0.001, 0.02)), agent)
        crashed: list[str] = []
        m.send_hooks.append(crash_wanting_recipient(3.0, 0.1, crashed))
        m.run_until(END)
        assert crashed and m.regenerations == 1
        assert_safe(m)
        assert_live(m, since=8.0)


# -- holder freeze ----------------------------------------------------------------------


def test_a_frozen_holder_wakes_up_stale_and_rejoins_the_new_lineage() -> None:
    """Guarantee: a holder frozen past its lease may still hold (and use) its old token
    when it wakes, but never commits on it: the first offer it makes is refused as
    stale-epoch (every live node declared its lineage dead before the regeneration), it
    yields, asks again and is served under the new lineage."""
    for seed in range(5):
        agent = AgentPlan(lead=1.0, hold=(0.3, 0.5))
        m = fleet(5, NetConfig(seed=seed, delay=(0.001, 0.05)), agent)
        frozen = first(m, (State.USING,), after=3.0)
        t0, t1 = m.now, m.now + 5.0
        m.freeze(frozen, at=t0, until=t1, gone_after=LEASE)
        m.run_until(END)
        assert m.regenerations == 1
        assert_safe(m)
        assert_live(m, since=t1)
        node = m.hosts[frozen].node
        assert node.yielded == 1 and node.lineage[0] == 1
        late = [(t, e) for t, r, e, _ in m.commits if r == frozen and t0 <= t and e == 0]
        assert late == []  # nothing committed on the old token
        refused = [t for t, r, text in m.logs if f"from {frozen}" in text and "stale" in text]
        assert refused and min(refused) >= t1


def test_a_short_freeze_under_the_lease_changes_nothing() -> None:
    m = fleet(5, NetConfig(seed=2, delay=(0.001, 0.05)))
    frozen = first(m, (State.USING,), after=3.0)
    m.freeze(frozen, at=m.now, until=m.now + 1.5, gone_after=LEASE)
    m.run_until(END)
    assert m.regenerations == 0
    assert_safe(m)
    assert_live(m, since=8.0)


# -- partitions and router restarts -----------------------------------------------------


def test_a_holder_cut_off_stays_parked_and_resumes_under_the_new_lineage() -> None:
    for seed in range(5):
        m = fleet(5, NetConfig(seed=seed, delay=(0.001, 0.05)))
        cut = first(m, (State.USING, State.IDLE), after=3.0)
        t0, t1 = m.now, m.now + 6.0
        m.partition([[cut]], at=t0, until=t1, gone_after=LEASE)
        m.run_until(END)
        assert m.regenerations == 1
        assert_safe(m, cut=frozenset({cut}))
        assert_live(m, since=t1)
        during = [t for t, r, _, _ in m.commits if r == cut and t0 < t < t1]
        assert during == []  # alone, nothing of its is committed
        assert m.hosts[cut].node.lineage[0] == 1


def test_a_router_restart_stops_every_commit_then_regenerates_once() -> None:
    for seed in range(5):
        m = fleet(5, NetConfig(seed=seed, delay=(0.001, 0.05)))
        t0 = 4.0 + seed * 0.37
        t1 = t0 + 4.0
        m.partition([[r] for r in m.hosts], at=t0, until=t1, gone_after=LEASE)
        m.run_until(END)
        assert [t for t, *_ in m.commits if t0 + 0.1 < t < t1] == []
        assert m.regenerations == 1
        assert_safe(m, cut=frozenset(m.hosts))
        assert_live(m, since=t1)


def test_a_group_partition_can_break_safety_which_is_why_it_is_not_covered() -> None:
    """The holder's side keeps committing until it notices it lost the majority (one
    lease); the majority regenerates without those commits. Documented in PROTOCOL.md."""
    broken = 0
    for seed in range(8):
        m = fleet(7, NetConfig(seed=seed, delay=(0.001, 0.02)), AgentPlan(lead=1.0))
        holder = first(m, (State.USING,), after=3.0)
        others = [r for r in m.hosts if r != holder]
        m.partition([[holder, *others[:2]]], at=m.now, until=m.now + 8.0, gone_after=LEASE)
        m.run_until(END)
        broken += bool(m.stale_commits)
    assert broken > 0


# -- spurious liveliness: two candidates ------------------------------------------------


def test_two_candidates_the_higher_lineage_wins_and_the_loser_yields_unused() -> None:
    m = fleet(6, NetConfig(seed=5, delay=(0.001, 0.02)))
    dead = first(m, (State.USING,), after=3.0)
    survivors = sorted(r for r in m.hosts if r != dead)
    low, high = survivors[0], survivors[1]
    m.crash(dead, at=m.now, gone_after=LEASE)
    m.run_until(m.now + LEASE - 0.1)
    m._gone(m.hosts[high], low)  # a wrong liveliness report: high thinks low is gone
    m.run_until(END)
    assert m.regenerations == 2 and m.lineages() == {(1, high)}
    assert m.hosts[low].node.yielded == 1
    assert_safe(m)
    assert m.outstanding() == []


# -- message loss, duplicates, stale messages -------------------------------------------


def test_duplicated_announcements_are_adopted_once() -> None:
    m = fleet(6, NetConfig(seed=8, duplicate=0.5, reorder=0.5, delay=(0.001, 0.1)))
    dead = first(m, (State.USING,), after=3.0)
    m.crash(dead, at=m.now, gone_after=LEASE)
    m.run_until(END)
    assert m.regenerations == 1
    assert all(h.node.yielded == 0 for r, h in m.hosts.items() if r != dead)
    assert_safe(m)
    assert_live(m, since=10.0)


def test_stale_epoch_messages_are_refused_or_answered() -> None:
    m = fleet(5, NetConfig(seed=1))
    dead = first(m, (State.USING,), after=3.0)
    old_token = m.hosts[dead].node.token
    m.crash(dead, at=m.now, gone_after=LEASE)
    m.run_until(20.0)
    assert old_token is not None and m.regenerations == 1
    live = next(r for r in m.hosts if r != dead)
    node = m.hosts[live].node
    ho = Handover(
        token=old_token.model_copy(update={"holder": live, "seq": old_token.seq + 9}),
        sender=dead,
        sent_at=20.0,
        take_by=20.2,
    )
    reply = node.on_handover(ho, 20.05)[0]
    assert reply.msg.reason == "stale-epoch"
    assert node.on_request(TokenRequest(robot=dead, epoch=0, req_id=1, t=20.0), 25.0)
    older = Regenerated(epoch=1, origin="a", t=20.0)  # (1, "a") < (1, "r0")
    assert isinstance(node.on_regenerated(older, 25.5)[0].msg, Regenerated)


lossy = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32 - 1),
        "n": st.integers(3, 8),
        "drop": st.floats(0.0, 0.2),
        "duplicate": st.floats(0.0, 0.3),
        "reorder": st.floats(0.0, 1.0),
        "delay_max": st.floats(0.0, 0.2),
        "timers_only": st.booleans(),
        "skew": st.floats(0.0, 0.02),
        "fault": st.sampled_from(["crash", "freeze", "recipient", "router"]),
        "at": st.floats(1.0, 9.0),
    }
)


@PROPERTY
@given(knobs=lossy)
def test_one_fault_under_message_loss_is_safe_and_everyone_is_served(knobs: dict) -> None:
    assert knobs["delay_max"] + 2 * knobs["skew"] < CFG.take_margin  # precondition B
    net = NetConfig(
        seed=knobs["seed"],
        drop=knobs["drop"],
        duplicate=knobs["duplicate"],
        reorder=knobs["reorder"],
        delay=(0.0, knobs["delay_max"]),
        report_no_reply=not knobs["timers_only"],
        skew=knobs["skew"],
    )
    m = fleet(knobs["n"], net)
    fault, at = knobs["fault"], knobs["at"]
    if fault == "router":
        m.partition([[r] for r in m.hosts], at=at, until=at + 4.0, gone_after=LEASE)
    elif fault == "recipient":
        m.send_hooks.append(crash_wanting_recipient(at, 0.05, []))
    else:
        victim = first(m, (State.USING, State.IDLE), after=at)
        if fault == "crash":
            m.crash(victim, at=m.now, gone_after=LEASE)
        else:
            m.freeze(victim, at=m.now, until=m.now + 4.0, gone_after=LEASE)
    m.run_until(90.0)
    assert_safe(m, cut=frozenset(m.hosts) if fault == "router" else frozenset())
    assert m.outstanding() == [] and len(m.lineages()) == 1
    assert m.regenerations <= 2


def test_a_restarted_holder_that_asks_for_the_token_has_lost_it() -> None:
    """Liveliness may see a restarted holder back before its loss was declared; its
    request shows it holds nothing, so the token is declared lost after the quiet period,
    unless news of the token comes first."""
    from token_protocol.core import Broadcast, TokenNode
    from token_protocol.messages import Snapshot

    def observer() -> TokenNode:
        b = TokenNode("r1", CFG, 0.0, peers=["r0", "r2"])
        b.on_token_seen("r0", 0, 5, 1.0)  # r0 accepted version 5: it holds the token
        b.on_peer_gone("r0", 2.0)  # its process is killed ...
        b.on_peer_alive("r0", 2.1)  # ... and restarted before the quiet period ends
        assert b.handle_timer(3.0) == []  # "back before we declared anything"
        return b

    b = observer()
    fresh = TokenRequest(robot="r0", epoch=0, req_id=9000, t=3.0)
    b.on_request(fresh, 3.0)
    assert b.get_timer() == 3.0 + CFG.regen_delay
    out = b.handle_timer(3.0 + CFG.regen_delay)
    assert any(isinstance(a, Broadcast) and isinstance(a.msg, Snapshot) for a in out)
    assert b.regenerating

    b = observer()  # the same, but the token shows up elsewhere meanwhile: no alarm
    b.on_request(fresh, 3.0)
    b.on_token_seen("r2", 0, 6, 3.1)
    assert b.handle_timer(3.0 + CFG.regen_delay) == [] and not b.regenerating
