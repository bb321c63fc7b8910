"""Token-protocol fleets for the tests: bare :class:`TokenNode` s with stand-in agents on
the in-memory network (:mod:`simulator.vnet`, which delivers, delays, loses and cuts).

Each node's stand-in agent asks for the token, holds it a while and releases it with a
random trajectory (the real robot over the same network is :mod:`simulator.netsim`).
Messages go through :func:`encode`/:func:`decode` unless ``wire=False``. Handovers are
queries: the recipient's :class:`Reply` goes back; the query closes ``query_timeout``
after it was sent (default the nodes' ``ack_timeout``), and if no reply came the sender
gets ``on_no_reply`` (unless ``report_no_reply=False``: nodes then rely on their own
timers). Every node starts knowing every other as alive (``peers``).

Agents: a node's agent departs on its released trajectory only on :class:`Committed`;
with ``AgentPlan.lead > 0`` a trajectory waits ``lead`` s at its start before moving (the
commit window, see the commit rule in :mod:`token_protocol.core`). :class:`Withdrawn`
makes it want again; :class:`Revoked` drops its plan. Each commit is also published to
the others' ``on_committed`` (lossy, like the trajectory topic).

Checks: after every event the live (not crashed) nodes in a holder state are counted;
more than one is recorded in :attr:`MemNet.violations` (a frozen stale holder counts
too; :attr:`MemNet.epoch_violations` records two *using* nodes of the same lineage).
:attr:`MemNet.enqueued` lists robots in the order they were appended to the token's
queue and :attr:`MemNet.handed` the order of accepted handovers (FIFO: equal when no
offer fails). The collision oracle: when a robot's update commits, every other robot
must be following (or about to commit) the trajectory the committer planned against,
i.e. the one in the Φ it was granted; :attr:`MemNet.stale_commits` records every
exception, and a planned-against update that is later withdrawn.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import cast

from simulator.vnet import NetConfig, Query, VirtualNet
from token_protocol._regen import Lineage
from token_protocol.core import (
    Action,
    Broadcast,
    Committed,
    Granted,
    Log,
    Reply,
    Revoked,
    SendHandover,
    State,
    TokenConfig,
    TokenNode,
    Withdrawn,
    ghost_key,
)
from token_protocol.messages import (
    BroadcastMessage,
    Handover,
    HandoverAck,
    Message,
    Phi,
    decode,
    encode,
)

__all__ = ["AgentPlan", "Grant", "Hook", "MemNet", "NetConfig"]

Hook = Callable[["MemNet", str, str, Handover], None]


@dataclass(frozen=True)
class AgentPlan:
    """What each node's agent does: hold the token ``hold`` s, commit a trajectory lasting
    ``travel`` s with ``knots`` knots, and (in auto mode) want again ``think`` s later."""

    hold: tuple[float, float] = (0.02, 0.2)
    travel: tuple[float, float] = (0.5, 3.0)
    think: tuple[float, float] = (0.0, 0.5)
    knots: int = 6
    lead: float = 1.0


@dataclass(frozen=True)
class Grant:
    """The agent of ``robot`` got the token (version ``seq``) at ``t`` after ``waited`` s."""

    t: float
    robot: str
    seq: int
    waited: float


@dataclass
class _Host:
    node: TokenNode
    pos: tuple[float, float]
    net: VirtualNet
    auto_until: float | None = None
    wanted_at: float | None = None
    physical: list[list[float]] | None = None  # the trajectory its vehicle follows
    pending: list[list[float]] | None = None  # released, not yet committed
    pending_pos: tuple[float, float] | None = None
    granted_phi: Phi | None = None  # Φ of its current grant
    used_phi: Phi | None = None  # Φ planned against for `physical` (None: initial)
    relied: list[tuple[float, str]] = field(default_factory=list)  # commits using `pending`
    pending_at_crash: list[list[float]] | None = None
    think: float | None = None  # auto mode: want again this long after arriving
    withdrawn: list[list[list[float]]] = field(default_factory=list)  # since last commit

    @property
    def crashed(self) -> bool:
        return self.net.hosts[self.node.robot].crashed


class MemNet:
    """N token nodes on one virtual clock; ``robots[0]`` is the genesis node by default."""

    def __init__(
        self,
        robots: Sequence[str],
        *,
        config: TokenConfig | None = None,
        net: NetConfig | None = None,
        agent: AgentPlan | None = None,
        genesis: str | None = None,
    ) -> None:
        self.config = config if config is not None else TokenConfig()
        self.net = net if net is not None else NetConfig()
        self.agent = agent if agent is not None else AgentPlan()
        self.vnet = VirtualNet(robots, self.net, self.config.ack_timeout)
        self.vnet.liveliness = self._liveliness
        self._rng = self.vnet.rng
        first = genesis if genesis is not None else robots[0]
        spots = {r: (float(2 * i), 0.0) for i, r in enumerate(robots)}
        phi = {r: [[0.0, x, y]] for r, (x, y) in spots.items()}
        offsets = {r: self.vnet.hosts[r].offset for r in robots}
        self.hosts: dict[str, _Host] = {
            r: _Host(
                TokenNode(r, self.config, offsets[r], genesis=r == first, phi=phi, peers=robots),
                spots[r],
                self.vnet,
                physical=phi[r],
            )
            for r in robots
        }
        for r, h in self.hosts.items():  # every robot published where it parks
            for other in robots:
                if other != r:
                    h.node.on_committed(other, phi[other], 0, 0, offsets[r])
        self.violations: list[tuple[float, tuple[str, ...]]] = []
        self.epoch_violations: list[tuple[float, Lineage, tuple[str, ...]]] = []
        self.stale_commits: list[tuple[float, str, str]] = []
        """(t, committer, other): the committer planned against a stale entry of other."""
        self.gaps: list[tuple[float, str, str]] = []
        """(t, committer, dead): planned against the update of a robot that died while it
        was on offer, before the start of that update was reserved (see PROTOCOL.md)."""
        self.commits: list[tuple[float, str, int, int]] = []
        self.grants: list[Grant] = []
        self.handed: list[str] = []
        self.enqueued: list[str] = []
        self.logs: list[tuple[float, str, str]] = []
        self.max_token_bytes = 0
        self.send_hooks: list[Hook] = []
        """Called as ``hook(net, sender, recipient, handover)`` when a handover is sent."""

    @property
    def now(self) -> float:
        """The virtual time."""
        return self.vnet.now

    @property
    def delivered(self) -> int:
        """Messages delivered so far."""
        return self.vnet.delivered

    # -- scripting ------------------------------------------------------------------

    def want(self, robot: str, at: float) -> None:
        """The agent of ``robot`` wants the token at time ``at``."""
        self.vnet.at(at, robot, partial(self._want, self.hosts[robot]), prio=2)

    def auto(self, robot: str, start: float, until: float) -> None:
        """``robot`` wants the token at ``start`` and again after each use, until ``until``."""
        self.hosts[robot].auto_until = until
        self.want(robot, start)

    def crash(self, robot: str, at: float, gone_after: float | None = None) -> None:
        """Crash ``robot`` at ``at`` (now, if not later); others get ``on_peer_gone``
        ``gone_after`` s after the crash (never if None)."""
        if at <= self.now:
            self._crash(robot, gone_after)
        else:
            self.vnet.at(at, None, partial(self._crash, robot, gone_after))

    def freeze(self, robot: str, at: float, until: float, gone_after: float | None = None) -> None:
        """Pause ``robot`` (see :meth:`simulator.vnet.VirtualNet.freeze`)."""
        self.vnet.freeze(robot, at, until, gone_after)

    def partition(
        self,
        groups: Sequence[Sequence[str]],
        at: float,
        until: float,
        gone_after: float | None = None,
    ) -> None:
        """Cut the links between ``groups`` (see :meth:`simulator.vnet.VirtualNet.partition`)."""
        self.vnet.partition(groups, at, until, gone_after)

    def run_until(self, t_end: float) -> None:
        """Process every event up to virtual time ``t_end``."""
        self.vnet.run_until(t_end)

    # -- observation ----------------------------------------------------------------

    def holders(self) -> list[str]:
        """Live nodes that consider themselves the holder (using or idle-holder)."""
        return [r for r, h in self.hosts.items() if not h.crashed and h.node.is_holder]

    def outstanding(self) -> list[str]:
        """Live robots whose agent wants the token and has not got it yet."""
        return [r for r, h in self.hosts.items() if not h.crashed and h.wanted_at is not None]

    def token_alive(self) -> bool:
        """Some live node holds the token or has it in flight."""
        return any(not h.crashed and h.node.token is not None for h in self.hosts.values())

    @property
    def regenerations(self) -> int:
        """Tokens regenerated so far, fleet-wide."""
        return sum(h.node.regenerated for h in self.hosts.values())

    def lineages(self) -> set[Lineage]:
        """Lineages of the tokens live nodes hold or have in flight."""
        return {
            (h.node.token.epoch, h.node.token.origin)
            for h in self.hosts.values()
            if not h.crashed and h.node.token is not None
        }

    # -- internals ------------------------------------------------------------------

    def _clock(self, host: _Host) -> float:
        return self.vnet.clock(host.node.robot)

    def _step(
        self,
        host: _Host,
        call: Callable[[], list[Action]],
        handover: Handover | None = None,
        query: Query | None = None,
    ) -> None:
        node = host.node
        before = list(node.token.queue) if node.token is not None else []
        version = node.token.version if node.token is not None else None
        actions = call()
        if handover is not None and any(
            isinstance(a, Reply) and a.msg.accepted and a.msg.reason is None for a in actions
        ):
            before, version = list(handover.token.queue), handover.token.version
        # robots appended to the queue by this event, including one popped at once
        offered = [
            a.recipient
            for a in actions
            if isinstance(a, SendHandover) and a.msg.token.version != version
        ]
        queue = node.token.queue if node.token is not None else []
        self.enqueued += [r for r in offered + queue if r not in before]
        self._apply(host, actions, query)
        t = node.get_timer()
        if t is not None:
            self.vnet.wake(node.robot, t, partial(self._wake, host))
        holders = tuple(self.holders())
        if len(holders) > 1 and (not self.violations or self.violations[-1][1] != holders):
            self.violations.append((self.now, holders))
        self._check_using()

    def _check_using(self) -> None:
        using: dict[Lineage, list[str]] = {}
        for r, h in self.hosts.items():
            tok = h.node.token
            if not h.crashed and tok is not None and h.node.state is State.USING:
                using.setdefault((tok.epoch, tok.origin), []).append(r)
        for lin, rs in using.items():
            if len(rs) > 1:
                self.epoch_violations.append((self.now, lin, tuple(rs)))

    def _apply(self, host: _Host, actions: list[Action], query: Query | None) -> None:
        me = host.node.robot
        for a in actions:
            if isinstance(a, Broadcast):
                self.vnet.broadcast(me, self._pack(a.msg), self._on_broadcast)
            elif isinstance(a, SendHandover):
                self._open_query(me, a)
            elif isinstance(a, Reply):
                assert query is not None, "Reply outside a handover query"
                if a.msg.accepted and a.msg.reason is None:
                    self.handed.append(me)
                self.vnet.reply(query, self._pack(a.msg))
            elif isinstance(a, Granted):
                self._granted(host, a)
            elif isinstance(a, Committed):
                self._committed(host, a)
            elif isinstance(a, Withdrawn):
                self._withdrawn(host)
            elif isinstance(a, Revoked):
                host.granted_phi = None
                if host.wanted_at is None:
                    host.wanted_at = self.now
            elif isinstance(a, Log):
                self.logs.append((self.now, me, a.text))

    def _pack(self, msg: Message) -> Message | bytes:
        return encode(msg) if self.net.wire else msg

    @staticmethod
    def _unpack(data: object) -> Message:
        return decode(data) if isinstance(data, bytes) else cast(Message, data)

    def _on_broadcast(self, dst: str, data: object) -> None:
        host = self.hosts[dst]
        msg = cast(BroadcastMessage, self._unpack(data))
        self._step(host, partial(host.node.on_broadcast, msg, self._clock(host)))

    def _open_query(self, sender: str, a: SendHandover) -> None:
        data = encode(a.msg)
        self.max_token_bytes = max(self.max_token_bytes, len(data))
        for hook in list(self.send_hooks):
            hook(self, sender, a.recipient, a.msg)
        payload = data if self.net.wire else a.msg
        self.vnet.query(sender, a.recipient, payload, self._on_handover, self._on_ack, self._close)

    def _on_handover(self, q: Query) -> None:
        msg = self._unpack(q.payload)
        assert isinstance(msg, Handover)
        host = self.hosts[q.recipient]
        self._step(host, partial(host.node.on_handover, msg, self._clock(host)), msg, q)

    def _on_ack(self, q: Query, data: object) -> None:
        msg = self._unpack(data)
        assert isinstance(msg, HandoverAck)
        host = self.hosts[q.sender]
        self._step(host, partial(host.node.on_ack, msg, self._clock(host)))

    def _close(self, q: Query) -> None:
        if not q.replied and self.net.report_no_reply:
            host = self.hosts[q.sender]
            msg = self._unpack(q.payload)
            assert isinstance(msg, Handover)
            now = self._clock(host)
            call = partial(host.node.on_no_reply, q.recipient, now, sent_at=msg.sent_at)
            self._step(host, call)

    def _wake(self, host: _Host, now: float) -> None:
        self._step(host, partial(host.node.handle_timer, now))

    def _want(self, host: _Host) -> None:
        if host.wanted_at is not None or host.node.state is State.USING:
            return
        host.wanted_at = self.now
        self._step(host, partial(host.node.want, self._clock(host)))

    def _granted(self, host: _Host, a: Granted) -> None:
        waited = self.now - host.wanted_at if host.wanted_at is not None else 0.0
        self.grants.append(Grant(self.now, host.node.robot, a.token.seq, waited))
        host.wanted_at = None
        host.granted_phi = a.token.phi
        hold = self._rng.uniform(*self.agent.hold)
        self.vnet.at(self.now + hold, host.node.robot, partial(self._release, host), prio=2)

    def _release(self, host: _Host) -> None:
        if host.node.state is not State.USING:
            return
        rng, (x0, y0), now = self._rng, host.pos, self._clock(host)
        x1, y1 = rng.uniform(0.0, 50.0), rng.uniform(0.0, 50.0)
        duration, k = rng.uniform(*self.agent.travel), max(2, self.agent.knots)
        fractions = [i / (k - 1) for i in range(k)]
        lead = self.agent.lead
        traj = [
            [now + lead + duration * f, x0 + (x1 - x0) * f, y0 + (y1 - y0) * f] for f in fractions
        ]
        if lead > 0:
            traj.insert(0, [now, x0, y0])
        host.pending, host.pending_pos, host.relied = traj, (x1, y1), []
        robot = host.node.robot
        self._step(host, partial(host.node.release, {robot: traj}, now))
        if host.auto_until is not None and self.now < host.auto_until:
            host.think = rng.uniform(*self.agent.think)  # asks again once arrived (or withdrawn)

    def _crash(self, robot: str, gone_after: float | None) -> None:
        host = self.hosts[robot]
        host.pending_at_crash = host.pending
        self.vnet.crash(robot, self.now, gone_after)

    def _liveliness(self, observer: str, robot: str, alive: bool) -> None:
        if alive:
            self._alive(self.hosts[observer], robot)
        else:
            self._gone(self.hosts[observer], robot)

    def _gone(self, host: _Host, robot: str) -> None:
        self._step(host, partial(host.node.on_peer_gone, robot, self._clock(host)))

    def _alive(self, host: _Host, robot: str) -> None:
        if not self.hosts[robot].crashed:
            self._step(host, partial(host.node.on_peer_alive, robot, self._clock(host)))

    def _committed(self, host: _Host, a: Committed) -> None:
        """The oracle (module docstring), then the vehicle departs on the update."""
        me, traj = host.node.robot, host.pending
        self.commits.append((self.now, me, a.epoch, a.seq))
        if traj is None:
            return
        seen = host.granted_phi or {}
        for other, h in self.hosts.items():
            if other == me:
                continue
            entry = seen.get(other)
            if _same(entry, h.physical):
                continue  # we planned against what it does
            if h.used_phi is not None and _same(h.used_phi.get(me), traj):
                continue  # it planned against this update (it used the token after us)
            ghost = ghost_key(other) in seen  # its start is reserved too
            if h.pending is not None and _same(entry, h.pending):
                if not ghost:
                    h.relied.append((self.now, me))  # fine unless it is withdrawn
                continue
            if ghost and any(_same(entry, w) for w in h.withdrawn):
                continue  # withdrawn, but we avoided both its start and the update
            dead_on_offer = h.crashed and _same(entry, h.pending_at_crash)
            if dead_on_offer and ghost:
                continue  # dead while on offer: both its start and its update are reserved
            (self.gaps if dead_on_offer else self.stale_commits).append((self.now, me, other))
        host.physical, host.used_phi, host.pending, host.withdrawn = traj, seen, None, []
        if host.pending_pos is not None:
            host.pos = host.pending_pos
        if host.think is not None:
            self.want(me, max(self.now, traj[-1][0] - self.vnet.hosts[me].offset) + host.think)
            host.think = None
        data = (me, traj, a.epoch, a.seq)  # the trajectory topic: confirms it to the others
        self.vnet.broadcast(me, data, self._on_committed_msg)

    def _on_committed_msg(self, dst: str, data: object) -> None:
        robot, traj, epoch, seq = cast(tuple[str, list[list[float]], int, int], data)
        host = self.hosts[dst]
        now = self._clock(host)
        self._step(host, partial(host.node.on_committed, robot, traj, epoch, seq, now))

    def _withdrawn(self, host: _Host) -> None:
        for t, committer in host.relied:
            self.stale_commits.append((t, committer, host.node.robot))
        if host.pending is not None:
            host.withdrawn.append(host.pending)
        host.pending, host.relied, host.think = None, [], None
        host.granted_phi = None
        self.want(host.node.robot, self.now)


def _same(entry: list[list[float]] | None, physical: list[list[float]] | None) -> bool:
    """``entry`` in a Φ describes ``physical`` (itself, or its compacted last knot)."""
    if entry is None or physical is None:
        return entry is physical
    return entry == physical or (len(entry) == 1 and entry[0] == physical[-1])
