"""Recordings of runs: ``.cobra`` files (gzip-compressed msgpack, versioned), one schema for
every producer (the monitor, the fast simulation, the in-memory fleet) and every reader
(``viz``).

A recording holds what is needed to replay a run: the environment reference (its spec
string and name), robot radii, and the fleet's own messages as they were seen: every
committed trajectory (:class:`fleet.messages.TrajectoryMsg`), task event
(:class:`~fleet.messages.Event`), token log entry (:class:`~fleet.messages.TokenLog`) and
alert (:class:`~fleet.messages.Alert`). Format in ``docs/RECORDING.md``.

:class:`Recorder` collects a recording message by message (``add``), then ``finish``
sorts it; ``write_recording(path, rec)`` / ``read_recording(path)`` store it;
:class:`RecordingError` (a one-line message) on a bad, foreign or newer-version file.
Version-1 files (commits as ``{robot, t, knots, …}``) are read too.
"""

from __future__ import annotations

import gzip
import time
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final, Literal

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fleet.messages import Alert, Event, TokenLog, TrajectoryMsg
from token_protocol.actions import departure as token_departure

FORMAT: Final = "cobra-recording"
VERSION: Final = 2
"""Version 2: commits are :class:`TrajectoryMsg` as on the wire (version 1: ``{robot, t,
knots, task_id?, epoch?, seq?}``)."""

Entry = TrajectoryMsg | Event | TokenLog | Alert
"""What a recording holds, besides its header."""


class RecordingError(ValueError):
    """A file that is not a readable recording (one-line reason)."""


class Recording(BaseModel):
    """One recorded run (see module docstring); lists in time order once finished."""

    # unknown header keys are ignored (and unknown entry keys, by the reader) so that
    # readers of a version accept additive extensions
    model_config = ConfigDict(extra="ignore")

    format: Literal["cobra-recording"] = "cobra-recording"
    version: int = VERSION
    env: str = Field(description="environment spec: built-in name or .xml/.json path")
    env_name: str
    source: str = Field(default="", description="'fastsim', 'memnet' or 'fleet'")
    created: float = Field(default_factory=time.time)
    meta: dict[str, Any] = Field(default_factory=dict)
    radii: dict[str, float] = Field(default_factory=dict)
    commits: list[TrajectoryMsg] = Field(default_factory=list)
    events: list[Event] = Field(default_factory=list)
    token: list[TokenLog] = Field(default_factory=list)
    alerts: list[Alert] = Field(default_factory=list)
    t_end: float = 0.0

    @property
    def t_start(self) -> float:
        """Time of the first commit (0 without commits)."""
        return min((c.t_commit for c in self.commits), default=0.0)

    def commits_of(self, robot: str) -> list[TrajectoryMsg]:
        """``robot``'s commits in the order they were recorded."""
        return [c for c in self.commits if c.robot == robot]


class Recorder:
    """Builds a :class:`Recording` entry by entry: the monitor adds what it sees on Zenoh,
    the simulations what their robots publish."""

    def __init__(self, env: str, env_name: str, source: str, meta: dict[str, Any]) -> None:
        self.rec = Recording(env=env, env_name=env_name, source=source, meta=dict(meta))

    def add(self, msg: BaseModel) -> None:
        """Record one fleet message; other messages (``Poses``, …) are ignored."""
        r = self.rec
        if isinstance(msg, TrajectoryMsg):
            if not msg.knots:
                raise ValueError(f"trajectory of {msg.robot} has no knots")
            r.radii[msg.robot] = float(msg.radius)
            r.commits.append(msg)
        elif isinstance(msg, Event):
            r.events.append(msg)
        elif isinstance(msg, TokenLog):
            r.token.append(msg)
        elif isinstance(msg, Alert):
            r.alerts.append(msg)

    def commit(
        self,
        robot: str,
        t: float,
        knots: list[list[float]],
        radius: float,
        task_id: str | None = None,
    ) -> None:
        """Record a trajectory committed at ``t`` (a simulation's; a parked start at 0)."""
        wire = [(float(k[0]), float(k[1]), float(k[2])) for k in knots]
        self.add(TrajectoryMsg(robot=robot, t_commit=t, departure=departure(wire),
                               radius=radius, knots=wire, task_id=task_id))  # fmt: skip

    def finish(self, t_end: float) -> Recording:
        """The recording, sorted by time, ending at ``t_end`` (or its last entry)."""
        r = self.rec
        r.commits.sort(key=lambda c: c.t_commit)
        r.events.sort(key=lambda e: e.t)
        r.token.sort(key=lambda e: e.t)
        r.alerts.sort(key=lambda a: a.t)
        last = [c.knots[-1][0] for c in r.commits] + [e.t for e in r.events]
        r.t_end = max(t_end, *last, 0.0)
        return r


