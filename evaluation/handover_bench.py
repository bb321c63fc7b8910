"""The token handover path alone, between two processes over a Zenoh router.

``cobra bench handover --robots 50 --knots 60 --samples 300``: a router, a responder
process serving ``token/query/b`` as an agent does (decode the ``Handover``, reply
an encoded ``HandoverAck``), and this process as the sender. It times send → ack as the
agent does (``Bus.get``, replies by callback), with a Φ of ``robots`` trajectories of
``knots`` knots of which one changes per handover, as in a fleet. So it gives the floor
under the fleet's handover figure: serialisation, two Zenoh hops through the router and
the thread handovers, with no other process competing for the CPU. ``--secure`` runs the
same over mutual TLS with the access control of a fresh fleet of two (robots ``a``, ``b``).

The bare commit round (issue 27): with ``acceptors`` > 0 it also starts that many acceptor
processes (``c0`` …) whose handlers do nothing (on Zenoh's thread, as an agent's acceptor
answers: no decode, no store, a ready-made ``Accepted``), and times rounds in which this
process sends one encoded ``Accept`` (the token with the same Φ) to ``quorum`` of them at
once (turning with the round, as thrifty accepts do) and waits for all their answers: the
floor under the fleet's commit figure (release → chosen by a majority), with the fleet's
message size and process hops but no storage, no decoding and no other process competing.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path

from fleet.acl import CERTS_ENV, tls_endpoint
from fleet.bus import Bus, client_config, open_bus
from fleet.keys import Keys
from planner.terp import DELTA
from token_protocol.token_messages import (
    Accept,
    Accepted,
    Ballot,
    Handover,
    HandoverAck,
    ProtocolError,
    Token,
    decode,
    encode,
)

FLEET = "hbench"


def _phi(robots: int, knots: int, rng: random.Random) -> dict[str, list[list[float]]]:
    return {f"r{i}": _traj(knots, rng) for i in range(robots)}


def _traj(knots: int, rng: random.Random) -> list[list[float]]:
    t0 = rng.uniform(0, 100)
    return [[t0 + DELTA * k, rng.uniform(0, 50), rng.uniform(0, 50)] for k in range(knots)]


async def serve(connect: str, name: str = "b") -> None:
    """The responder: answer every handover with an ack, as an agent does; an acceptor
    (``name`` not ``b``) answers every query at once with a ready-made ``Accepted``."""
    bus = await open_bus(client_config(name, [connect]))  # secured if $COBRA_ZENOH_CERTS
    if name != "b":
        ballot = Ballot(n=1, robot="a", inc=1)
        ok = encode(Accepted(acceptor=name, ballot=ballot, seq=0, ok=True, promised=ballot))

        def now(key: str, data: bytes, reply) -> bool:  # type: ignore[no-untyped-def]
            reply(ok)
            return True

        bus.queryable(Keys(FLEET).token_query(name), lambda k, d, reply: None, now=now)
        print("ready", flush=True)
        try:
            await asyncio.Event().wait()
        finally:
            bus.close()
        return

    def on_handover(key: str, data: bytes, reply) -> None:  # type: ignore[no-untyped-def]
        try:
            msg = decode(data)
        except ProtocolError:
            return
        if isinstance(msg, Handover):
            tok = msg.token
            ack = HandoverAck(robot="b", ballot=tok.ballot, seq=tok.seq, accepted=True)
            reply(encode(ack))

    bus.queryable(Keys(FLEET).token_query("b"), on_handover)
    print("ready", flush=True)
    try:
        await asyncio.Event().wait()
    finally:
        bus.close()


async def _measure(
    bus: Bus, robots: int, knots: int, samples: int, gap: float = 0.0
) -> dict[str, float]:
    rng = random.Random(1)
    phi = _phi(robots, knots, rng)
    key = Keys(FLEET).token_query("b", "a")
    lat, enc, dec = [], [], []
    tok = Token(ballot=Ballot(n=1, robot="b", inc=1), seq=0, phi=phi, holder="b", t=0.0)
    for i in range(samples + 20):  # the first 20 warm up
        # one entry changes per handover; the others are the same objects, as in an agent
        # (a token arrives by decode and leaves by ``model_copy`` with the own entry new)
        new = {**tok.phi, f"r{i % robots}": _traj(knots, rng)}
        tok = tok.model_copy(update={"phi": new, "seq": i})
        t0 = time.perf_counter()
        data = encode(Handover(token=tok, sender="a", sent_at=0.0))
        t1 = time.perf_counter()
        decode(data)  # what the recipient pays, timed here on its own
        t2 = time.perf_counter()
        s0 = time.perf_counter()
        replies = await bus.get(key, data, timeout=2.0, first=True)
        ms = (time.perf_counter() - s0) * 1000
        if gap:
            await asyncio.sleep(gap)  # idle, as between two handovers of a fleet
        if not replies:
            raise RuntimeError("the responder did not answer")
        if i >= 20:
            lat.append(ms)
            enc.append((t1 - t0) * 1000)
            dec.append((t2 - t1) * 1000)
    q = statistics.quantiles(lat, n=100)
    return {
        "bytes": len(data),
        "p50_ms": statistics.median(lat),
        "p99_ms": q[98],
        "encode_ms": statistics.median(enc),
        "decode_ms": statistics.median(dec),
    }


async def _measure_round(
    bus: Bus, robots: int, knots: int, samples: int, acceptors: int, quorum: int, gap: float
) -> dict[str, float]:
    """Rounds of one ``Accept`` to ``quorum`` of the acceptors at once, until all answer."""
    rng = random.Random(2)
    names = [f"c{i}" for i in range(acceptors)]
    keys = {a: Keys(FLEET).token_query(a, "a") for a in names}
    ballot = Ballot(n=1, robot="a", inc=1)
    tok = Token(ballot=ballot, seq=0, phi=_phi(robots, knots, rng), holder="a", t=0.0)
    lat: list[float] = []
    size = 0
    for i in range(samples + 20):  # the first 20 warm up
        new = {**tok.phi, f"r{i % robots}": _traj(knots, rng)}
        tok = tok.model_copy(update={"phi": new, "seq": i})
        t0 = time.perf_counter()
        data = encode(Accept(token=tok))  # encoded once for all, as the agent does
        size = len(data)
        asked = [names[(i + j) % acceptors] for j in range(quorum)]
        pending = [bus.query(keys[a], data, 2.0, True) for a in asked]
        answers = await asyncio.gather(*pending)
        ms = (time.perf_counter() - t0) * 1000
        if not all(answers):
            raise RuntimeError("an acceptor did not answer")
        if gap:
            await asyncio.sleep(gap)
        if i >= 20:
            lat.append(ms)
    q = statistics.quantiles(lat, n=100)
    return {"bytes": size, "p50_ms": statistics.median(lat), "p99_ms": q[98]}


async def bench(
    robots: int,
    knots: int,
    samples: int,
    port: int,
    gap: float = 0.0,
    secure: Path | None = None,
    acceptors: int = 0,
    quorum: int = 3,
) -> dict[str, dict[str, float]]:
    """Start router and responder, time ``samples`` handovers ``gap`` s apart, stop both
    (port 0: the router takes a free one); ``secure``: an empty folder for a fleet CA and
    certificates of ``a``, ``b`` and the acceptors, every link mutual TLS with access
    control. ``acceptors`` > 0: also ``samples`` bare commit rounds to ``quorum`` of that
    many acceptor processes. Returns ``{"handover": ..., "round": ...}`` (no round: none)."""
    from deploy.router import READY

    py = sys.executable
    env = dict(os.environ)
    listen = f"tcp/127.0.0.1:{port}"
    extra: list[str] = []
    if secure is not None:
        from deploy.certs import init

        init(secure, FLEET, ["a", "b", *(f"c{i}" for i in range(acceptors))])
        env[CERTS_ENV] = str(secure)
        listen, extra = tls_endpoint(listen), ["--secure", str(secure)]
    router = subprocess.Popen(
        [py, "-m", "deploy.router", "--listen", listen, *extra],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    responder = None
    others: list[subprocess.Popen[str]] = []
    try:
        assert router.stdout is not None
        line = await asyncio.to_thread(router.stdout.readline)
        if READY not in line:
            raise RuntimeError(f"the router could not start on {listen}")
        connect = line.split(READY, 1)[1].split(",")[0].strip()
        responder = subprocess.Popen(
            [py, "-m", "evaluation.handover_bench", "--serve", connect],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(acceptors):
            others.append(
                subprocess.Popen(
                    [py, "-m", "evaluation.handover_bench", "--serve", connect, "--name", f"c{i}"],
                    stdout=subprocess.PIPE,
                    text=True,
                    env=env,
                )
            )
        for proc in (responder, *others):
            assert proc.stdout is not None
            await asyncio.to_thread(proc.stdout.readline)
        bus = await open_bus(client_config("a", [connect], certs_dir=secure))
        try:
            await asyncio.sleep(0.5)
            out = {"handover": await _measure(bus, robots, knots, samples, gap)}
            if acceptors:
                out["round"] = await _measure_round(
                    bus, robots, knots, samples, acceptors, quorum, gap
                )
            return out
        finally:
            bus.close()
    finally:
        procs = [p for p in (responder, *others, router) if p is not None]
        for p in procs:
            p.terminate()
        for p in procs:  # never leave a router behind (it would hold the port)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main(argv: list[str] | None = None) -> int:
    """``python -m evaluation.handover_bench --serve ENDPOINT`` (the responder)."""
    p = argparse.ArgumentParser(prog="python -m evaluation.handover_bench")
    p.add_argument("--serve", required=True)
    p.add_argument("--name", default="b", help="b: the handover responder; else an acceptor")
    a = p.parse_args(argv)
    try:
        asyncio.run(serve(a.serve, a.name))
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
