"""Monitor process: watches a fleet over Zenoh and reports what went wrong.

Checks (see :mod:`simulator.monitor_core`): exact collisions between committed
trajectories and between the bodies' executed motion (the world's progress knots),
overlapping bodies in the world poses, task deadlines (a task's
``deadline_s`` or the Lemma-34 bound), planning-window violations and overlapping token
holders. Trajectories and events are read with advanced subscribers (:mod:`fleet.bus`):
what was published while the router was away is recovered from the robots' caches, and
what cannot be recovered becomes a ``missed-samples`` alert. While such replays may still
be coming (a robot's liveliness lost, or back for less than :data:`SETTLE_S`, or a late
delivery), pairs with that robot are judged later, against what was current
(:meth:`~simulator.monitor_core.MonitorCore.flush`). Alerts go, on an advanced
publisher, to ``cobra/<fleet>/monitor/alerts`` (JSON); on SIGTERM/SIGINT or a
``{"cmd": "stop"}`` on the control key it writes the JSON report and exits.

    python -m simulator.monitor --fleet demo --env warehouse --robots 20 --epoch E \
        --report report.json [--record run.cobra]
"""

from __future__ import annotations

import asyncio
import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from fleet.bus import ROUTER, client_config, open_bus_waiting
from fleet.cli import config_or_exit
from fleet.clock import SharedClock
from fleet.keys import ANY, Keys, robot_of, sender_of
from fleet.messages import Alert, Event, Poses, Progress, TokenLog, TrajectoryMsg
from fleet.recording import Recorder, write_recording
from fleet.wire import WireError, from_json, to_json, unpack
from planner.envjson import load_environment
from planner.planners import PLANNING_WINDOW
from simulator.metrics import base_duration, shortest_lengths
from simulator.monitor_core import MonitorCore


class MonitorConfig(BaseModel):
    """Monitor process settings."""

    fleet: str = Field(default="demo", description="fleet name")
    connect: list[str] = Field(default_factory=lambda: [ROUTER], description="Zenoh router")
    env: str = Field(description="built-in site or site file")
    robots: int = Field(ge=1, description="fleet size n for the Lemma-34 bound")
    window: float = Field(default=PLANNING_WINDOW, ge=0, description="planning window w (s)")
    epoch: float = Field(description="shared clock epoch (Unix s)")
    speed: float = Field(default=1.0, gt=0, description="fleet time runs this much faster")
    report: str | None = Field(default=None, description="write the report (JSON) here")
    record: str | None = Field(default=None, description="write a recording (.cobra) here")
    margin: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="the robots' planning margin (m, --margin): plans are judged with it, "
        "bodies' executed motion without it",
    )


def longest_path_s(env_spec: str) -> float:
    """R: the longest shortest path between two endpoints, in seconds at v_max."""
    env = load_environment(env_spec)
    best = 0.0
    ends = list(env.endpoints.values())
    for v in ends:
        d = shortest_lengths(env, v)
        best = max(best, max(d[w] for w in ends))
    return best / env.robot.vmax


SETTLE_S = 3.0
"""Wall s after a robot is back (or a replay came) before pairs with it are judged: its
publishers' caches answer within a heartbeat (:data:`fleet.bus.HEARTBEAT_S`) or two."""
MAX_HOLD_S = 30.0
"""Wall s a gone robot's pairs wait for it before it is judged by what is known of it."""

READY = "monitor: ready"
"""Printed (stderr) once subscribed: from then on no robot's message is missed."""


