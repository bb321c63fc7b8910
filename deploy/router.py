"""A Zenoh router started from Python (no separate binary to install).

python -m deploy.router --listen tcp/127.0.0.1:7447

Port 0 listens on a free port: the ready line (:data:`READY` and the endpoints) names it,
so whoever starts a router never races another process for a port.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

import zenoh

from fleet.bus import ROUTER, listening, zenoh_config

READY = "router listening on"
"""The start of the line the router prints once it listens; the endpoints follow."""


def main(argv: list[str] | None = None) -> int:
    """Run a router until SIGTERM/SIGINT."""
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__)
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help=f"endpoint to listen on (repeatable; port 0: any free port), default {ROUTER}",
    )
    p.add_argument("--config", default=None, help="a Zenoh JSON5 config file instead")
    p.add_argument(
        "--secure",
        default=None,
        metavar="CREDS_DIR",
        help="authenticate with CREDS_DIR/users.txt and apply deploy/secure's access control",
    )
    a = p.parse_args(argv)
    if a.config:
        conf = zenoh.Config.from_file(a.config)
    elif a.secure:
        from pathlib import Path

        from deploy.secure import router_config

        try:
            conf = router_config(a.listen or [ROUTER], Path(a.secure))
        except (OSError, ValueError) as exc:
            print(f"router: error: {exc}", file=sys.stderr)
            return 2
    else:
        conf = zenoh_config("router", listen=a.listen or [ROUTER])
    if not a.config:
        conf.insert_json5("adminspace/enabled", "true")  # to read back the port it got
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
        print(f"router: cannot start: {exc}", file=sys.stderr)
        return 2
    where = listening(session) or a.listen or [ROUTER]
    print(f"{READY} {', '.join(where)}", flush=True)
    try:
        stop.wait()
    finally:
        _close(session)
    return 0


CLOSE_S = 5.0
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
