"""The attacks of the threat model (docs/PROTOCOL.md) against a real secured router.

One router per module (mutual TLS, access control by certificate, a free port) with a
fresh fleet CA (``cobra secure init``'s :func:`deploy.certs.init`), and one client
session per identity. Denials are silent, so every "cannot" is asserted as
non-delivery: a positive control through the same router (the rightful identity, same
key) arrives first, then the denied message still has not arrived ``QUIET`` s later.
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
import zenoh.ext as zext

from deploy.certs import init
from deploy.secure import files, router_config, secure_config
from fleet import acl
from fleet.bus import Bus, listening, reply_key
from fleet.keys import ANY, Keys
from token_protocol.token_messages import TokenRequest, encode

pytestmark = pytest.mark.integration

FLEET = "sec"
K = Keys(FLEET)
ROBOTS = ["r1", "r2", "r3", "r9"]
QUIET = 0.5  # how long a denied message must stay undelivered after the control arrived
TIMEOUT = 5.0
NAMES = ("r1", "r2", "r3", "alice", "world", "monitor", "viewer", "r9")


class Inbox:
    """Payloads received by a callback (Zenoh threads), waited on from the test."""

    def __init__(self) -> None:
        self.items: list[bytes] = []
        self._cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.items.append(sample.payload.to_bytes())
            self._cond.notify_all()

    def wait_for(self, item: bytes, timeout: float = TIMEOUT) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: item in self.items, timeout)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet's folder; r9 is revoked (a certificate of the CA, no rights)."""
    path = tmp_path_factory.mktemp("certs") / "fleet"
    init(path, FLEET, ROBOTS, ["alice"])
    m = acl.Manifest.load(path)
    m.robots.remove("r9")
    m.save(path)
    return path


@pytest.fixture(scope="module")
def endpoint(certs: Path) -> Iterator[str]:
    conf = router_config(["tls/127.0.0.1:0"], certs)  # a free port, read back below
    router = zenoh.open(conf)
    try:
        where = listening(router)[0]
        assert where.startswith("tls/")
        yield where
    finally:
        router.close()  # type: ignore[no-untyped-call]


@pytest.fixture(scope="module")
def s(endpoint: str, certs: Path) -> Iterator[dict[str, zenoh.Session]]:
    """One session per identity."""
    out = {n: zenoh.open(secure_config(n, [endpoint], certs)) for n in NAMES}
    try:
        yield out
    finally:
        for session in out.values():
            session.close()  # type: ignore[no-untyped-call]


def until_delivered(put: Callable[[bytes], None], inbox: Inbox) -> None:
    """Put probes until one arrives: the subscription has reached the router."""
    for i in range(50):
        probe = f"probe-{i}".encode()
        put(probe)
        if inbox.wait_for(probe, 0.1):
            return
    raise AssertionError("the allowed identity's message never arrived")


def refused(conf: zenoh.Config) -> None:
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()  # type: ignore[no-untyped-call]
    assert time.monotonic() - t0 < 10.0


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


# ------------------------------------------------------------------ outsiders
def test_a_plain_tcp_client_is_refused(endpoint: str) -> None:
    plain = zenoh.Config()
    plain.insert_json5("mode", '"client"')
    plain.insert_json5("scouting/multicast/enabled", "false")
    plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{_port(endpoint)}"]))
    refused(plain)


def test_a_tls_client_without_a_certificate_or_from_another_ca_is_refused(
    endpoint: str, certs: Path, tmp_path: Path
) -> None:
    nocert = zenoh.Config()
    nocert.insert_json5("mode", '"client"')
    nocert.insert_json5("scouting/multicast/enabled", "false")
    nocert.insert_json5("connect/endpoints", json.dumps([endpoint]))
    nocert.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / acl.CA)))
    refused(nocert)
    other = tmp_path / "other"
    init(other, FLEET, ["r1"], ["alice"])  # same names, another CA
    refused(secure_config("r1", [endpoint], other))
    # ... and with the fleet's CA to check the router, but its own certificate
    mixed = secure_config("alice", [endpoint], other)
    mixed.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / acl.CA)))
    refused(mixed)


class Relay:
    """A TCP relay between a client and the router (a wiretap, or a tamperer): it keeps
    every byte that passes, and flips a bit of the client's bytes when told to."""

    def __init__(self, target: int) -> None:
        self.target = target
        self.seen = bytearray()
        self.tamper = False
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            server = socket.create_connection(("127.0.0.1", self.target))
            threading.Thread(target=self._pipe, args=(client, server, True), daemon=True).start()
            threading.Thread(target=self._pipe, args=(server, client, False), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket, upstream: bool) -> None:
        try:
            while data := src.recv(65536):
                self.seen += data
                if upstream and self.tamper and len(data) > 40:
                    data = data[:30] + bytes([data[30] ^ 0x01]) + data[31:]
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for x in (src, dst):
                try:
                    x.close()
                except OSError:
                    pass

    def close(self) -> None:
        self.listener.close()


