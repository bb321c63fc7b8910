"""Recordings of fleet runs: ``.cobra`` files (gzip-compressed msgpack, versioned).

A recording holds what is needed to replay a run: the environment reference (its spec
string and name), robot radii, every committed trajectory with its commit time, task
events, token grants/releases and monitor alerts. Format in ``docs/RECORDING.md``.

``write_recording(path, rec)`` / ``read_recording(path)``; :class:`RecordingError` (a
one-line message) on a bad, foreign or newer-version file. :class:`Recorder` collects a
recording message by message (the monitor uses it); :func:`from_fastsim` turns the
entries of ``SimConfig.record`` into one.
"""

from __future__ import annotations

import gzip
import time
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError

FORMAT = "cobra-recording"
VERSION = 1
Knot = tuple[float, float, float]


class RecordingError(ValueError):
    """A file that is not a readable recording (one-line reason)."""


class _Model(BaseModel):
    # unknown fields are ignored so that version-1 readers accept additive extensions
    model_config = ConfigDict(extra="ignore")


class Commit(_Model):
    """A trajectory a robot committed at (fleet or virtual) time ``t``."""

    robot: str
    t: float
    knots: list[Knot] = Field(min_length=1)
    task_id: str | None = None
    epoch: int | None = None  # the token version that committed it (fleet runs)
    seq: int | None = None


class RecEvent(_Model):
    """A task event (the fields of ``fleet.messages.Event``)."""

    robot: str
    kind: str
    t: float
    task_id: str | None = None
    goal: str | None = None
    start: str | None = None
    reason: str | None = None
    departure: float | None = None
    arrival: float | None = None
    plan_ms: float | None = None
    token_wait: float | None = None
    issued: float | None = None
    deadline: float | None = None


class TokenEntry(_Model):
    """A token grant, release or regeneration (``handover`` entries carry the latency,
    ``commit`` entries the quorum round trip), with the token version (epoch, seq) in
    fleet runs."""

    robot: str
    kind: Literal["grant", "release", "handover", "regenerated", "commit"]
    t: float
    handover_ms: float | None = None
    commit_ms: float | None = None
    epoch: int | None = None
    seq: int | None = None


class RecAlert(_Model):
    """A monitor alert."""

    kind: str
    t: float
    robots: list[str] = Field(default_factory=list)
    detail: str = ""


class Recording(_Model):
    """One recorded run (see module docstring)."""

    format: Literal["cobra-recording"] = "cobra-recording"
    version: int = VERSION
    env: str = Field(description="environment spec: built-in name or .xml/.json path")
    env_name: str
    source: str = Field(default="", description="'fastsim' or 'fleet'")
    created: float = Field(default_factory=time.time)
    meta: dict[str, Any] = Field(default_factory=dict)
    radii: dict[str, float] = Field(default_factory=dict)
    commits: list[Commit] = Field(default_factory=list)
    events: list[RecEvent] = Field(default_factory=list)
    token: list[TokenEntry] = Field(default_factory=list)
    alerts: list[RecAlert] = Field(default_factory=list)
    t_end: float = 0.0

    @property
    def t_start(self) -> float:
        """Time of the first commit (0 without commits)."""
        return min((c.t for c in self.commits), default=0.0)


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
        return Recording.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"]) or "file"
        raise RecordingError(f"{p}: bad recording: {loc}: {err['msg']}") from None


class Recorder:
    """Builds a :class:`Recording` from the messages a monitor sees.

    :meth:`add` takes the pydantic messages of ``fleet.messages`` (``TrajectoryMsg``,
    ``Event``, ``TokenLog``, ``Alert``) by duck typing; ``Poses`` and others are ignored.
    """

    def __init__(self, env: str, env_name: str, source: str, meta: dict[str, Any]) -> None:
        self.rec = Recording(env=env, env_name=env_name, source=source, meta=dict(meta))

    def add(self, msg: BaseModel) -> None:
        """Record one message (by its type name)."""
        kind = type(msg).__name__
        if kind not in ("TrajectoryMsg", "Event", "TokenLog", "Alert"):
            return
        d = msg.model_dump()
        if kind == "TrajectoryMsg":
            self.rec.radii[d["robot"]] = float(d["radius"])
            self.rec.commits.append(
                Commit(
                    robot=d["robot"],
                    t=d["t_commit"],
                    knots=d["knots"],
                    task_id=d["task_id"],
                    epoch=d["epoch"],
                    seq=d["seq"],
                )  # fmt: skip
            )
        elif kind == "Event":
            self.rec.events.append(RecEvent.model_validate(d))
        elif kind == "TokenLog":
            keep = set(TokenEntry.model_fields)  # the log's other fields (origin) are not kept
            self.rec.token.append(
                TokenEntry.model_validate({k: v for k, v in d.items() if k in keep})
            )
        elif kind == "Alert":
            self.rec.alerts.append(RecAlert.model_validate(d))

    def finish(self, t_end: float) -> Recording:
        """The recording, sorted by time, ending at ``t_end``."""
        r = self.rec
        r.commits.sort(key=lambda c: c.t)
        r.events.sort(key=lambda e: e.t)
        r.token.sort(key=lambda e: e.t)
        r.alerts.sort(key=lambda a: a.t)
        r.t_end = max(t_end, *(c.knots[-1][0] for c in r.commits), 0.0)
        return r


def from_fastsim(
    entries: Iterable[dict[str, Any]],
    env: str,
    env_name: str,
    radius: float,
    meta: dict[str, Any],
    alerts: Iterable[RecAlert] = (),
) -> Recording:
    """A recording from the entries a fast simulation appended to ``SimConfig.record``."""
    rec = Recording(env=env, env_name=env_name, source="fastsim", meta=dict(meta))
    t_end = 0.0
    for e in entries:
        kind = e.get("kind")
        if kind in ("start", "commit"):
            rec.commits.append(Commit(robot=e["robot"], t=e["t"], knots=e["knots"]))
            rec.radii[e["robot"]] = radius
        elif kind == "event":
            ev = RecEvent.model_validate(e["event"])
            rec.events.append(ev)
            t_end = max(t_end, ev.t)
        elif kind in ("grant", "release"):
            rec.token.append(TokenEntry(robot=e["robot"], kind=kind, t=e["t"]))
    rec.alerts.extend(alerts)
    rec.commits.sort(key=lambda c: c.t)
    rec.t_end = max(t_end, *(c.knots[-1][0] for c in rec.commits), 0.0)
    return rec
