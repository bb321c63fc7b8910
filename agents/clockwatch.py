"""How far a robot's own clock is from the fleet's (pure state; issue 26, item 4).

Every robot runs on its own computer and clock. The fleet's reference is the time stamp a
Zenoh router puts on each sample it forwards (the router's clock; in the in-memory
network, the network's virtual time). A sample received when the robot's clock reads
``now`` and stamped ``ref`` (both in fleet seconds) says ``now - ref = offset + delay``
with ``delay >= 0``, so the smallest value over a short window estimates the offset
from above for a fast clock and from below for a slow one, as NTP's filter does.

:class:`ClockWatch` keeps, per stamping source (one router, or one per host), the samples
of the last ``window`` seconds; a source with at least ``min_samples`` of them gives an
estimate (their minimum). The robot is *beyond* the bound when more than half of the
sources that give one say ``|offset| > bound``: with a router per host a robot is
compared with the others' routers too, and one robot with a bad clock does not make the
others think theirs is bad. :meth:`ClockWatch.sample` returns the change (``"beyond"``,
``"within"``) when the verdict changes, for the robot to stop departing and say so.
"""

from __future__ import annotations

import statistics
from collections import deque
from typing import Final, Literal

CLOCK_BOUND: Final[float] = 0.25
"""The default largest offset (wall s) a robot's clock may have from the fleet's before
it stops departing: the margin its departures and the token's compaction keep."""

CLOCK_PING: Final[float] = 2.0
"""How often (wall s) every agent puts an empty clock ping for the router to stamp: so
that even the idle holder, which hears no one else, keeps being measured."""

PINGS_HEARD: Final[float] = 2.0
"""About how many clock pings a second a robot of a large fleet hears from the others in
all (issue 27): each robot pings every ``n / PINGS_HEARD`` s when it sees ``n`` others,
so the fleet delivers ~``PINGS_HEARD`` per robot and second (100/s at 50 robots) instead
of ``n / CLOCK_PING`` (1250/s), still ~20 samples per :data:`CLOCK_WINDOW`."""


def ping_interval(peers: int, u: float = 0.5) -> float:
    """Wall seconds to a robot's next clock ping when it sees ``peers`` other live robots:
    :data:`CLOCK_PING`, or ``peers / PINGS_HEARD`` if longer, times ``0.5 + u`` for a
    ``u`` drawn from [0, 1) (robots started together do not ping in bursts)."""
    return max(CLOCK_PING, peers / PINGS_HEARD) * (0.5 + u)


CLOCK_WINDOW: Final[float] = 10.0
"""The agents' window (wall s): a robot is judged on its best sample of the last 10 s, so
a loaded machine that delays every sample for a moment raises no false alarm."""

Change = Literal["beyond", "within"]


class ClockWatch:
    """The robot's clock offset from the fleet's reference (see the module docstring)."""

    def __init__(self, bound: float, window: float = 10.0, min_samples: int = 3) -> None:
        if not bound >= 0.0 or window <= 0.0 or min_samples < 1:
            raise ValueError("ClockWatch: need bound >= 0, window > 0, min_samples >= 1")
        self.bound, self.window, self.min_samples = bound, window, min_samples
        self._samples: dict[str, deque[tuple[float, float]]] = {}
        self.beyond = False

    def estimates(self) -> dict[str, float]:
        """Each source's offset estimate (s) from its samples in the window."""
        return {
            s: min(v for _, v in q) for s, q in self._samples.items() if len(q) >= self.min_samples
        }

    @property
    def offset(self) -> float | None:
        """The median of the sources' estimates (None: not enough samples yet)."""
        est = list(self.estimates().values())
        return statistics.median(est) if est else None

    def sample(self, source: str, ref: float, now: float) -> Change | None:
        """A sample stamped ``ref`` by ``source``, received when the robot's clock read
        ``now``; the verdict's change, if it changed."""
        q = self._samples.setdefault(source, deque())
        q.append((now, now - ref))
        while q and q[0][0] < now - self.window:
            q.popleft()
        est = self.estimates()
        if not est:
            return None
        off = sum(1 for v in est.values() if abs(v) > self.bound)
        beyond = 2 * off > len(est)
        if beyond == self.beyond:
            return None
        self.beyond = beyond
        return "beyond" if beyond else "within"
