"""The operator console: the live view's page that acts on the fleet.

:class:`Console` runs on the view process's asyncio loop beside a
:class:`viz.live.LiveView`. It asks every robot it knows of (liveliness, roster, poses,
events) for its status once a second and for its task records every few seconds (one
query per robot, never blocking the loop: the replies come on Zenoh's threads and are
posted to it), keeps the robots' events, and
answers the page's actions (``POST /api/action``, from the HTTP server's threads: each is
handed to the loop and waited for there, with a time-out, so the loop never waits for
the page).

Identity. Without ``--secure`` the console acts as ``$COBRA_OPERATOR`` (default
``operator``): the fleet has no authentication then. With ``--secure DIR`` the view
reads as ``viewer`` and the page is read-only until it names an operator: the console
then opens a second session with that operator's certificate from DIR (only operators
listed in DIR's ``fleet.json`` with a certificate there), and acts with it. The router's
access control is the real guard (a viewer's writes are refused there); the console
refuses actions from a page that named no operator before anything is sent.

Every answer is ``{"ok": bool, "text": one line}``: accepted or rejected with the robot's
reason; bad input (an unknown endpoint, a malformed robot name) is a one-line message.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from fleet.bus import Bus, client_config, direct, open_bus
from fleet.keys import ANY, Keys, check_name, robot_of
from planner.environment import Environment
from viz.actions import ACTIONS, ActionError
from viz.board import Board

READ_ONLY = "read-only: the viewer may not act (name an operator with a certificate)"
NON_OPERATORS = frozenset({"viewer", "world", "monitor", "router"})
"""Identities of a certificates folder that are never operators."""
ACTION_TIMEOUT = 20.0
"""Wall seconds a page's action may take (the fleet's answer included)."""
STATUS_TIMEOUT = 2.5
"""Wall seconds the robots have to answer a status query (a loaded host is slow)."""
POLL_S = 1.0
TASKS_EVERY = 5
"""Every how many status rounds the robots' task records are asked too."""
"""How often the robots' statuses are asked (wall s)."""


Act = Callable[["Console", Bus, str, dict[str, Any]], Awaitable[str]]
"""One kind of action: (console, the acting bus, operator, request) -> the answer text;
raises :class:`ActionError` when refused."""


