"""An in-memory network on a virtual clock, with faults: the fleet without Zenoh.

Hosts are named; each has a clock off the virtual time by a fixed amount drawn from
``[-skew, skew]``. What runs on a host (a :class:`agents.robot.RobotNode` in
:mod:`memnet.netsim`, a bare token node in the protocol tests) is the owner's business:
this module only schedules calls and delivers payloads.

Delivery (:class:`NetConfig`, seeded): each message is lost with probability ``drop``
(query replies with ``drop_reply``), sent twice with probability ``duplicate``, delayed
uniformly in ``delay = (min, max)`` (replies in ``delay_reply`` if given); a directed link
delivers in order unless the message is picked (probability ``reorder``) to overtake.

Queries, as in Zenoh: :meth:`VirtualNet.query` delivers a request; the recipient answers
with :meth:`VirtualNet.reply`; the query closes ``query_timeout`` s after it was sent,
later replies are discarded, and the sender's ``closed`` callback says whether a reply
came. Events at the same instant run deliveries first, then timers and faults, then
agents (``prio`` 0, 1, 2).

Slow members: :attr:`VirtualNet.slow` adds a delay to every message from or to a host
(a slow Wi-Fi link), :attr:`VirtualNet.late` to its answers only (a slow acceptor).

Faults: :meth:`crash` stops a host (calls to it are dropped; what it sent before is still
delivered unless ``crash_drops_in_flight``), :meth:`revive` starts it again (a restart);
:meth:`freeze` pauses it (its inputs queue up and run in arrival order when it resumes);
:meth:`partition` cuts the links between groups for a while (a router restart: every host
alone; a Wi-Fi blip: one host alone). Liveliness is the owner's :attr:`liveliness`
callback ``(observer, robot, alive)``, called ``gone_after`` s into a crash, freeze or cut
(the lease), and again when it ends.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial


@dataclass(frozen=True)
class NetConfig:
    """Network knobs (probabilities and seconds); see the module docstring."""

    seed: int = 0
    drop: float = 0.0
    drop_reply: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: tuple[float, float] = (0.001, 0.01)
    delay_reply: tuple[float, float] | None = None
    skew: float = 0.0
    query_timeout: float | None = None
    report_no_reply: bool = True
    wire: bool = True
    crash_drops_in_flight: bool = False


@dataclass
class Host:
    """One host's fault state and clock offset."""

    name: str
    offset: float = 0.0
    crashed: bool = False
    frozen: int = 0  # nesting depth of freezes
    buffer: list[Callable[[], None]] = field(default_factory=list)
    wakes: set[float] = field(default_factory=set)


@dataclass
class Query:
    """One query in flight: who asked whom, what, and until when replies count."""

    sender: str
    recipient: str
    payload: object
    closes: float
    on_reply: Callable[[Query, object], None]
    replied: bool = False
    closed: bool = False


Deliver = Callable[[str, object], None]
"""``deliver(recipient, payload)``."""

Entry = tuple[float, int, int, "str | None", "Callable[[], None] | _Fanout"]
"""An event: (time, priority, order, host or None, what to call or a broadcast's copy)."""


