"""Authenticated, access-controlled Zenoh configs for a COBRA fleet (Zenoh 1.x).

Who may do what is :mod:`fleet.acl`, generated from the key expressions of
:mod:`fleet.keys`; this package builds ``zenoh.Config`` objects from it and writes it out
as JSON5 files for Zenoh's own tools (``zenohd -c router.json5``, a client's ``-c
viewer.json5``). The files of this folder are that output: ``python -m deploy.secure``
writes them again (``tests/test_secure_acl.py`` fails when they are stale).

:func:`make_credentials` writes a dictionary of random passwords; :func:`router_config`
and :func:`secure_config` build the router's and an identity's ``zenoh.Config``.

    conf = router_config(listen=["tcp/0.0.0.0:7447"], creds_dir=Path("/etc/cobra"))
    session = zenoh.open(secure_config("viewer", connect=["tcp/host:7447"], creds_dir=...))
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.acl import ROLES, USERS, client_settings, make_credentials, read_credentials
from fleet.acl import router_settings as acl_router_settings
from fleet.bus import ROUTER, client_config
from fleet.links import router_config as links_router_config

HERE = Path(__file__).resolve().parent
_DEFAULT = (ROUTER,)
_COMMON = {
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
    "transport/shared_memory/enabled": False,  # fleet/bus.py: RSS would grow with the fleet
}


def router_config(listen: Sequence[str] = _DEFAULT, creds_dir: Path = HERE) -> zenoh.Config:
    """The secured router (``python -m deploy.router --secure``) listening on ``listen``,
    with the dictionary of ``creds_dir``; FileNotFoundError when it has none."""
    dictionary = (creds_dir / USERS).resolve()
    if not dictionary.is_file():
        raise FileNotFoundError(f"no credentials dictionary at {dictionary}")
    return links_router_config(list(listen), secure=creds_dir)


def secure_config(
    role: str,
    connect: Sequence[str] = _DEFAULT,
    creds_dir: Path = HERE,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A client of identity ``role`` connecting to ``connect``, its password read from
    ``creds_dir/users.txt``; ``lease_ms`` as in :func:`fleet.bus.zenoh_config`."""
    return client_config(role, list(connect), lease_ms, creds_dir=creds_dir)


def nest(settings: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a/b": 1, "a/c": 2}`` as ``{"a": {"b": 1, "c": 2}}`` (a config file's shape)."""
    out: dict[str, Any] = {}
    for key, value in settings.items():
        *path, last = key.split("/")
        node = out
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def dump(value: Any, indent: str = "") -> str:
    """``value`` as JSON (valid JSON5): objects one member a line, lists of plain values on
    one line (a rule's messages and key expressions stay readable)."""
    inner = indent + "  "
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {dump(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value):
        items = [f"{inner}{dump(v, inner)}" for v in value]
        return "[\n" + ",\n".join(items) + f"\n{indent}]"
    return json.dumps(value, ensure_ascii=False)


HEADER = """\
// GENERATED from fleet/acl.py (the keys of fleet/keys.py) by `python -m deploy.secure`:
// do not edit; tests/test_secure_acl.py fails when this file is stale.
"""


def files() -> dict[str, str]:
    """The JSON5 files of this folder by name: the router and one client per identity."""
    router = {"mode": "router", "listen/endpoints": list(_DEFAULT), **_COMMON}
    router |= acl_router_settings(USERS)
    out = {
        "router.json5": HEADER
        + "// A router with user/password authentication and access control. With zenohd,\n"
        + '// replace "users.txt" by the path of your dictionary (one "user:password" a\n'
        + "// line); python -m deploy.router --secure DIR applies the same access control.\n"
        + dump(nest(router))
        + "\n"
    }
    for role in ROLES:
        client = {"mode": "client", "connect/endpoints": list(_DEFAULT), **_COMMON}
        client |= client_settings(role, "<from users.txt>")
        out[f"{role}.json5"] = (
            HEADER
            + f'// The client config of the "{role}" identity; secure_config("{role}", ...)\n'
            + "// builds it with the password from the credentials dictionary.\n"
            + dump(nest(client))
            + "\n"
        )
    return out


def write_files(folder: Path = HERE) -> list[Path]:
    """Write :func:`files` into ``folder``; returns the paths written."""
    paths = []
    for name, text in files().items():
        path = folder / name
        path.write_text(text)
        paths.append(path)
    return paths


__all__ = [
    "HERE",
    "ROLES",
    "dump",
    "files",
    "make_credentials",
    "nest",
    "read_credentials",
    "router_config",
    "secure_config",
    "write_files",
]
