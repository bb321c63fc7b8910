"""Zenoh configs of a secured COBRA fleet (mutual TLS, access control by certificate).

Who may do what is :mod:`fleet.acl`, generated from the key expressions of
:mod:`fleet.keys` and a certificates folder's manifest (``cobra secure init``,
:mod:`deploy.certs`). This package builds the ``zenoh.Config`` of the router and of each
identity from such a folder, and writes the same as JSON5 files for Zenoh's own tools
(``zenohd -c DIR/router.json5``, a client's ``-c DIR/viewer.json5``): ``cobra secure
init`` writes them beside the certificates, ``python -m deploy.secure DIR`` again (after
an edit of ``DIR/fleet.json``).

    conf = router_config(["tls/0.0.0.0:7447"], certs_dir=Path("/etc/cobra/certs"))
    session = zenoh.open(secure_config("viewer", ["tls/host:7447"], certs_dir=...))
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.acl import Manifest, client_settings, router_settings
from fleet.bus import PORT, client_config
from fleet.links import router_config as links_router_config

TLS_ROUTER = f"tls/127.0.0.1:{PORT}"
"""The default endpoint of a secured router on this machine."""
_COMMON = {"transport/shared_memory/enabled": False}  # fleet/bus.py: RSS grew with the fleet


def router_config(listen: Sequence[str], certs_dir: Path) -> zenoh.Config:
    """The secured router listening on ``listen`` with the certificates and manifest of
    ``certs_dir``; :class:`fleet.links.RouterConfigError` when they are missing."""
    return links_router_config(list(listen), secure=certs_dir)


def secure_config(
    identity: str, connect: Sequence[str], certs_dir: Path, lease_ms: int | None = None
) -> zenoh.Config:
    """A client of ``identity`` connecting to ``connect`` with its certificate from
    ``certs_dir``; ``lease_ms`` as in :func:`fleet.bus.zenoh_config`."""
    return client_config(identity, list(connect), lease_ms, certs_dir=certs_dir)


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
// GENERATED from fleet/acl.py and fleet.json by `python -m deploy.secure DIR`: do not
// edit (edit fleet.json and run it again). Paths are those of the folder when written.
"""


def files(certs_dir: Path) -> dict[str, str]:
    """The JSON5 files of ``certs_dir``'s fleet by name: the router and one client per
    identity (the router's ``router.json5`` is ``zenohd -c``'s)."""
    manifest = Manifest.load(certs_dir)
    router = {"mode": "router", "listen/endpoints": ["tls/0.0.0.0:7447"], **_COMMON}
    router |= router_settings(certs_dir)
    out = {"router.json5": HEADER + dump(nest(router)) + "\n"}
    for ident in manifest.identities():
        if ident == "router":
            continue
        client = {"mode": "client", "connect/endpoints": [TLS_ROUTER], **_COMMON}
        client |= client_settings(ident, certs_dir)
        out[f"{ident}.json5"] = HEADER + dump(nest(client)) + "\n"
    return out


def write_files(certs_dir: Path) -> list[Path]:
    """Write :func:`files` into ``certs_dir`` (mode 0600); returns the paths written."""
    paths = []
    for name, text in files(certs_dir).items():
        path = certs_dir / name
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(path, 0o600)
        paths.append(path)
    return paths


__all__ = [
    "TLS_ROUTER",
    "dump",
    "files",
    "nest",
    "router_config",
    "secure_config",
    "write_files",
]
