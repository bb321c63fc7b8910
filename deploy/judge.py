"""After-run judge: did any two robots' executed motions collide?

    python -m deploy.judge LOGDIR [--json]

Reads every robot's own departure log (``*.jsonl`` under ``LOGDIR``, written by agents
run with ``--departures-log``, :mod:`fleet.departures`), joins each robot's departures
in commit order into the motion it executed (each trajectory up to the start of the next,
as the monitor does), and checks every pair with the exact judge of
:mod:`planner.collision`. It needs no live session: what a partition kept from the
monitor is in the robots' own logs.

It also reports every *jump*: a departure that does not start where the robot's body
stood (a restarted agent planning from a place it is not). The joined motion then runs
straight from the body to the new start, which is not a real motion; collisions on that
stretch are marked "across a jump".

One line per jump and per collision (pair, time of first contact, deepest overlap of the
two bodies, token versions), then a summary line; ``--json`` prints the result as JSON
instead. Exit 0 without collisions and jumps, 1 with, 2 when there is nothing to judge.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

from execution.motion import join, jump
from fleet.departures import read_departures
from fleet.messages import TrajectoryMsg
from planner.collision import check_all, min_distance
from planner.trajectory import Trajectory


@dataclass(frozen=True)
class Collision:
    """Two robots' bodies overlapping: first contact at ``t``, at most ``depth`` metres."""

    a: str
    b: str
    t: float
    depth: float
    t_deepest: float
    versions: tuple[str, str]  # token versions (epoch.seq) of the two trajectories at ``t``
    across_jump: str | None = None  # a robot whose jump (:class:`Jump`) the contact lies in


JUMP_M = 0.01
"""A departure that starts farther than this (m) from where the robot's body stood."""


@dataclass(frozen=True)
class Jump:
    """Robot ``robot`` departed at ``t`` from ``start`` while its body stood at ``body``."""

    robot: str
    t: float
    distance: float
    body: tuple[float, float]
    start: tuple[float, float]
    version: str
    since: float  # the joined motion moves straight from ``body`` (at ``since``) to ``start``


@dataclass
class Verdict:
    """What the judge found."""

    robots: int = 0
    departures: int = 0
    collisions: list[Collision] = field(default_factory=list)
    jumps: list[Jump] = field(default_factory=list)

    def line(self) -> str:
        """The summary line."""
        across = sum(1 for c in self.collisions if c.across_jump)
        return (
            f"judge: {self.robots} robots, {self.departures} departures, "
            f"{len(self.collisions)} collisions ({across} across a jump), "
            f"{len(self.jumps)} jumps"
        )


def load(logdir: Path) -> dict[str, list[TrajectoryMsg]]:
    """Every robot's departures, by robot, in commit order."""
    out: dict[str, list[TrajectoryMsg]] = {}
    for path in sorted(logdir.rglob("*.jsonl")):
        for msg in read_departures(path):
            out.setdefault(msg.robot, []).append(msg)
    for msgs in out.values():
        msgs.sort(key=lambda m: m.t_commit)
    return out


def _version_at(msgs: list[TrajectoryMsg], t: float) -> str:
    """The token version of the departure that drove the robot at ``t``."""
    now = [m for m in msgs if m.knots[0][0] <= t + 1e-9] or msgs[:1]
    return f"{now[-1].epoch}.{now[-1].seq}"


def judge(departures: dict[str, list[TrajectoryMsg]]) -> Verdict:
    """Check every pair of executed motions with the exact judge."""
    executed: dict[str, Trajectory] = {}
    radii: dict[str, float] = {}
    jumps: list[Jump] = []
    # before its first line a robot stood where that line starts (parked): from the
    # earliest time of any log on, so every pair is checked over the whole run
    t0 = min((m[0].knots[0][0] for m in departures.values() if m), default=0.0)
    for robot, msgs in departures.items():
        first = msgs[0].knots
        tr = Trajectory([(t0, first[0][1], first[0][2]), *first] if first[0][0] > t0 else first)
        for m in msgs[1:]:
            new = Trajectory(m.knots)
            j = jump(tr, new)
            if j.distance > JUMP_M:
                jumps.append(Jump(robot, j.t, j.distance, j.body, j.start,
                                  f"{m.epoch}.{m.seq}", j.since))  # fmt: skip
            tr = join(tr, new)
        executed[robot] = tr
        radii[robot] = max(m.radius for m in msgs)
    verdict = Verdict(robots=len(executed), departures=sum(map(len, departures.values())),
                      jumps=jumps)  # fmt: skip
    for a, b, t, _d in check_all(executed, radii):
        t_min, d_min = min_distance(executed[a], executed[b])
        versions = (_version_at(departures[a], t), _version_at(departures[b], t))
        depth = radii[a] + radii[b] - d_min
        across = next((j.robot for j in jumps if j.robot in (a, b)
                       and j.since - 1e-9 <= t <= j.t + 1e-9), None)  # fmt: skip
        verdict.collisions.append(Collision(a, b, t, depth, t_min, versions, across))
    return verdict


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    p = argparse.ArgumentParser(prog="python -m deploy.judge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("logdir", help="folder with the robots' departure logs (*.jsonl)")
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")
    a = p.parse_args(argv)
    logdir = Path(a.logdir)
    if not logdir.is_dir():
        print(f"judge: error: {logdir} is not a folder", file=sys.stderr)
        return 2
    deps = load(logdir)
    if not deps:
        print(f"judge: error: no departure logs (*.jsonl) under {logdir}", file=sys.stderr)
        return 2
    v = judge(deps)
    if a.json:
        print(json.dumps(asdict(v), indent=1))
    else:
        for j in v.jumps:
            print(
                f"jump {j.robot} at t={j.t:.2f} s: departed from ({j.start[0]:.2f}, "
                f"{j.start[1]:.2f}) while its body stood at ({j.body[0]:.2f}, {j.body[1]:.2f}), "
                f"{j.distance:.2f} m away (token version {j.version})"
            )
        for c in v.collisions:
            print(
                f"collision {c.a}-{c.b} at t={c.t:.2f} s, overlap up to {c.depth * 100:.1f} cm "
                f"(t={c.t_deepest:.2f} s), token versions {c.versions[0]} / {c.versions[1]}"
                + (f", across {c.across_jump}'s jump" if c.across_jump else "")
            )
        print(v.line())
    return 1 if v.collisions or v.jumps else 0


if __name__ == "__main__":
    sys.exit(main())
