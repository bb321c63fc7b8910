"""What the ``cobra`` subcommands share: the user-mistake error and the operator's connection.

:class:`UserError` is a user mistake, printed by :func:`cobra_cli.main.main` as one line with
exit status 2; :func:`run_as_operator` connects to a live fleet as the ``operator`` identity
and runs one coroutine over the bus (``cobra task`` and ``cobra fleet``).
"""

from __future__ import annotations

import argparse
import asyncio
import os
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any


class UserError(Exception):
    """A user mistake: printed as one line, exit status 2."""


def fleet_options(
    q: argparse.ArgumentParser, timeout: float, timeout_help: str = "wait this long (wall s)"
) -> None:
    """The options of every command that talks to a live fleet as an operator:
    ``--connect``, ``--fleet``, ``--secure`` and ``--timeout`` (default ``timeout``)."""
    q.add_argument("--connect", action="append", default=None, help="Zenoh router endpoint")
    q.add_argument("--fleet", default="demo", help="fleet name (default demo)")
    q.add_argument(
        "--secure",
        default=None,
        metavar="DIR",
        help="connect over TLS with the operator's certificate in DIR (cobra secure init)",
    )
    q.add_argument("--timeout", type=float, default=timeout, help=timeout_help)


def run_as_operator(
    args: argparse.Namespace, body: Callable[[Any], Coroutine[Any, Any, int]]
) -> int:
    """Connect as the operator and run ``body(bus)``; connection trouble is one line.

    ``args`` carries ``connect``, ``secure`` and the positive durations ``timeout``,
    ``wait_timeout`` and ``duration`` where the subcommand has them.
    """
    import zenoh

    from fleet.acl import CA, CERTS_ENV, OPERATOR_ENV, cert_path, operator_name
    from fleet.bus import (
        ROUTER,
        EndpointError,
        check_endpoint,
        client_config,
        open_bus,
        session_error,
    )

    connect = args.connect or [ROUTER]
    for endpoint in connect:
        try:
            check_endpoint(endpoint)
        except EndpointError as exc:
            raise UserError(f"--connect: {exc}") from None
    for dest, flag in (
        ("timeout", "timeout"),
        ("wait_timeout", "wait-timeout"),
        ("duration", "for"),
    ):
        value = getattr(args, dest, None)
        if value is not None and not value > 0:
            raise UserError(f"--{flag} must be positive, not {value:g}")
    if args.secure:
        if not (Path(args.secure) / CA).is_file():
            raise UserError(f"--secure {args.secure}: no {CA} there (cobra secure init)")
        if not cert_path(Path(args.secure), operator_name()).is_file():
            raise UserError(
                f"--secure {args.secure}: no certificate of operator {operator_name()!r} "
                f"there (${OPERATOR_ENV} names the operator)"
            )
        os.environ[CERTS_ENV] = args.secure

    async def main() -> int:
        bus = await open_bus(client_config(operator_name(), connect))
        try:
            return await body(bus)
        finally:
            bus.close()

    try:
        return asyncio.run(main())
    except zenoh.ZError as exc:
        reason = session_error(exc, connect, operator_name())
        raise UserError(f"cannot connect to {', '.join(connect)}: {reason}") from None
