"""The Zenoh link settings of a COBRA fleet, and the config of its routers.

Every link of a fleet (agent → router, router → router) uses the same settings:

* **lease** ``transport/link/tx/lease`` (:data:`LEASE_MS`, 2 s): a node that hears nothing
  from the other end of a link for a lease closes the link, and every liveliness token
  behind it vanishes. Each end advertises its own lease and the other end uses it, so a
  router keeps Zenoh's 10 s unless told: a cut between two routers was then noticed only
  after ~10 s. Routers get ``--lease-ms`` (default :data:`LEASE_MS`) like the agents.
* **keep-alive** ``transport/link/tx/keep_alive`` (:data:`KEEP_ALIVE`): messages per lease.
* **reconnect back-off** ``connect/retry`` (:data:`RETRY`): after a link was lost, Zenoh
  tries to connect again after ``period_init_ms``, multiplying the wait by
  ``period_increase_factor`` up to ``period_max_ms``. Zenoh's 1000 / 4000 ms × 2 let a
  healed router link wait up to 4 s; ours retries every 200-500 ms.

The quorum protocol makes safety independent of these; liveness (noticing a lost robot,
a healed link) still wants them short.

:func:`router_config` builds a router's ``zenoh.Config`` from the command line: the
project's defaults (multicast scouting off, shared memory off, the admin space on so the
router can report its endpoints), the link settings, ``listen``/``connect`` endpoints and
``--secure`` (mutual TLS and access control by certificate, :mod:`fleet.acl`: its
``tcp/`` endpoints are taken as ``tls/``, and it speaks TLS only); a hand-written
config file is the base those are merged onto. What cannot be merged raises
:class:`RouterConfigError` (one line).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.acl import router_settings, tls_endpoint
from fleet.bus import check_endpoint

LEASE_MS = 2000
"""Lease of every link of the fleet (ms): a silent link is closed after this long."""
KEEP_ALIVE = 4
"""Keep-alive messages per lease."""
RETRY: dict[str, float] = {
    "period_init_ms": 200,
    "period_max_ms": 500,
    "period_increase_factor": 1.5,
}
"""Reconnect back-off of a lost link (Zenoh 1.x ``connect/retry``)."""

PROJECT_DEFAULTS: dict[str, Any] = {
    "scouting/multicast/enabled": False,
    # Zenoh 1.x maps every peer's 16 MB shared-memory pool; our messages are small and
    # shared memory does not cross hosts (fleet/bus.py)
    "transport/shared_memory/enabled": False,
    "adminspace/enabled": True,  # the router reads back the endpoints it really listens on
}
"""What every router of the fleet runs with, whatever its config file says."""


class RouterConfigError(ValueError):
    """A router configuration that cannot be built (one line)."""


def link_settings(lease_ms: int = LEASE_MS) -> dict[str, Any]:
    """The lease, keep-alive and reconnect back-off of a link, as config key → value."""
    if lease_ms < 100:
        raise RouterConfigError(f"a lease of {lease_ms} ms is too short (at least 100 ms)")
    return {
        "transport/link/tx/lease": lease_ms,
        "transport/link/tx/keep_alive": KEEP_ALIVE,
        "connect/retry": dict(RETRY),
    }


def apply(conf: zenoh.Config, settings: dict[str, Any]) -> zenoh.Config:
    """Insert every ``key → value`` of ``settings`` into ``conf`` (values as JSON)."""
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _secure_parts(secure: Path) -> dict[str, Any]:
    """The TLS settings and access control of a secured router (:mod:`fleet.acl`)."""
    try:
        return router_settings(secure)
    except (OSError, ValueError) as exc:
        raise RouterConfigError(str(exc).splitlines()[0]) from None


def router_config(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    lease_ms: int = LEASE_MS,
    secure: Path | None = None,
    config_file: Path | None = None,
) -> zenoh.Config:
    """A router's config: ``config_file`` (or Zenoh's defaults) with the project's defaults,
    the link settings, the endpoints and ``secure``'s access control merged on top.

    A config file whose mode is not ``router``, or that brings its own authentication or
    access control together with ``secure``, is refused."""
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
            raise RouterConfigError(f"cannot read {config_file}: {exc}".splitlines()[0]) from None
        mode = json.loads(conf.get_json("mode"))
        if mode not in (None, "router"):
            raise RouterConfigError(f"{config_file} sets mode {mode!r}; a router needs 'router'")
        own_acl = json.loads(conf.get_json("access_control/enabled")) is True
        own_auth = json.loads(conf.get_json("transport/link/tls/listen_certificate")) is not None
        if secure is not None and (own_acl or own_auth):
            raise RouterConfigError(
                f"{config_file} has its own TLS certificate or access control; "
                "drop it or drop --secure"
            )
    else:
        conf = zenoh.Config()
    settings: dict[str, Any] = {"mode": "router", **PROJECT_DEFAULTS, **link_settings(lease_ms)}
    for endpoint in [*listen, *connect]:
        try:
            check_endpoint(endpoint)
        except ValueError as exc:
            raise RouterConfigError(str(exc)) from None
    if secure is not None:  # TLS links only
        listen, connect = [tls_endpoint(e) for e in listen], [tls_endpoint(e) for e in connect]
    if listen:
        settings["listen/endpoints"] = list(listen)
    if connect:
        settings["connect/endpoints"] = list(connect)
    if secure is not None:
        settings |= _secure_parts(secure)
    try:
        return apply(conf, settings)
    except Exception as exc:  # noqa: BLE001 - a bad endpoint, say
        raise RouterConfigError(f"bad router setting: {exc}".splitlines()[0]) from None


__all__ = [
    "KEEP_ALIVE",
    "LEASE_MS",
    "PROJECT_DEFAULTS",
    "RETRY",
    "RouterConfigError",
    "apply",
    "link_settings",
    "router_config",
]
