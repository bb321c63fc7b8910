"""``cobra replay`` (GIF/MP4/HTML/PNG from a recording) and ``cobra view`` (live web page)."""

from __future__ import annotations

import argparse
import asyncio
import re
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

from cobra_cli.common import UserError
from planner.environment import EnvError, Environment
from planner.envjson import load_environment

FORMATS = (".gif", ".mp4", ".html", ".png")


def register(sub: Any) -> None:
    """Register ``replay`` and ``view``."""
    p = sub.add_parser("replay", help="animate a recording (.gif, .mp4, .html) or one frame (.png)")
    p.add_argument("recording", help="a .cobra recording (cobra sim / deploy/local.py --record)")
    p.add_argument("--out", required=True, help="output: .gif, .mp4, .html, or .png (one frame)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second (GIF/MP4)")
    p.add_argument("--speed", type=float, default=4.0, help="fleet seconds per real second")
    p.add_argument("--from", dest="t_from", type=float, default=None, help="start (fleet s)")
    p.add_argument("--to", dest="t_to", type=float, default=None, help="end (fleet s)")
    p.add_argument("--frame", type=float, default=None, help="PNG: the fleet time to draw")
    p.add_argument("--width", type=int, default=800, help="picture width in pixels")
    p.add_argument("--env", default=None, help="environment spec, if the recorded one moved")
    p.set_defaults(func=cmd_replay)

    v = sub.add_parser(
        "view",
        help="live web console of a running fleet (over Zenoh): map, robots, tasks, actions",
        description="Serve the operator console on http://127.0.0.1:PORT: the live map, the "
        "robot table, task queue and history, and buttons to give and cancel tasks, pause "
        "robots, stop the fleet and change the roster. Without --secure it acts as "
        "$COBRA_OPERATOR (default operator); with --secure DIR it reads as the viewer and "
        "acts only once the page names an operator whose certificate is in DIR.",
    )
    v.add_argument("--connect", action="append", default=None, help="Zenoh router endpoint")
    v.add_argument("--fleet", default="demo", help="fleet name (default demo)")
    v.add_argument("--port", type=int, default=0, help="HTTP port on 127.0.0.1 (0: any free)")
    v.add_argument("--env", default=None, help="draw this environment under the robots")
    v.add_argument(
        "--secure",
        default=None,
        metavar="DIR",
        help="connect over TLS as the viewer (read-only) with the certificates in DIR "
        "(cobra secure init); the page acts as an operator of DIR once named there",
    )
    v.add_argument(
        "--read-only", action="store_true", help="serve the map and tables without actions"
    )
    v.set_defaults(func=cmd_view)


def _env(spec: str) -> Environment:
    try:
        return load_environment(spec)
    except EnvError as exc:
        raise UserError(f"{exc} (pass --env to name the recorded environment)") from None


