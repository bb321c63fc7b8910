"""Messages a robot agent takes and emits (pydantic models; JSON for people).

A task is ``{"goal": "E17", "task_id": "optional", "deadline_s": optional, "if_busy":
"wait"}``, or a sequence of stops ``{"goals": ["E5", "E17"], "dwell_s": 5}`` (a dwell per
stop: one number for every stop, or a list, one per stop), with ``"wait_timeout_s": 60``
to give up (rejected, with a reason) a task that waited that long for its goal to free;
``{"cancel": "<task_id>"}`` on the same key cancels one that has not left yet, and
``{"command": "pause"}`` / ``{"command": "resume"}`` (:class:`RobotCommand`) pauses the
robot at its next safe point and lets it go on.
Events are what the agent reports about its tasks: accepted, queued (its goal is another
robot's destination: it waits), rejected (with a reason), planned, replanned, departed,
arrived, cancelled; a task of several stops says ``reached`` at each stop but the last
(``stop``: its index, ``stops``: how many) and ``arrived`` at the last; a robot's
operator commands give ``paused`` and ``unpaused``; the world adds delayed (the body
stands still against its plan: stopped, or waiting for a robot it must let pass) and
resumed; ``clock`` says a
robot's clock went beyond the fleet's bound (it stops departing) or came back. A robot's
:class:`TaskState` is one task's state as that robot knows it (the answer on
``cobra/<fleet>/tasks/<task_id>``, kept in its journal).
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

EventKind = Literal[
    "accepted",
    "queued",
    "rejected",
    "planned",
    "replanned",
    "departed",
    "arrived",
    "cancelled",
    "reached",
    "paused",
    "unpaused",
    "joined",
    "roster",
    "delayed",
    "resumed",
    "clock",
    "interlock",
]

TASK_ID = re.compile(r"^[^/*$?#@\s][^/*$?#\s]{0,127}$")
"""A task id usable as one chunk of a key expression (``cobra/<fleet>/tasks/<id>``), so
that it can be queried and cancelled: 1-128 characters, none of ``/ * $ ? #`` or spaces,
not starting with ``@`` (Zenoh's verbatim chunks, which wildcards do not match)."""


MAX_STOPS = 32
"""The most stops one task may have."""


def _check_finite(name: str, v: float | None) -> float | None:
    if v is not None and not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number of seconds")
    return v


class Task(BaseModel):
    """A relocation task: go to endpoint ``goal``, or visit ``goals`` in order, standing
    ``dwell_s`` at each stop but the last (one number for all, or one per stop).

    With ``goals``, ``goal`` is the last of them (filled in when left out); :attr:`stops`
    is the list of stops either way. ``wait_timeout_s``: with ``if_busy="wait"``, a task
    still waiting for its goal to free after that long (fleet s) is rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    goal: str = Field(min_length=1, max_length=64)
    goals: list[str] | None = Field(default=None, min_length=1, max_length=MAX_STOPS)
    dwell_s: float | list[float] | None = Field(
        default=None, description="seconds to stand at each stop but the last"
    )
    task_id: str | None = Field(default=None, max_length=128)
    deadline_s: float | None = Field(default=None, gt=0)
    if_busy: Literal["wait", "reject"] = Field(
        default="wait",
        description="the goal is another robot's destination: wait until it frees "
        "(queued), or reject the task",
    )
    wait_timeout_s: float | None = Field(
        default=None, gt=0, description="with if_busy wait: reject after waiting this long"
    )

    @model_validator(mode="before")
    @classmethod
    def _goal_of_goals(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("goals") and "goal" not in data:
            goals = data["goals"]
            if isinstance(goals, list) and goals and isinstance(goals[-1], str):
                return {**data, "goal": goals[-1]}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Task:
        if self.goals is not None:
            if self.goal != self.goals[-1]:
                raise ValueError("give goal or goals, not both (goal is the last of goals)")
            for g in self.goals:
                if not 1 <= len(g) <= 64:
                    raise ValueError("every stop must be 1-64 characters")
        d = self.dwell_s
        dwells = d if isinstance(d, list) else [d or 0.0]
        if isinstance(d, list) and len(d) != len(self.stops):
            raise ValueError(f"dwell_s has {len(d)} values for {len(self.stops)} stops")
        for v in dwells:
            if not (math.isfinite(v) and 0 <= v <= 86400):
                raise ValueError("dwell_s must be 0-86400 s")
        return self

    @field_validator("deadline_s")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        return _check_finite("deadline_s", v)

    @field_validator("task_id")
    @classmethod
    def _key_safe(cls, v: str | None) -> str | None:
        if v is not None and not TASK_ID.match(v):
            raise ValueError(
                f"task id {v!r} must be 1-128 characters without / * $ ? # or spaces, "
                "not starting with @"
            )
        return v

    @field_validator("wait_timeout_s")
    @classmethod
    def _finite_wait(cls, v: float | None) -> float | None:
        return _check_finite("wait_timeout_s", v)

    @property
    def stops(self) -> list[str]:
        """The endpoints to visit, in order (one for a plain relocation)."""
        return list(self.goals) if self.goals is not None else [self.goal]

    def dwell(self, i: int) -> float:
        """How long (s) to stand at stop ``i`` before leaving for the next."""
        d = self.dwell_s
        if isinstance(d, list):
            return float(d[i])
        return float(d or 0.0)


class Cancel(BaseModel):
    """Cancel the task ``cancel`` (its id) if it has not departed."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    cancel: str = Field(min_length=1, max_length=128)


class RobotCommand(BaseModel):
    """An operator's order to a robot, on its task key: ``pause`` (stop at the next safe
    point, take no new departure; tasks are still accepted and queued) or ``resume``.
    ``scope``: ``fleet`` for ``cobra fleet stop|resume`` (sent to every robot; a fleet
    resume lifts only fleet stops, a robot resume lifts both)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    command: Literal["pause", "resume"]
    scope: Literal["robot", "fleet"] = "robot"


class CommandAnswer(BaseModel):
    """A robot's answer to a :class:`RobotCommand`: whether it is paused now, and why."""

    model_config = ConfigDict(extra="ignore")
    robot: str
    ok: bool
    paused: bool
    holds: list[str] = Field(default_factory=list, description="robot, fleet: who holds it")
    phase: str | None = None
    reason: str | None = None


class BodyHold(BaseModel):
    """A robot core's order to its body (JSON on ``cobra/<fleet>/robots/<id>/hold``):
    ``hold``: stand still at the next safe point (the world holds the body where it is,
    inside the occurrence it drives; execution by precedence keeps the others off it);
    False: go on. ``seq`` grows with every order (a stale one is ignored)."""

    model_config = ConfigDict(extra="forbid")
    robot: str = Field(min_length=1, max_length=64)
    hold: bool
    t: float
    seq: int = Field(default=0, ge=0)


class Event(BaseModel):
    """Something that happened to a robot's task, at virtual or shared-clock time ``t``."""

    model_config = ConfigDict(extra="forbid")
    robot: str
    kind: EventKind
    t: float
    task_id: str | None = None
    goal: str | None = None
    reason: str | None = None
    departure: float | None = None
    arrival: float | None = None
    plan_ms: float | None = None
    start: str | None = None
    token_wait: float | None = None
    issued: float | None = None
    deadline: float | None = None
    delay_s: float | None = None
    """delayed: how long the stop lasts (None: unknown); resumed: how long it stood."""
    late_s: float | None = None
    """delayed/resumed: how far the body is behind its committed trajectory (s)."""
    refused: bool | None = None
    """roster: True if the holder refused or dropped the change (``reason`` says why:
    it would change nothing, it was superseded, it was not applied in time)."""
    stop: int | None = None
    """A task of several stops: the index (from 0) of the stop this event is about."""
    stops: int | None = None
    """A task of several stops: how many it has."""
    by: str | None = None
    """paused/unpaused: ``robot`` or ``fleet`` (who holds or released it)."""
    goals: list[str] | None = None
    """accepted, for a task of several stops: every stop."""


TaskStateName = Literal[
    "accepted", "queued", "planned", "departed", "arrived", "rejected", "cancelled"
]
"""A task's states; the last three are terminal."""


class TaskState(BaseModel):
    """One task as its robot knows it: the state it is in (since ``t``, fleet s), when it
    first entered each state (``times``), why it is in this one (``reason``), its
    deadline, its planned departure and arrival (the actual arrival once arrived), how
    often it was planned again and (only if ever) how often it was accepted again after a
    restart of its robot.

    Its JSON is the answer on ``cobra/<fleet>/tasks/<task_id>`` (every field, ``null``
    included, in this order; ``restarts`` only when not 0, ``goals`` and ``stop`` only
    for a task of several stops) and a record of the robot's
    journal. Frozen: the robot's task book (:class:`agents.taskbook.TaskBook`) replaces a
    record when it changes, so an answer once given stays as it was."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    task_id: str
    robot: str = ""
    goal: str | None = None
    state: TaskStateName
    t: float = 0.0
    times: dict[str, float] = Field(default_factory=dict)
    reason: str | None = None
    deadline: float | None = None
    departure: float | None = None
    arrival: float | None = None
    replans: int = 0
    restarts: int = 0
    goals: list[str] | None = None
    """A task of several stops: every stop (``goal`` is the one it heads for or is at)."""
    stop: int | None = None
    """A task of several stops: the index of the stop it heads for or stands at."""

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        out = handler(self)
        if isinstance(out, dict):
            for k in ("restarts", "goals", "stop"):
                if out.get(k) is None or (k == "restarts" and not out.get(k)):
                    out.pop(k, None)
        return out


class TrajectoryMsg(BaseModel):
    """A committed trajectory on the wire (msgpack): who, when committed, when it departs."""

    model_config = ConfigDict(extra="forbid")
    robot: str
    t_commit: float
    departure: float
    radius: float
    knots: list[tuple[float, float, float]]
    task_id: str | None = None
    epoch: int = Field(default=0, ge=0, description="token version that committed it")
    seq: int = Field(default=0, ge=0)
    origin: str = Field(default="", max_length=64, description="lineage origin")


class Progress(BaseModel):
    """A body's execution (msgpack, from the world): the last occurrence it left, whom it
    waits for, how late it is, and its motion executed since the previous message."""

    model_config = ConfigDict(extra="forbid")
    robot: str
    t: float
    left: int = Field(ge=-1, description="index of the last occurrence left (-1: none)")
    waiting_for: list[str] = Field(default_factory=list)
    late_s: float = 0.0
    stopped: bool = False
    resume_at: float | None = Field(default=None, description="a stopped body goes on then")
    knots: list[tuple[float, float, float]] = Field(default_factory=list)
    seen: dict[str, tuple[float, int]] = Field(
        default_factory=dict,
        description="ROS 2 bodies: per other robot, the start of its latest trajectory in "
        "this robot's graph and the occurrence this body was in when it went there "
        "(execution/tracking.py: a robot adds its own trajectory once acknowledged)",
    )
    yields: list[tuple[int, str, float, float, int, int, list[tuple[int, int]]]] = Field(
        default_factory=list,
        description="ROS 2 bodies, switchable order: the meetings this robot lets another "
        "pass first (its count of yields, that robot, the starts of its and this robot's "
        "trajectories they are about, its first and last occurrence of the stretch, and "
        "the (this robot's, its) occurrence pairs); only this robot's own yields "
        "(execution/tracking.py)",
    )


class DelayCommand(BaseModel):
    """Stop one robot's body now (JSON on ``cobra/<fleet>/world/control``)."""

    model_config = ConfigDict(extra="forbid")
    robot: str = Field(min_length=1, max_length=64)
    duration_s: float | None = Field(default=None, gt=0, description="None: for good")


class Poses(BaseModel):
    """World poses at time ``t``: robot → (x, y)."""

    model_config = ConfigDict(extra="forbid")
    t: float
    poses: dict[str, tuple[float, float]]


class TokenLog(BaseModel):
    """A holder's announcement for the monitor: grant or release of the token."""

    model_config = ConfigDict(extra="forbid")
    robot: str
    kind: Literal["grant", "release", "handover", "regenerated", "commit"]
    t: float
    epoch: int = 0
    seq: int = 0
    handover_ms: float | None = None
    commit_ms: float | None = None
    """``commit``: release -> chosen by a majority of acceptors (no planning in it)."""
    origin: str = ""
    """With ``epoch``, the token's lineage: the robot that won its last election."""


class Alert(BaseModel):
    """Something the monitor found wrong."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal[
        "collision",
        "pose-collision",
        "body-collision",
        "body-unknown",
        "missed-deadline",
        "window-violation",
        "token-overlap",
        "rejected-task",
        "bad-message",
        "missed-samples",
        "forged-message",
        "duplicate-robot",
        "interlock",
    ]
    t: float
    robots: list[str] = Field(default_factory=list)
    detail: str = ""
