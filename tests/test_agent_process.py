"""The agent process's glue without Zenoh: a recording bus stands in for the session."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from agents.process import AgentProcess, AgentProcessConfig
from fleet.clock import SharedClock
from planner.envjson import load_environment
from token_protocol.token_messages import Ballot, TokenRequest, TokenSeen, peek_type

B = Ballot(n=1, robot="r2", inc=1)


class RecordingBus:
    """Records every put; nothing is sent anywhere."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key, payload))

    def post(self, fn: Any, *args: Any) -> None:
        asyncio.get_running_loop().call_soon(fn, *args)


def agent(**kw: Any) -> tuple[AgentProcess, RecordingBus]:
    start = load_environment("hall").endpoint_names[0]
    cfg = AgentProcessConfig(id="r1", env="hall", start=start, fleet="t", **kw)
    bus = RecordingBus()
    return AgentProcess(cfg, bus, SharedClock(time.time(), 1.0)), bus  # type: ignore[arg-type]


def _types(bus: RecordingBus) -> list[str | None]:
    return [peek_type(d) for k, d in bus.puts if "/token/request/" in k]


async def test_a_beacon_and_what_follows_it_go_out_later_in_order() -> None:
    ap, bus = agent(beacon_delay=0.05)
    ap._broadcast(TokenSeen(holder="r1", ballot=B, seq=4, t=1.0))
    ap._broadcast(TokenRequest(robot="r1", inc=1, req_id=2, t=1.0))
    assert _types(bus) == []  # held back: the ack travels first
    await asyncio.sleep(0.2)
    assert _types(bus) == ["TokenSeen", "TokenRequest"]
    ap._broadcast(TokenRequest(robot="r1", inc=1, req_id=3, t=2.0))
    assert _types(bus) == ["TokenSeen", "TokenRequest", "TokenRequest"]  # nothing held: at once


async def test_without_a_beacon_delay_broadcasts_go_out_at_once() -> None:
    ap, bus = agent(beacon_delay=0.0)
    ap._broadcast(TokenSeen(holder="r1", ballot=B, seq=4, t=1.0))
    assert _types(bus) == ["TokenSeen"]


async def test_an_idle_robot_keeps_beacons_for_later_and_handles_them_in_order() -> None:
    ap, bus = agent()
    ap.inbox.urgent = False  # neither wants nor holds the token
    seen = []
    ap.node.on_broadcast = lambda msg, now: seen.append((type(msg).__name__, now)) or []  # type: ignore[method-assign]
    from token_protocol.token_messages import encode

    ap._received(
        "broadcast",
        "cobra/t/token/request/r2",
        encode(TokenSeen(holder="r2", ballot=B, seq=1, t=1.0)),
    )
    ap._received(
        "broadcast",
        "cobra/t/token/request/r2",
        encode(TokenRequest(robot="r2", inc=1, req_id=1, t=1.0)),
    )
    await asyncio.sleep(0.05)
    assert seen == []  # the loop was not woken
    ap._drain()
    assert [t for t, _ in seen] == ["TokenSeen", "TokenRequest"]
    assert seen[0][1] <= seen[1][1]  # each at its arrival time


def test_a_bad_beacon_delay_is_refused() -> None:
    with pytest.raises(ValueError, match="beacon_delay"):
        agent(beacon_delay=5.0)


def _handover_logs(bus: RecordingBus) -> list[tuple[int, float | None]]:
    from fleet.messages import TokenLog
    from fleet.wire import unpack

    logs = [unpack(d, TokenLog) for k, d in bus.puts if "/token/log/" in k]
    return [(g.seq, g.handover_ms) for g in logs if g.kind == "handover"]