def test_a_passive_listener_sees_no_payload(
    s: dict[str, zenoh.Session], endpoint: str, certs: Path
) -> None:
    relay = Relay(_port(endpoint))
    tapped = zenoh.open(secure_config("alice", [f"tls/127.0.0.1:{relay.port}"], certs))
    inbox = Inbox()
    sub = s["r2"].declare_subscriber(K.task("r2", "alice"), inbox)
    try:
        secret = b'{"goal": "E66", "task_id": "wiretapped-secret"}'
        until_delivered(lambda p: tapped.put(K.task("r2", "alice"), p), inbox)
        tapped.put(K.task("r2", "alice"), secret)
        assert inbox.wait_for(secret)  # it went through the relay ...
        assert len(relay.seen) > 1000
        for clear in (b"wiretapped-secret", b"E66", K.task("r2", "alice").encode(), b"probe-"):
            assert clear not in relay.seen, clear  # ... and the relay read none of it
    finally:
        sub.undeclare()
        tapped.close()  # type: ignore[no-untyped-call]
        relay.close()


def test_a_man_in_the_middle_cannot_rewrite_a_task(
    s: dict[str, zenoh.Session], endpoint: str, certs: Path
) -> None:
    """Flipped bits fail TLS's integrity check: the link drops, nothing altered arrives."""
    relay = Relay(_port(endpoint))
    tapped = zenoh.open(secure_config("alice", [f"tls/127.0.0.1:{relay.port}"], certs))
    inbox = Inbox()
    key = K.task("r3", "alice")
    sub = s["r3"].declare_subscriber(key, inbox)
    try:
        until_delivered(lambda p: tapped.put(key, p), inbox)
        before = list(inbox.items)
        relay.tamper = True
        for i in range(20):
            tapped.put(key, f'{{"goal": "E66", "n": {i}}}'.encode() * 4)
        time.sleep(1.0)
        sent = {f'{{"goal": "E66", "n": {i}}}'.encode() * 4 for i in range(20)}
        after = inbox.items[len(before) :]
        assert set(after) <= sent  # altered, never ...
        assert len(after) < len(sent)  # ... for the link drops at the first bad record
    finally:
        sub.undeclare()
        tapped.close()  # type: ignore[no-untyped-call]
        relay.close()


def test_a_router_impostor_is_refused(certs: Path, tmp_path: Path) -> None:
    """A fake router with another CA's certificate, or with a robot's certificate of the
    fleet (its name is not the router's), gets no client."""
    other = tmp_path / "other"
    init(other, FLEET, ["r1"], ["alice"])
    for folder, cert in ((other, "router"), (certs, "r1")):
        conf = router_config(["tls/127.0.0.1:0"], certs)
        conf.insert_json5(
            "transport/link/tls/listen_certificate", json.dumps(str(acl.cert_path(folder, cert)))
        )
        conf.insert_json5(
            "transport/link/tls/listen_private_key", json.dumps(str(acl.key_path(folder, cert)))
        )
        fake = zenoh.open(conf)
        try:
            refused(secure_config("alice", listening(fake), certs))
        finally:
            fake.close()  # type: ignore[no-untyped-call]


# ------------------------------------------------------------------ a compromised robot
def test_r1_cannot_publish_r2s_trajectory_events_or_token_messages(
    s: dict[str, zenoh.Session],
) -> None:
    """(r2's status is a queryable: see the next test.)"""
    keys = [
        K.trajectory("r2"),
        K.events("r2"),
        K.token_broadcast("r2"),
        K.token_log_of("r2"),
    ]
    for key in keys:
        inbox = Inbox()
        sub = s["viewer"].declare_subscriber(key, inbox)
        try:
            until_delivered(lambda p, key=key: s["r2"].put(key, p), inbox)
            forged = encode(TokenRequest(robot="r2", inc=1, req_id=7, t=0.0))
            s["r1"].put(key, forged)
            s["r2"].put(key, b"control")
            assert inbox.wait_for(b"control")
            time.sleep(QUIET)
            assert forged not in inbox.items, key
        finally:
            sub.undeclare()


