"""World process: moves every robot along its latest committed trajectory.

It is the only source of positions: it publishes ``Poses`` (msgpack) on
``cobra/<fleet>/world/poses`` at ``rate_hz`` (10 Hz by default).

    python -m simulator.world --fleet demo --connect tcp/127.0.0.1:7447 --epoch E --speed 2
"""

from __future__ import annotations

import asyncio
import signal
import sys

from pydantic import BaseModel, Field

from fleet.bus import ROUTER, client_config, open_bus
from fleet.cli import config_or_exit
from fleet.clock import SharedClock
from fleet.keys import Keys, robot_of
from fleet.messages import Poses, TrajectoryMsg
from fleet.wire import WireError, pack, unpack
from planner.trajectory import Trajectory


class WorldConfig(BaseModel):
    """World process settings."""

    fleet: str = Field(default="demo", description="fleet name")
    connect: list[str] = Field(default_factory=lambda: [ROUTER], description="Zenoh router")
    epoch: float = Field(description="shared clock epoch (Unix s)")
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    rate_hz: float = Field(default=10.0, gt=0, description="pose publications per second")


class World:
    """Latest trajectory per robot; poses at any fleet time."""

    def __init__(self) -> None:
        self.trajectories: dict[str, Trajectory] = {}

    def commit(self, robot: str, traj: Trajectory) -> None:
        """A robot committed a new trajectory (from its start time on it replaces the old)."""
        self.trajectories[robot] = traj

    def poses(self, t: float) -> Poses:
        """Every robot's position at fleet time ``t``."""
        return Poses(t=t, poses={r: tr.position(t) for r, tr in sorted(self.trajectories.items())})


READY = "world: ready"
"""Printed (stderr) once subscribed: from then on no trajectory is missed."""


async def run(cfg: WorldConfig) -> None:
    """Run the world until SIGTERM/SIGINT."""
    keys = Keys(cfg.fleet)
    clock = SharedClock(cfg.epoch, cfg.speed)
    bus = await open_bus(client_config("agent", cfg.connect))
    world = World()

    def on_traj(key: str, data: bytes) -> None:
        try:
            msg = unpack(data, TrajectoryMsg)
            world.commit(msg.robot, Trajectory(msg.knots))
        except (WireError, ValueError) as exc:
            print(f"world: ignored trajectory on {key}: {exc}", file=sys.stderr)
        _ = robot_of(key)

    bus.subscribe_reliable(keys.all_trajectories, on_traj)  # recovered after an outage
    print(READY, file=sys.stderr, flush=True)  # the launcher starts the robots after this
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    period = 1.0 / cfg.rate_hz
    try:
        while not stop.is_set():
            bus.put(keys.poses, pack(world.poses(clock.now())))
            try:
                await asyncio.wait_for(stop.wait(), timeout=period)
            except TimeoutError:
                pass
    finally:
        bus.close()


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    cfg = config_or_exit(WorldConfig, "simulator.world", __doc__, argv)
    if cfg is None:
        return 2
    asyncio.run(run(cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
