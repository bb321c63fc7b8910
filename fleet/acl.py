"""Who may do what on which key: a secured fleet's TLS settings and its router's access
control by certificate, generated from :mod:`fleet.keys`.

A secured fleet (``cobra secure init``, :mod:`deploy.certs`) has a folder with its CA, one
certificate per identity (its common name, CN, is the identity) and ``fleet.json``
(:class:`Manifest`: the fleet, its robots and operators). Every link is TLS with mutual
authentication against that CA only (:func:`client_settings`, :func:`router_settings`);
the router then filters every message with a default-deny ``access_control`` block whose
subjects are certificate common names (:func:`access_control`):

============== ===========================================================================
identity (CN)  may send
============== ===========================================================================
robot ``rX``   on rX's keys only: its trajectory, events and body orders (``hold``;
               advanced publishers), its
               token broadcasts (``token/request/rX``) and log, token queries *from* rX
               (``token/query/*/rX``); serve its status, task and token queryables
               (``token/query/rX/*``) and task states; its ``alive/rX`` token
``world``      body facts: progress and ``delayed``/``resumed`` events of every body,
               poses
``monitor``    its alerts (an advanced publisher), nothing else
``viewer``     nothing
operator ``o`` tasks (``robots/*/task/o``: put or query), roster changes
               (``fleet/roster/o``), run and world control (``control/o``,
               ``world/control/o``)
``router``     everything (a linked router; it applies the same rules to its clients)
============== ===========================================================================

Every identity may subscribe to anything of its fleet, watch liveliness, query statuses,
task states and the advanced publishers' caches, and receive whatever it subscribed or
served (the egress rule). A certificate of the CA whose CN is in no subject (a revoked
robot) may do nothing at all: the default is deny.

A key a sender writes on ends in its own name (:func:`fleet.keys.sender_of`) and only the
certificate of that name may write there, so a receiver that checks the payload against
the key knows who sent it (agents/process.py, simulator/*). In the router a message is
checked when it comes in (ingress, the sender's CN) and when it goes out (egress, each
receiver's CN); explicit deny beats allow, which beats the default. Denials are silent.

This module is pure: it builds config blocks as data (``zenoh.Config`` key → value).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from fleet.keys import ANY, Keys, check_name

WORLD, MONITOR, VIEWER, ROUTER_ID = "world", "monitor", "viewer", "router"
"""The fixed identities (CNs) besides robots and operators."""
FIXED = (WORLD, MONITOR, VIEWER, ROUTER_ID)
OPERATOR = "operator"
"""The operator identity when none is named (``$COBRA_OPERATOR`` names another)."""
OPERATOR_ENV = "COBRA_OPERATOR"
CERTS_ENV = "COBRA_ZENOH_CERTS"
"""Environment variable: a certificates folder (``cobra secure init --out``); when set,
every COBRA process connects over mutual TLS with its identity's certificate."""
CA = "ca.crt"
"""The fleet CA's certificate inside a certificates folder."""
MANIFEST = "fleet.json"
"""The manifest inside a certificates folder."""
ADVANCED = "@adv"
"""The chunk under which an advanced publisher of ``zenoh.ext`` keeps its own keys."""

ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
"""The message kinds of Zenoh 1.x access control."""


class Manifest(BaseModel):
    """A secured fleet: its name, robots and operators (``fleet.json``)."""

    model_config = ConfigDict(extra="forbid")
    fleet: str
    robots: list[str] = Field(min_length=1)
    operators: list[str] = Field(default_factory=lambda: [OPERATOR], min_length=1)

    @model_validator(mode="after")
    def _names(self) -> Manifest:
        check_name("fleet", self.fleet)
        names = [*self.robots, *self.operators]
        for n in names:
            check_name("identity", n)
        clash = sorted({n for n in names if names.count(n) > 1 or n in FIXED})
        if clash:
            raise ValueError(f"identity names used twice or reserved: {', '.join(clash)}")
        return self

    def identities(self) -> list[str]:
        """Every CN of the fleet: robots, operators, then the fixed ones."""
        return [*self.robots, *self.operators, *FIXED]

    def save(self, folder: Path) -> Path:
        """Write ``folder/fleet.json`` (mode 0600)."""
        path = folder / MANIFEST
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(self.model_dump_json(indent=2) + "\n")
        return path

    @classmethod
    def load(cls, folder: Path) -> Manifest:
        """``folder/fleet.json``; FileNotFoundError or ValueError (one line)."""
        path = folder / MANIFEST
        if not path.is_file():
            raise FileNotFoundError(f"no {MANIFEST} in {folder} (cobra secure init --out)")
        return cls.model_validate(json.loads(path.read_text()))


