"""Thin asyncio adapter over a Zenoh session (eclipse-zenoh 1.x has no asyncio API).

Zenoh runs callbacks on its own threads, one at a time: they never block here, they only
hand the sample to the event loop with ``loop.call_soon_threadsafe``. They run *directly*
on Zenoh's network thread (``zenoh.handlers.Callback(..., indirect=False)``): the
default (``indirect=True``) adds a Python thread per subscriber or queryable and one more
thread hop per message, which costs memory and latency in every agent. A direct callback
waits for the GIL while the loop computes; that is harmless, since it only posts to the
loop, and zenoh-python releases the GIL in every blocking call (``put``, ``reply``,
``get``), so the loop and the network thread cannot deadlock.

``get`` also uses a callback (replies and the end of the query are posted to the loop),
so no worker thread ever blocks on a query. A query handed to the loop is always
finished (:func:`finish`) so the querier does not wait out its timeout.

What people and other systems must not miss (events, trajectories, alerts) goes out on
*advanced* publishers (``zenoh.ext``, :meth:`Bus.publisher`): each keeps its last
:data:`CACHE` samples, numbers them, and sends a sporadic heartbeat (the last number, once
a :data:`HEARTBEAT_S` period in which it changed). An advanced subscriber
(:meth:`Bus.subscribe_reliable`) asks a publisher it sees for the first time for its
cache (history for late joiners, also after a router restart), notices a gap from the
numbers or the heartbeat and asks the publisher's cache for what it missed; what is no
longer cached is reported to ``on_miss`` (never silent). Plain ``zenoh subscribe`` still
receives every live sample.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh
import zenoh.ext as zext

from fleet.acl import CERTS_ENV, client_settings, tls_endpoint

Handler = Callable[[str, bytes], None]

PORT = 7447
"""The default port of a fleet's Zenoh router."""
ROUTER = f"tcp/127.0.0.1:{PORT}"
"""The default router endpoint (a fleet on this machine)."""


CACHE = 64
"""Samples an advanced publisher keeps for late or cut-off subscribers (per key)."""
HEARTBEAT_S = 1.0
"""Period (wall s) of an advanced publisher's sporadic heartbeat (only sent when it
published since the last one): how soon a subscriber learns it missed the last sample."""

MissHandler = Callable[[str, int], None]
"""``on_miss(source, n)``: ``n`` samples of ``source`` (the key it published on, or its
Zenoh id if none of its samples arrived) are lost for good (no longer in its cache)."""


def direct(cb: Callable[[Any], Any], drop: Callable[[], Any] | None = None) -> Any:
    """``cb`` as a Zenoh handler that runs on Zenoh's own thread (no extra Python thread)."""
    return zenoh.handlers.Callback(cb, drop, indirect=False)