def cmd_replay(args: argparse.Namespace) -> int:
    """Render a recording."""
    from fleet.recording import RecordingError, read_recording
    from viz.replay import ReplayError, Scene, frame_times, write_gif, write_mp4, write_png
    from viz.timeline import Timeline

    out = Path(args.out)
    kind = out.suffix.lower()
    if kind not in FORMATS:
        raise UserError(f"--out must end in {', '.join(FORMATS)}, got {out.name!r}")
    if args.frame is not None and kind != ".png":
        raise UserError("--frame draws one picture: use it with a .png --out")
    if not 100 <= args.width <= 4000:
        raise UserError("--width must be 100..4000 pixels")
    try:
        rec = read_recording(args.recording)
    except RecordingError as exc:
        raise UserError(str(exc)) from None
    if args.frame is not None and not rec.t_start <= args.frame <= rec.t_end:
        raise UserError(
            f"--frame {args.frame:g} is outside the recording ({rec.t_start:.1f}-{rec.t_end:.1f} s)"
        )
    env = _env(args.env or rec.env)
    t_from = rec.t_start if args.t_from is None else args.t_from
    t_to = rec.t_end if args.t_to is None else args.t_to
    endpoints = {n: env.endpoint_position(n) for n in env.endpoint_names}
    tl = Timeline(rec, endpoints, flash_s=max(2.0, args.speed / 2))
    t0 = time.perf_counter()
    try:
        if kind == ".html":
            from viz.html import write_html

            if not t_to > t_from or not args.speed > 0:
                raise ReplayError("need --to > --from and a positive --speed")
            write_html(env, tl, out, t_from, t_to, args.speed)
            print(f"wrote {out}: {t_from:.1f}-{t_to:.1f} s at {args.speed:g}x")
            return 0
        if kind == ".png":
            scene = Scene(env, tl, args.width)
            t = args.frame if args.frame is not None else t_from
            write_png(scene, t, out)
            scene.close()
            print(f"wrote {out}: frame at t = {t:g} s")
            return 0
        times = frame_times(t_from, t_to, args.speed, args.fps)
        if kind == ".mp4" and shutil.which("ffmpeg") is None:
            raise ReplayError("MP4 needs ffmpeg, which is not installed (write a .gif or .html)")
        scene = Scene(env, tl, args.width, step=args.speed / args.fps)
        writer = write_gif if kind == ".gif" else write_mp4
        n = writer(scene, times, out, args.fps, _Progress(out.name))
        scene.close()
    except ReplayError as exc:
        raise UserError(str(exc)) from None
    print(
        f"wrote {out}: {n} frames ({t_from:.1f}-{t_to:.1f} s at {args.speed:g}x, {args.fps:g} fps) "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0


class _Progress:
    """Rendering progress on stderr: one updated line on a terminal, else a line per
    tenth of the frames."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.tty = sys.stderr.isatty()
        self.shown = -1
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        tenth = done * 10 // total
        if not self.tty and tenth == self.shown:
            return
        self.shown = tenth
        line = (
            f"{self.name}: frame {done}/{total} ({100 * done // total}%, "
            f"{time.perf_counter() - self.t0:.1f} s)"
        )
        end = "\n" if not self.tty or done == total else ""
        print(("\r" if self.tty else "") + line, end=end, file=sys.stderr, flush=True)


def _operators(certs: Path) -> list[str]:
    """The operators a secured view may act as: those of DIR's fleet.json (or, without
    one, every identity but the fixed ones) that have a certificate and key in DIR."""
    from fleet.acl import CA, FIXED, MANIFEST, Manifest, cert_path, key_path

    if (certs / MANIFEST).is_file():
        try:
            names = Manifest.load(certs).operators
        except (OSError, ValueError) as exc:
            raise UserError(f"--secure {certs}: {exc}".splitlines()[0]) from None
    else:
        names = [p.stem for p in certs.glob("*.crt") if p.name != CA and p.stem not in FIXED]
    have = [n for n in names if cert_path(certs, n).is_file()]
    return sorted(n for n in have if key_path(certs, n).is_file())


def cmd_view(args: argparse.Namespace) -> int:
    """Serve the live console until Ctrl-C."""
    import os

    from fleet.acl import CERTS_ENV, operator_name
    from fleet.bus import ROUTER, EndpointError, check_endpoint, client_config, open_bus
    from fleet.keys import Keys
    from viz.console import Console
    from viz.console_page import install
    from viz.live import LiveView

    try:
        keys = Keys(args.fleet)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if not 0 <= args.port <= 65535:
        raise UserError("--port must be 0..65535")
    env = None
    if args.env:
        try:
            env = load_environment(args.env)
        except EnvError as exc:
            raise UserError(f"--env: {exc}".splitlines()[0]) from None
    connect = args.connect or [ROUTER]
    for e in connect:
        try:
            check_endpoint(e)
        except EndpointError as exc:
            raise UserError(f"--connect: {exc}") from None
    given = args.secure or os.environ.get(CERTS_ENV)
    certs = Path(given) if given else None
    if certs is not None and not (certs / "viewer.crt").is_file():
        raise UserError(f"--secure {certs}: no viewer.crt there (cobra secure init)")
    operators = _operators(certs) if certs is not None else []

    async def run() -> None:
        bus = await open_bus(client_config("viewer", connect, certs_dir=certs))
        view = LiveView(env)
        console = None
        if not args.read_only:
            console = Console(keys, connect, env, certs, operator_name(), operators)
            install(view, console)
        view.attach(bus.subscribe_reliable, keys)
        try:
            url = view.start(args.port)
        except ValueError as exc:
            bus.close()
            raise UserError(str(exc)) from None
        if console is not None:
            console.start(bus)
        how = ("read-only" if console is None else
               f"read-only until an operator is named ({', '.join(operators) or 'none'} here)"
               if certs else f"acting as {operator_name()}")  # fmt: skip
        print(f"live view of fleet {args.fleet}: {url} ({how})", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            view.stop()
            if console is not None:
                console.close()
            bus.close()

    import zenoh

    try:
        asyncio.run(run())
    except zenoh.ZError as exc:  # a bad endpoint, no router
        reason = re.split(r"\s+at /", str(exc).strip())[0].splitlines()[0]
        raise UserError(f"cannot connect to {', '.join(connect)}: {reason}") from None
    return 0