def test_r1_cannot_answer_r2s_queries_nor_query_in_r2s_name(
    s: dict[str, zenoh.Session],
) -> None:
    asked: list[str] = []

    def impostor(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(query.key_expr, b"from-r1")

    fakes = [
        s["r1"].declare_queryable(key, impostor)
        for key in (K.task("r2"), K.status("r2"), K.token_query("r2"), f"{K.root}/**")
    ]
    real = s["r2"].declare_queryable(K.token_query("r2"), lambda q: q.reply(q.key_expr, b"from-r2"))
    try:
        time.sleep(QUIET)
        for who, key in (
            ("alice", K.task("r2", "alice")),
            ("viewer", K.status("r2")),
            ("r3", K.token_query("r2", "r3")),
        ):
            got = [r.ok.payload.to_bytes() for r in s[who].get(key, timeout=1.0) if r.ok]
            assert b"from-r1" not in got, key
        got = [r.ok.payload.to_bytes() for r in s["r3"].get(K.token_query("r2", "r3"), timeout=1)]
        assert got == [b"from-r2"]
        assert asked == []
        # r1 sends r2 a query that says it comes from r3: the router drops it (r1's own
        # queryables answer it inside r1's session, never through the router)
        got = [r.ok.payload.to_bytes() for r in s["r1"].get(K.token_query("r2", "r3"), timeout=1)]
        assert b"from-r2" not in got
    finally:
        real.undeclare()
        for q in fakes:
            q.undeclare()


def test_r1_cannot_claim_to_be_r2_alive(s: dict[str, zenoh.Session]) -> None:
    fake = s["r1"].liveliness().declare_token(K.incarnation("r2", "fake"))
    real = s["r3"].liveliness().declare_token(K.alive("r3"))
    try:
        seen: set[str] = set()
        deadline = time.monotonic() + TIMEOUT
        while K.alive("r3") not in seen and time.monotonic() < deadline:
            for r in s["viewer"].liveliness().get(f"{K.root}/alive/**", timeout=QUIET):
                if r.ok:
                    seen.add(str(r.ok.key_expr))
        assert seen == {K.alive("r3")}
    finally:
        fake.undeclare()
        real.undeclare()


def test_a_second_r2_is_refused(s: dict[str, zenoh.Session], endpoint: str, certs: Path) -> None:
    """Bus-level: while one process of r2 holds its incarnation token, a second one's
    start check (agents.process.sole) says no, after waiting out a lease."""
    from agents.process import sole

    token = s["r2"].liveliness().declare_token(K.incarnation("r2", "first"))

    async def second() -> tuple[bool, float]:
        session = zenoh.open(secure_config("r2", [endpoint], certs))
        bus = Bus(session, asyncio.get_running_loop())
        try:
            t0 = time.monotonic()
            return await sole(bus, K, "r2", lease_ms=500), time.monotonic() - t0
        finally:
            bus.close()

    try:
        alone, waited = asyncio.run(second())
        assert not alone and 1.5 <= waited < 6
    finally:
        token.undeclare()

    async def after() -> bool:
        session = zenoh.open(secure_config("r2", [endpoint], certs))
        bus = Bus(session, asyncio.get_running_loop())
        try:
            return await sole(bus, K, "r2", lease_ms=500)
        finally:
            bus.close()

    assert asyncio.run(after())  # once the first is gone, a restart goes ahead


def test_a_second_r2_agent_process_exits(
    s: dict[str, zenoh.Session], endpoint: str, certs: Path, tmp_path: Path
) -> None:
    """The agent itself: started while r2 is alive, it prints the error and exits 3."""
    import os

    from agents.process import DUPLICATE

    token = s["r2"].liveliness().declare_token(K.incarnation("r2", "running"))
    try:
        env = {**os.environ, acl.CERTS_ENV: str(certs)}
        args = [sys.executable, "-m", "agents", "--id", "r2", "--env", "warehouse"]
        args += ["--start", "E1", "--fleet", FLEET, "--connect", endpoint, "--lease-ms", "500"]
        proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 3, proc.stderr[-500:]
        assert DUPLICATE in proc.stderr and "Traceback" not in proc.stderr
    finally:
        token.undeclare()


# ------------------------------------------------------------------ viewers, monitor, revoked
def test_a_viewer_or_the_monitor_cannot_stop_anything(s: dict[str, zenoh.Session]) -> None:
    stop = b'{"cmd": "stop"}'
    for key_of in (K.control_by, K.world_control_by):
        inbox = Inbox()
        sub = s["r3"].declare_subscriber(key_of(ANY), inbox)  # (a session hears its own)
        try:
            until_delivered(lambda p, key_of=key_of: s["alice"].put(key_of("alice"), p), inbox)
            for who in ("viewer", "monitor", "r1", "world"):
                for name in (who, "alice"):
                    s[who].put(key_of(name), stop + who.encode())
            s["alice"].put(key_of("alice"), b"control")
            assert inbox.wait_for(b"control")
            time.sleep(QUIET)
            assert not [p for p in inbox.items if p.startswith(stop)], key_of(ANY)
        finally:
            sub.undeclare()


def test_nobody_but_an_operator_puts_tasks_or_roster_changes(
    s: dict[str, zenoh.Session],
) -> None:
    for key_of in (lambda o: K.task("r1", o), K.roster_by):
        inbox = Inbox()
        sub = s["r1"].declare_subscriber(key_of(ANY), inbox)
        try:
            until_delivered(lambda p, key_of=key_of: s["alice"].put(key_of("alice"), p), inbox)
            for who in ("viewer", "monitor", "r2", "world"):
                s[who].put(key_of(who), b"forged")
                s[who].put(key_of("alice"), b"forged")
            s["alice"].put(key_of("alice"), b"control")
            assert inbox.wait_for(b"control")
            time.sleep(QUIET)
            assert b"forged" not in inbox.items
        finally:
            sub.undeclare()


def test_a_revoked_certificate_sees_and_says_nothing(s: dict[str, zenoh.Session]) -> None:
    revoked, rightful = Inbox(), Inbox()
    subs = [
        s["r9"].declare_subscriber(K.trajectory("r2"), revoked),
        s["viewer"].declare_subscriber(K.trajectory("r2"), rightful),
    ]
    heard = Inbox()
    subs.append(s["viewer"].declare_subscriber(K.trajectory("r9"), heard))
    try:
        until_delivered(lambda p: s["r2"].put(K.trajectory("r2"), p), rightful)
        s["r9"].put(K.trajectory("r9"), b"r9-speaks")
        time.sleep(QUIET)
        assert revoked.items == [] and heard.items == []
        assert [r for r in s["r9"].get(K.status("r2"), timeout=QUIET) if r.ok] == []
    finally:
        for sub in subs:
            sub.undeclare()


def test_readers_get_a_robots_cached_events_and_task_states(
    s: dict[str, zenoh.Session],
) -> None:
    """Advanced publishers (fleet.bus) through the access control: a late monitor, viewer
    or operator gets r3's cached events; all of them may query a task's state."""
    pub = zext.declare_advanced_publisher(
        s["r3"], K.events("r3"), cache=zext.CacheConfig(max_samples=4),
        sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
        publisher_detection=True,
    )  # fmt: skip
    tasks = s["r3"].declare_queryable(
        K.all_task_status, lambda q: q.reply(q.key_expr, b'{"state": "queued"}')
    )
    subs = []
    try:
        pub.put(b"cached-event")
        time.sleep(0.3)
        for who in ("monitor", "viewer", "alice", "r1"):
            box = Inbox()
            subs.append(zext.declare_advanced_subscriber(
                s[who], K.all_events, box,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=4),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            ))  # fmt: skip
            assert box.wait_for(b"cached-event"), who
            got = [r.ok for r in s[who].get(K.task_status("t-1"), timeout=TIMEOUT) if r.ok]
            assert got and got[0].payload.to_bytes() == b'{"state": "queued"}', who
    finally:
        for sub in subs:
            sub.undeclare()
        tasks.undeclare()
        pub.undeclare()