def zenoh_config(
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    lease_ms: int | None = None,
    multicast: bool = False,
    extra: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A Zenoh config: ``mode`` client/peer/router, endpoints, optional lease (ms)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    # Zenoh 1.x enables shared memory by default: every process then maps the 16 MB pool
    # of every peer it received from, so RSS grew with the fleet (router ~1 GB at 50
    # robots). Our messages are small and SHM does not cross hosts: off.
    c.insert_json5("transport/shared_memory/enabled", "false")
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    if lease_ms is not None:
        c.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
        c.insert_json5("transport/link/tx/keep_alive", json.dumps(4))
    for k, v in (extra or {}).items():
        c.insert_json5(k, json.dumps(v))
    return c


def listening(session: zenoh.Session) -> list[str]:
    """The endpoints a router session really listens on (a ``:0`` port resolved), read
    from its own admin space (``adminspace/enabled`` in its config)."""
    for reply in session.get(f"@/{session.info.zid()}/router", timeout=5.0):
        if reply.ok is not None:
            return [str(x) for x in json.loads(reply.ok.payload.to_bytes()).get("locators", [])]
    return []


def client_config(
    identity: str, connect: list[str], lease_ms: int | None = None, certs_dir: Path | None = None
) -> zenoh.Config:
    """The client config of a COBRA process of ``identity`` (a robot id, ``world``,
    ``monitor``, ``viewer`` or an operator): plain, or mutual TLS with its certificate
    from ``certs_dir`` (default: the folder ``$COBRA_ZENOH_CERTS`` names, if set; see
    :mod:`fleet.acl`); a secured client's ``tcp/`` endpoints are taken as ``tls/``."""
    if certs_dir is None and (env := os.environ.get(CERTS_ENV)):
        certs_dir = Path(env)
    if certs_dir is None:
        return zenoh_config("client", connect=connect, lease_ms=lease_ms)
    extra = client_settings(identity, certs_dir)
    tls = [tls_endpoint(e) for e in connect]
    return zenoh_config("client", connect=tls, lease_ms=lease_ms, extra=extra)


def reply_key(served: str, asked: str) -> str:
    """The key a queryable on ``served`` answers a query on ``asked`` with: the two merged
    chunk by chunk (a ``*`` of one takes the other's chunk), so a robot answers a query for
    every robot (``robots/*/status``) on its own key (``robots/r3/status``), which the access
    control lets it reply on (not on the query's wildcard); the query's key when the two
    do not line up."""
    a, b = served.split("/"), asked.split("/")
    if len(a) != len(b) or "**" in a or "**" in b:
        return asked
    out = []
    for x, y in zip(a, b, strict=True):
        if x != y and "*" not in (x, y):
            return asked
        out.append(y if x == "*" else x)
    return "/".join(out)


def finish(query: zenoh.Query) -> None:
    """Finish a query (its querier stops waiting once every queryable has finished it)."""
    query.drop()  # type: ignore[no-untyped-call]  # zenoh 1.x's stub leaves drop() unannotated


class Bus:
    """Zenoh session bound to an asyncio loop."""

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.loop = loop
        self._decl: list[Any] = []

    def post(self, fn: Callable[..., None], *args: Any) -> None:
        """Run ``fn(*args)`` on the loop (callable from any thread)."""
        try:
            self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:
            pass  # loop closed during shutdown

    def subscribe(self, key: str, handler: Handler) -> None:
        """Call ``handler(key, payload)`` on the loop for every sample on ``key``."""
        self.subscribe_raw(key, lambda k, data: self.post(handler, k, data))

    def subscribe_raw(self, key: str, sink: Handler) -> None:
        """Call ``sink(key, payload)`` on *Zenoh's thread* for every sample on ``key``.

        For sinks that only queue the sample (see :mod:`agents.inbox`) and decide
        themselves whether to wake the loop: ``sink`` must be quick and never block.
        """

        def cb(sample: zenoh.Sample) -> None:
            sink(str(sample.key_expr), sample.payload.to_bytes())

        self._decl.append(self.session.declare_subscriber(key, direct(cb)))

    def subscribe_stamped(self, key: str, sink: Callable[[str, float, str], None]) -> None:
        """Call ``sink(key, stamp, source)`` on *Zenoh's thread* for every sample on ``key``
        that carries a time stamp (a router stamps what it forwards): the stamp in Unix
        seconds and the id of the clock that made it (the router's). For the robots'
        clock check (:mod:`agents.clockwatch`): ``sink`` must be quick."""

        def cb(sample: zenoh.Sample) -> None:
            ts = sample.timestamp
            if ts is not None:
                sink(str(sample.key_expr), ts.get_time().timestamp(), str(ts.get_id()))

        self._decl.append(self.session.declare_subscriber(key, direct(cb)))

    def publisher(self, key: str, cache: int = CACHE) -> Callable[[bytes], None]:
        """An advanced publisher on ``key`` keeping its last ``cache`` samples (see the
        module docstring); returns its ``put(payload)``."""
        pub = zext.declare_advanced_publisher(
            self.session,
            key,
            cache=zext.CacheConfig(max_samples=cache),
            sample_miss_detection=zext.MissDetectionConfig(
                heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
            ),
            publisher_detection=True,
        )
        self._decl.append(pub)
        return pub.put

    def subscribe_reliable(
        self,
        key: str,
        handler: Handler,
        history: int = CACHE,
        on_miss: MissHandler | None = None,
    ) -> None:
        """Like :meth:`subscribe`, with an advanced subscriber: first up to ``history``
        cached samples of every publisher on ``key``, then live ones, gaps
        recovered from the publishers' caches; ``on_miss`` (on the loop) hears of samples
        that could not be recovered."""
        self.subscribe_reliable_raw(
            key,
            lambda k, data: self.post(handler, k, data),
            history,
            (lambda src, n: self.post(on_miss, src, n)) if on_miss is not None else None,
        )

    def subscribe_reliable_raw(
        self, key: str, sink: Handler, history: int = CACHE, on_miss: MissHandler | None = None
    ) -> None:
        """:meth:`subscribe_reliable` with ``sink`` and ``on_miss`` on *Zenoh's thread*."""
        sources: dict[str, str] = {}  # publisher id -> the key it publishes on

        def cb(sample: zenoh.Sample) -> None:
            info = sample.source_info
            if on_miss is not None and info is not None and info.source_id is not None:
                sources.setdefault(str(info.source_id), str(sample.key_expr))
            sink(str(sample.key_expr), sample.payload.to_bytes())

        sub = zext.declare_advanced_subscriber(
            self.session,
            key,
            direct(cb),
            # history also brings back what was published while the router was away: the
            # subscriber then sees the publisher anew and asks for its cache
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=max(1, history)),
            recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        )
        self._decl.append(sub)
        if on_miss is not None:

            def missed(m: zext.Miss) -> None:
                src = str(m.source)
                on_miss(sources.get(src, src), int(m.nb))

            self._decl.append(sub.sample_miss_listener(direct(missed)))

    def queryable(
        self,
        key: str,
        handler: Callable[[str, bytes, Callable[[bytes], None]], None],
        now: Callable[[str, bytes, Callable[[bytes], None]], bool] | None = None,
    ) -> None:
        """Serve queries on ``key``: ``handler(key, payload, reply)`` runs on the loop.

        ``reply(bytes)`` answers and finishes the query; if the handler does not reply,
        the query is finished empty. ``now``, if given, first sees every query on
        *Zenoh's thread*: it returns True if it dealt with it (then ``handler`` does not
        run), False to hand it to the loop. It must not wait for the loop.
        """

        def run(query: zenoh.Query, k: str, payload: bytes) -> None:
            done = False

            def reply(data: bytes) -> None:
                nonlocal done
                if not done:
                    done = True
                    try:
                        query.reply(reply_key(key, k), data)
                    finally:
                        finish(query)

            try:
                handler(k, payload, reply)
            finally:
                if not done:
                    done = True
                    finish(query)

        def cb(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            k = str(query.key_expr)
            if now is not None:
                try:
                    if now(k, payload, lambda d: query.reply(reply_key(key, k), d)):
                        finish(query)
                        return
                except Exception as exc:  # noqa: BLE001 - never lose the Zenoh thread
                    print(f"bus: query handler failed: {exc!r}"[:200], file=sys.stderr)
                    finish(query)
                    return
            self.post(run, query, k, payload)

        self._decl.append(self.session.declare_queryable(key, direct(cb)))

    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key``."""
        self.session.put(key, payload)

    async def get(
        self, selector: str, payload: bytes | None, timeout: float, first: bool = False
    ) -> list[bytes]:
        """Query ``selector``: the ok replies' payloads, once the query is finished (or,
        with ``first``, as soon as one ok reply is in). Nothing blocks: replies and the
        end of the query come as callbacks and are posted to the loop."""
        return await self.query(selector, payload, timeout, first)

    def query(
        self, selector: str, payload: bytes | None, timeout: float, first: bool = False
    ) -> asyncio.Future[list[bytes]]:
        """Like :meth:`get`, but the query leaves *now* (on the loop's thread), not when
        a task first runs: the future holds the replies."""
        fut: asyncio.Future[list[bytes]] = self.loop.create_future()
        out: list[bytes] = []

        def finish() -> None:
            if not fut.done():
                fut.set_result(list(out))

        def on_reply(r: zenoh.Reply) -> None:
            if r.ok is not None:
                out.append(r.ok.payload.to_bytes())
                if first:
                    self.post(finish)

        # no consolidation: every robot answers a wildcard query (``robots/*/status``) on
        # the query's own key, and Zenoh's default keeps one reply per key
        self.session.get(
            selector, direct(on_reply, lambda: self.post(finish)), payload=payload,
            timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE,
        )  # fmt: skip
        return fut

    def alive(self, key: str) -> Any:
        """Declare a liveliness token on ``key`` (kept until close)."""
        tok = self.session.liveliness().declare_token(key)
        self._decl.append(tok)
        return tok

    def alive_now(self, key: str, timeout: float) -> asyncio.Future[list[str]]:
        """The liveliness tokens alive on ``key`` now (a liveliness query; never blocks
        the loop)."""
        fut: asyncio.Future[list[str]] = self.loop.create_future()
        out: list[str] = []

        def done() -> None:
            if not fut.done():
                fut.set_result(list(out))

        def on_reply(r: zenoh.Reply) -> None:
            if r.ok is not None:
                out.append(str(r.ok.key_expr))

        self.session.liveliness().get(
            key, direct(on_reply, lambda: self.post(done)), timeout=timeout
        )
        return fut

    def watch_alive(self, key: str, handler: Callable[[str, bool], None]) -> None:
        """``handler(key, alive)`` on the loop when a liveliness token appears/vanishes."""

        def cb(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.post(handler, str(sample.key_expr), alive)

        self._decl.append(
            self.session.liveliness().declare_subscriber(key, direct(cb), history=True)
        )

    def close(self) -> None:
        """Undeclare everything and close the session (a process must not exit without)."""
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        self._decl.clear()
        try:
            self.session.close()  # type: ignore[no-untyped-call]  # unannotated in zenoh's stub
        except Exception:  # noqa: BLE001
            pass


async def open_bus(conf: zenoh.Config) -> Bus:
    """Open a session (in a thread: opening may wait for the router) bound to this loop."""
    session = await asyncio.to_thread(zenoh.open, conf)
    return Bus(session, asyncio.get_running_loop())


CONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 2000, "period_increase_factor": 1.5}
"""Back-off of a client waiting for a router that is not up yet (:func:`open_bus_waiting`)."""


async def open_bus_waiting(make: Callable[[], zenoh.Config], say: Callable[[str], None]) -> Bus:
    """Like :func:`open_bus`, but a router that does not answer yet is waited for (an
    agent restarted while its router restarts must not exit): ``say`` hears of it once,
    then Zenoh retries with :data:`CONNECT_RETRY`'s back-off until a router answers.
    ``make`` builds the config (a config is used up by a failed open)."""
    try:
        return await open_bus(make())
    except zenoh.ZError as exc:
        if "Unable to connect" not in str(exc):
            raise
        say(f"{str(exc).split('!')[0]}: retrying until a router answers")
    conf = make()
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return await open_bus(conf)
