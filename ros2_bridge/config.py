"""The ROS 2 bridge's configuration (one pydantic model; ``cobra ros2 bridge`` flags)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class BridgeConfig(BaseModel):
    """Settings of ``cobra ros2 bridge``."""

    model_config = ConfigDict(extra="forbid")
    connect: list[str] | None = Field(
        default=None, description="Zenoh router endpoint (default the local fleet's)"
    )
    fleet: str = Field(default="demo", description="fleet name")
    env: str | None = Field(
        default=None, description="environment (roadmap markers, goal snapping); none: robots only"
    )
    secure: str | None = Field(
        default=None,
        description=(
            "connect over TLS as the operator ($COBRA_OPERATOR, default 'operator') "
            "with its certificate in this folder (cobra secure init)"
        ),
    )
    frame: str = Field(default="map", min_length=1, description="frame of every marker and goal")
    rate: float = Field(default=2.0, gt=0, le=50, description="marker publications per second")
    snap: float = Field(
        default=2.0,
        gt=0,
        description="a goal pose farther than this (m) from every endpoint is refused",
    )
    timeout: float = Field(default=3.0, gt=0, description="task query timeout (wall s)")
    domain_id: int | None = Field(
        default=None, ge=0, le=232, description="ROS 2 domain (default $ROS_DOMAIN_ID or 0)"
    )
    markers_topic: str = Field(default="/cobra/markers", description="MarkerArray topic")
    tasks_topic: str = Field(default="/cobra/tasks", description="std_msgs/String JSON tasks")
    events_topic: str = Field(
        default="/cobra/task_events", description="std_msgs/String JSON task events"
    )
