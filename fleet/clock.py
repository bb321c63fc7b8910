"""The shared clock: one time base for every process of a fleet.

``t = (wall - epoch) · speed``: ``epoch`` is a Unix time agreed at start (the launcher
passes ``--epoch``), ``speed`` a factor (> 1 runs faster than real time). All planning,
trajectories and deadlines are in this time, in seconds. Processes on several hosts need
their wall clocks synchronised (NTP/PTP) to well below the planning window.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class SharedClock:
    """Fleet time from the wall clock (see module docstring)."""

    epoch: float
    speed: float = 1.0
    offset: float = 0.0
    """Fault injection: this host's wall clock reads ``offset`` s ahead of true time (a
    badly synchronised computer; issue 26, item 4)."""

    def now(self) -> float:
        """Current fleet time (s)."""
        return (time.time() + self.offset - self.epoch) * self.speed

    def wall_delay(self, t: float) -> float:
        """Real seconds from now until fleet time ``t`` (may be negative)."""
        return (t - self.now()) / self.speed

    def to_wall(self, t: float) -> float:
        """Unix time at which fleet time ``t`` happens (by this host's clock)."""
        return self.epoch + t / self.speed

    def of_wall(self, unix: float) -> float:
        """The fleet time of Unix time ``unix`` read on another, true clock (a router's
        time stamp)."""
        return (unix - self.epoch) * self.speed