async def test_every_accepted_handover_is_timed_by_its_ack() -> None:
    from token_protocol.token_messages import Handover, HandoverAck, Token, encode

    ap, bus = agent()
    replies = [encode(HandoverAck(robot="r2", ballot=B, seq=5, accepted=True))]

    def query(*a: Any, **k: Any) -> asyncio.Future[list[bytes]]:
        fut = asyncio.get_running_loop().create_future()
        asyncio.get_running_loop().call_later(0.01, fut.set_result, list(replies))
        return fut

    bus.query = query  # type: ignore[attr-defined]
    offer = Handover(token=Token(ballot=B, seq=5, phi={}, holder="r2", t=1.0), sender="r1",
                     sent_at=1.0)  # fmt: skip
    ap._send("r2", offer)
    await asyncio.sleep(0.05)
    ((seq, ms),) = _handover_logs(bus)
    assert seq == 5 and ms is not None and ms >= 10.0  # timed by the ack
    no = HandoverAck(robot="r2", ballot=B, seq=5, accepted=False, reason="stale-ballot")
    replies[:] = [encode(no)]
    ap._send("r2", offer)
    await asyncio.sleep(0.05)
    replies[:] = []  # no answer
    ap._send("r2", offer)
    await asyncio.sleep(0.05)
    assert len(_handover_logs(bus)) == 1  # refusals and silence are no handovers