def departure(knots: Sequence[Sequence[float]]) -> float:
    """When a trajectory leaves its first position (its end if it never moves): the
    token's definition (:func:`token_protocol.actions.departure`)."""
    t = token_departure(knots)
    return knots[-1][0] if t is None else t


def write_recording(path: str | Path, rec: Recording) -> Path:
    """Write ``rec`` to ``path`` (atomically: a temp file, then rename)."""
    p = Path(path)
    data = msgpack.packb(rec.model_dump(mode="json", exclude_none=True), use_bin_type=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(gzip.compress(data, compresslevel=9, mtime=0))
    tmp.replace(p)
    return p


def read_recording(path: str | Path) -> Recording:
    """Read a recording; :class:`RecordingError` with a one-line reason if it is not one."""
    p = Path(path)
    try:
        blob = p.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror})") from None
    if blob[:2] != b"\x1f\x8b":
        raise RecordingError(f"{p}: not a COBRA recording (not gzip-compressed)")
    try:
        raw = msgpack.unpackb(gzip.decompress(blob), raw=False, strict_map_key=False)
    except (OSError, EOFError, zlib.error):
        raise RecordingError(f"{p}: not a COBRA recording (truncated or corrupt gzip)") from None
    except Exception as exc:  # noqa: BLE001 - msgpack raises many types
        raise RecordingError(f"{p}: not a COBRA recording (bad msgpack: {exc})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        what = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise RecordingError(f"{p}: not a COBRA recording (format {what!r})")
    version = raw.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise RecordingError(f"{p}: recording has no valid version number")
    if version > VERSION:
        raise RecordingError(
            f"{p}: recording format version {version} is newer than this program reads "
            f"({VERSION}); update cobra-fleet"
        )
    try:
        rec = Recording.model_validate(_known_keys(_from_v1(raw) if version < 2 else raw))
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "file"
        raise RecordingError(f"{p}: bad recording: {loc}: {err['msg']}") from None
    for i, c in enumerate(rec.commits):
        if not c.knots:
            raise RecordingError(f"{p}: bad recording: commits.{i}.knots: no knot")
    return rec


_LISTS: Final[dict[str, type[BaseModel]]] = {
    "commits": TrajectoryMsg,
    "events": Event,
    "token": TokenLog,
    "alerts": Alert,
}


def _known_keys(raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` with the keys a message does not know dropped from each list's entries."""
    out = dict(raw)
    for key, model in _LISTS.items():
        entries = raw.get(key)
        if isinstance(entries, list):
            names = model.model_fields.keys()
            out[key] = [
                {k: v for k, v in e.items() if k in names} if isinstance(e, dict) else e
                for e in entries
            ]
    return out


def _from_v1(raw: dict[str, Any]) -> dict[str, Any]:
    """A version-1 recording in the version-2 shape: each commit ``{robot, t, knots, …}``
    becomes a :class:`TrajectoryMsg` (its radius from ``radii``, departure from its knots)."""
    out = dict(raw)
    radii = raw.get("radii")
    if not isinstance(radii, dict):
        radii = {}
    commits = []
    for c in raw.get("commits") or []:
        if not isinstance(c, dict):
            commits.append(c)  # left for validation to refuse
            continue
        try:
            dep = departure(c.get("knots"))  # type: ignore[arg-type]
        except (TypeError, ValueError, IndexError):
            dep = 0.0  # bad knots: validation refuses them
        commits.append({
            **{k: v for k, v in c.items() if k != "t"},
            "t_commit": c.get("t"),
            "departure": dep,
            "radius": radii.get(c.get("robot"), 0.0),
        })  # fmt: skip
    out["commits"] = commits
    return out