class Console:
    """Status polling, the board, identities and actions (see the module docstring)."""

    def __init__(
        self,
        keys: Keys,
        connect: list[str],
        env: Environment | None = None,
        certs: Path | None = None,
        operator: str = "operator",
        operators: list[str] | None = None,
    ) -> None:
        self.keys = keys
        self.connect = connect
        self.env = env
        self.certs = certs
        self.operator = operator
        self.operators = sorted(operators or [])
        self.board = Board()
        self.lock = threading.Lock()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.bus: Bus | None = None
        self.buses: dict[str, Bus] = {}
        self.log: deque[dict[str, Any]] = deque(maxlen=30)
        self.poses: Callable[[], tuple[dict[str, tuple[float, float]], dict[str, str]]] = lambda: (
            {},
            {},
        )
        self._poller: asyncio.Task[None] | None = None
        self.alive: set[str] = set()
        self._waiting: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self.actions: dict[str, Act] = dict(ACTIONS)

    @property
    def secure(self) -> bool:
        """Whether the console reads as the viewer and acts only for a named operator."""
        return self.certs is not None

    # ------------------------------------------------------------ loop side
    def start(self, bus: Bus) -> None:
        """Begin (on the loop): poll the statuses; ``bus`` is the view's reading session."""
        self.loop = asyncio.get_running_loop()
        self.bus = bus
        if not self.secure:
            self.buses[self.operator] = bus
        bus.watch_alive(self.keys.all_alive, self.on_alive)
        self._poller = asyncio.ensure_future(self._poll())

    def on_event(self, key: str, data: bytes) -> None:
        """A robot's event (on the loop); it ends a wait of :meth:`expect` if it names one."""
        with self.lock:
            self.board.on_event(key, data, time.monotonic())
        if self._waiting:
            d = load(data)
            fut = self._waiting.get(str(d.get("task_id"))) if isinstance(d, dict) else None
            if fut is not None and not fut.done() and d.get("kind") in ("roster", "rejected"):
                fut.set_result(d)

    def expect(self, change_id: str) -> asyncio.Future[dict[str, Any]]:
        """A future for the ``roster`` (or ``rejected``) event of change ``change_id``."""
        assert self.loop is not None
        fut = self._waiting[change_id] = self.loop.create_future()
        return fut

    def unexpect(self, change_id: str) -> None:
        """Stop waiting for change ``change_id``."""
        self._waiting.pop(change_id, None)

    async def _poll(self) -> None:
        rounds = 0
        while True:
            try:
                await self.ask_status(STATUS_TIMEOUT)
                if rounds % TASKS_EVERY == 0:
                    await self.ask_tasks(STATUS_TIMEOUT)
            except Exception as exc:  # noqa: BLE001 - a failed round is only skipped
                print(f"console: status round failed: {exc!r}"[:200], file=sys.stderr)
            rounds += 1
            await asyncio.sleep(POLL_S)

    def query(self, selector: str, payload: bytes | None, timeout: float,
              bus: Bus | None = None) -> asyncio.Future[list[tuple[str, bytes]]]:  # fmt: skip
        """Query ``selector`` on the loop without blocking it: (key, payload) of every ok
        reply once the query ends (the bus's ``get`` drops the keys, which the board
        checks against the payloads)."""
        bus = bus or self.bus
        assert bus is not None and self.loop is not None
        fut: asyncio.Future[list[tuple[str, bytes]]] = self.loop.create_future()
        out: list[tuple[str, bytes]] = []

        def done() -> None:
            if not fut.done():
                fut.set_result(list(out))

        def on_reply(r: Any) -> None:
            if r.ok is not None:
                out.append((str(r.ok.key_expr), r.ok.payload.to_bytes()))

        bus.session.get(
            selector, direct(on_reply, lambda: bus.post(done)), payload=payload, timeout=timeout
        )
        return fut

    def on_alive(self, key: str, alive: bool) -> None:
        """A robot's liveliness token came or went (on the loop): a robot to ask."""
        robot = robot_of(key)
        if alive and robot is not None and robot != ANY and key == self.keys.alive(robot):
            self.alive.add(robot)

    def robots_known(self) -> list[str]:
        """Every robot the console knows of: alive, roster members, posed, heard."""
        poses, _ = self.poses()
        with self.lock:
            roster = self.board.roster()
            names = self.alive | set(poses) | set(self.board.heard)
            names |= set(roster["members"]) if roster else set()
        return sorted(names)

    async def ask_status(self, timeout: float = 1.0) -> None:
        """Ask every known robot for its status, into the board: one query per robot, on
        its own key (the answer's key names the robot its payload must name; a robot
        that stops answering goes stale in the table)."""
        if self.bus is None:
            return  # not connected yet
        asks = [self.query(self.keys.status(r), None, timeout) for r in self.robots_known()]
        for replies in await asyncio.gather(*asks):
            for key, data in replies:
                with self.lock:
                    self.board.on_status(key, data, time.monotonic())

    async def ask_tasks(self, timeout: float = 1.0) -> None:
        """Ask every known robot for its task records (``robots/<id>/tasks``), into the
        board: the history of tasks whose events came before the console listened."""
        if self.bus is None:
            return
        robots = self.robots_known()
        asks = [self.query(self.keys.task_list(r), None, timeout) for r in robots]
        for robot, replies in zip(robots, await asyncio.gather(*asks), strict=True):
            for key, data in replies:
                recs = load(data)
                if robot_of(key) != robot or not isinstance(recs, list):
                    continue
                with self.lock:
                    for rec in recs:
                        if isinstance(rec, dict) and rec.get("robot") == robot:
                            self.board.on_task_record(rec)

    async def bus_for(self, operator: str) -> Bus:
        """The session acting as ``operator`` (opened on first use in secure mode)."""
        bus = self.buses.get(operator)
        if bus is None:
            assert self.certs is not None
            bus = await open_bus(client_config(operator, self.connect, certs_dir=self.certs))
            if operator in self.buses:  # another request opened one meanwhile
                bus.close()
                return self.buses[operator]
            self.buses[operator] = bus
        return bus

    async def perform(self, op: str, operator: str, req: dict[str, Any]) -> str:
        """Run action ``op`` as ``operator`` (on the loop); its answer text."""
        bus = await self.bus_for(operator)
        return await self.actions[op](self, bus, operator, req)

    def close(self) -> None:
        """Stop polling and close the operators' sessions (not the view's own)."""
        if self._poller is not None:
            self._poller.cancel()
        for name, bus in list(self.buses.items()):
            if bus is not self.bus:
                bus.close()
            del self.buses[name]

    # ------------------------------------------------------------ HTTP side
    def identity(self, req: dict[str, Any]) -> str:
        """The operator a page's request acts as; ActionError if it may not act."""
        if not self.secure:
            return self.operator
        name = req.get("as")
        if not isinstance(name, str) or not name or name in NON_OPERATORS:
            raise ActionError(READ_ONLY)
        if name not in self.operators:
            known = ", ".join(self.operators) or "none"
            raise ActionError(f"{name!r} is not an operator with a certificate here "
                              f"(operators: {known})")  # fmt: skip
        return name

    def handle(self, req: Any) -> tuple[int, dict[str, Any]]:
        """A page's action (HTTP thread): (HTTP status, ``{"ok", "text"}``)."""
        if not isinstance(req, dict) or not isinstance(req.get("op"), str):
            return 400, {"ok": False, "text": "bad request: expected a JSON object with 'op'"}
        op = req["op"]
        if op != "login" and op not in self.actions:
            return 400, {"ok": False, "text": f"unknown action {op[:40]!r}"}
        try:
            operator = self.identity(req)
        except ActionError as exc:
            return 403, self._logged(op, {"ok": False, "text": str(exc)})
        if op == "login":
            coro: Awaitable[str] = self._login(operator)
        else:
            coro = self.perform(op, operator, req)
        if self.loop is None:
            return 503, {"ok": False, "text": "the console is not connected yet"}
        fut = asyncio.run_coroutine_threadsafe(_text(coro), self.loop)
        try:
            ok, text = fut.result(timeout=ACTION_TIMEOUT)
        except concurrent.futures.TimeoutError:
            fut.cancel()
            ok, text = False, f"{op}: no answer within {ACTION_TIMEOUT:g} s"
        return 200, self._logged(op, {"ok": ok, "text": text, "as": operator})

    async def _login(self, operator: str) -> str:
        await self.bus_for(operator)
        return f"acting as operator {operator}"

    def _logged(self, op: str, answer: dict[str, Any]) -> dict[str, Any]:
        with self.lock:
            self.log.appendleft({"op": op, "ok": answer["ok"], "text": answer["text"],
                                 "wall": time.time()})  # fmt: skip
        return answer

    def snapshot(self) -> dict[str, Any]:
        """What the page's tables show (any thread)."""
        poses, late = self.poses()
        with self.lock:
            queue, history = self.board.task_lists()
            return {
                "t": self.board.fleet_t,
                "robots": self.board.robots(time.monotonic(), poses, late),
                "queue": queue,
                "history": history[:50],
                "roster": self.board.roster(),
                "fleet": self.fleet_state(),
                "log": list(self.log)[:8],
                "mode": {
                    "secure": self.secure,
                    "operator": None if self.secure else self.operator,
                    "operators": self.operators,
                },  # fmt: skip
                "endpoints": sorted(self.env.endpoints) if self.env else [],
            }

    def fleet_state(self) -> str | None:
        """``stopped`` while a robot is held by a fleet stop, ``running`` once robots
        answer, None before."""
        if any("fleet" in (st.get("holds") or []) for st in self.board.status.values()):
            return "stopped"
        return "running" if self.board.status else None

    def rows(self) -> list[Any]:
        """The robots' statuses as :class:`fleet.operator.FleetRow` rows."""
        from fleet.operator import newest_roster, row_of

        with self.lock:
            answers = list(self.board.status.values())
        roster = newest_roster(answers)
        return [row_of(a, roster) for a in answers]

    def rosters(self) -> list[dict[str, Any]]:
        """The rosters the robots' statuses report (for the roster check)."""
        with self.lock:
            found = [st.get("roster") for st in self.board.status.values()]
        return [
            r for r in found if isinstance(r, dict) and {"version", "members", "ends"} <= set(r)
        ]

    def nearest_idle(self, goal: str) -> str | None:
        """The idle robot standing nearest to endpoint ``goal`` (straight line, by
        :func:`fleet.operator.nearest_idle`), or None."""
        from fleet.operator import nearest_idle

        if self.env is None or goal not in self.env.endpoints:
            return None
        x, y = self.env.endpoint_position(goal)
        best = nearest_idle(self.rows(), (float(x), float(y)))
        return None if best is None else best.robot

    def check_robot(self, name: Any) -> str:
        """A robot name from the page; ActionError if malformed."""
        if not isinstance(name, str):
            raise ActionError("robot: give a robot's name")
        try:
            return check_name("robot", name.strip())
        except ValueError as exc:
            raise ActionError(str(exc)) from None

    def check_endpoint(self, name: Any, what: str = "goal") -> str:
        """An endpoint name from the page; ActionError if the site has no such one."""
        if not isinstance(name, str) or not name.strip():
            raise ActionError(f"{what}: give an endpoint's name")
        out = str(name).strip()
        if self.env is not None and out not in self.env.endpoints:
            raise ActionError(f"{what} {out[:40]!r} is not an endpoint of {self.env.name}")
        return out


async def _text(coro: Awaitable[str]) -> tuple[bool, str]:
    try:
        return True, await coro
    except ActionError as exc:
        return False, str(exc)
    except Exception as exc:  # noqa: BLE001 - the page gets one line, never a traceback
        return False, f"failed: {type(exc).__name__}: {exc}".splitlines()[0][:200]


def load(data: bytes) -> Any:
    """A page's request body as JSON (None if it is not)."""
    try:
        return json.loads(data)
    except ValueError:
        return None
