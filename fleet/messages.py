"""Messages a robot agent takes and emits (pydantic models; JSON for people).

A task is ``{"goal": "E17", "task_id": "optional", "deadline_s": optional, "if_busy":
"wait"}``; ``{"cancel": "<task_id>"}`` on the same key cancels one that has not left yet.
Events are what the agent reports about its tasks: accepted, queued (its goal is another
robot's destination: it waits), rejected (with a reason), planned, replanned, departed,
arrived, cancelled; the world adds delayed (the body stands still against its
plan: stopped, or waiting for a robot it must let pass) and resumed; ``clock`` says a
robot's clock went beyond the fleet's bound (it stops departing) or came back. A robot's
:class:`TaskState` is one task's state as that robot knows it (the answer on
``cobra/<fleet>/tasks/<task_id>``, kept in its journal).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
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
    "joined",
    "roster",
    "delayed",
    "resumed",
    "clock",
    "interlock",
]


class Task(BaseModel):
    """A relocation task: go to endpoint ``goal``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    goal: str = Field(min_length=1, max_length=64)
    task_id: str | None = Field(default=None, max_length=128)
    deadline_s: float | None = Field(default=None, gt=0)
    if_busy: Literal["wait", "reject"] = Field(
        default="wait",
        description="the goal is another robot's destination: wait until it frees "
        "(queued), or reject the task",
    )

    @field_validator("deadline_s")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("deadline_s must be a finite number of seconds")
        return v


class Cancel(BaseModel):
    """Cancel the task ``cancel`` (its id) if it has not departed."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    cancel: str = Field(min_length=1, max_length=128)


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
    included, in this order; ``restarts`` only when not 0) and a record of the robot's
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

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        out = handler(self)
        if isinstance(out, dict) and not out.get("restarts"):
            out.pop("restarts", None)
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
