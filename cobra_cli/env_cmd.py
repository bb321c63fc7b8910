"""``cobra env check|show|export``: inspect, draw and convert environments."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from cobra_cli.common import UserError
from planner.doctor import FixResult, fix_endpoints
from planner.envfile import save_env_json
from planner.environment import Environment
from planner.envjson import load_environment
from planner.sites import SiteOptions, is_site_file, load_site, parse_spec
from planner.wellformed import check_well_formed

SITE_HELP = (
    "built-in name (hall, office, warehouse, ...), .xml/.json path, or a site file: "
    "*.building.yaml / nav-graph .yaml (Open-RMF), map_server .yaml, MovingAI .map"
)


def add_site_args(p: Any) -> None:
    """The site argument and the importer options shared by the env subcommands."""
    p.add_argument("env", help=SITE_HELP)
    p.add_argument("--radius", type=float, default=None, help="body radius in m")
    g = p.add_argument_group("site import options (site files only)")
    g.add_argument(
        "--graph", type=int, default=None, help="Open-RMF graph_idx (default: most lanes)"
    )
    g.add_argument("--level", default=None, help="Open-RMF level name (default: the first)")
    g.add_argument("--fleet-config", default=None, help="Open-RMF fleet config YAML (footprint)")
    g.add_argument("--vmax", type=float, default=None, help="top speed in m/s")
    g.add_argument("--cell", type=float, default=None, help="MovingAI metres per cell (1)")
    g.add_argument("--connect", type=int, choices=(4, 8), default=None, help="MovingAI grid")
    g.add_argument(
        "--endpoints",
        default=None,
        help="'auto' (choose well-formed endpoints) or a YAML of named poses",
    )
    g.add_argument("--max-endpoints", type=int, default=None, help="bound for --endpoints auto")
    g.add_argument("--spacing", type=float, default=None, help="occupancy map roadmap spacing (m)")


def load_with_notes(args: argparse.Namespace) -> tuple[Environment, list[str]]:
    """The environment named by ``args.env`` with the importer's notes (site files)."""
    path, extra = parse_spec(args.env)
    opts = SiteOptions().with_(
        graph=args.graph,
        level=args.level,
        fleet_config=args.fleet_config,
        radius=args.radius,
        vmax=args.vmax,
        cell=args.cell,
        connect=args.connect,
        endpoints=args.endpoints,
        max_endpoints=args.max_endpoints,
        spacing=args.spacing,
    )
    opts = opts.with_(**extra)
    if is_site_file(path):
        imp = load_site(path, opts)
        return imp.env, imp.notes
    if opts != SiteOptions(radius=args.radius):
        raise UserError("site import options apply to .yaml and .map site files only")
    return load_environment(args.env, radius=args.radius), []


def register(sub: Any) -> None:
    """Register the ``env`` subcommands."""
    env = sub.add_parser("env", help="inspect, draw and convert environments")
    esub = env.add_subparsers(dest="env_command", required=True)

    c = esub.add_parser("check", help="check that an infrastructure is well-formed")
    add_site_args(c)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=cmd_check)

    s = esub.add_parser("show", help="draw an environment to a PNG")
    add_site_args(s)
    s.add_argument("--out", required=True, help="output PNG path")
    s.add_argument("--no-labels", action="store_true", help="do not label endpoints")
    s.add_argument(
        "--doctor",
        action="store_true",
        help="mark the endpoints `env fix` would drop and those blocking failing pairs",
    )
    s.set_defaults(func=cmd_show)

    x = esub.add_parser("export", help="save an environment in the project's JSON format")
    add_site_args(x)
    x.add_argument("--out", required=True, help="output .json path")
    x.set_defaults(func=cmd_export)

    f = esub.add_parser("fix", help="keep as many endpoints as possible so that it is well-formed")
    add_site_args(f)
    f.add_argument("--out", required=True, help="output .json path of the fixed site")
    f.add_argument("--keep", default="", help="endpoint names never to drop: NAME,NAME,...")
    f.add_argument("--png", default=None, help="also draw the site with dropped spots marked")
    f.add_argument("--json", action="store_true", help="print the report as JSON")
    f.set_defaults(func=cmd_fix)


def _json_or_notes(
    as_json: bool, report: Any, elapsed: float, notes: list[str], width: int
) -> bool:
    """Print ``report()`` with time and notes as JSON (True), or just the notes (False)."""
    if as_json:
        d = report()
        d["seconds"] = round(elapsed, 3)
        d["notes"] = notes
        print(json.dumps(d, indent=1))
        return True
    for n in notes:
        print(f"{'note':<{width}}: {n}")
    return False


def cmd_check(args: argparse.Namespace) -> int:
    """Print the well-formedness report; 0 when well-formed, 1 when not."""
    t0 = time.perf_counter()
    env, notes = load_with_notes(args)
    rep = check_well_formed(env)
    elapsed = time.perf_counter() - t0
    if not _json_or_notes(args.json, rep.to_dict, elapsed, notes, 12):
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

    env, notes = load_with_notes(args)
    for n in notes:
        print(f"note: {n}")
    if args.doctor:
        res = fix_endpoints(env)
        path = _draw_fix(env, res, args.out, not args.no_labels)
        print(f"{len(res.kept)} of {len(res.original)} endpoints kept; {len(res.dropped)} dropped")
    else:
        path = save_environment_png(env, args.out, labels=not args.no_labels)
    print(f"wrote {path}")
    return 0


def _draw_fix(env: Environment, res: FixResult, out: str, labels: bool) -> Any:
    from viz.draw import save_environment_png

    dropped = {d.name: env.endpoint_position(d.name) for d in res.dropped}
    title = (
        f"{env.name}: {len(res.kept)} of {len(res.original)} endpoints kept "
        f"(x dropped, o blocking a pair), r = {env.robot.radius:g} m"
    )
    return save_environment_png(
        res.env, out, labels=labels, dropped=dropped, blocking=res.blocking, title=title
    )


def cmd_export(args: argparse.Namespace) -> int:
    """Write the environment as project JSON."""
    env, notes = load_with_notes(args)
    for n in notes:
        print(f"note: {n}")
    _save(env, args.out)
    print(f"wrote {args.out}")
    return 0


def _save(env: Environment, out: str) -> None:
    try:
        save_env_json(env, out)
    except OSError as exc:
        raise UserError(f"{out}: cannot write ({exc.strerror})") from None


def cmd_fix(args: argparse.Namespace) -> int:
    """Drop as few endpoints as the greedy can so that the site is well-formed; save it."""
    t0 = time.perf_counter()
    env, notes = load_with_notes(args)
    keep = [k.strip() for k in args.keep.split(",") if k.strip()]
    res = fix_endpoints(env, keep)
    _save(res.env, args.out)
    elapsed = time.perf_counter() - t0
    if args.png:
        _draw_fix(env, res, args.png, True)
    if not _json_or_notes(args.json, res.to_dict, elapsed, notes, 8):
        print(f"site    : {env.source or env.name}")
        print(f"kept    : {len(res.kept)} of {len(res.original)} endpoints: {', '.join(res.kept)}")
        print(f"dropped : {len(res.dropped)}")
        for d in res.dropped:
            also = [b for b in d.blockers if b != d.name and d.name not in d.pair]
            blk = f" (that pair is also blocked by {', '.join(also)})" if also else ""
            print(f"  {d.name}: {d.reason()}{blk}")
        print(f"wrote {args.out}" + (f" and {args.png}" if args.png else ""))
        print(f"fixed in: {elapsed:.2f} s")
    return 0
