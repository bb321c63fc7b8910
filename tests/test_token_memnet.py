"""Fleet-level properties of the token protocol on the in-memory network (seeded).

Safety precondition in these tests (A-D of :mod:`token_protocol.core`): acks are never
lost (``drop_reply = 0``) and arrive within ``d_ack <= 0.2 s``; node clocks are off the
virtual time by at most ``eps <= 0.02 s``, so ``d_ack + 2 * eps <= 0.24 s < take_margin
= 0.25 s``; queries stay open for ``ack_timeout``; inputs are handled in arrival order
(also after a freeze); one genesis node. Under it, requests and handovers may be lost
(``drop <= 0.2``), duplicated, reordered and delayed, nodes may crash or freeze, and
still no two live nodes ever consider themselves holder. FIFO additionally needs no loss
and handover delays below the take window (0.25 s), so that no offer fails. Hypothesis
runs derandomized, so every run tries the same cases.
"""

from __future__ import annotations

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tokennet import AgentPlan, Hook, MemNet, NetConfig

from token_protocol.core import TokenConfig
from token_protocol.messages import Handover

CFG = TokenConfig()
STOP = 10.0  # robots keep asking until then
BOUND = 60.0  # ...and every request must be granted within this long after STOP
PROPERTY = settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def fleet(n: int, net: NetConfig, agent: AgentPlan | None = None) -> MemNet:
    """``n`` robots, all asking for the token repeatedly from a random start until STOP."""
    m = MemNet([f"r{i}" for i in range(n)], config=CFG, net=net, agent=agent)
    starts = random.Random(net.seed)
    for robot in m.hosts:
        m.auto(robot, start=starts.uniform(0.0, 2.0), until=STOP)
    return m


def assert_safe_and_live(m: MemNet, crashed: frozenset[str] = frozenset()) -> None:
    assert m.violations == [], f"two holders: {m.violations[:3]}"
    assert m.outstanding() == [], f"never granted: {m.outstanding()}"
    assert m.token_alive()
    served = {g.robot for g in m.grants}
    assert set(m.hosts) - crashed <= served
    assert max(g.waited for g in m.grants) < BOUND


lossy = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**32 - 1),
        "drop": st.floats(0.0, 0.2),
        "duplicate": st.floats(0.0, 0.3),
        "reorder": st.floats(0.0, 1.0),
        "delay_max": st.floats(0.0, 0.2),
        "timers_only": st.booleans(),
        "skew": st.floats(0.0, 0.02),
    }
)
freezes = st.lists(
    st.tuples(st.integers(0, 19), st.floats(0.0, STOP), st.floats(0.0, 3.0)), max_size=3
)


def net_of(knobs: dict, **extra: object) -> NetConfig:
    return NetConfig(
        seed=knobs["seed"],
        drop=knobs["drop"],
        duplicate=knobs["duplicate"],
        reorder=knobs["reorder"],
        delay=(0.0, knobs["delay_max"]),
        report_no_reply=not knobs["timers_only"],
        skew=knobs["skew"],
        **extra,  # type: ignore[arg-type]
    )


@PROPERTY
@given(n=st.integers(5, 20), knobs=lossy, pauses=freezes)
def test_one_holder_and_every_request_granted_under_loss(
    n: int, knobs: dict, pauses: list[tuple[int, float, float]]
) -> None:
    assert knobs["delay_max"] + 2 * knobs["skew"] < CFG.take_margin  # precondition B
    m = fleet(n, net_of(knobs))
    for i, at, duration in pauses:
        m.freeze(f"r{i % n}", at=at, until=at + duration)
    m.run_until(STOP + BOUND)
    assert_safe_and_live(m)


@PROPERTY
@given(
    n=st.integers(5, 20),
    seed=st.integers(0, 2**32 - 1),
    duplicate=st.floats(0.0, 0.3),
    reorder=st.floats(0.0, 1.0),
    delay_max=st.floats(0.0, 0.2),
)
def test_fifo_without_loss(
    n: int, seed: int, duplicate: float, reorder: float, delay_max: float
) -> None:
    assert delay_max < CFG.take_window  # no offer arrives too late
    net = NetConfig(seed=seed, duplicate=duplicate, reorder=reorder, delay=(0.0, delay_max))
    m = fleet(n, net)
    m.run_until(STOP + BOUND)
    assert_safe_and_live(m)
    assert m.handed == m.enqueued and len(m.handed) > n


def test_requests_are_served_in_order_of_arrival_at_the_holder() -> None:
    order = [f"r{i}" for i in range(1, 12)]
    random.Random(7).shuffle(order)
    agent = AgentPlan(hold=(0.3, 0.3))
    m = MemNet(["r0", *sorted(order)], net=NetConfig(seed=3, delay=(0.001, 0.01)), agent=agent)
    m.want("r0", 0.0)
    for i, robot in enumerate(order):
        m.want(robot, 0.1 + 0.02 * i)  # spaced wider than the largest delay
    m.run_until(30.0)
    assert [g.robot for g in m.grants] == ["r0", *order]
    assert m.violations == [] and m.outstanding() == []