def cert_path(folder: Path, identity: str) -> Path:
    """The certificate of ``identity`` in a certificates folder."""
    return folder / f"{identity}.crt"


def key_path(folder: Path, identity: str) -> Path:
    """The private key of ``identity`` in a certificates folder."""
    return folder / f"{identity}.key"


def operator_name() -> str:
    """This process's operator identity: ``$COBRA_OPERATOR`` or :data:`OPERATOR`."""
    return os.environ.get(OPERATOR_ENV) or OPERATOR


def advanced(key: str) -> str:
    """The keys an advanced publisher on ``key`` declares beside it (cache, heartbeat)."""
    return f"{key}/{ADVANCED}/**"


def _rule(
    rule_id: str, messages: Iterable[str], key_exprs: Iterable[str], flow: str = "ingress"
) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


SERVE = ["declare_queryable", "reply"]
LIVELINESS_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def _cached(k: Keys) -> list[str]:
    """The advanced publishers' own keys: ``@adv`` is a verbatim chunk, which ``**`` does
    not reach into, so they are named."""
    return [
        advanced(x)
        for x in (k.all_events, k.all_trajectories, k.all_progress, k.all_holds, k.alerts)
    ]


def _read_rules(k: Keys) -> list[dict[str, Any]]:
    """What every identity may do: subscribe, query what is queried, receive."""
    every = f"{k.root}/**"
    cached = _cached(k)
    return [
        _rule("read-subscribe", LIVELINESS_READ, [every, *cached]),
        _rule(
            "read-query",
            ["query"],
            [k.status(ANY), k.all_task_status, k.all_task_lists, *cached],
        ),
        # the router hands each identity what it subscribed to, the queries its own
        # queryables are allowed to serve and the replies to its queries: who may *send*
        # each of those is the ingress rules' business
        _rule("receive", ALL_MESSAGES, [every, *cached], "egress"),
    ]


def _robot_rules(k: Keys, r: str) -> list[dict[str, Any]]:
    own = [k.trajectory(r), k.events(r), k.progress(r), k.hold(r)]  # advanced publishers
    # (progress: a robot that drives a ROS 2 body reports it itself, ros2_edge)
    adv = [advanced(x) for x in own]
    return [
        _rule(
            f"robot-{r}-publish",
            ["put"],
            [*own, *adv, k.token_broadcast(r), k.token_log_of(r), k.clock_of(r)],
        ),
        # (a cache answers on the key its samples were published on)
        _rule(
            f"robot-{r}-serve",
            SERVE,
            [
                *own,
                k.status(r),
                k.task(r),
                k.token_query(r),
                k.all_task_status,
                k.task_list(r),
                *adv,
            ],  # fmt: skip
        ),
        _rule(f"robot-{r}-ask", ["query"], [k.token_query(ANY, r), *adv]),
        _rule(f"robot-{r}-alive", ["liveliness_token"], [k.alive(r), k.incarnation(r, ANY), *adv]),
    ]


def _operator_rules(k: Keys, o: str) -> list[dict[str, Any]]:
    orders = [k.task(ANY, o), k.roster_by(o), k.control_by(o), k.world_control_by(o)]
    return [
        _rule(f"operator-{o}-order", ["put"], orders),
        _rule(f"operator-{o}-task-query", ["query"], [k.task(ANY, o)]),
    ]