class VirtualNet:
    """Hosts on one virtual clock (see the module docstring)."""

    def __init__(self, names: Sequence[str], net: NetConfig, query_timeout: float) -> None:
        self.net = net
        self.now = 0.0
        self.rng = random.Random(net.seed)
        skew = net.skew
        self.hosts: dict[str, Host] = {
            n: Host(n, self.rng.uniform(-skew, skew) if skew else 0.0) for n in names
        }
        self.query_timeout = net.query_timeout or query_timeout
        self.liveliness: Callable[[str, str, bool], None] = lambda observer, robot, alive: None
        """Called on ``observer`` when ``robot``'s liveliness changes (set by the owner)."""
        self.delivered = 0
        self._heap: list[Entry] = []
        self._order = itertools.count()
        self._links: dict[tuple[str, str], float] = {}
        """When the last message on each link arrives (a link delivers in order)."""
        self._links_cap = 4 * len(self.hosts)
        self._cuts: list[tuple[list[frozenset[str]], float, float]] = []
        self.sent = 0
        """Messages sent so far (each copy of a broadcast counts): the step counter of a
        fault schedule."""
        self.slow: dict[str, tuple[float, float]] = {}
        """A slow link: every message from or to the host waits this much more (uniform
        in ``(min, max)`` s, each way)."""
        self.late: dict[str, float] = {}
        """A slow acceptor: the host's answers to queries leave this many seconds late."""
        self.tap: Callable[[int, str, str], str | None] | None = None
        """Called as ``tap(step, src, dst)`` before each send; it may answer ``"drop"`` or
        ``"dup"`` for that message, or do anything else (inject a fault) and answer None."""

    # -- time -------------------------------------------------------------------------
    def clock(self, name: str) -> float:
        """What ``name``'s clock reads now."""
        return self.now + self.hosts[name].offset

    def at(self, t: float, target: str | None, fn: Callable[[], None], prio: int = 1) -> None:
        """Call ``fn`` at virtual time ``t`` (not before now), on host ``target`` (None: the
        network itself, never paused)."""
        heapq.heappush(self._heap, (max(t, self.now), prio, next(self._order), target, fn))

    def wake(self, name: str, t: float, fn: Callable[[float], None]) -> None:
        """Call ``fn(now)`` on ``name`` when its clock reads ``t`` (once per distinct ``t``)."""
        host = self.hosts[name]
        if t in host.wakes:
            return
        host.wakes.add(t)

        def fire() -> None:
            host.wakes.discard(t)
            fn(max(self.clock(name), t))  # not a rounding error before the timer

        self.at(t - host.offset, name, fire)

    def run_until(self, t_end: float) -> None:
        """Process every event up to virtual time ``t_end``."""
        heap = self._heap
        while heap and heap[0][0] <= t_end:
            t, _, _, target, call = heapq.heappop(heap)
            self.now = max(self.now, t)
            # a broadcast's copy: its next copy takes its place in the heap
            fn = call.pop(heap) if isinstance(call, _Fanout) else call
            host = self.hosts[target] if target is not None else None
            if host is not None and host.crashed:
                continue
            if host is not None and host.frozen:
                host.buffer.append(fn)
                continue
            fn()
        self.now = max(self.now, t_end)

    def idle(self) -> bool:
        """Nothing is scheduled any more."""
        return not self._heap

    # -- delivery ---------------------------------------------------------------------
    def send(
        self,
        src: str,
        dst: str,
        payload: object,
        deliver: Deliver,
        drop: float | None = None,
        delay: tuple[float, float] | None = None,
    ) -> None:
        """Send ``payload`` from ``src`` to ``dst``; ``deliver(dst, payload)`` on arrival."""
        for t, order in self._copies(src, dst, drop, delay):
            self._push(t, 0, order, dst, partial(self._arrive, src, dst, payload, deliver))

    def _copies(
        self, src: str, dst: str, drop: float | None, delay: tuple[float, float] | None
    ) -> list[tuple[float, int]]:
        """The copies of one message from ``src`` to ``dst`` that will arrive: (arrival
        time, event order) each; the draws and the link's order as for any message."""
        rng = self.rng
        step, self.sent = self.sent, self.sent + 1
        verdict = self.tap(step, src, dst) if self.tap is not None else None
        if verdict == "drop":
            return []
        if rng.random() < (self.net.drop if drop is None else drop) or self.cut(src, dst):
            return []
        copies = 2 if rng.random() < self.net.duplicate or verdict == "dup" else 1
        out = []
        for _ in range(copies):
            t = self.now + rng.uniform(*(delay or self.net.delay))
            for end in (src, dst):
                if end in self.slow:
                    t += rng.uniform(*self.slow[end])
            if rng.random() >= self.net.reorder:
                t = max(t, self._links.get((src, dst), 0.0))
                self._links[src, dst] = t
                if len(self._links) > self._links_cap:
                    self._prune_links()
            out.append((max(t, self.now), next(self._order)))
        return out

    def _prune_links(self) -> None:
        """Forget the links whose last message has arrived (``max`` with a past time is a
        no-op): N robots have N² links, few of them busy at once."""
        now = self.now
        self._links = {k: t for k, t in self._links.items() if t > now}
        self._links_cap = max(4 * len(self.hosts), 2 * len(self._links))

    def _push(
        self, t: float, prio: int, order: int, target: str | None, fn: Callable[[], None] | _Fanout
    ) -> None:
        heapq.heappush(self._heap, (t, prio, order, target, fn))

    def broadcast(self, src: str, payload: object, deliver: Deliver) -> None:
        """Send ``payload`` from ``src`` to every other host (each copy lossy on its own).

        The copies are drawn at once, as if each were sent on its own, but they enter the
        event queue one at a time (:class:`_Fanout`): each with the time and order it
        would have had, so events run in the same order as with one entry per copy,
        while the queue holds one entry per broadcast, not one per recipient."""
        copies = [
            (t, order, dst)
            for dst in self.hosts
            if dst != src
            for t, order in self._copies(src, dst, None, None)
        ]
        if copies:
            fan = _Fanout(self, src, payload, deliver, sorted(copies, reverse=True))
            t, order, dst = fan.copies[-1]
            self._push(t, 0, order, dst, fan)

    def query(
        self,
        src: str,
        dst: str,
        payload: object,
        deliver: Callable[[Query], None],
        on_reply: Callable[[Query, object], None],
        closed: Callable[[Query], None],
    ) -> Query:
        """Send a query: ``deliver(query)`` on ``dst``; its replies go to ``on_reply`` on
        ``src`` until it closes; then ``closed(query)`` on ``src``."""
        q = Query(src, dst, payload, self.now + self.query_timeout, on_reply)
        if dst in self.hosts:
            self.send(src, dst, payload, lambda _dst, _p: deliver(q))

        def close() -> None:
            q.closed = True
            closed(q)

        self.at(q.closes, src, close)
        return q

    def reply(self, q: Query, payload: object) -> None:
        """Answer query ``q`` (from its recipient)."""

        def arrive(_dst: str, data: object) -> None:
            if not q.closed:
                q.replied = True
                q.on_reply(q, data)

        delay = self.net.delay_reply or self.net.delay
        late = self.late.get(q.recipient, 0.0)
        if late > 0:
            delay = (delay[0] + late, delay[1] + late)
        self.send(q.recipient, q.sender, payload, arrive, self.net.drop_reply, delay)

    def _arrive(self, src: str, dst: str, payload: object, deliver: Deliver) -> None:
        if self.net.crash_drops_in_flight and self.hosts[src].crashed:
            return
        if self.cut(src, dst):
            return
        self.delivered += 1
        deliver(dst, payload)

    # -- faults -----------------------------------------------------------------------
    def crash(self, name: str, at: float, gone_after: float | None = None) -> None:
        """Crash ``name`` at ``at`` (now, if not later); the others see it gone
        ``gone_after`` s later (never if None)."""
        if at <= self.now:
            self._crash(name, gone_after)
        else:
            self.at(at, None, partial(self._crash, name, gone_after))

    def _crash(self, name: str, gone_after: float | None) -> None:
        host = self.hosts[name]
        host.crashed, host.buffer, host.frozen = True, [], 0
        host.wakes.clear()
        if gone_after is not None:
            self._tell_others(name, self.now + gone_after, False)

    def revive(self, name: str) -> None:
        """Start crashed ``name`` again, empty (the owner puts a fresh node there)."""
        host = self.hosts[name]
        host.crashed, host.buffer, host.frozen = False, [], 0
        host.wakes.clear()

    def freeze(self, name: str, at: float, until: float, gone_after: float | None = None) -> None:
        """Pause ``name`` from ``at`` (now, if not later) to ``until``. If it lasts longer
        than ``gone_after``, the others see it gone then, and alive at ``until``."""
        start = max(at, self.now)
        if at <= self.now:
            self._set_frozen(name, True)
        else:
            self.at(at, None, partial(self._set_frozen, name, True))
        self.at(until, None, partial(self._set_frozen, name, False))
        if gone_after is not None and until - start > gone_after:
            self._tell_others(name, start + gone_after, False)
            self._tell_others(name, until, True)

    def partition(
        self,
        groups: Sequence[Sequence[str]],
        at: float,
        until: float,
        gone_after: float | None = None,
    ) -> None:
        """Cut the links between ``groups`` (hosts not listed form one more group) from
        ``at`` to ``until``; messages crossing a cut are lost. After ``gone_after`` each
        side sees the other gone, and alive again at ``until``."""
        sets = [frozenset(g) for g in groups]
        rest = frozenset(self.hosts) - frozenset().union(*sets)
        if rest:
            sets.append(rest)
        start = max(at, self.now)
        self._cuts.append((sets, start, until))
        if gone_after is None or until - start <= gone_after:
            return
        for a in self.hosts:
            for b in self.hosts:
                if _apart(sets, a, b):
                    self.at(start + gone_after, b, partial(self.liveliness, b, a, False))
                    self.at(until, b, partial(self._alive, b, a))

    def cut(self, src: str, dst: str) -> bool:
        """The link from ``src`` to ``dst`` is cut now."""
        if not self._cuts:
            return False
        if any(until <= self.now for _, _, until in self._cuts):  # over for good
            self._cuts = [c for c in self._cuts if c[2] > self.now]
        return any(
            start <= self.now < until and _apart(groups, src, dst)
            for groups, start, until in self._cuts
        )

    def _tell_others(self, name: str, t: float, alive: bool) -> None:
        for other in self.hosts:
            if other != name:
                if alive:
                    self.at(t, other, partial(self._alive, other, name))
                else:
                    self.at(t, other, partial(self.liveliness, other, name, False))

    def _alive(self, observer: str, robot: str) -> None:
        if not self.hosts[robot].crashed:
            self.liveliness(observer, robot, True)

    def _set_frozen(self, name: str, frozen: bool) -> None:
        host = self.hosts[name]
        if host.crashed:
            return
        host.frozen = max(0, host.frozen + (1 if frozen else -1))
        while host.buffer and not host.crashed and not host.frozen:
            host.buffer.pop(0)()


class _Fanout:
    """The copies of one broadcast still to come, latest first; the event queue holds the
    next one only (under its own time and order: see :meth:`VirtualNet.broadcast`)."""

    __slots__ = ("net", "src", "payload", "deliver", "copies")

    def __init__(
        self,
        net: VirtualNet,
        src: str,
        payload: object,
        deliver: Deliver,
        copies: list[tuple[float, int, str]],
    ) -> None:
        self.net, self.src, self.payload, self.deliver = net, src, payload, deliver
        self.copies = copies

    def pop(self, heap: list[Entry]) -> Callable[[], None]:
        """The copy just taken from ``heap`` (its delivery), its successor put in."""
        _, _, dst = self.copies.pop()
        if self.copies:
            t, order, nxt = self.copies[-1]
            heapq.heappush(heap, (t, 0, order, nxt, self))
        return partial(self.net._arrive, self.src, dst, self.payload, self.deliver)


def _apart(groups: list[frozenset[str]], a: str, b: str) -> bool:
    return not any(a in g and b in g for g in groups)
