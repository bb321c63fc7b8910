"""Messages a robot agent takes and emits (pydantic models; JSON for people).

A task is ``{"goal": "E17", "task_id": "optional", "deadline_s": optional}``. Events are
what the agent reports about its tasks: accepted, rejected (with a reason), planned,
replanned, departed, arrived.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

EventKind = Literal["accepted", "rejected", "planned", "replanned", "departed", "arrived"]


class Task(BaseModel):
    """A relocation task: go to endpoint ``goal``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    goal: str = Field(min_length=1, max_length=64)
    task_id: str | None = Field(default=None, max_length=128)
    deadline_s: float | None = Field(default=None, gt=0)

    @field_validator("deadline_s")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("deadline_s must be a finite number of seconds")
        return v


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