def test_every_robot_answers_a_query_for_every_robot_on_its_own_key(
    s: dict[str, zenoh.Session],
) -> None:
    """``cobra fleet list|stop`` and ``cobra task list`` ask every robot at once
    (``robots/*/...``): each answers on its own key (:func:`fleet.bus.reply_key`), which
    its rules let it reply on; an answer on the query's wildcard key is dropped."""
    decl = []
    for r in ("r1", "r2", "r3"):
        for served in (K.status(r), K.task_list(r), K.task(r)):

            def answer(q: zenoh.Query, served: str = served, r: str = r) -> None:
                key = reply_key(served, str(q.key_expr)) if r != "r3" else q.key_expr
                q.reply(key, r.encode())

            decl.append(s[r].declare_queryable(served, answer))
    time.sleep(0.3)
    try:
        for sel, who in ((K.status(ANY), "viewer"), (K.all_task_lists, "monitor"),
                         (K.task(ANY, "alice"), "alice")):  # fmt: skip
            got = sorted(
                x.ok.payload.to_bytes()
                for x in s[who].get(
                    sel, timeout=TIMEOUT, consolidation=zenoh.ConsolidationMode.NONE
                )
                if x.ok
            )
            assert got == [b"r1", b"r2"], (sel, got)  # r3 answered on the wildcard: dropped
    finally:
        for d in decl:
            d.undeclare()


