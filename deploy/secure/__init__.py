"""Authenticated, access-controlled Zenoh configs for a COBRA fleet (Zenoh 1.x).

The router (``router.json5``) accepts only clients whose user/password is in its
dictionary (``transport/auth/usrpwd/dictionary_file``, one ``user:password`` a line) and
filters every message with a default-deny ``access_control`` block, by username:

============ ==============================================================================
identity     may
============ ==============================================================================
``agent``    everything the agents and the world do: ``token/**``, its ``trajectory``,
             ``events``, ``status``, ``progress``, ``alive/*`` liveliness, ``world/poses``;
             receive (not send) tasks and the world's stop orders (``world/control``)
``operator`` put a task on ``cobra/*/robots/*/task`` or query with it, read the verdict;
             stop a body (``world/control``); read everything like a viewer
``monitor``  read-only: subscribe to ``cobra/**``, query ``robots/*/status``, liveliness
``viewer``   the same as ``monitor``
============ ==============================================================================

Advanced publishers (events, trajectories, alerts; :mod:`fleet.bus`) also use keys under
``<key>/@adv/**`` (their cache queryable, presence token and heartbeat): their owners may
declare them, readers may find them, query the caches and receive heartbeats, never send
one. Every agent serves task states on ``cobra/*/tasks/*``; readers may query them.

Denials are silent (dropped, no error). :func:`make_credentials` writes a dictionary of
random passwords; :func:`router_config` and :func:`secure_config` build ``zenoh.Config``
objects from the JSON5 files of this folder and that dictionary.

    conf = router_config(listen=["tcp/0.0.0.0:7447"], creds_dir=Path("/etc/cobra"))
    session = zenoh.open(secure_config("viewer", connect=["tcp/host:7447"], creds_dir=...))
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import zenoh

HERE = Path(__file__).resolve().parent
ROLES = ("agent", "operator", "monitor", "viewer")
USERS = "users.txt"
"""Name of the dictionary file inside ``creds_dir``."""
_DEFAULT = ("tcp/127.0.0.1:7447",)


def make_credentials(creds_dir: Path, roles: Iterable[str] = ROLES) -> Path:
    """Write ``creds_dir/users.txt`` with a fresh random password per role (mode 0600)."""
    creds_dir.mkdir(parents=True, exist_ok=True)
    path = creds_dir / USERS
    lines = [f"{role}:{secrets.token_urlsafe(18)}" for role in roles]
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def read_credentials(creds_dir: Path) -> dict[str, str]:
    """The ``user -> password`` map of ``creds_dir/users.txt``."""
    out: dict[str, str] = {}
    for line in (creds_dir / USERS).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            user, _, password = line.partition(":")
            out[user.strip()] = password.strip()
    return out


def _load(name: str, settings: Mapping[str, object]) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(HERE / f"{name}.json5"))
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def router_config(listen: Sequence[str] = _DEFAULT, creds_dir: Path = HERE) -> zenoh.Config:
    """The router of ``router.json5`` listening on ``listen``, with the dictionary of
    ``creds_dir``."""
    dictionary = (creds_dir / USERS).resolve()
    if not dictionary.is_file():
        raise FileNotFoundError(f"no credentials dictionary at {dictionary}")
    settings: dict[str, object] = {
        "listen/endpoints": list(listen),
        "transport/auth/usrpwd/dictionary_file": str(dictionary),
    }
    return _load("router", settings)


def secure_config(
    role: str,
    connect: Sequence[str] = _DEFAULT,
    creds_dir: Path = HERE,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A client of identity ``role`` connecting to ``connect``, its password read from
    ``creds_dir/users.txt``; ``lease_ms`` as in :func:`fleet.bus.zenoh_config`."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(ROLES)}")
    passwords = read_credentials(creds_dir)
    if role not in passwords:
        raise KeyError(f"no password for {role!r} in {creds_dir / USERS}")
    settings: dict[str, object] = {
        "connect/endpoints": list(connect),
        "transport/auth/usrpwd/password": passwords[role],
    }
    if lease_ms is not None:
        settings["transport/link/tx/lease"] = lease_ms
        settings["transport/link/tx/keep_alive"] = 4
    return _load(role, settings)


__all__ = [
    "HERE",
    "ROLES",
    "make_credentials",
    "read_credentials",
    "router_config",
    "secure_config",
]
