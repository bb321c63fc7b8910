"""``cobra env check|show|export``: inspect, draw and convert environments."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from planner.envjson import load_environment, save_env_json
from planner.wellformed import check_well_formed


def register(sub: Any) -> None:
    """Register the ``env`` subcommands."""
    env = sub.add_parser("env", help="inspect, draw and convert environments")
    esub = env.add_subparsers(dest="env_command", required=True)

    c = esub.add_parser("check", help="check that an infrastructure is well-formed")
    c.add_argument("env", help="built-in name (hall, office, warehouse, ...) or .xml/.json path")
    c.add_argument("--radius", type=float, default=None, help="body radius in m")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=cmd_check)

    s = esub.add_parser("show", help="draw an environment to a PNG")
    s.add_argument("env")
    s.add_argument("--out", required=True, help="output PNG path")
    s.add_argument("--radius", type=float, default=None)
    s.add_argument("--no-labels", action="store_true", help="do not label endpoints")
    s.set_defaults(func=cmd_show)

    x = esub.add_parser("export", help="save an environment in the project's JSON format")
    x.add_argument("env")
    x.add_argument("--out", required=True, help="output .json path")
    x.add_argument("--radius", type=float, default=None)
    x.set_defaults(func=cmd_export)


def cmd_check(args: argparse.Namespace) -> int:
    """Print the well-formedness report; 0 when well-formed, 1 when not."""
    t0 = time.perf_counter()
    env = load_environment(args.env, radius=args.radius)
    rep = check_well_formed(env)
    elapsed = time.perf_counter() - t0
    if args.json:
        d = rep.to_dict()
        d["seconds"] = round(elapsed, 3)
        print(json.dumps(d, indent=1))
    else:
        print(f"environment : {rep.environment}")
        print(f"radius      : {rep.radius:g} m")
        print(f"vertices    : {rep.vertices}")
        print(f"edges       : {rep.edges}")
        print(f"endpoints   : {rep.endpoints}")
        print(f"connected   : {'yes' if rep.connected else 'no'}")
        verdict = "yes" if rep.well_formed else f"no ({rep.failing_pairs} endpoint pairs fail)"
        print(f"well-formed : {verdict}")
        for f in rep.failures:
            blk = ", ".join(f.blockers) if f.blockers else "(no path at all)"
            print(f"  {f.a} - {f.b}: blocked by {blk}")
        if rep.failing_pairs > len(rep.failures):
            print(f"  ... and {rep.failing_pairs - len(rep.failures)} more pairs")
        print(f"checked in  : {elapsed:.2f} s")
    return 0 if rep.well_formed else 1


def cmd_show(args: argparse.Namespace) -> int:
    """Draw the environment to a PNG."""
    from viz.draw import save_environment_png

    env = load_environment(args.env, radius=args.radius)
    path = save_environment_png(env, args.out, labels=not args.no_labels)
    print(f"wrote {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Write the environment as project JSON."""
    env = load_environment(args.env, radius=args.radius)
    save_env_json(env, args.out)
    print(f"wrote {args.out}")
    return 0
