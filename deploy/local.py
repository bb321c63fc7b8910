"""Run a whole COBRA fleet on this machine: router, world, monitor, N agents, dispatcher.

    python deploy/local.py --env warehouse --robots 20 --tasks 4 --speed 2 --seed 1 \
        [--report out.json] [--no-dispatch] [--connect tcp/host:7447 | --link tcp/hostB:7447] \
        [--record run.cobra] [--summary-png tasks.png] [--view [--view-port 8080]]
    python deploy/local.py --env office.building.yaml --fleet-config tinyRobot_config.yaml

A site file (Open-RMF building or nav graph, map_server map, MovingAI grid) is imported
once, with ``--endpoints auto`` (as many of its spots as stay well-formed), and handed to
every child as project JSON in the log folder; tasks name the site's own waypoints.

Starts a Zenoh router (Python, router mode; linked to other routers with ``--link``) unless
``--connect`` names one to use instead, then the world,
the monitor and N agent processes (``r0`` … ``r{N-1}``, ``r0`` creates the token), waits
until every agent has joined, and issues the thesis task stream. Shows progress; stops every
child on Ctrl-C or failure; prints the summary; exits 0 only if every task finished with no
collision and no missed deadline.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agents.process import ready_line  # noqa: E402
from agents.robot import RobotConfig  # noqa: E402
from agents.view import VIEW_PLANNERS  # noqa: E402
from deploy.dispatcher import Dispatcher  # noqa: E402
from deploy.router import READY as ROUTER_READY  # noqa: E402
from execution.delays import add_delay_args  # noqa: E402
from fleet.acl import CERTS_ENV, operator_name, tls_endpoint  # noqa: E402
from fleet.bus import PORT, EndpointError, check_endpoint, client_config, open_bus  # noqa: E402
from fleet.clock import SharedClock  # noqa: E402
from fleet.keys import Keys  # noqa: E402
from fleet.messages import Event  # noqa: E402
from planner.environment import MARGIN, EnvError, Environment, with_margin  # noqa: E402
from planner.envjson import load_environment  # noqa: E402
from planner.planners import DEFAULT_PLANNER, PLANNERS, PLANNING_WINDOW  # noqa: E402
from planner.terp import DELTA  # noqa: E402
from planner.wellformed import check_well_formed, largest_margin  # noqa: E402
from simulator.monitor import READY as MONITOR_READY  # noqa: E402
from simulator.world import READY as WORLD_READY  # noqa: E402

PY = sys.executable


def _pdeathsig() -> None:
    """In the child: die with SIGTERM when the launcher dies (no orphans)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


CHILD_ENV = {"MALLOC_ARENA_MAX": "2"}
"""Defaults for the children's environment (the caller's environment wins): two malloc
arenas instead of one per thread keeps each agent's resident memory smaller."""


OBSERVER_NICE = 5
"""How much lower the CPU priority of world and monitor is than the agents'. They observe
and are off the robots' control path; on a shared host (50 agents on 2 cores) their checks
of each new trajectory otherwise compete with the next token handover. Deployed, they run
on machines of their own."""


STARTING = 4
"""Agents starting up at once. Start-up (imports, site, planner tables) is CPU-bound, so
starting 50 at once on 2 cores is not faster than 4 at a time, but it made the first
robots join through the token while 50 processes competed for the CPU (the slowest
handovers of a run)."""