def rules(manifest: Manifest) -> list[dict[str, Any]]:
    """The access-control rules of ``manifest``'s fleet."""
    k = Keys(manifest.fleet)
    out = _read_rules(k)
    for r in manifest.robots:
        out += _robot_rules(k, r)
    for o in manifest.operators:
        out += _operator_rules(k, o)
    out += [
        _rule("world-bodies", ["put"], [k.all_progress, k.all_events, k.poses]),
        # the world's progress may go out on an advanced publisher (cache, heartbeat)
        _rule(
            "world-progress-cache",
            ["put", *SERVE, "liveliness_token"],
            [k.all_progress, advanced(k.all_progress)],
        ),
        _rule(
            "monitor-alerts",
            ["put", *SERVE, "liveliness_token"],
            [k.alerts, advanced(k.alerts)],
        ),
        _rule("router-link", ALL_MESSAGES, [f"{k.root}/**", *_cached(k)]),
    ]
    return out


READ = ["read-subscribe", "read-query", "receive"]


def policies(manifest: Manifest) -> dict[str, list[str]]:
    """The rules (by id) each identity (CN) is subject to."""
    out: dict[str, list[str]] = {}
    for r in manifest.robots:
        out[r] = [*READ, *(x["id"] for x in _robot_rules(Keys(manifest.fleet), r))]
    for o in manifest.operators:
        out[o] = [*READ, *(x["id"] for x in _operator_rules(Keys(manifest.fleet), o))]
    out[WORLD] = [*READ, "world-bodies", "world-progress-cache"]
    out[MONITOR] = [*READ, "monitor-alerts"]
    out[VIEWER] = list(READ)
    out[ROUTER_ID] = ["router-link", "receive"]
    return out


def access_control(manifest: Manifest) -> dict[str, Any]:
    """The router's ``access_control`` block: default deny, :func:`rules`, one subject
    per identity (by certificate common name) and :func:`policies`."""
    pol = policies(manifest)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules(manifest),
        "subjects": [{"id": f"cn-{i}", "cert_common_names": [i]} for i in pol],
        "policies": [{"rules": pol[i], "subjects": [f"cn-{i}"]} for i in pol],
    }


# ---------------------------------------------------------------- TLS settings
def _tls_common(folder: Path) -> dict[str, Any]:
    return {
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": str((folder / CA).resolve()),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/verify_name_on_connect": True,
        "transport/link/tls/close_link_on_expiration": True,
    }


def _need(path: Path) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"no {path.name} in {path.parent} (cobra secure init --out)")
    return path.resolve()


def client_settings(identity: str, folder: Path) -> dict[str, Any]:
    """What a client of ``identity`` adds to its config (config key → value): TLS only,
    the fleet CA, its certificate and key. FileNotFoundError (one line) if missing."""
    _need(folder / CA)
    return {
        **_tls_common(folder),
        "transport/link/tls/connect_certificate": str(_need(cert_path(folder, identity))),
        "transport/link/tls/connect_private_key": str(_need(key_path(folder, identity))),
    }


def router_settings(folder: Path) -> dict[str, Any]:
    """What a secured router adds to its config: TLS only, mutual authentication against
    the fleet CA, its ``router`` certificate both to listen and to link to other routers,
    and the :func:`access_control` of ``folder``'s manifest."""
    cert, key = _need(cert_path(folder, ROUTER_ID)), _need(key_path(folder, ROUTER_ID))
    _need(folder / CA)
    return {
        **_tls_common(folder),
        "transport/link/tls/listen_certificate": str(cert),
        "transport/link/tls/listen_private_key": str(key),
        "transport/link/tls/connect_certificate": str(cert),
        "transport/link/tls/connect_private_key": str(key),
        "access_control": access_control(Manifest.load(folder)),
    }


def tls_endpoint(endpoint: str) -> str:
    """``tcp/host:port`` as ``tls/host:port`` (a secured fleet has TLS links only)."""
    proto, sep, rest = endpoint.partition("/")
    return f"tls/{rest}" if sep and proto == "tcp" else endpoint


__all__ = [
    "ADVANCED",
    "ALL_MESSAGES",
    "CA",
    "CERTS_ENV",
    "FIXED",
    "MANIFEST",
    "MONITOR",
    "OPERATOR",
    "OPERATOR_ENV",
    "ROUTER_ID",
    "VIEWER",
    "WORLD",
    "Manifest",
    "access_control",
    "advanced",
    "cert_path",
    "client_settings",
    "key_path",
    "operator_name",
    "policies",
    "router_settings",
    "rules",
    "tls_endpoint",
]
