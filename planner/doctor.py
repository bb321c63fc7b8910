"""The well-formedness doctor: keep as many endpoints as possible, say why others go.

Greedy with a repair pass. While the site is not well-formed, each failing pair (a, b)
charges its blockers (the endpoints on a least-blocked path between them, see
:mod:`planner.wellformed`); a pair with no blocker (a or b cannot be reached at all)
charges a and b. The endpoint with the highest charge (then: in most failing pairs, then
last in order) that the user did not ask to ``keep`` is dropped, with the pair that
charged it as the reason. Afterwards every dropped endpoint is offered back once (latest
first) and stays when the site remains well-formed. Every verdict comes from
:func:`planner.wellformed.check_well_formed`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from planner.environment import EnvError, Environment
from planner.wellformed import PairFailure, check_well_formed


@dataclass
class Dropped:
    """An endpoint the doctor removed, the failing pair that made it go and its blockers."""

    name: str
    pair: tuple[str, str]
    blockers: list[str]
    pairs_failing: int

    def reason(self) -> str:
        """One line: why this endpoint was dropped."""
        a, b = self.pair
        if self.name in self.pair:
            other = b if self.name == a else a
            if not self.blockers:
                return f"cannot be joined with {other} at all"
            return f"cannot be joined with {other}: blocked by kept {', '.join(self.blockers)}"
        more = (
            f" (and {self.pairs_failing - 1} more failing pairs)" if self.pairs_failing > 1 else ""
        )
        return f"blocks {a} - {b}{more}"


@dataclass
class FixResult:
    """Outcome of :func:`fix_endpoints`: the fixed site and what happened to each endpoint."""

    env: Environment
    original: list[str]
    kept: list[str]
    dropped: list[Dropped] = field(default_factory=list)
    blocking: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready summary."""
        return {
            "endpoints": len(self.original),
            "kept": self.kept,
            "dropped": [
                {"name": d.name, "pair": list(d.pair), "blockers": d.blockers, "reason": d.reason()}
                for d in self.dropped
            ],
            "blocking": self.blocking,
        }


def with_endpoints(env: Environment, names: Sequence[str]) -> Environment:
    """``env`` restricted to the endpoints ``names`` (in the original order)."""
    keep = set(names)
    return Environment(
        env.name,
        env.boundary,
        env.obstacles,
        env.roadmap,
        {n: v for n, v in env.endpoints.items() if n in keep},
        env.robot,
        env.source,
    )


def _failures(env: Environment) -> list[PairFailure]:
    rep = check_well_formed(env, max_reported=1 << 30)
    if not rep.connected and not rep.failing_pairs:
        return []
    return rep.failures


def fix_endpoints(
    env: Environment,
    keep: Sequence[str] = (),
    progress: Callable[[int, int], None] | None = None,
) -> FixResult:
    """The largest well-formed endpoint subset the greedy finds, keeping ``keep``."""
    names = env.endpoint_names
    unknown = [k for k in keep if k not in env.endpoints]
    if unknown:
        raise EnvError(f"{env.name}: --keep names {unknown[0]!r}, which is not an endpoint")
    forced = set(keep)
    current = list(names)
    dropped: list[Dropped] = []
    blocking: set[str] = set()
    while True:
        fails = _failures(with_endpoints(env, current))
        if progress:
            progress(len(names) - len(current), len(fails))
        if not fails:
            break
        charge: Counter[str] = Counter()
        member: Counter[str] = Counter()
        first: dict[str, PairFailure] = {}
        for f in fails:
            member[f.a] += 1
            member[f.b] += 1
            # blockers pay; when every blocker is to be kept, the pair's free ends pay
            who = [x for x in f.blockers if x not in forced]
            who = who or [x for x in (f.a, f.b) if x not in forced]
            if not who:
                blk = ", ".join(f.blockers) or "nothing (no path at all)"
                raise EnvError(
                    f"{env.name}: the kept endpoints alone are not well-formed: "
                    f"{f.a} - {f.b} blocked by {blk}"
                )
            blocking.update(f.blockers)
            for x in who:
                charge[x] += 1
                first.setdefault(x, f)
        order = {n: i for i, n in enumerate(names)}
        worst = max(charge, key=lambda x: (charge[x], member[x], order[x]))
        f = first[worst]
        dropped.append(Dropped(worst, (f.a, f.b), list(f.blockers), charge[worst]))
        current.remove(worst)
    # repair: offer each dropped endpoint back, latest first
    for d in list(reversed(dropped)):
        trial = [n for n in names if n in current or n == d.name]
        if not _failures(with_endpoints(env, trial)):
            current = trial
            dropped.remove(d)
    fixed = with_endpoints(env, current)
    if not check_well_formed(fixed).well_formed:
        raise EnvError(f"{env.name}: the roadmap is not connected; no endpoint subset helps")
    kept = [n for n in names if n in current]
    return FixResult(fixed, names, kept, dropped, sorted(blocking, key=names.index))
