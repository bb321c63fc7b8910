"""A Zenoh router started from Python (no separate binary to install).

    python -m deploy.router --listen tcp/0.0.0.0:7447 [--connect tcp/hostB:7447 ...] \
        [--lease-ms 2000] [--secure CREDS_DIR] [--config router.json5]

Port 0 listens on a free port: the ready line (:data:`READY` and the endpoints) names it,
so whoever starts a router never races another process for a port. ``--connect``
(repeatable) links this router to other routers (several hosts, one fleet). The link
settings (lease, keep-alive, reconnect back-off) and the project's defaults are those of
:mod:`fleet.links`, also on a hand-written ``--config``, which is only the base they are
merged onto.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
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
        metavar="CREDS_DIR",
        help="authenticate with CREDS_DIR/users.txt and apply deploy/secure's access control",
    )
    a = p.parse_args(argv)
    listen = a.listen or ([] if a.config else [ROUTER])
    try:
        conf = router_config(
            listen,
            a.connect,
            a.lease_ms,
            secure=Path(a.secure) if a.secure else None,
            config_file=Path(a.config) if a.config else None,
        )
    except RouterConfigError as exc:
        print(f"router: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        print(f"router: cannot start: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    print(f"{READY} {', '.join(_endpoints(session, listen))}", flush=True)
    if a.connect:
        print(f"router linking to {', '.join(a.connect)} (lease {a.lease_ms} ms)", flush=True)
    try:
        while not stop.wait(0.5):  # wake now and then: the signal handler runs on this thread
            pass
    finally:
        _close(session)
    return 0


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
