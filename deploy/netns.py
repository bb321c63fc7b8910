"""A test bed of "hosts" made of Linux network namespaces, and faults on their links.

    python deploy/netns.py up --hosts 3 [--name NAME]   # prints the bed's name
    python deploy/netns.py exec h1 -- python -m deploy.router --listen tcp/0.0.0.0:7447
    python deploy/netns.py cut h2            # h2 loses every link
    python deploy/netns.py split h0,h1/h2    # no link between the two groups
    python deploy/netns.py blip h1 0.8       # h1 cut for 0.8 s, then its links back
    python deploy/netns.py heal              # every link up again
    python deploy/netns.py run --hosts 3 --robots 9 --cut h2 --at 10 --for 5   # a fleet
    python deploy/netns.py measure           # how fast a cut and a heal are noticed
    python deploy/netns.py down [--name NAME]

The test bed itself (namespaces, links, faults) is :mod:`deploy.testbed`; ``run`` and
``measure`` are :mod:`deploy.netfleet`'s. Needs root and ``ip netns`` (iproute2).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deploy import netfleet  # noqa: E402
from deploy.testbed import NetnsError, Testbed, unavailable  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """The hand commands (module docstring)."""
    p = argparse.ArgumentParser(
        prog="python deploy/netns.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    for cmd in ("up", "down", "cut", "heal", "split", "blip", "exec"):
        s = sub.add_parser(cmd)
        s.add_argument("--name", default=None, help="the test bed (default: the only one)")
        if cmd == "up":
            s.add_argument("--hosts", type=int, default=3)
        if cmd in ("cut", "blip", "exec"):
            s.add_argument("host", help="h0, h1, ...")
        if cmd == "split":
            s.add_argument("groups", help="e.g. h0,h1/h2")
        if cmd == "blip":
            s.add_argument("seconds", type=float)
        if cmd == "exec":
            s.add_argument("command", nargs=argparse.REMAINDER)
    netfleet.add_commands(sub)
    a = p.parse_args(argv)
    why = unavailable()
    if why is not None:
        print(f"netns.py: error: {why}", file=sys.stderr)
        return 2
    try:
        if a.cmd in ("run", "measure"):
            return int(a.func(a))
        if a.cmd == "up":
            bed = Testbed(a.hosts, a.name).up()
            print(bed.name)
            return 0
        bed = Testbed.load(a.name)
        if a.cmd == "down":
            bed.down()
        elif a.cmd == "cut":
            bed.cut(bed.host(a.host))
        elif a.cmd == "heal":
            bed.heal()
        elif a.cmd == "split":
            bed.split(bed.parse_groups(a.groups))
        elif a.cmd == "blip":
            bed.blip(bed.host(a.host), a.seconds)
        elif a.cmd == "exec":
            cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
            return subprocess.call(bed.wrap(bed.host(a.host), cmd or ["bash"]))
    except (NetnsError, RuntimeError, ValueError) as exc:  # a child that could not start, …
        print(f"netns.py: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; the bed and its children are gone", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
