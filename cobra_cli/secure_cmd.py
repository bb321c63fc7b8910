"""``cobra secure init|revoke``: a fleet's certificates and who may do what.

    cobra secure init --fleet demo --robots r0..r9 [--operators alice,bob] \
        [--hosts hostA,10.0.0.5] --out DIR
    cobra secure revoke r7 --dir DIR

``init`` makes the fleet CA and one certificate per robot, operator, ``world``,
``monitor``, ``viewer`` and ``router`` (:mod:`deploy.certs`), the manifest ``fleet.json``
and the JSON5 configs for Zenoh's own tools (:mod:`deploy.secure`). ``revoke`` takes a
robot or operator out of the manifest: once the router reads it again (``kill -HUP`` the
router, or restart it) that certificate may do nothing at all, although it still
authenticates (Zenoh's TLS has no revocation list: a leaked CA key means a new CA).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cobra_cli.common import UserError


def register(sub: Any) -> None:
    """Register ``secure init`` and ``secure revoke``."""
    p = sub.add_parser("secure", help="a fleet's certificates and access control")
    ssub = p.add_subparsers(dest="secure_command", required=True)
    q = ssub.add_parser("init", help="make the fleet CA and every identity's certificate")
    q.add_argument("--fleet", required=True, help="fleet name")
    q.add_argument("--robots", required=True, help="robot ids: r0..r9, or a,b,c")
    q.add_argument(
        "--operators", default="operator", help="operator names, comma-separated (default operator)"
    )
    q.add_argument(
        "--hosts",
        default="",
        help="host names or addresses the router is reached at (comma-separated; "
        "localhost and 127.0.0.1 always)",
    )
    q.add_argument("--out", required=True, help="folder to write (must hold no CA yet)")
    q.set_defaults(func=cmd_init)
    r = ssub.add_parser("revoke", help="take a robot or operator out of the access control")
    r.add_argument("identity", help="robot id or operator name")
    r.add_argument("--dir", required=True, help="the certificates folder")
    r.set_defaults(func=cmd_revoke)


def cmd_init(args: argparse.Namespace) -> int:
    """Write the folder; print what it holds."""
    from deploy.certs import expand_robots, init
    from deploy.secure import write_files

    out = Path(args.out)
    try:
        robots = expand_robots(args.robots)
        operators = [o.strip() for o in args.operators.split(",") if o.strip()]
        hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
        manifest = init(out, args.fleet, robots, operators, hosts)
        write_files(out)
    except (ValueError, OSError) as exc:
        raise UserError(str(exc).splitlines()[0]) from None
    print(
        f"fleet {manifest.fleet}: CA and {len(manifest.identities())} certificates in {out} "
        f"({len(robots)} robots, operators {', '.join(operators)}); copy to each host only "
        "ca.crt and its own <identity>.crt/.key; ca.key stays off the fleet"
    )
    return 0


def cmd_revoke(args: argparse.Namespace) -> int:
    """Drop the identity from the manifest and the configs."""
    from deploy.secure import write_files
    from fleet.acl import Manifest

    folder = Path(args.dir)
    try:
        m = Manifest.load(folder)
        if args.identity in m.robots:
            m.robots.remove(args.identity)
        elif args.identity in m.operators:
            m.operators.remove(args.identity)
        else:
            raise ValueError(f"{args.identity!r} is no robot or operator of fleet {m.fleet}")
        Manifest.model_validate(m.model_dump()).save(folder)
        for name in (f"{args.identity}.json5",):
            (folder / name).unlink(missing_ok=True)
        write_files(folder)
    except (ValueError, OSError) as exc:
        raise UserError(str(exc).splitlines()[0]) from None
    print(
        f"{args.identity} revoked in {folder}/fleet.json: its certificate may do nothing "
        "once the router reads it (kill -HUP the router's pid, or restart it)"
    )
    return 0