class Children:
    """Child processes with log files; all stopped on exit."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.offsets: dict[str, int] = {}
        """Where each child's log stood when it was last started (its own lines follow)."""
        self.env: dict[str, str] = {}
        """Set for every child started from now on (over the caller's environment)."""

    def start(self, name: str, args: list[str], nice: int = 0) -> subprocess.Popen[bytes]:
        """Start ``args`` as child ``name``, output to ``logdir/name.log``; ``nice`` lowers
        its CPU priority by that much."""

        def pre() -> None:
            _pdeathsig()
            if nice:
                os.nice(nice)

        # append: a restarted child keeps the log of its predecessor
        log = open(self.logdir / f"{name}.log", "ab")  # noqa: SIM115 - lives with the child
        self.offsets[name] = log.tell()
        p = subprocess.Popen(
            args,
            env=CHILD_ENV | dict(os.environ) | self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=pre,
        )
        self.procs[name] = p
        return p

    def wait_ready(self, name: str, marker: str, timeout: float = 120.0) -> None:
        """Wait until child ``name`` printed ``marker`` in its log (since it was last
        started: a restarted child's predecessor does not count); RuntimeError if it died
        or took longer than ``timeout`` s."""
        log = self.logdir / f"{name}.log"
        end = time.monotonic() + timeout
        while marker not in self.log_since_start(name):
            if self.procs[name].poll() is not None:
                raise RuntimeError(f"{name} exited during start-up (see {log})")
            if time.monotonic() > end:
                raise RuntimeError(f"{name} was not ready after {timeout:.0f} s (see {log})")
            time.sleep(0.1)

    def log_since_start(self, name: str) -> str:
        """What child ``name`` wrote to its log since it was last started."""
        with open(self.logdir / f"{name}.log", "rb") as f:
            f.seek(self.offsets.get(name, 0))
            return f.read().decode(errors="replace")

    def dead(self) -> list[str]:
        """Children that exited."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def usage(self, prefix: str) -> dict[str, float]:
        """RSS (MB) and CPU seconds of the live children named ``prefix<number>``."""
        rss: list[float] = []
        pss: list[float] = []
        cpu: list[float] = []
        tick = os.sysconf("SC_CLK_TCK")
        for n, p in self.procs.items():
            if not (n.startswith(prefix) and n[len(prefix) :].isdigit()) or p.poll() is not None:
                continue
            try:
                status = Path(f"/proc/{p.pid}/status").read_text()
                kb = next(int(x.split()[1]) for x in status.splitlines() if x.startswith("VmRSS"))
                roll = Path(f"/proc/{p.pid}/smaps_rollup").read_text()
                pss_kb = next(int(x.split()[1]) for x in roll.splitlines() if x.startswith("Pss:"))
                pss.append(pss_kb / 1024)
                stat = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                rss.append(kb / 1024)
                cpu.append((int(stat[11]) + int(stat[12])) / tick)
            except (OSError, StopIteration, ValueError):
                continue
        if not rss:
            return {}
        return {
            "processes": len(rss),
            "rss_mb_mean": float(np.mean(rss)),
            "rss_mb_max": float(np.max(rss)),
            "pss_mb_mean": float(np.mean(pss)),
            "cpu_s_mean": float(np.mean(cpu)),
            "cpu_s_total": float(np.sum(cpu)),
        }

    def stop_all(self, grace: float = 3.0) -> None:
        """SIGTERM every child, then SIGKILL what is left after ``grace`` s."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        end = time.time() + grace
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, end - time.time()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def spawn_fleet(
    kids: Children,
    env: str,
    starts: dict[str, str],
    connect: str,
    epoch: float,
    speed: float,
    fleet: str,
    report_path: Path,
    window: float = PLANNING_WINDOW,
    delta: float = DELTA,
    adaptive: bool = False,
    planner: str = DEFAULT_PLANNER,
    start_router: bool = True,
    links: Sequence[str] = (),
    record: str | None = None,
    state_dir: Path | None = None,
    observer_nice: int = OBSERVER_NICE,
    world_extra: list[str] | None = None,
    use_progress: bool = False,
    margin: float = MARGIN,
    bodies: str = "world",
    testbot_extra: Sequence[str] = (),
    ros_domain: int | None = None,
    skew: Mapping[str, float] | None = None,
    body_switching: str = "off",
    speculative: bool = RobotConfig.speculative,
) -> str:
    """Start router (optional), world, monitor and one agent per ``starts`` entry; world
    and monitor run ``observer_nice`` below the agents' CPU priority. Returns the router
    endpoint (with ``start_router`` and port 0, the free port the router took); the
    router links to the routers ``links``. ``bodies="ros2"``: no world; one ROS 2 test
    robot per agent instead (:func:`start_testbots`, ``testbot_extra`` its options),
    each agent drives and reads its own (``--body ros2``). ``skew``: robot → its
    computer's clock offset (s), passed to its agent and its test robot (fault injection);
    ``speculative``: the agents plan while they wait for the token (False: on grant)."""
    skew = dict(skew or {})
    if start_router:
        connect = start_router_on(kids, connect, links=links)
    common = component_args(fleet, connect, epoch, speed)
    radius = with_margin(load_environment(env), margin).robot.radius
    if bodies == "ros2":
        start_testbots(kids, env, starts, testbot_extra, ros_domain, wait=False, skew=skew)
    else:
        world = [PY, "-m", "simulator.world", *common, "--delta", repr(delta)]
        world += ["--radius", repr(radius), *(world_extra or [])]
        kids.start("world", world, nice=observer_nice)
    kids.start(
        "monitor",
        [
            PY,
            "-m",
            "simulator.monitor",
            *common,
            "--env",
            env,
            "--robots",
            str(len(starts)),
            "--window",
            repr(window),
            "--report",
            str(report_path),
            *(["--record", str(Path(record).resolve())] if record else []),
            *(["--margin", repr(margin)] if margin else []),
        ],
        nice=observer_nice,
    )
    # the robots publish from their first second on (joins): the observers must listen
    if bodies == "ros2":
        from ros2_edge.testbot import READY as TESTBOT_READY

        for robot in starts:  # they started up while the monitor did
            kids.wait_ready(f"bot-{robot}", TESTBOT_READY)
    else:
        kids.wait_ready("world", WORLD_READY)
    kids.wait_ready("monitor", MONITOR_READY)
    time.sleep(0.2)  # their subscriptions reach the router
    starting: list[str] = []  # at most STARTING agents start up at once
    for i, (robot, start) in enumerate(starts.items()):
        while len(starting) >= STARTING:
            first = starting.pop(0)
            kids.wait_ready(first, ready_line(first))
        extra = ["--window", repr(window), "--delta", repr(delta), "--planner", planner]
        extra += ["--adaptive"] if adaptive else []
        extra += ["--use-progress"] if use_progress else []
        extra += ["--speculative" if speculative else "--no-speculative"]
        extra += ["--margin", repr(margin)] if margin else []
        extra += ["--body", "ros2"] if bodies == "ros2" else []
        extra += ["--body-switching", body_switching] if body_switching != "off" else []
        extra += ["--clock-offset", repr(skew[robot])] if robot in skew else []
        if i == 0:  # the genesis robot creates the token with the fleet's roster
            extra += genesis_args(starts)
        args = agent_args(robot, start, env, connect, epoch, speed, fleet, state_dir, extra)
        kids.start(robot, args)
        starting.append(robot)
    return connect