async def run(cfg: MonitorConfig) -> dict[str, object]:
    """Run until stopped; returns (and writes) the report."""
    keys = Keys(cfg.fleet)
    clock = SharedClock(cfg.epoch, cfg.speed)
    env = load_environment(cfg.env)
    core = MonitorCore(
        robots=cfg.robots,
        longest_path_s=longest_path_s(cfg.env),
        window=cfg.window,
        t0_of=lambda s, g: base_duration(env, s, g),
        # replays come within a few heartbeats (wall s) of a heal: fleet s at this speed
        settle=SETTLE_S * cfg.speed,
        max_hold=MAX_HOLD_S * cfg.speed,
        margin=cfg.margin,
    )
    bus = await open_bus_waiting(
        lambda: client_config("monitor", cfg.connect),
        lambda text: print(f"monitor: {text}", file=sys.stderr, flush=True),
    )
    put_alert = bus.publisher(keys.alerts)
    stop = asyncio.Event()
    recorder = None
    if cfg.record:
        meta = {"fleet": cfg.fleet, "robots": cfg.robots, "speed": cfg.speed, "epoch": cfg.epoch}
        recorder = Recorder(cfg.env, env.name, "fleet", meta)

    def publish(alerts: list[Alert]) -> None:
        for a in alerts:
            put_alert(to_json(a))
            print(f"monitor: ALERT {a.kind} {a.robots} {a.detail}", file=sys.stderr, flush=True)

    def guarded(
        model: type, decode: object, handler: object, owner: Callable[[str], str | None] = robot_of
    ) -> object:
        def cb(key: str, data: bytes) -> None:
            try:
                msg = decode(data, model)  # type: ignore[operator]
            except WireError as exc:
                print(f"monitor: ignored message on {key}: {exc}", file=sys.stderr)
                return
            claimed = getattr(msg, "robot", None)
            if claimed is not None and claimed != owner(key):  # a payload names its key
                publish(core.on_forged(key, owner(key), claimed, clock.now()))
                return
            publish(take(msg, handler, recorder))  # type: ignore[arg-type]

        return cb

    def missed(source: str, n: int) -> None:
        publish(core.on_missed(source, n, clock.now()))

    bus.subscribe_reliable(
        keys.all_trajectories,
        guarded(  # type: ignore[arg-type]
            TrajectoryMsg, unpack, lambda m: core.on_trajectory(m, clock.now())
        ),
        on_miss=missed,
    )
    bus.subscribe(keys.poses, guarded(Poses, unpack, core.on_poses))  # type: ignore[arg-type]
    bus.subscribe_reliable(
        keys.all_progress,
        guarded(Progress, unpack, core.on_progress),  # type: ignore[arg-type]
        on_miss=missed,
    )
    bus.subscribe_reliable(
        keys.all_events,
        guarded(Event, from_json, core.on_event),  # type: ignore[arg-type]
        on_miss=missed,
    )
    bus.subscribe(keys.token_log, guarded(TokenLog, unpack, core.on_token_log, sender_of))  # type: ignore[arg-type]

    alive: set[str] = set()

    def on_alive(key: str, is_alive: bool) -> None:
        robot = key.rsplit("/", 1)[-1]
        (alive.add if is_alive else alive.discard)(robot)
        if not is_alive:
            publish(core.on_robot_gone(robot, clock.now()))
        else:
            core.on_robot_alive(robot, clock.now())

    def on_task(key: str, data: bytes) -> None:
        # a task for a robot that is not in the fleet: nobody else would answer it
        robot = robot_of(key)
        if robot is None or robot in alive:
            return
        ev = Event(
            robot=robot,
            kind="rejected",
            t=clock.now(),
            reason=f"no robot {robot!r} is alive in fleet {cfg.fleet!r}",
        )
        bus.put(keys.events(robot), to_json(ev))

    bus.watch_alive(keys.all_alive, on_alive)

    def on_incarnation(key: str, is_alive: bool) -> None:
        robot = robot_of(key)
        if robot is not None:
            publish(core.on_incarnation(robot, sender_of(key), is_alive, clock.now()))

    bus.watch_alive(keys.incarnation(ANY, ANY), on_incarnation)
    bus.subscribe(keys.all_tasks, on_task)

    def on_control(key: str, data: bytes) -> None:
        try:
            if json.loads(data).get("cmd") == "stop":
                print(f"monitor: stop from operator {sender_of(key)}", file=sys.stderr)
                stop.set()
        except (ValueError, AttributeError):
            pass

    bus.subscribe(keys.control, on_control)
    print(READY, file=sys.stderr, flush=True)  # the launcher starts the robots after this
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        while not stop.is_set():
            publish(core.check_deadlines(clock.now()))
            publish(core.flush(clock.now()))  # checks held while replays came in
            try:
                await asyncio.wait_for(stop.wait(), timeout=0.5)
            except TimeoutError:
                pass
    finally:
        report = core.report(clock.now())
        if recorder is not None and cfg.record:
            _write_recording(recorder, core.alerts, cfg.record, clock.now())
        if cfg.report:
            tmp = Path(cfg.report + ".tmp")
            tmp.write_text(json.dumps(report, indent=1))
            tmp.replace(cfg.report)
        bus.close()
    return report


def take(msg: BaseModel, handler: Callable[[Any], list[Alert]], recorder: Any) -> list[Alert]:
    """One decoded message: the core's ``handler`` first, then the recording. A message the
    recording cannot hold is noted and left out of it; the core has seen it already."""
    alerts = handler(msg)
    if recorder is not None:
        try:
            recorder.add(msg)
        except ValueError as exc:  # pydantic's ValidationError is a ValueError
            print(f"monitor: not recorded: {type(msg).__name__}: {exc}".splitlines()[0],
                  file=sys.stderr)  # fmt: skip
    return alerts


def _write_recording(recorder: Recorder, alerts: list[Alert], path: str, now: float) -> None:
    for a in alerts:
        recorder.add(a)
    try:
        write_recording(path, recorder.finish(now))
    except OSError as exc:
        print(f"monitor: cannot write the recording {path}: {exc}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    cfg = config_or_exit(MonitorConfig, "simulator.monitor", __doc__, argv)
    if cfg is None:
        return 2
    asyncio.run(run(cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
