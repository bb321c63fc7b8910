"""Who may do what on which key: the router's access control, generated from :mod:`fleet.keys`.

A secured router (``python -m deploy.router --secure DIR``) accepts only clients whose
user/password is in ``DIR/users.txt`` (one ``user:password`` a line) and filters every
message with a default-deny ``access_control`` block, by username (the *identity*):

============ ==============================================================================
identity     may
============ ==============================================================================
``agent``    everything the agents and the world do: the token protocol (``token/**``),
             its ``trajectory``, ``events``, ``status``, ``progress``, ``alive/*``
             liveliness, ``world/poses``; receive (not send) tasks, roster changes and
             the world's stop orders (``world/control``)
``operator`` put a task on ``robots/*/task`` or query with it and read the verdict; put
             roster changes (the only identity that may); stop a body or the run
             (``world/control``, ``control``); read everything like a viewer
``monitor``  read everything like a viewer; publish its alerts, answer tasks for robots
             that are not alive with a ``rejected`` event, stop the run (``control``)
``viewer``   read-only: subscribe to anything, query ``robots/*/status`` and
             ``tasks/*``, watch liveliness
============ ==============================================================================

Advanced publishers (events, trajectories, alerts: :meth:`fleet.bus.Bus.publisher`) also
use keys under ``<key>/@adv/**`` (their cache queryable, presence token and heartbeat):
their owners may declare them, readers may find them, query the caches and receive
heartbeats, never send one. No reader may query, put or declare anything on a task, token,
liveliness or roster key: a query carries a payload and would inject one.

In the router a message is checked when it comes in (ingress, the sender's identity) and
again when it goes out (egress, each receiver's identity), so receiving a put needs
``put`` on egress and receiving a reply ``reply`` on egress. Explicit deny beats allow,
which beats the default. Denials are silent (dropped, no error).

Every key expression in the rules comes from :class:`fleet.keys.Keys` (for every fleet,
robot and task): a key renamed there is renamed here. This module is pure: it builds the
config blocks as data (``zenoh.Config`` key → value) for :mod:`fleet.bus` (clients),
:mod:`fleet.links` (routers) and ``deploy/secure`` (the same as JSON5 files for Zenoh's
own tools).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from fleet.keys import ANY, ROOT, Keys

ROLES = ("agent", "operator", "monitor", "viewer")
"""The identities, one username each."""
USERS = "users.txt"
"""Name of the credentials dictionary inside a credentials folder."""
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


def advanced(key: str) -> str:
    """The keys an advanced publisher on ``key`` declares beside it (cache, heartbeat)."""
    return f"{key}/{ADVANCED}/**"


def _rule(
    rule_id: str,
    messages: Iterable[str],
    key_exprs: Iterable[str],
    flow: str | None = None,
    permission: str = "allow",
) -> dict[str, Any]:
    rule: dict[str, Any] = {"id": rule_id, "permission": permission}
    if flow is not None:
        rule["flows"] = [flow]
    rule["messages"] = list(messages)
    rule["key_exprs"] = list(key_exprs)
    return rule


def rules(keys: Keys | None = None) -> list[dict[str, Any]]:
    """The access-control rules over ``keys`` (default: every fleet's)."""
    k = keys or Keys.every_fleet()
    every = f"{ROOT}/**"
    published = [k.all_events, k.all_trajectories]  # the agents' advanced publishers
    adv_published = [advanced(x) for x in published]
    readable = [*published, k.alerts]  # what readers get with history and recovery
    adv_readable = [advanced(x) for x in readable]
    declare_and_read = ["put", "declare_subscriber", "declare_queryable", "query", "reply"]
    liveliness = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
    return [
        # -- agents: the token protocol, their trajectories, events, status, progress,
        #    world poses; tasks only come in (an agent cannot inject one)
        _rule(
            "agent-own",
            ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply"],
            [
                k.token_all,
                k.clock,
                k.trajectory(ANY),
                k.events(ANY),
                k.status(ANY),
                k.progress(ANY),
                k.poses,
            ],
        ),  # fmt: skip
        # -- the world (an agent identity) takes stop orders for bodies from operators
        _rule("agent-world-control-sub", ["declare_subscriber"], [k.world_control], "ingress"),
        _rule("agent-world-control-receive", ["put"], [k.world_control], "egress"),
        _rule("agent-liveliness", liveliness, [k.all_alive]),
        # -- their advanced publishers (cache queryable, presence token, heartbeat put),
        #    and the task states every agent serves
        _rule("agent-advanced", declare_and_read + liveliness, [*adv_published, k.all_task_status]),
        _rule(
            "agent-task-serve",
            ["declare_subscriber", "declare_queryable", "reply"],
            [k.all_tasks],
            "ingress",
        ),
        _rule("agent-task-receive", ["put", "query"], [k.all_tasks], "egress"),
        # -- roster changes: only operators put them; agents receive them
        _rule("operator-roster", ["put"], [k.roster], "ingress"),
        _rule("agent-roster-subscribe", ["declare_subscriber"], [k.roster], "ingress"),
        _rule("agent-roster-receive", ["put"], [k.roster], "egress"),
        # -- operators: put a task, or query with it and read the verdict
        _rule("operator-task", ["put", "query"], [k.all_tasks], "ingress"),
        _rule("operator-task-verdict", ["reply"], [k.all_tasks], "egress"),
        # -- the run's control key (stop, report written) and the world's stop orders
        _rule("control", ["put"], [k.control, k.world_control], "ingress"),
        # -- the monitor publishes its alerts, and answers tasks for robots that are not
        #    alive with a "rejected" event on that robot's events key
        _rule("monitor-publish", ["put"], [k.alerts, k.all_events], "ingress"),
        _rule(
            "monitor-advanced",
            ["put", "declare_queryable", "reply", "liveliness_token"],
            [advanced(k.alerts), k.alerts],
        ),
        # -- readers (monitor, viewer, operator): subscribe to anything, query the status
        #    and task states only, watch liveliness
        _rule(
            "read-subscribe",
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            [every],
            "ingress",
        ),
        _rule("read-receive", ["put", "delete", "liveliness_token"], [every], "egress"),
        _rule("read-status", ["query", "reply"], [k.status(ANY), k.all_task_status]),
        # advanced subscribers: find the publishers (liveliness), hear their heartbeats,
        # ask their caches for history and for what they missed ...
        _rule(
            "read-advanced",
            ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
            adv_readable,
            "ingress",
        ),
        # ... and receive the heartbeats, presence and cached samples (a cache answers on
        # the key the sample was published on); a reader cannot fake a heartbeat
        _rule(
            "read-cached", ["put", "reply", "liveliness_token"], readable + adv_readable, "egress"
        ),
        # a query carries a payload: on a task or handover key it would inject one
        _rule(
            "no-injecting-query",
            ["query", "put", "delete", "declare_queryable", "liveliness_token"],
            [k.token_all, k.all_tasks, k.all_alive, k.roster],
            "ingress",
            permission="deny",
        ),
    ]


READ = ["read-subscribe", "read-receive", "read-status", "read-advanced", "read-cached"]
POLICIES: dict[str, list[str]] = {
    "agent": [
        "agent-own",
        "agent-liveliness",
        "agent-advanced",
        "agent-task-serve",
        "agent-task-receive",
        "read-advanced",
        "read-cached",
        "agent-roster-subscribe",
        "agent-roster-receive",
        "agent-world-control-sub",
        "agent-world-control-receive",
    ],
    "operator": ["operator-task", "operator-task-verdict", "operator-roster", *READ, "control"],
    "monitor": [*READ, "no-injecting-query", "monitor-publish", "monitor-advanced", "control"],
    "viewer": [*READ, "no-injecting-query"],
}
"""The rules (by id) each identity is subject to."""


def access_control(keys: Keys | None = None) -> dict[str, Any]:
    """The router's ``access_control`` block: default deny, :func:`rules`, one subject per
    identity (by username) and :data:`POLICIES`."""
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules(keys),
        "subjects": [{"id": f"{role}s", "usernames": [role]} for role in ROLES],
        "policies": [{"rules": POLICIES[role], "subjects": [f"{role}s"]} for role in ROLES],
    }