def start_testbots(
    kids: Children,
    env: str,
    starts: Mapping[str, str],
    extra: Sequence[str] = (),
    domain: int | None = None,
    wait: bool = True,
    skew: Mapping[str, float] | None = None,
) -> None:
    """One ROS 2 test robot per robot (``bot-<robot>``), at its start endpoint, as fast as
    the site's plans (its v_max), in ROS domain ``domain`` (None: a random one) on
    localhost only (set in ``kids.env`` for every child from now on); waits until all
    are up (``wait``)."""
    from ros2_edge.ros import local_ros_env
    from ros2_edge.testbot import READY as TESTBOT_READY

    e = load_environment(env)
    kids.env.update(local_ros_env(domain))
    for robot, start in starts.items():
        x, y = e.endpoint_position(start)
        args = [PY, "-m", "ros2_edge.testbot", "--robot", robot, "--x", repr(x), "--y", repr(y)]
        args += ["--v-max", repr(e.robot.vmax), "--seed", str(len(kids.procs)), *extra]
        args += ["--clock-offset", repr(skew[robot])] if skew and robot in skew else []
        kids.start(f"bot-{robot}", args)
    if wait:
        for robot in starts:
            kids.wait_ready(f"bot-{robot}", TESTBOT_READY)


def genesis_args(starts: Mapping[str, str], acceptors: Sequence[str] = ()) -> list[str]:
    """The genesis robot's arguments: the roster (every robot and where it stands) and,
    if given, the acceptor set (else the first five members by name)."""
    out = ["--genesis"] + [f"--roster={r}={e}" for r, e in starts.items()]
    return out + [f"--acceptors={a}" for a in acceptors]


def start_router_on(
    kids: Children, listen: str, name: str = "router", links: Sequence[str] = ()
) -> str:
    """Start our router on ``listen`` and wait until it listens; returns its endpoint
    (port 0: the free port it took, so no one races for a port). RuntimeError if it
    cannot start (say, the port is taken)."""
    log = kids.logdir / f"{name}.log"
    seen = log.read_text(errors="replace").count(ROUTER_READY) if log.exists() else 0
    kids.start(name, router_args(listen, links))
    end = time.monotonic() + 30.0
    while True:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ROUTER_READY in ln]
        if len(lines) > seen:
            return lines[-1].split(ROUTER_READY, 1)[1].split(",")[0].strip()
        if kids.procs[name].poll() is not None:
            raise RuntimeError(f"the router could not start on {listen} (see {log})")
        if time.monotonic() > end:
            raise RuntimeError(f"the router did not listen after 30 s (see {log})")
        time.sleep(0.05)


def component_args(fleet: str, connect: str, epoch: float, speed: float) -> list[str]:
    """The flags every component takes: its fleet, router, fleet clock epoch and speed."""
    return ["--fleet", fleet, "--connect", connect, "--epoch", repr(epoch), "--speed", repr(speed)]


def router_args(connect: str, links: Sequence[str] = (), lease_ms: int | None = None) -> list[str]:
    """Command line of our router on ``connect``, linked to the routers ``links``, with
    its links' lease ``lease_ms`` (secured when ``$COBRA_ZENOH_CERTS`` is set)."""
    creds = os.environ.get(CERTS_ENV)
    args = [PY, "-m", "deploy.router", "--listen", connect]
    args += [x for link in links for x in ("--connect", link)]
    args += ["--lease-ms", str(lease_ms)] if lease_ms is not None else []
    return args + (["--secure", creds] if creds else [])