def test_the_command_line_is_generated_from_the_config(capsys: pytest.CaptureFixture) -> None:
    from agents.process import main

    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for flag in ("--regen-delay", "--beacon-delay", "--state-dir", "--think", "--delta"):
        assert flag in text
    assert "plain" not in text  # one token protocol
    assert main(["--id", "r1", "--start", "NOPE", "--env", "hall"]) == 2
    assert main(["--id", "r1", "--start", "E1", "--env", "hall", "--speed", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("agent: error: --start")
    assert err[1].startswith("agent: error: --speed")


async def test_a_handover_is_answered_before_the_robot_takes_the_token() -> None:
    """The sender waits for the ack: granting (Φ, planning) comes after it went out."""
    from token_protocol.token_messages import Handover, Token, encode

    ap, bus = agent()
    order: list[str] = []
    ap.node.alive.add("r2")
    real_do = ap._do
    ap._do = lambda acts: order.append("do") or real_do(acts)  # type: ignore[method-assign]
    b = Ballot(n=2, robot="r1", inc=ap.node.token.inc)
    tok = Token(ballot=b, seq=5, phi={}, holder="r1", t=ap.clock.now())
    offer = Handover(token=tok, sender="r2", sent_at=ap.clock.now())
    ap._on_query("cobra/t/token/query/r1/r2", encode(offer), lambda data: order.append("reply"))
    assert order == ["reply", "do"]
    assert ap._held_back  # and then it took the token: its beacon waits for beacon_delay


async def test_an_accept_is_stored_and_answered_on_zenohs_thread(tmp_path: Any) -> None:
    import threading

    from agents.marker import Marker, boot_id, write_marker
    from agents.slots import SlotFile
    from token_protocol.acceptor import Acceptor
    from token_protocol.token_messages import Accept, Accepted, Handover, Token, decode, encode

    # a robot that stopped cleanly before: its state is trusted (a blank one recovers first)
    SlotFile(tmp_path / "t-r1.acceptor").write(Acceptor("r1").dump())
    write_marker(SlotFile(tmp_path / "t-r1.run"), Marker(boot_id(), clean=True, durable=True))
    ap, bus = agent(state_dir=str(tmp_path))
    assert ap.trust is not None and ap.trust.why == "trusted"
    ap.node.alive.add("r2")
    tok = Token(ballot=B, seq=3, phi={}, holder="r2", t=1.0, members=["r1", "r2"],
                acceptors=["r1", "r2"])  # fmt: skip
    answers: list[bytes] = []
    posted: list[Any] = []
    bus.post = lambda fn, *a: posted.append((fn, a))  # type: ignore[method-assign]
    took: list[bool] = []

    def zenoh_thread() -> None:
        accept = encode(Accept(token=tok))
        took.append(ap._on_query_now("cobra/t/token/query/r1/r2", accept, answers.append))
        given = tok.model_copy(update={"holder": "r1", "ballot": Ballot(n=2, robot="r1", inc=1)})
        ho = Handover(token=given, sender="r2", sent_at=1.0)
        took.append(ap._on_query_now("k", encode(ho), answers.append))

    t = threading.Thread(target=zenoh_thread)
    t.start()
    t.join()
    assert took == [True, False]  # the handover is left to the loop
    (ans,) = [decode(a) for a in answers]
    assert isinstance(ans, Accepted) and ans.ok and ans.seq == 3
    stored = Acceptor("r1", SlotFile(tmp_path / "t-r1.acceptor").read())
    assert stored.accepted is not None and stored.accepted.token.seq == 3  # before the answer
    assert len(posted) == 1  # the rest of the step goes to the loop


def test_token_messages_that_name_another_sender_than_their_key_are_dropped(
    tmp_path: Any,
) -> None:
    """A payload must name the robot its key names (the ACL lets only that robot's
    certificate write there): a broadcast or a token query that does not is counted and
    dropped, never handed to the node; the robot's own key is what it broadcasts on."""
    from agents.marker import Marker, boot_id, write_marker
    from agents.slots import SlotFile
    from fleet.keys import Keys
    from token_protocol.acceptor import Acceptor
    from token_protocol.token_messages import Prepare, encode

    # a trusted state (a blank robot answers no Prepare until it recovered)
    SlotFile(tmp_path / "t-r1.acceptor").write(Acceptor("r1").dump())
    write_marker(SlotFile(tmp_path / "t-r1.run"), Marker(boot_id(), clean=True, durable=True))

    async def body() -> None:
        ap, bus = agent(state_dir=str(tmp_path))
        ap.node.alive.add("r2")
        k = Keys("t")
        ap._broadcast(TokenRequest(robot="r1", inc=1, req_id=1, t=1.0))
        assert bus.puts[-1][0] == k.token_broadcast("r1")
        forged = encode(TokenRequest(robot="r2", inc=1, req_id=9, t=1.0))
        ap._received("broadcast", k.token_broadcast("r3"), forged)
        ap._drain()
        assert ap.forged == 1
        replies: list[bytes] = []
        prepare = encode(Prepare(ballot=Ballot(n=5, robot="r2", inc=1), t=1.0))
        assert ap._query(k.token_query("r1", "r3"), prepare, replies.append) == []
        assert replies == [] and ap.forged == 2
        ap._query(k.token_query("r1", "r2"), prepare, replies.append)  # the same, rightly sent
        assert len(replies) == 1 and ap.forged == 2

    asyncio.run(body())


async def test_a_token_query_stays_open_for_late_answers() -> None:
    """Issue 25: a query's answer counts for the query window (4 × ack_timeout), not only
    for ack_timeout: before, Zenoh dropped a slow member's answers and the fleet stalled."""
    from token_protocol.token_messages import Prepare

    ap, bus = agent(ack_timeout=0.5)
    asked: list[float] = []

    def query(selector: str, payload: bytes | None, timeout: float, first: bool = False) -> Any:
        asked.append(timeout)
        fut = asyncio.get_running_loop().create_future()
        fut.set_result([])
        return fut

    bus.query = query  # type: ignore[attr-defined]
    ap._send("r2", Prepare(ballot=B, t=1.0))
    await asyncio.sleep(0.01)
    assert asked == [2.0]


def test_genesis_without_a_roster_is_refused_in_one_line(capsys: pytest.CaptureFixture) -> None:
    from agents.process import main

    start = load_environment("hall").endpoint_names[0]
    # a port nobody listens on: before the check, this tried to start a fleet of one
    argv = ["--id", "r0", "--env", "hall", "--start", start, "--genesis",
            "--connect", "tcp/127.0.0.1:9"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--genesis needs --roster" in err, err


def test_the_agent_judges_its_stored_state_and_marks_a_clean_stop(tmp_path: Any) -> None:
    first, _ = agent(state_dir=str(tmp_path))
    assert first.trust is not None and first.trust.blank and first.node.token.amnesiac
    from token_protocol.node import Store

    for a in first.node.token.boot():  # the boot store (start() would carry it out)
        if isinstance(a, Store):
            first._store(a)
    first.clean_stop()
    again, _ = agent(state_dir=str(tmp_path))
    assert again.trust is not None and again.trust.why == "trusted"
    assert again.node.token.amnesiac  # the blank flag is stored until it recovers
    slot = tmp_path / "t-r1.acceptor.0"
    slot.write_bytes(slot.read_bytes()[:5])  # a torn write
    torn, _ = agent(state_dir=str(tmp_path))
    assert torn.trust is not None and torn.trust.amnesiac and torn.node.token.amnesiac
