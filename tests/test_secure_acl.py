"""The access-controlled router of deploy/secure on loopback (real Zenoh sessions).

One router (free port, no scouting) with a fresh credentials dictionary, and one client
session per identity. Denials are silent, so every "cannot" is asserted as non-delivery:
a positive control through the same router (an allowed identity, same key) arrives
first, then the denied message still has not arrived ``QUIET`` s later.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from deploy.secure import HERE, ROLES, make_credentials, router_config, secure_config
from fleet.bus import listening
from fleet.keys import Keys
from token_protocol.token_messages import TokenRequest, encode

pytestmark = pytest.mark.integration

K = Keys("sec")
QUIET = 0.5  # how long a denied message must stay undelivered after the control arrived
TIMEOUT = 5.0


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
def creds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("creds")
    make_credentials(path)
    return path


@pytest.fixture(scope="module")
def endpoint(creds: Path) -> Iterator[str]:
    conf = router_config(["tcp/127.0.0.1:0"], creds)  # a free port, read back below
    conf.insert_json5("adminspace/enabled", "true")
    router = zenoh.open(conf)
    try:
        yield listening(router)[0]
    finally:
        router.close()


@pytest.fixture(scope="module")
def s(endpoint: str, creds: Path) -> Iterator[dict[str, zenoh.Session]]:
    """One session per identity, plus a second agent (``agent2``)."""
    names = [*ROLES, "agent2"]
    out = {n: zenoh.open(secure_config(n.rstrip("2"), [endpoint], creds)) for n in names}
    try:
        yield out
    finally:
        for session in out.values():
            session.close()


def until_delivered(put: Callable[[bytes], None], inbox: Inbox) -> None:
    """Put probes until one arrives: the subscription has reached the router."""
    for i in range(50):
        probe = f"probe-{i}".encode()
        put(probe)
        if inbox.wait_for(probe, 0.1):
            return
    raise AssertionError("the allowed identity's message never arrived")


def test_every_config_of_the_folder_parses() -> None:
    files = sorted(HERE.glob("*.json5"))
    assert {f.stem for f in files} == {"router", *ROLES}
    for f in files:
        zenoh.Config.from_file(str(f))


def test_a_client_without_or_with_wrong_credentials_cannot_connect(
    endpoint: str, creds: Path
) -> None:
    plain = zenoh.Config()
    plain.insert_json5("mode", '"client"')
    plain.insert_json5("scouting/multicast/enabled", "false")
    plain.insert_json5("connect/endpoints", json.dumps([endpoint]))
    wrong = secure_config("viewer", [endpoint], creds)
    wrong.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
    stranger = secure_config("viewer", [endpoint], creds)
    stranger.insert_json5("transport/auth/usrpwd/user", '"mallory"')
    for conf in (plain, wrong, stranger):
        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(conf)
        assert time.monotonic() - t0 < TIMEOUT  # refused at once, no retry loop


def test_an_operator_task_is_delivered_but_not_a_viewers_a_monitors_or_an_agents(
    s: dict[str, zenoh.Session],
) -> None:
    key = K.task("r1")
    inbox = Inbox()
    sub = s["agent"].declare_subscriber(key, inbox)
    try:
        until_delivered(lambda p: s["operator"].put(key, p), inbox)
        for who in ("viewer", "monitor", "agent2"):
            s[who].put(key, f'{{"goal": "E1", "task_id": "{who}"}}'.encode())
        s["operator"].put(key, b'{"goal": "E2", "task_id": "operator"}')
        assert inbox.wait_for(b'{"goal": "E2", "task_id": "operator"}')
        time.sleep(QUIET)
        assert not [p for p in inbox.items if b"viewer" in p or b"monitor" in p or b"agent2" in p]
    finally:
        sub.undeclare()


def test_only_an_operator_may_query_with_a_task(s: dict[str, zenoh.Session]) -> None:
    key = K.task("r2")
    asked: list[str] = []

    def serve(query: zenoh.Query) -> None:
        asked.append(query.payload.to_bytes().decode() if query.payload else "")
        query.reply(query.key_expr, b'{"accepted": true}')

    q = s["agent"].declare_queryable(key, serve)
    try:
        for _ in range(50):
            ok = [r.ok for r in s["operator"].get(key, payload=b"op", timeout=1.0) if r.ok]
            if ok:
                break
        assert ok and ok[0].payload.to_bytes() == b'{"accepted": true}'
        for who in ("viewer", "monitor", "agent2"):
            replies = list(s[who].get(key, payload=who.encode(), timeout=QUIET))
            assert [r for r in replies if r.ok] == [], who
        assert set(asked) == {"op"}  # the queryable never saw the others
    finally:
        q.undeclare()


def test_a_viewer_cannot_send_or_query_token_messages(s: dict[str, zenoh.Session]) -> None:
    inbox = Inbox()
    sub = s["agent"].declare_subscriber(K.token_request, inbox)
    handover = K.token_query("r3")
    asked: list[bytes] = []

    def serve(query: zenoh.Query) -> None:
        asked.append(b"?")
        query.reply(query.key_expr, b"ack")

    q = s["agent"].declare_queryable(handover, serve)
    try:
        until_delivered(lambda p: s["agent2"].put(K.token_request, p), inbox)
        fake = encode(TokenRequest(robot="r9", inc=1, req_id=1, t=0.0))
        for who in ("viewer", "monitor", "operator"):
            s[who].put(K.token_request, fake)
        s["agent2"].put(K.token_request, b"control")
        assert inbox.wait_for(b"control")
        time.sleep(QUIET)
        assert fake not in inbox.items
        assert [r for r in s["agent2"].get(handover, payload=b"h", timeout=1.0) if r.ok]
        n = len(asked)
        for who in ("viewer", "monitor", "operator"):
            assert [r for r in s[who].get(handover, payload=b"h", timeout=QUIET) if r.ok] == []
        assert len(asked) == n
    finally:
        sub.undeclare()
        q.undeclare()


def test_a_viewer_cannot_fake_a_robot(s: dict[str, zenoh.Session]) -> None:
    """Neither a liveliness token nor a handover queryable of a viewer reaches the agents."""
    real = s["agent2"].liveliness().declare_token(K.alive("r4"))
    fake = s["viewer"].liveliness().declare_token(K.alive("r5"))
    impostor = s["viewer"].declare_queryable(
        K.token_query("r5"), lambda q: q.reply(q.key_expr, b"stolen")
    )
    try:
        seen: set[str] = set()
        deadline = time.monotonic() + TIMEOUT
        while "r4" not in seen and time.monotonic() < deadline:
            for r in s["agent"].liveliness().get(K.all_alive, timeout=QUIET):
                if r.ok:
                    seen.add(str(r.ok.key_expr).rsplit("/", 1)[-1])
        assert seen == {"r4"}
        watched = Inbox()  # as fleet.bus.Bus.watch_alive: a subscriber with history
        watch = (
            s["agent"]
            .liveliness()
            .declare_subscriber(
                K.all_alive,
                lambda smp: watched.items.append(str(smp.key_expr).encode()),
                history=True,
            )
        )
        time.sleep(QUIET)
        watch.undeclare()
        assert watched.items == [K.alive("r4").encode()]
        replies = s["agent"].get(K.token_query("r5"), payload=b"h", timeout=QUIET)
        assert [r for r in replies if r.ok] == []
    finally:
        impostor.undeclare()
        fake.undeclare()
        real.undeclare()


def test_monitors_and_viewers_can_subscribe_to_poses_and_query_status(
    s: dict[str, zenoh.Session],
) -> None:
    inboxes = {who: Inbox() for who in ("monitor", "viewer", "operator")}
    subs = [s[who].declare_subscriber(K.poses, box) for who, box in inboxes.items()]
    status = s["agent"].declare_queryable(
        K.status("r6"), lambda q: q.reply(q.key_expr, b'{"robot": "r6"}')
    )
    try:
        for box in inboxes.values():
            until_delivered(lambda p: s["agent"].put(K.poses, p), box)
        for who in inboxes:
            got = [r.ok for r in s[who].get(K.status("r6"), timeout=TIMEOUT) if r.ok]
            assert got and got[0].payload.to_bytes() == b'{"robot": "r6"}', who
        for key in (K.trajectory("r6"), K.events("r6"), K.token_log):  # what agents publish
            box = Inbox()
            sub = s["monitor"].declare_subscriber(key, box)
            subs.append(sub)
            until_delivered(lambda p, key=key: s["agent"].put(key, p), box)
    finally:
        status.undeclare()
        for sub in subs:
            sub.undeclare()


def test_readers_get_the_agents_cached_events_and_task_states(
    s: dict[str, zenoh.Session],
) -> None:
    """Advanced publishers (fleet.bus) through the access control: a late monitor, viewer
    or operator gets an agent's cached events; all three may query a task's state."""
    import zenoh.ext as zext

    pub = zext.declare_advanced_publisher(
        s["agent"], K.events("r7"), cache=zext.CacheConfig(max_samples=4),
        sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
        publisher_detection=True,
    )  # fmt: skip
    tasks = s["agent"].declare_queryable(
        K.all_task_status, lambda q: q.reply(q.key_expr, b'{"state": "queued"}')
    )
    subs = []
    try:
        pub.put(b"cached-event")
        time.sleep(0.3)
        for who in ("monitor", "viewer", "operator"):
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
