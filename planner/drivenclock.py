"""The driver's clock, for planners that read none of their own."""

from __future__ import annotations

from collections.abc import Callable


class DrivenClock:
    """Mixin: ``clock`` (seconds, e.g. ``time.monotonic``) comes from the driver; without
    one a planner takes no deadline and times nothing."""

    clock: Callable[[], float] | None

    def now(self) -> float:
        """The driver's clock (0 without one)."""
        return self.clock() if self.clock is not None else 0.0

    def _check_deadline(self, deadline: float | None) -> None:
        if deadline is not None and self.clock is None:
            raise ValueError(f"{type(self).__name__}: a deadline needs a clock")