def agent_args(
    robot: str,
    start: str,
    env: str,
    connect: str,
    epoch: float,
    speed: float,
    fleet: str,
    state_dir: Path | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """Command line of agent ``robot`` (as first started, or restarted with the same id)."""
    args = [PY, "-m", "agents", "--id", robot, "--env", env, "--start", start]
    args += component_args(fleet, connect, epoch, speed)
    if state_dir is not None:
        args += ["--state-dir", str(state_dir)]
    return args + list(extra)


def parse(argv: list[str] | None) -> argparse.Namespace:
    """Command line."""
    p = argparse.ArgumentParser(
        prog="python deploy/local.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--env",
        default="warehouse",
        help="the site: built-in name (hall, office, warehouse, warehouse-xl), ICAPS .xml, "
        "project .json, or a site file (.building.yaml, nav graph, map.yaml, .map) "
        "(default warehouse)",
    )
    p.add_argument(
        "--fleet-config", default=None, help="Open-RMF fleet config for a site file (footprint)"
    )
    p.add_argument(
        "--robots", type=int, default=10, help="agents r0 … r{N-1}, one process each (default 10)"
    )
    p.add_argument(
        "--tasks",
        type=int,
        default=4,
        help="tasks per robot of the thesis task stream (default 4; none with --no-dispatch)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="fleet clock speed: fleet seconds per wall second (default 1; 2 = twice as fast)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="where robots start, the task stream, delays (default 1)",
    )
    p.add_argument(
        "--fleet", default="demo", help="fleet name: keys cobra/<fleet>/… (default demo)"
    )
    p.add_argument("--report", default=None, help="write the summary as JSON here")
    p.add_argument(
        "--no-dispatch",
        action="store_true",
        help="no task stream: send tasks yourself (cobra task put); runs until --timeout or Ctrl-C",
    )
    p.add_argument("--connect", default=None, help="use this router instead of starting one")
    p.add_argument(
        "--link",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="the router we start links to this other router (repeatable): one fleet over "
        "several hosts",
    )
    p.add_argument(
        "--port", type=int, default=PORT, help="port of the router we start (0: any free port)"
    )
    p.add_argument(
        "--window",
        type=float,
        default=PLANNING_WINDOW,
        help=f"planning window w: a robot departs w fleet s after it got the token "
        f"(default {PLANNING_WINDOW:g})",
    )
    p.add_argument(
        "--adaptive",
        action="store_true",
        help="adaptive planning window: start at one δ, double while planning is late",
    )
    p.add_argument(
        "--planner",
        choices=PLANNERS,
        default=DEFAULT_PLANNER,
        help="every robot's best-response planner",
    )
    p.add_argument("--delta", type=float, default=DELTA, help="TERP time step δ (s)")
    p.add_argument(
        "--margin",
        type=float,
        default=MARGIN,
        help=f"safety margin (m) added to the robot radius in planning and in the judge "
        f"(default {MARGIN:g})",
    )
    p.add_argument(
        "--allow-ill-formed",
        action="store_true",
        help="run a site that is not well-formed for the robots (with margin) anyway, with a "
        "warning: robots may then wait for each other for ever (cobra env check)",
    )
    p.add_argument(
        "--use-progress",
        action="store_true",
        help="agents read the bodies' progress: plan around late robots (TERP only), "
        "a task is done when the body arrives",
    )
    p.add_argument(
        "--speculative",
        action=argparse.BooleanOptionalAction,
        default=RobotConfig.speculative,
        help="robots plan their next task while they wait for the token, and the grant "
        "commits it if still valid (--no-speculative: they plan once they hold it)",
    )
    p.add_argument(
        "--first-delay",
        type=float,
        default=30.0,
        help="first tasks come after a random delay in [0, this] s",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=600.0,
        help="give up after this fleet time (--no-dispatch: stop then), default 600 s",
    )
    p.add_argument(
        "--observer-nice",
        type=int,
        default=OBSERVER_NICE,
        help="world and monitor run this much lower in CPU priority than the agents (0: same)",
    )
    p.add_argument(
        "--bodies",
        choices=("world", "ros2"),
        default="world",
        help="who moves the bodies: the world process, or one ROS 2 test robot per robot "
        "(pip install '.[ros2]'; real time: --speed 1; docs/ROS2.md)",
    )
    p.add_argument(
        "--body-switching",
        choices=("off", "yield"),
        default="off",
        help="--bodies ros2: 'yield' lets a late robot give a meeting to one it would hold "
        "(switchable order on the robots' own graphs)",
    )
    p.add_argument(
        "--ros-domain",
        type=int,
        default=None,
        help="--bodies ros2: the ROS domain id (default: a random one, so parallel fleets "
        "do not hear each other)",
    )
    p.add_argument(
        "--skew",
        action="append",
        default=[],
        metavar="ROBOT=SECONDS",
        help="fault injection: ROBOT's computer clock runs SECONDS ahead (negative: behind), "
        "its agent's and (--bodies ros2) its test robot's; it should stop departing and say "
        "so (a 'clock' event). The run is done when the other robots' tasks are",
    )
    add_delay_args(p, "precedence", "the world moves bodies")
    p.add_argument("--logdir", default=None, help="children's logs (default: a temp folder)")
    p.add_argument("--record", default=None, help="the monitor writes a recording here (.cobra)")
    p.add_argument("--summary-png", default=None, help="per-task summary picture (PNG)")
    p.add_argument("--view", action="store_true", help="serve a live web view of the fleet")
    p.add_argument("--view-port", type=int, default=0, help="live view HTTP port (0: any free)")
    p.add_argument(
        "--view-read-only", action="store_true",
        help="the live view only watches (default: an operator's console, as cobra view)",
    )  # fmt: skip
    p.add_argument(
        "--secure",
        nargs="?",
        const="",
        default=None,
        metavar="CERTS_DIR",
        help="mutual TLS and access control by certificate: every child connects with its "
        "own; the certificates of CERTS_DIR (cobra secure init, for a fleet over several "
        "hosts) or, without it, a fresh fleet CA in the log folder (certs/)",
    )
    a = p.parse_args(argv)
    given = [("--connect", a.connect)] if a.connect else []
    for flag, endpoint in given + [("--link", e) for e in a.link]:
        try:
            check_endpoint(endpoint)
        except EndpointError as exc:
            p.error(f"{flag}: {exc}")
    a.skew = _skews(p, a.skew, a.robots)
    if not 0 <= a.observer_nice <= 19:
        p.error(f"--observer-nice must be between 0 and 19, not {a.observer_nice}")
    try:
        from execution.delays import DelayConfig

        DelayConfig.parse(a.delay_stops, a.delay_slow, a.delay_stop, a.seed)
    except ValueError as exc:
        p.error(str(exc))
    if not 0.0 <= a.margin < float("inf"):
        p.error(f"--margin must be a finite number of metres >= 0, not {a.margin:g}")
    if a.use_progress and a.planner not in VIEW_PLANNERS:
        p.error(f"--use-progress needs --planner {' or '.join(VIEW_PLANNERS)} (not {a.planner})")
    if a.body_switching != "off" and a.bodies != "ros2":
        p.error("--body-switching is for --bodies ros2 (the world switches with --execution)")
    if a.bodies == "ros2":
        if a.speed != 1.0:
            p.error("--bodies ros2 runs in real time: --speed 1")
        if a.delay_stops or a.delay_slow or a.delay_stop:
            p.error("--bodies ros2: delays are the world's (stop a test robot instead)")
        from ros2_edge.ros import missing

        if (why := missing()) is not None:
            p.error(f"--bodies ros2: {why}")
    if a.execution == "plan" and (a.delay_stops or a.delay_slow or a.delay_stop):
        p.error("--execution plan moves bodies exactly as planned: no delays")
    return a


def _skews(p: argparse.ArgumentParser, specs: list[str], robots: int) -> dict[str, float]:
    """``--skew ROBOT=SECONDS`` options as a mapping (parser error if malformed)."""
    out: dict[str, float] = {}
    for spec in specs:
        robot, _, sec = spec.partition("=")
        try:
            off = float(sec)
        except ValueError:
            off = float("nan")
        if robot not in {f"r{i}" for i in range(robots)} or not math.isfinite(off):
            p.error(f"--skew wants ROBOT=SECONDS with a robot r0..r{robots - 1}, not {spec!r}")
        out[robot] = off
    return out


def world_args(a: argparse.Namespace) -> list[str]:
    """The world's execution and delay options from ours."""
    out = ["--execution", a.execution, "--delay-seed", str(a.seed)]
    out += ["--delay-stops", a.delay_stops] if a.delay_stops else []
    out += ["--delay-slow", repr(a.delay_slow)] if a.delay_slow else []
    for s in a.delay_stop:
        out += ["--delay-stop", s]
    return out


def import_site(spec: str, fleet_config: str | None, logdir: Path) -> str:
    """A site file's import (well-formed endpoints) saved as JSON in ``logdir``; its path.

    Built-in names and .xml/.json files are returned unchanged.
    """
    from planner.envfile import save_env_json
    from planner.sites import SiteOptions, is_site_file, load_site, parse_spec

    path, extra = parse_spec(spec)
    if not is_site_file(path):
        if fleet_config:
            raise EnvError("--fleet-config applies to site files (.yaml, .map) only")
        return spec
    opts = SiteOptions(fleet_config=fleet_config, endpoints="auto").with_(**extra)
    imp = load_site(path, opts)
    for note in imp.notes:
        print(f"site: {note}", flush=True)
    out = logdir / "site.json"
    save_env_json(imp.env, out)
    return str(out)


def _certs(given: Path | None, logdir: Path, fleet: str, robots: list[str]) -> Path:
    """The certificates folder of a secured run: ``given`` (it must be ``fleet``'s and
    hold every robot and the operator), or a fresh CA in ``logdir/certs``."""
    from fleet.acl import Manifest, cert_path

    if given is None:
        from deploy.certs import init

        init(logdir / "certs", fleet, robots, [operator_name()])
        return logdir / "certs"
    try:
        m = Manifest.load(given)
    except (OSError, ValueError) as exc:
        raise EnvError(f"--secure {given}: {exc}".splitlines()[0]) from None
    missing = [r for r in robots if r not in m.robots]
    if m.fleet != fleet or missing or not cert_path(given, operator_name()).is_file():
        raise EnvError(
            f"--secure {given}: its fleet is {m.fleet!r} with robots "
            f"{', '.join(m.robots)}; this run needs fleet {fleet!r}, robots "
            f"{', '.join(robots)} and operator {operator_name()!r}"
        )
    return given


def site_label(spec: str) -> str:
    """How the launcher names a site: a built-in by its name, a file by its file name (a
    project JSON exported from ``hall`` and edited still says ``hall`` inside)."""
    from planner.sites import parse_spec

    path, _ = parse_spec(spec)
    return Path(path).name if Path(path).exists() else spec


def checked_site(
    env: Environment, margin: float, label: str, spec: str, allow: bool = False
) -> Environment:
    """``env`` with robots ``margin`` m wider, if it is a well-formed infrastructure for
    them (else robots may wait for each other for ever); otherwise EnvError, or with
    ``allow`` a warning on stderr and the site as it is."""
    wide = with_margin(env, margin)
    rep = check_well_formed(wide, max_reported=0)
    if rep.connected and rep.failing_pairs == 0:
        return wide
    radius = f"{wide.robot.radius:g} m" + (
        f" ({env.robot.radius:g} + margin {margin:g})" if margin else ""
    )
    why = (
        "its roadmap is not connected"
        if not rep.connected
        else f"{rep.failing_pairs} endpoint pairs cannot be joined past parked robots"
    )
    text = f"{label} is not well-formed for robots of radius {radius}: {why}"
    if margin and rep.connected:
        text += f" (the largest margin it allows is {largest_margin(env, margin):.2f} m)"
    if not allow:
        raise EnvError(f"{text}; cobra env check {spec} says which; --allow-ill-formed runs it")
    print(
        f"local.py: WARNING: {text}: robots may wait for each other for ever",
        file=sys.stderr,
        flush=True,
    )
    return wide


async def launch(a: argparse.Namespace) -> int:
    """Run the fleet; returns the exit status."""
    t_launch = time.time()
    made = a.logdir is None or not Path(a.logdir).exists()
    logdir = Path(a.logdir or tempfile.mkdtemp(prefix="cobra-run-"))
    logdir.mkdir(parents=True, exist_ok=True)
    label = site_label(a.env)
    try:
        spec, a.env = a.env, import_site(a.env, a.fleet_config, logdir)
        env = checked_site(load_environment(a.env), a.margin, label, spec, a.allow_ill_formed)
        if not 1 <= a.robots <= len(env.endpoints):
            raise EnvError(f"--robots must be 1..{len(env.endpoints)} for {label}")
        if a.speed <= 0 or a.tasks < 0:
            raise EnvError("--speed must be positive and --tasks non-negative")
        try:
            keys = Keys(a.fleet)
        except ValueError as exc:
            raise EnvError(f"--fleet: {exc}") from None
        rng = np.random.default_rng(a.seed)
        names = env.endpoint_names
        starts = {
            f"r{i}": names[int(k)]
            for i, k in enumerate(rng.choice(len(names), size=a.robots, replace=False))
        }
        connect = a.connect or f"tcp/127.0.0.1:{a.port}"
        if a.secure is not None:
            certs = _certs(Path(a.secure) if a.secure else None, logdir, a.fleet, list(starts))
            os.environ[CERTS_ENV] = str(certs)  # inherited by every child
            connect = tls_endpoint(connect)
    except EnvError:
        if made:  # a refused start leaves no empty run folder behind
            shutil.rmtree(logdir, ignore_errors=True)
        raise
    kids = Children(logdir)
    epoch = time.time()
    clock = SharedClock(epoch, a.speed)
    report_path = logdir / "monitor-report.json"
    stream = "no task stream (--no-dispatch)" if a.no_dispatch else f"{a.tasks} tasks each"
    print(
        f"cobra fleet: {a.robots} robots on {label}, {stream}, speed "
        f"{a.speed:g}x; logs in {logdir}" + (" (secure)" if a.secure is not None else ""),
        flush=True,
    )
    started: float | None = None
    disp_joined: list[float] = []
    bots: dict[str, float] = {}
    try:
        connect = spawn_fleet(
            kids,
            a.env,
            starts,
            connect,
            epoch,
            a.speed,
            a.fleet,
            report_path,
            window=a.window,
            delta=a.delta,
            adaptive=a.adaptive,
            planner=a.planner,
            start_router=not a.connect,
            links=a.link,
            record=a.record,
            state_dir=logdir / "state",
            observer_nice=a.observer_nice,
            world_extra=world_args(a),
            use_progress=a.use_progress,
            speculative=a.speculative,
            margin=a.margin,
            bodies=a.bodies,
            ros_domain=a.ros_domain,
            body_switching=a.body_switching,
            skew=a.skew,
        )
        started = time.time() - t_launch
        if not a.connect:
            print(f"router on {connect} (zenoh --connect {connect} ...)", flush=True)
        bus = await open_bus(client_config(operator_name(), [connect]))
        console = None
        if a.view:
            from viz.console import Console
            from viz.console_page import install
            from viz.live import LiveView

            view = LiveView(env)
            if not a.view_read_only:  # the launcher's own session is the operator's
                console = Console(keys, [connect], env, operator=operator_name())
                install(view, console)
            view.attach(bus.subscribe_reliable, keys)
            print(f"live view: {view.start(a.view_port)}", flush=True)
            if console is not None:
                console.start(bus)
                print(f"  (the page acts as operator {operator_name()}: pause, stop, tasks)")
        counts = {"accepted": 0, "rejected": 0, "arrived": 0, "cancelled": 0}
        inline = sys.stdout.isatty() and not a.no_dispatch  # the progress line is redrawn

        def on_event(ev: Event) -> None:
            if ev.kind in counts:
                counts[ev.kind] += 1
            if ev.kind == "rejected":
                print(("\n" if inline else "") + rejected_line(ev), flush=True)

        disp = Dispatcher(
            bus,
            keys,
            clock,
            names,
            starts,
            tasks=a.tasks,
            seed=a.seed,
            first_delay=a.first_delay,
            dispatch=not a.no_dispatch,
            on_event=on_event,
        )
        disp.start()

        async def joined() -> None:
            await disp.all_joined.wait()
            disp_joined.append(time.time() - t_launch)

        waiter = asyncio.ensure_future(joined())
        runner = asyncio.ensure_future(disp.run())
        status = await follow(a, kids, disp, counts, clock, connect, t_launch)
        usage = kids.usage("r")
        bots = kids.usage("bot-r")
        bus.put(keys.control_by(operator_name()), json.dumps({"cmd": "stop"}).encode())
        for _ in range(100):
            if report_path.exists():
                break
            await asyncio.sleep(0.1)
        runner.cancel()
        waiter.cancel()
        if a.view:
            view.stop()
        if console is not None:
            console.close()
        bus.close()
    finally:
        kids.stop_all()
    if not report_path.exists():
        print("cobra fleet: the monitor wrote no report (see its log)", file=sys.stderr)
        return 1
    rep = json.loads(report_path.read_text())
    rep["agents"] = usage
    rep["started_s"] = started
    rep["joined_s"] = disp_joined[0] if disp_joined else None
    if a.bodies == "ros2":
        rep["testbots"] = bots
        rep["ros_domain"] = kids.env.get("ROS_DOMAIN_ID")
    rep["robots"] = a.robots
    rep["env"] = label
    rep["speed"] = a.speed
    rep["status"] = status
    if a.skew:
        rep["skew"] = a.skew
        rep["skewed_tasks_done"] = {
            r: sum(1 for t in rep["tasks"] if t.get("robot") == r and t.get("arrival") is not None)
            for r in a.skew
        }
    _summary(rep)
    if a.report:
        Path(a.report).write_text(json.dumps(rep, indent=1))
        print(f"wrote {a.report}")
    if a.summary_png:
        from viz.plots import plot_run_summary

        plot_run_summary(rep["tasks"], a.summary_png, title=f"{label}: {a.robots} robots")
        print(f"wrote {a.summary_png}")
    if a.record and Path(a.record).exists():
        print(f"wrote {a.record}")
    ok = (
        rep["tasks_completed"] == rep["tasks_total"] == a.robots * a.tasks
        and rep["collisions"] == 0
        and rep["missed_deadlines"] == 0
    )
    if a.no_dispatch or a.skew:  # (skewed: the others' tasks are done, see _progress)
        ok = rep["collisions"] == 0 and rep["missed_deadlines"] == 0
    return 0 if ok and status == "done" else 1


def rejected_line(ev: Event) -> str:
    """The launcher's line for a robot's ``rejected`` event (a task it could not read has
    no id)."""
    what = f"task {ev.task_id}" if ev.task_id else "a task"
    return f"{ev.robot} rejected {what}: {ev.reason}"


def ready_note(a: argparse.Namespace, joined: int, after_s: float, connect: str) -> str:
    """The line saying every robot joined: what comes next (the task stream, or how to
    send tasks yourself)."""
    head = f"fleet ready: {joined}/{a.robots} robots joined after {after_s:.1f} s"
    if a.no_dispatch:
        return f"{head}; send tasks: cobra task put r0 GOAL --connect {connect} --fleet {a.fleet}"
    return f"{head}; issuing {a.robots * a.tasks} tasks"


def progress_line(a: argparse.Namespace, t: float, joined: int, counts: Mapping[str, int]) -> str:
    """The progress line: with the task stream, done of its total; without
    (``--no-dispatch``), what the robots were sent."""
    head = f"  t={t:7.1f} s  joined {joined}/{a.robots}  "
    if a.no_dispatch:
        return head + (
            f"tasks accepted {counts['accepted']}, done {counts['arrived']}, "
            f"rejected {counts['rejected']}, cancelled {counts['cancelled']}"
        )
    return (
        head + f"tasks done {counts['arrived']}/{a.robots * a.tasks}  rejected {counts['rejected']}"
    )


async def follow(
    a: argparse.Namespace,
    kids: Children,
    disp: Dispatcher,
    counts: dict[str, int],
    clock: SharedClock,
    connect: str,
    t_launch: float,
) -> str:
    """Show the run's progress until it ends: ``done`` (every task of the stream arrived;
    ``--no-dispatch``: ``--timeout`` reached), ``timeout`` or ``child-died``. Says once
    when every robot has joined (``fleet ready``)."""
    total = a.robots * a.tasks
    start = time.time()
    inline = sys.stdout.isatty() and not a.no_dispatch  # one line, redrawn
    last_state: tuple[int, ...] = ()
    last_print = 0.0
    ready = False
    while True:
        dead = kids.dead()
        if dead:
            print(
                f"\ncobra fleet: {', '.join(dead)} exited early (logs in {kids.logdir})",
                file=sys.stderr,
            )
            return "child-died"
        joined = len(disp.joined)
        line = progress_line(a, clock.now(), joined, counts)
        state = (joined, *counts.values())
        if inline:
            print("\r" + line, end="", flush=True)
        elif a.no_dispatch:  # a line when something changed: the user types meanwhile
            if state != last_state:
                print(line, flush=True)
        elif time.time() - last_print > 5.0:
            print(line, flush=True)
            last_print = time.time()
        last_state = state
        if not ready and disp.all_joined.is_set():
            ready = True
            note = ready_note(a, joined, time.time() - t_launch, connect)
            print(("\n" if inline else "") + note, flush=True)
        if not a.no_dispatch and a.skew and joined == a.robots and _others_done(disp, a.skew):
            print(flush=True)  # the skewed robots' tasks wait: they must not depart
            return "done"
        if not a.no_dispatch and counts["arrived"] >= total and joined == a.robots:
            print(flush=True)
            return "done"
        if clock.now() > a.timeout or time.time() - start > a.timeout / a.speed + 120:
            if a.no_dispatch:
                print(f"cobra fleet: --timeout {a.timeout:g} s reached, stopping", flush=True)
                return "done"
            print("\ncobra fleet: timed out", file=sys.stderr)
            return "timeout"
        await asyncio.sleep(0.5)


def _others_done(disp: Dispatcher, skew: Mapping[str, float]) -> bool:
    """Has every robot not in ``skew`` done all its tasks?"""
    return all(
        disp.remaining[r] <= 0 and not disp.open[r] and not disp.sent[r]
        for r in disp.starts
        if r not in skew
    )


def _summary(rep: dict[str, Any]) -> None:
    def f(x: Any, fmt: str = "{:.1f}") -> str:
        return "-" if x is None else fmt.format(x)

    rows = rep["tasks"]
    travel = [r["travel_prolongation"] for r in rows if r["travel_prolongation"] is not None]
    print(f"tasks        : {rep['tasks_completed']}/{rep['tasks_total']} completed")
    print(
        f"collisions   : {rep['collisions']}   missed deadlines: {rep['missed_deadlines']}   "
        f"window violations: {rep['window_violations']}   token overlaps: "
        f"{rep['token_overlaps']}"
    )
    print(
        f"token        : {rep['handovers']} handovers, "
        f"p50 {f(rep['token_handover_p50_ms'], '{:.2f}')} ms, "
        f"p99 {f(rep['token_handover_p99_ms'], '{:.2f}')} ms, mean wait "
        f"{f(rep['mean_token_wait_ms'])} ms"
    )
    if rep.get("handovers_after_join"):
        print(
            f"  after join : {rep['handovers_after_join']} handovers, "
            f"p50 {f(rep['token_handover_after_join_p50_ms'], '{:.2f}')} ms, "
            f"p99 {f(rep['token_handover_after_join_p99_ms'], '{:.2f}')} ms"
        )
    if rep.get("commits"):
        speed = float(rep.get("speed") or 1.0)  # the robots time commits in fleet time
        p50, p99 = (None if x is None else x / speed for x in (rep["commit_p50_ms"],
                                                               rep["commit_p99_ms"]))  # fmt: skip
        print(
            f"commits      : {rep['commits']} (release -> chosen by a majority), "
            f"p50 {f(p50, '{:.2f}')} ms, p99 {f(p99, '{:.2f}')} ms"
        )
    if travel:
        print(f"prolongation : travel mean {np.mean(travel):.2f} s")
    if rep.get("body_judged_until") is not None:
        print(
            f"bodies       : {rep.get('body_collisions', 0)} collisions of executed motion "
            f"(judged until t={rep['body_judged_until']:.1f} s), "
            f"{rep.get('delayed_events', 0)} delayed events"
        )
    ag = rep.get("agents") or {}
    if ag:
        print(
            f"agents       : RSS mean {ag['rss_mb_mean']:.0f} MB (max {ag['rss_mb_max']:.0f}),"
            f" PSS mean {ag.get('pss_mb_mean', 0):.0f} MB, CPU mean {ag['cpu_s_mean']:.1f} s"
        )


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse(argv)
    try:
        return asyncio.run(launch(a))
    except EnvError as exc:
        print(f"local.py: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a child that could not start (its log says why)
        print(f"local.py: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ninterrupted; children stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