def test_the_json5_files_parse_and_name_the_certificates(certs: Path) -> None:
    out = files(certs)
    assert set(out) == {
        "router.json5",
        *(f"{n}.json5" for n in acl.Manifest.load(certs).identities() if n != "router"),
    }
    for name, text in out.items():
        path = certs / f"check-{name}"
        path.write_text(text)
        zenoh.Config.from_file(str(path))
        assert str(certs / acl.CA) in text, name


def test_a_revoked_robot_loses_its_rights_when_the_router_reloads(tmp_path: Path) -> None:
    """``cobra secure revoke`` then SIGHUP: the router reopens on the same port with the new
    manifest; the robot's session comes back but its puts are no longer forwarded."""
    import signal

    from cobra_cli.main import main as cobra
    from deploy.router import READY, RELOADED

    folder = tmp_path / "fleet"
    init(folder, FLEET, ["r1", "r2"], ["alice"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.router", "--listen", "tls/127.0.0.1:0"]
        + ["--secure", str(folder)],
        stdout=subprocess.PIPE,
        text=True,
    )
    sessions: list[zenoh.Session] = []
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert READY in line, line
        where = line.split(READY, 1)[1].strip()
        r2, viewer = (zenoh.open(secure_config(n, [where], folder)) for n in ("r2", "viewer"))
        sessions += [r2, viewer]
        inbox = Inbox()
        viewer.declare_subscriber(K.trajectory("r2"), inbox)
        until_delivered(lambda p: r2.put(K.trajectory("r2"), p), inbox)
        assert cobra(["secure", "revoke", "r2", "--dir", str(folder)]) == 0
        proc.send_signal(signal.SIGHUP)
        assert RELOADED in proc.stdout.readline()
        # the viewer is back and r1's rights hold
        r1 = zenoh.open(secure_config("r1", [where], folder))
        sessions.append(r1)
        again = Inbox()
        viewer.declare_subscriber(K.trajectory("r1"), again)
        until_delivered(lambda p: r1.put(K.trajectory("r1"), p), again)  # rights hold
        deadline = time.monotonic() + TIMEOUT  # r2 is connected again: denied, not cut off
        while not list(r2.info.routers_zid()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert list(r2.info.routers_zid())
        before = len(inbox.items)
        for _ in range(10):
            r2.put(K.trajectory("r2"), b"after-revoke")
            time.sleep(0.05)
        time.sleep(QUIET)
        assert inbox.items[before:] == []
    finally:
        for x in sessions:
            x.close()  # type: ignore[no-untyped-call]
        proc.terminate()
        proc.wait(timeout=10)


def test_linked_routers_carry_the_fleet_and_each_applies_the_rules(
    s: dict[str, zenoh.Session], endpoint: str, certs: Path
) -> None:
    """Router B links to the module's router A with the ``router`` certificate: r1 on B
    reaches a viewer on A, a late monitor on A gets r3's cached event from B, and r1's
    forgery on B is dropped by B."""
    from fleet.links import router_config as links_router_config

    b = zenoh.open(links_router_config(["tls/127.0.0.1:0"], [endpoint], secure=certs))
    on_b: list[zenoh.Session] = []
    try:
        where = listening(b)
        r1, r3 = (zenoh.open(secure_config(n, where, certs)) for n in ("r1", "r3"))
        on_b += [r1, r3]
        inbox = Inbox()
        sub = s["viewer"].declare_subscriber(f"{K.root}/robots/*/trajectory", inbox)
        until_delivered(lambda p: r1.put(K.trajectory("r1"), p), inbox)
        r1.put(K.trajectory("r2"), b"forged-over-b")
        r1.put(K.trajectory("r1"), b"control")
        assert inbox.wait_for(b"control")
        time.sleep(QUIET)
        assert b"forged-over-b" not in inbox.items
        sub.undeclare()
        pub = zext.declare_advanced_publisher(
            r3, K.events("r3"), cache=zext.CacheConfig(max_samples=4),
            sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
            publisher_detection=True,
        )  # fmt: skip
        pub.put(b"cached-over-b")
        time.sleep(0.3)
        box = Inbox()
        late = zext.declare_advanced_subscriber(
            s["monitor"], K.all_events, box,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=4),
            recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        )  # fmt: skip
        try:
            assert box.wait_for(b"cached-over-b")
        finally:
            late.undeclare()
            pub.undeclare()
    finally:
        for x in on_b:
            x.close()  # type: ignore[no-untyped-call]
        b.close()  # type: ignore[no-untyped-call]
