"""Each robot's own log of the trajectories it departed on (one JSON line a departure).

An agent started with ``--departures-log PATH`` appends every trajectory it commits
(publishes on ``Committed``, the moment it sets off on it) to ``PATH``, with the token
version that committed it. The log is written on the robot's own host, through no
network, so an after-run judge (:mod:`deploy.judge`) sees what each robot really did,
even where a partition kept its trajectories from the rest of the fleet.

A line is :class:`fleet.messages.TrajectoryMsg` as JSON plus ``wall`` (Unix s when it
was written). The first line of a log is where the robot stood when its agent first
started (stationary, ``origin`` ``"start"``): a robot that never departs is judged too. A
restarted agent appends to the same file.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

from pydantic import ValidationError

from fleet.messages import TrajectoryMsg


class DepartureLog:
    """Appends departures to one file; each line is flushed and fsync'ed (a robot killed
    right after departing keeps its line)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def start(self, robot: str, x: float, y: float, t: float, radius: float) -> None:
        """Log where the robot stands at ``t``, unless the log has lines already (a
        restarted agent: its last departure says where it is)."""
        if self.path.exists() and self.path.stat().st_size > 0:
            return
        self.append(TrajectoryMsg(robot=robot, t_commit=t, departure=t, radius=radius,
                                  knots=[(t, x, y)], origin="start"))  # fmt: skip

    def append(self, msg: TrajectoryMsg) -> None:
        """Log one departure."""
        line = json.dumps(msg.model_dump(mode="json") | {"wall": time.time()}) + "\n"
        with self.path.open("a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


def read_departures(path: str | Path) -> Iterator[TrajectoryMsg]:
    """The departures of one log, in file order; a torn or foreign line (a robot killed
    while writing) is skipped."""
    with Path(path).open() as f:
        for line in f:
            try:
                raw = json.loads(line)
                raw.pop("wall", None)
                yield TrajectoryMsg.model_validate(raw)
            except (ValueError, AttributeError, ValidationError):
                continue
