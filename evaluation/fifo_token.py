"""An in-process token with FIFO waiting, for the fast simulation (no network)."""

from __future__ import annotations

from collections import deque

from planner.trajectory import Trajectory


class LocalToken:
    """One holder at a time; requesters served first come, first served.

    ``phi`` is Φ, every robot's current trajectory; a release replaces it.
    """

    def __init__(self, phi: dict[str, Trajectory]) -> None:
        self.phi: dict[str, Trajectory] = dict(phi)
        self.holder: str | None = None
        self.queue: deque[str] = deque()
        self.handovers = 0
        self.granted_at: dict[str, float] = {}

    def request(self, robot: str, now: float) -> bool:
        """Ask for the token; True if granted at once (else queued, served in order)."""
        if self.holder is None and not self.queue:
            self.holder = robot
            self.handovers += 1
            self.granted_at[robot] = now
            return True
        if robot != self.holder and robot not in self.queue:
            self.queue.append(robot)
        return False

    def release(self, robot: str, phi: dict[str, Trajectory], now: float) -> str | None:
        """The holder hands the token on; returns the next holder, if anyone waits."""
        if robot != self.holder:
            raise RuntimeError(f"{robot} released a token held by {self.holder}")
        self.phi = dict(phi)
        self.holder = None
        if self.queue:
            self.holder = self.queue.popleft()
            self.handovers += 1
            self.granted_at[self.holder] = now
        return self.holder
