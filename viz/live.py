"""Live view of a running fleet: a small local web page fed from Zenoh.

:class:`LiveView` keeps the latest world poses, committed trajectories, task events, token
grants/releases and monitor alerts (handlers take ``(key, payload)`` and run on the
caller's asyncio loop, see ``fleet.bus``) and serves, on ``http://127.0.0.1:PORT``
(stdlib ``http.server`` in a daemon thread):

* ``/`` the page (SVG drawing, polls ``state.json`` five times a second),
* ``/env.json`` the environment geometry (``null`` without one: the view then fits the
  robots),
* ``/state.json`` ``{"t", "robots": [...], "done", "total", "queue", "alerts", "age"}``;
  a robot's ``late`` is ``"yield"`` while its body waits at a boundary for a robot planned
  to pass first (world ``Progress``), ``"stop"`` while a delay holds it.

The operator console (:mod:`viz.console_page`) plugs in through ``routes`` (more GET
paths), ``post`` (the page's actions), ``event_listeners`` (each robot event, on the
loop) and ``set_page``.

Payloads are decoded leniently (msgpack poses and trajectories, JSON events and alerts);
a malformed one is counted in ``bad`` and ignored.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import msgpack

from planner.environment import Environment
from planner.trajectory import Trajectory
from viz.timeline import PALETTE, robot_order
from viz.web import LEGEND, env_geometry, page

Handler = Callable[[str, bytes], None]

BODY = """<div id="wrap"><svg id="fleet" xmlns="http://www.w3.org/2000/svg"></svg>
<div id="hud">connecting...</div><div id="alerts"></div></div>
<div id="bar"><span id="title">COBRA fleet, live</span><span id="status"></span>LEGEND</div>
""".replace("LEGEND", LEGEND)

LIVE_JS = r"""
const view = new FleetView(document.getElementById("fleet"), null);
let hasEnv = false;
function poll() {
  fetch("state.json", {cache: "no-store"}).then(r => r.json()).then(s => {
    if (!hasEnv) view.fit(s.robots);
    view.update(s.robots);
    const t = s.t === null ? 0 : s.t;
    document.getElementById("hud").textContent = hud(t, s.done, s.total, s.queue, 1);
    document.getElementById("alerts").textContent = s.alerts.join("\n");
    document.getElementById("status").textContent =
      s.age === null ? "no poses yet" : s.age > 2 ? "no poses for " + s.age.toFixed(0) + " s" : "";
    document.body.dataset.t = t.toFixed(3);
    document.body.dataset.robots = String(s.robots.length);
  }).catch(() => {
    document.getElementById("status").textContent = "disconnected";
  }).finally(() => setTimeout(poll, 200));
}
fetch("env.json", {cache: "no-store"}).then(r => r.json()).then(env => {
  if (env) { view.drawEnv(env); hasEnv = true; document.getElementById("title").textContent =
    "COBRA fleet, live: " + env.name; }
}).catch(() => {}).finally(poll);
"""


class LiveView:
    """Fleet state for the page, and the HTTP server that serves it."""

    def __init__(self, env: Environment | None = None, flash_s: float = 2.0) -> None:
        self.env = env
        self.flash_s = flash_s
        self.lock = threading.Lock()
        self.t: float | None = None
        self.pose_wall: float | None = None
        self.poses: dict[str, tuple[float, float]] = {}
        self.trajs: dict[str, Trajectory] = {}
        self.radii: dict[str, float] = {}
        self.colors: dict[str, str] = {}
        self.waiting: dict[str, str | None] = {}
        self.late: dict[str, str] = {}  # robot -> "yield" (precedence) | "stop" (held)
        self.yields_to: dict[str, list[str]] = {}  # robot -> whom it lets pass first
        self.accepted: set[tuple[str, str | None]] = set()
        self.done = 0
        self.holder: str | None = None
        self.alerts: deque[tuple[float, list[str], str]] = deque(maxlen=50)
        self.bad = 0
        self.server: ThreadingHTTPServer | None = None
        self.host = "127.0.0.1"
        self._page = page("COBRA fleet, live", BODY, LIVE_JS).encode()
        self.routes: dict[str, Callable[[], bytes]] = {}
        self.post: Callable[[str, bytes], tuple[int, bytes]] | None = None
        self.event_listeners: list[Handler] = []
        self._env_json = json.dumps(env_geometry(env) if env else None).encode()

    def set_page(self, html: str) -> None:
        """Serve ``html`` at ``/`` instead of the plain live page."""
        self._page = html.encode()

    def moving(self) -> tuple[dict[str, tuple[float, float]], dict[str, str]]:
        """(latest world poses, robots late: ``"yield"`` or ``"stop"``, a yielding robot's
        ``"yield to r3 r5"``), copies."""
        with self.lock:
            late = dict(self.late)
            for r, whom in self.yields_to.items():
                if late.get(r) == "yield":
                    late[r] = "yield to " + " ".join(whom)
            return dict(self.poses), late

    # ------------------------------------------------------------------ feeds
    def attach(self, subscribe: Callable[[str, Handler], None], keys: Any) -> None:
        """Subscribe the feeds with ``subscribe(key, handler)`` (``Bus.subscribe_reliable``:
        a view opened late shows the robots' recent events and trajectories)."""
        subscribe(keys.poses, self.on_poses)
        subscribe(keys.all_trajectories, self.on_trajectory)
        subscribe(keys.all_events, self.on_event)
        subscribe(keys.alerts, self.on_alert)
        subscribe(keys.token_log, self.on_token_log)
        subscribe(keys.all_progress, self.on_progress)

    def _decode(self, data: bytes, packed: bool) -> dict[str, Any] | None:
        try:
            d = msgpack.unpackb(data, raw=False) if packed else json.loads(data)
        except Exception:  # noqa: BLE001 - any malformed payload is just counted
            d = None
        if not isinstance(d, dict):
            self.bad += 1
            return None
        return d

    def on_poses(self, key: str, data: bytes) -> None:
        """World poses (msgpack ``{"t", "poses": {robot: [x, y]}}``)."""
        d = self._decode(data, True)
        if d is None:
            return
        try:
            poses = {str(r): (float(p[0]), float(p[1])) for r, p in d["poses"].items()}
            t = float(d["t"])
        except (TypeError, KeyError, ValueError, IndexError, AttributeError):
            self.bad += 1
            return
        with self.lock:
            self.t, self.poses, self.pose_wall = t, poses, time.monotonic()
            for r in poses:
                self._color(r)

    def on_trajectory(self, key: str, data: bytes) -> None:
        """A committed trajectory (msgpack ``TrajectoryMsg``)."""
        d = self._decode(data, True)
        if d is None:
            return
        try:
            robot, traj = str(d["robot"]), Trajectory(d["knots"])
            radius = float(d.get("radius", 0.5))
        except (TypeError, KeyError, ValueError, AttributeError):
            self.bad += 1
            return
        with self.lock:
            self.trajs[robot] = traj
            self.radii[robot] = radius
            self._color(robot)

    def on_event(self, key: str, data: bytes) -> None:
        """A task event (JSON): waiting from ``accepted`` to ``planned``; ``arrived`` counts."""
        for listener in self.event_listeners:
            listener(key, data)
        d = self._decode(data, False)
        if d is None or not isinstance(d.get("robot"), str):
            return
        robot, kind = d["robot"], d.get("kind")
        with self.lock:
            if kind == "accepted":
                self.accepted.add((robot, d.get("task_id")))
                self.waiting[robot] = d.get("goal")
            elif kind in ("planned", "rejected"):
                self.waiting.pop(robot, None)
            elif kind == "arrived":
                self.done += 1

    def on_progress(self, key: str, data: bytes) -> None:
        """A body's progress (msgpack ``Progress``): does it yield to someone, is it held?"""
        d = self._decode(data, True)
        if d is None or not isinstance(d.get("robot"), str):
            return
        state = "yield" if d.get("waiting_for") else "stop" if d.get("stopped") else ""
        whom = d.get("waiting_for")
        with self.lock:
            if isinstance(whom, list) and whom:
                self.yields_to[d["robot"]] = [str(w) for w in whom][:8]
            else:
                self.yields_to.pop(d["robot"], None)
            if state:
                self.late[d["robot"]] = state
            else:
                self.late.pop(d["robot"], None)

    def on_token_log(self, key: str, data: bytes) -> None:
        """Token grant/release announcements (msgpack ``TokenLog``): who holds it."""
        d = self._decode(data, True)
        if d is None or not isinstance(d.get("robot"), str):
            return
        with self.lock:
            if d.get("kind") == "grant":
                self.holder = d["robot"]
            elif d.get("kind") == "release" and self.holder == d["robot"]:
                self.holder = None

    def on_alert(self, key: str, data: bytes) -> None:
        """A monitor alert (JSON ``Alert``)."""
        d = self._decode(data, False)
        if d is None:
            return
        robots = [str(r) for r in d.get("robots", []) if isinstance(r, str)]
        text = f"{d.get('kind', 'alert')}: {' '.join(robots)} {d.get('detail', '')}"
        with self.lock:
            t = d.get("t") if isinstance(d.get("t"), int | float) else self.t
            self.alerts.append((float(t or 0.0), robots, text[:120]))

    def _color(self, robot: str) -> str:
        c = self.colors.get(robot)
        if c is None:
            digits = "".join(ch for ch in robot if ch.isdigit())
            i = int(digits) if digits else len(self.colors)
            c = self.colors[robot] = PALETTE[i % len(PALETTE)]
        return c

    # ----------------------------------------------------------------- state
    def snapshot(self) -> dict[str, Any]:
        """What the page draws now."""
        with self.lock:
            t = self.t
            flashing = [a for a in self.alerts if t is not None and a[0] <= t < a[0] + self.flash_s]
            red = {r for a in flashing for r in a[1]}
            default_r = self.env.robot.radius if self.env else 0.5
            eps = (
                {n: self.env.roadmap.pos[v].tolist() for n, v in self.env.endpoints.items()}
                if self.env
                else {}
            )
            robots = []
            for r in robot_order(self.poses):
                x, y = (round(v, 3) for v in self.poses[r])
                tr = self.trajs.get(r)
                path = goal = None
                if tr is not None and t is not None and t < tr.arrival_time:
                    path = [[x, y], *tr.xy[tr.t > t].round(3).tolist()]
                    goal = list(tr.goal)
                wpos = eps.get(self.waiting.get(r) or "")
                robots.append({
                    "id": r, "x": x, "y": y, "r": self.radii.get(r, default_r),
                    "color": self._color(r), "path": path, "goal": goal,
                    "waiting": r in self.waiting, "waitGoal": wpos, "holder": r == self.holder,
                    "alert": r in red, "late": self.late.get(r),
                })  # fmt: skip
            return {
                "t": t,
                "robots": robots,
                "done": self.done,
                "total": len(self.accepted),
                "queue": len(set(self.waiting) - {self.holder}),
                "alerts": [a[2] for a in flashing][-3:],
                "age": None if self.pose_wall is None else time.monotonic() - self.pose_wall,
            }

    # ------------------------------------------------------------------ http
    def start(self, port: int = 0, host: str = "127.0.0.1") -> str:
        """Serve the page in a daemon thread; returns its URL (port 0: any free port)."""
        view = self
        self.host = host

        class Req(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - http.server API
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    body, ctype = view._page, "text/html; charset=utf-8"
                elif path == "/env.json":
                    body, ctype = view._env_json, "application/json"
                elif path == "/state.json":
                    body, ctype = json.dumps(view.snapshot()).encode(), "application/json"
                elif path in view.routes:
                    body, ctype = view.routes[path](), "application/json"
                else:
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_POST(self) -> None:  # noqa: N802 - http.server API
                path = self.path.split("?", 1)[0]
                origin = self.headers.get("Origin")
                host = self.headers.get("Host", "")
                try:
                    n = int(self.headers.get("Content-Length") or 0)
                except ValueError:
                    n = -1
                if view.post is None:
                    code, body = 404, b'{"ok": false, "text": "this view does not act"}'
                elif origin is not None and origin != f"http://{host}":
                    code, body = 403, b'{"ok": false, "text": "another site may not act here"}'
                elif not 0 <= n <= 65536:
                    code, body = 400, b'{"ok": false, "text": "request too large"}'
                elif "json" not in (self.headers.get("Content-Type") or ""):
                    code, body = 415, b'{"ok": false, "text": "send JSON"}'
                else:
                    code, body = view.post(path, self.rfile.read(n))
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
                pass

        try:
            self.server = ThreadingHTTPServer((host, port), Req)
        except OSError as exc:
            raise ValueError(
                f"live view: cannot listen on {host}:{port} ({exc.strerror})"
            ) from None
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, name="live-view", daemon=True).start()
        return self.url

    @property
    def url(self) -> str:
        """The page's address."""
        assert self.server is not None
        return f"http://{self.host}:{self.server.server_port}/"

    def stop(self) -> None:
        """Stop serving."""
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()
            self.server = None
