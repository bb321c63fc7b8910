"""Delay models: what makes a robot's body late against its committed trajectory.

* random stops (``--delay-stops RATE_PER_MIN:MIN_S-MAX_S``): while a body moves, stops come
  as a Poisson process of ``RATE_PER_MIN`` per minute of motion, each lasting a uniform
  ``MIN_S``…``MAX_S`` seconds (a person steps in front of it);
* slow stretches (``--delay-slow FRACTION``): each moving piece is, with probability
  ``FRACTION``, driven at half its planned speed (a slipping wheel, a sagging battery);
* scripted stops (``--delay-stop ROBOT@T+D``, repeatable; ``D`` may be ``inf``: frozen
  for good): ``ROBOT`` stands still from fleet time ``T`` for ``D`` seconds.

Seeded per robot, so a run is reproducible. Pure: no clock, no I/O.
"""

from __future__ import annotations

import argparse
import math
import re
import zlib
from dataclasses import dataclass, field

import numpy as np

_STOPS = re.compile(r"^\s*([0-9.eE+-]+)\s*:\s*([0-9.eE+-]+)\s*-\s*([0-9.eE+-]+)\s*$")
_SCRIPT = re.compile(r"^\s*([A-Za-z0-9_\-]{1,64})\s*@\s*([0-9.eE+-]+)\s*\+\s*([0-9.eE+-]+|inf)\s*$")


def add_delay_args(p: argparse.ArgumentParser, execution: str, what: str) -> None:
    """``--execution`` (default ``execution``; ``what`` says what it moves) and the
    ``--delay-*`` options, for the command lines that run late bodies."""
    p.add_argument(
        "--execution",
        choices=["plan", "precedence", "switch", "timed"],
        default=execution,
        help=f"how {what}: exactly as planned (no delays), late bodies by precedence, by "
        "precedence with switchable order (an on-time robot passes a late one's meeting "
        "first), or late bodies by the plans' clock",
    )
    p.add_argument("--delay-stops", default=None, help="random stops RATE_PER_MIN:MIN_S-MAX_S")
    p.add_argument("--delay-slow", type=float, default=None, help="share of pieces at half speed")
    p.add_argument(
        "--delay-stop", action="append", default=[], help="ROBOT@T+D: stop one (D may be inf)"
    )


@dataclass(frozen=True)
class ScriptedStop:
    """``robot`` stands still from ``t`` for ``duration`` seconds (inf: for good)."""

    robot: str
    t: float
    duration: float

    @classmethod
    def parse(cls, text: str) -> ScriptedStop:
        """``ROBOT@T+D`` (seconds; ``D`` may be ``inf``); ValueError with one line."""
        m = _SCRIPT.match(text)
        if m is None:
            raise ValueError(f"delay stop {text!r}: expected ROBOT@T+D, e.g. r3@20+15 or r3@20+inf")
        t, d = float(m.group(2)), float(m.group(3))
        if not (math.isfinite(t) and t >= 0 and d > 0):
            raise ValueError(f"delay stop {text!r}: T must be >= 0 and D > 0")
        return cls(m.group(1), t, d)


@dataclass(frozen=True)
class DelayConfig:
    """Which delays a run injects (all off by default)."""

    stop_rate_per_min: float = 0.0
    stop_min_s: float = 2.0
    stop_max_s: float = 10.0
    slow_fraction: float = 0.0
    slow_factor: float = 0.5
    script: tuple[ScriptedStop, ...] = ()
    seed: int = 1

    @property
    def any(self) -> bool:
        """Does this inject anything?"""
        return bool(self.stop_rate_per_min > 0 or self.slow_fraction > 0 or self.script)

    @classmethod
    def parse(
        cls,
        stops: str | None = None,
        slow: float | None = None,
        script: list[str] | None = None,
        seed: int = 1,
    ) -> DelayConfig:
        """From the command-line forms; ValueError (one line) on bad input."""
        rate, lo, hi = 0.0, 2.0, 10.0
        if stops:
            m = _STOPS.match(stops)
            if m is None:
                raise ValueError(f"--delay-stops {stops!r}: expected RATE_PER_MIN:MIN_S-MAX_S")
            rate, lo, hi = (float(g) for g in m.groups())
            if not (rate >= 0 and 0 <= lo <= hi and math.isfinite(hi)):
                raise ValueError(f"--delay-stops {stops!r}: need RATE >= 0, 0 <= MIN_S <= MAX_S")
        f = 0.0 if slow is None else float(slow)
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"--delay-slow {slow!r}: a fraction in [0, 1]")
        items = tuple(ScriptedStop.parse(s) for s in (script or []))
        return cls(rate, lo, hi, f, 0.5, items, seed)


@dataclass
class Delays:
    """The delays of one run, drawn lazily per robot."""

    config: DelayConfig = field(default_factory=DelayConfig)
    _rng: dict[str, np.random.Generator] = field(default_factory=dict)
    _extra: list[ScriptedStop] = field(default_factory=list)

    def _g(self, robot: str) -> np.random.Generator:
        g = self._rng.get(robot)
        if g is None:
            g = np.random.default_rng([self.config.seed, zlib.crc32(robot.encode())])
            self._rng[robot] = g
        return g

    def moving_until_stop(self, robot: str) -> float:
        """Seconds of motion until ``robot``'s next random stop (inf: none)."""
        rate = self.config.stop_rate_per_min / 60.0
        return math.inf if rate <= 0 else float(self._g(robot).exponential(1.0 / rate))

    def stop_duration(self, robot: str) -> float:
        """How long a random stop lasts (s)."""
        c = self.config
        return float(self._g(robot).uniform(c.stop_min_s, c.stop_max_s))

    def speed_factor(self, robot: str) -> float:
        """The fraction of its planned speed at which ``robot`` drives its next piece."""
        c = self.config
        if c.slow_fraction <= 0:
            return 1.0
        return c.slow_factor if float(self._g(robot).random()) < c.slow_fraction else 1.0

    def add_stop(self, stop: ScriptedStop) -> None:
        """A stop ordered at run time (a control message)."""
        self._extra.append(stop)

    def scripted(self, robot: str, t_from: float) -> ScriptedStop | None:
        """The first scripted stop of ``robot`` at or after ``t_from``."""
        mine = [s for s in (*self.config.script, *self._extra) if s.robot == robot]
        later = [s for s in mine if s.t >= t_from - 1e-9]
        return min(later, key=lambda s: s.t) if later else None
