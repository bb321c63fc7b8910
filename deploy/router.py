"""A Zenoh router started from Python (no separate binary to install).

    python -m deploy.router --listen tcp/0.0.0.0:7447 [--connect tcp/hostB:7447 ...] \
        [--lease-ms 2000] [--secure CERTS_DIR] [--config router.json5]

Port 0 listens on a free port: the ready line (:data:`READY` and the endpoints) names it,
so whoever starts a router never races another process for a port. ``--connect``
(repeatable) links this router to other routers (several hosts, one fleet). The link
settings (lease, keep-alive, reconnect back-off) and the project's defaults are those of
:mod:`fleet.links`, also on a hand-written ``--config``, which is only the base they are
merged onto.

``--secure CERTS_DIR`` (a folder of ``cobra secure init``): TLS links only, mutual
authentication against the fleet CA, and the access control by certificate of
``CERTS_DIR/fleet.json`` (:mod:`fleet.acl`). ``SIGHUP`` makes a secured router read that
manifest again and reopen its session with the new rules (every link is dropped and
comes back: a robot removed from the manifest has no rights from then on).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from fleet.bus import ROUTER, listening
from fleet.links import LEASE_MS, RouterConfigError, router_config

READY = "router listening on"
"""The start of the line the router prints once it listens; the endpoints follow."""


def _endpoints(session: zenoh.Session, listen: list[str]) -> list[str]:
    """The endpoints the router really listens on, from its admin space. Zenoh 1.10 lists
    none for a ``0.0.0.0`` listener while its ``--connect`` routers are out of reach: then,
    after 2 s, the configured ones (their port is fixed unless it is 0)."""
    end = time.monotonic() + 2.0
    while True:
        where = listening(session)
        if where or time.monotonic() > end:
            return where or listen
        time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    """Run a router until SIGTERM/SIGINT."""
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__)
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help=f"endpoint to listen on (repeatable; port 0: any free port), default {ROUTER}",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router to link to (repeatable); reconnects after a lost link",
    )
    p.add_argument(
        "--lease-ms",
        type=int,
        default=LEASE_MS,
        help=f"lease of this router's links (ms): a silent link is closed after it "
        f"(default {LEASE_MS})",
    )
    p.add_argument(
        "--config",
        default=None,
        help="a Zenoh JSON5 config file as the base (the project's defaults, the link "
        "settings and the flags above are merged onto it)",
    )
    p.add_argument(
        "--secure",
        default=None,
        metavar="CERTS_DIR",
        help="mutual TLS with the certificates of CERTS_DIR (cobra secure init) and access "
        "control by certificate from CERTS_DIR/fleet.json (SIGHUP: read it again)",
    )
    a = p.parse_args(argv)
    listen = a.listen or ([] if a.config else [ROUTER])

    def build(where: list[str] = listen) -> zenoh.Config:
        return router_config(
            where,
            a.connect,
            a.lease_ms,
            secure=Path(a.secure) if a.secure else None,
            config_file=Path(a.config) if a.config else None,
        )

    try:
        conf = build()
    except RouterConfigError as exc:
        print(f"router: error: {exc}", file=sys.stderr)
        return 2
    stop, reload = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if a.secure:
        signal.signal(signal.SIGHUP, lambda *_: reload.set())
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        print(f"router: cannot start: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    where = _endpoints(session, listen)
    print(f"{READY} {', '.join(where)}", flush=True)
    exposed = [e for e in listen if not a.secure and not loopback(e)]
    if exposed:
        print(
            f"router: WARNING: listening on {', '.join(exposed)} without --secure: whoever "
            "reaches it may read and write the whole fleet in clear (see docs/DEPLOY.md)",
            file=sys.stderr,
            flush=True,
        )
    if a.connect:
        print(f"router linking to {', '.join(a.connect)} (lease {a.lease_ms} ms)", flush=True)
    again = where if any(e.endswith(":0") for e in listen) else listen  # the same ports
    try:
        while not stop.wait(0.5):  # wake now and then: the signal handler runs on this thread
            if reload.is_set():
                reload.clear()
                session = _reload(session, lambda: build(again))
    finally:
        _close(session)
    return 0


def loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` (``proto/host:port``) listens on this machine only."""
    host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


RELOADED = "router reloaded its access control"
"""What a secured router prints once it listens again after SIGHUP."""


def _reload(session: zenoh.Session, build: Callable[[], zenoh.Config]) -> zenoh.Session:
    """Reopen the session with the manifest as it is now; a manifest that cannot be read
    keeps the old session (and says why)."""
    try:
        conf = build()
    except RouterConfigError as exc:
        print(f"router: reload refused, keeping the old rules: {exc}", flush=True)
        return session
    session.close()  # type: ignore[no-untyped-call]  # unannotated in zenoh's stub
    for _ in range(50):  # the port is free again once the old listener is gone
        try:
            new = zenoh.open(conf)
            print(RELOADED, flush=True)
            return new
        except Exception:  # noqa: BLE001 - zenoh raises its own error type
            time.sleep(0.1)
    print("router: could not listen again after the reload; exiting", flush=True)
    sys.exit(2)


CLOSE_S = 3.0
"""How long a stopping router waits for Zenoh to close its session before it just exits."""


def _close(session: zenoh.Session) -> None:
    """Close the session, but exit anyway after :data:`CLOSE_S`: a router told to stop
    must stop (its close was seen to hang now and then on a loaded machine)."""
    closer = threading.Thread(target=session.close, daemon=True)
    closer.start()
    closer.join(CLOSE_S)
    if closer.is_alive():
        print(f"router: the session did not close within {CLOSE_S:g} s; exiting", flush=True)
        sys.stdout.flush()
        os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