# ---------------------------------------------------------------- credentials and configs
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


def client_settings(role: str, password: str) -> dict[str, Any]:
    """What a client of identity ``role`` adds to its config (config key → value): no
    scouting, user and password. ValueError for an unknown role."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(ROLES)}")
    return {
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/auth/usrpwd/user": role,
        "transport/auth/usrpwd/password": password,
    }


def client_credentials(role: str, creds_dir: Path) -> dict[str, Any]:
    """:func:`client_settings` of ``role`` with its password from ``creds_dir/users.txt``
    (KeyError if it has none there)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: one of {', '.join(ROLES)}")
    passwords = read_credentials(creds_dir)
    if role not in passwords:
        raise KeyError(f"no password for {role!r} in {creds_dir / USERS}")
    return client_settings(role, passwords[role])


def router_settings(dictionary: str | Path, keys: Keys | None = None) -> dict[str, Any]:
    """What a secured router adds to its config: the credentials dictionary (its path as
    given) and :func:`access_control`."""
    return {
        "transport/auth/usrpwd/dictionary_file": str(dictionary),
        "access_control": access_control(keys),
    }


__all__ = [
    "ADVANCED",
    "ALL_MESSAGES",
    "POLICIES",
    "ROLES",
    "USERS",
    "access_control",
    "advanced",
    "client_credentials",
    "client_settings",
    "make_credentials",
    "read_credentials",
    "router_settings",
    "rules",
]