def crash_recipient(k: int, gone_after: float | None, after_accept: bool = False) -> Hook:
    """A send hook crashing the recipient of the ``k``-th handover as it is sent."""
    count = [0]

    def hook(m: MemNet, sender: str, recipient: str, ho: Handover) -> None:
        count[0] += 1
        if count[0] == k:
            at = m.now + (0.5 * CFG.take_window if after_accept else 0.0)
            m.crash(recipient, at=at, gone_after=gone_after)

    return hook


@PROPERTY
@given(
    knobs=lossy,
    k=st.integers(1, 30),
    gone_after=st.one_of(st.none(), st.floats(0.0, 2.0)),
)
def test_a_recipient_crashing_during_handover_does_not_lose_the_token(
    knobs: dict, k: int, gone_after: float | None
) -> None:
    m = fleet(8, net_of(knobs))
    m.send_hooks.append(crash_recipient(k, gone_after))
    m.run_until(STOP + BOUND)
    crashed = frozenset(r for r, h in m.hosts.items() if h.crashed)
    assert len(crashed) == 1
    assert_safe_and_live(m, crashed)


@PROPERTY
@given(knobs=lossy, k=st.integers(1, 30), gone_after=st.one_of(st.none(), st.floats(0.0, 2.0)))
def test_a_recipient_crashing_after_accepting_never_makes_two_holders(
    knobs: dict, k: int, gone_after: float | None
) -> None:
    """The token may die with it (regeneration is a later issue), but is never doubled."""
    m = fleet(8, net_of(knobs, delay_reply=(0.0, 0.01)))
    m.send_hooks.append(crash_recipient(k, gone_after, after_accept=True))
    m.run_until(STOP + BOUND)
    assert m.violations == []


def test_a_frozen_recipient_is_given_up_on_and_refuses_the_late_token() -> None:
    m = fleet(6, NetConfig(seed=11, delay=(0.0, 0.05)))
    frozen: list[str] = []

    def hook(net: MemNet, sender: str, recipient: str, ho: Handover) -> None:
        if not frozen and net.now > 1.0:
            frozen.append(recipient)
            net.freeze(recipient, at=net.now, until=net.now + 3.0)

    m.send_hooks.append(hook)
    m.run_until(STOP + BOUND)
    assert frozen
    texts = [(robot, text) for _, robot, text in m.logs]
    assert any(f"gave up on {frozen[0]}" in text for _, text in texts)
    assert any(robot == frozen[0] and "expired" in text for robot, text in texts)
    assert_safe_and_live(m)


def test_a_sender_frozen_while_its_ack_is_in_flight_stays_safe() -> None:
    m = fleet(6, NetConfig(seed=5, delay=(0.0, 0.1)))
    frozen: list[str] = []

    def hook(net: MemNet, sender: str, recipient: str, ho: Handover) -> None:
        if len(frozen) < 3 and net.now > 1.0:
            frozen.append(sender)
            net.freeze(sender, at=net.now, until=net.now + 2.0)

    m.send_hooks.append(hook)
    m.run_until(STOP + BOUND)
    assert len(frozen) == 3
    assert_safe_and_live(m)


@PROPERTY
@given(knobs=lossy)
def test_handovers_slower_than_take_by_are_refused_not_doubled(knobs: dict) -> None:
    """Offers may arrive after take_by (up to 0.6 s late): only acks must be quick."""
    m = fleet(6, net_of({**knobs, "delay_max": 0.6}, delay_reply=(0.0, 0.2)))
    m.run_until(STOP + BOUND)
    assert_safe_and_live(m)


def test_lost_acks_can_fork_the_token_which_is_why_precondition_a_is_needed() -> None:
    forked = 0
    for seed in range(5):
        m = fleet(8, NetConfig(seed=seed, drop=0.2, drop_reply=0.3, delay=(0.0, 0.1)))
        m.run_until(STOP + 10.0)
        forked += bool(m.violations)
    assert forked > 0


def test_a_holder_crash_loses_the_token_but_nobody_else_takes_it() -> None:
    m = fleet(5, NetConfig(seed=2))
    m.crash("r0", at=0.0)  # the genesis node, holding the token
    m.run_until(10.0)
    assert not m.token_alive() and m.violations == [] and m.grants == []
    assert sorted(m.outstanding()) == ["r1", "r2", "r3", "r4"]


def test_token_size_stays_bounded_under_compaction() -> None:
    n, knots = 10, 8
    agent = AgentPlan(knots=knots, hold=(0.01, 0.05), think=(0.0, 0.2))
    m = MemNet([f"r{i}" for i in range(n)], net=NetConfig(seed=9), agent=agent)
    for robot in m.hosts:
        m.auto(robot, start=0.0, until=120.0)
    m.run_until(15.0)
    early = m.max_token_bytes
    m.run_until(125.0)
    assert len(m.grants) > 40 * n
    # per robot: a trajectory of `knots` [t, x, y] float64 triples (28 bytes each), its
    # queue and served entries; plus the envelope and the handover's own fields
    bound = n * (knots * 28 + 40) + 300
    assert early <= m.max_token_bytes <= bound
    holder = next(h.node for h in m.hosts.values() if h.node.token is not None)
    assert holder.token is not None and len(holder.token.phi) == n
    ended = [k for k in holder.token.phi.values() if k[-1][0] < holder.token.t - 5.0]
    assert all(len(k) == 1 for k in ended)
