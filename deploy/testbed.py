"""A test bed of "hosts" made of Linux network namespaces, and faults on their links.

Host ``hI`` is the namespace ``<name>-hI``. Every two hosts are joined by a veth pair (a
full mesh, no bridge, no forwarding): host ``i`` has interface ``l<j>`` with address
:meth:`Testbed.addr` on the pair's own /24, so a host reaches another only over their
direct link, and a router reaches a router behind a cut link only through a third
router. A cut sets *both* ends of a link down (connecting to a cut host then fails at
once instead of waiting for TCP's timeouts). Nothing is created outside the namespaces:
the veth pairs are made inside them, the machine's own network is never touched.

Needs root and ``ip netns`` (iproute2); :func:`unavailable` says why not. Every bed has a
unique name (``cobra<pid>x<random>``), so runs side by side do not collide; the context
manager (``with Testbed(3) as bed:``) and ``down`` delete its namespaces. The bed's state
is kept in ``/run/cobra-netns/<name>.json`` for the hand commands
(``python deploy/netns.py``, :mod:`deploy.netns`).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType

STATE = Path("/run/cobra-netns")
"""Where the hand commands find their beds."""
MAX_HOSTS = 16


class NetnsError(RuntimeError):
    """A bed that cannot be built or found (one line)."""


def unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"cobra-probe-{os.getpid()}-{secrets.token_hex(2)}"  # can we really make one?
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` does not work here: {r.stderr.strip() or r.returncode}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class Testbed:
    """``hosts`` namespaces in a full mesh of veth links (see the module docstring)."""

    __test__ = False  # not a pytest test class

    def __init__(self, hosts: int, name: str | None = None) -> None:
        if not 2 <= hosts <= MAX_HOSTS:
            raise NetnsError(f"--hosts must be 2..{MAX_HOSTS}, not {hosts}")
        self.hosts = hosts
        self.name = name or f"cobra{os.getpid()}x{secrets.token_hex(2)}"
        self.down_links: set[tuple[int, int]] = set()

    # ------------------------------------------------------------ names
    def ns(self, i: int) -> str:
        """The namespace of host ``i``."""
        return f"{self.name}-h{i}"

    def host(self, label: str) -> int:
        """Host index of ``label`` (``h2`` or ``2``); NetnsError if there is none."""
        text = label.strip().removeprefix("h")
        if not text.isdigit() or not 0 <= int(text) < self.hosts:
            raise NetnsError(f"no host {label!r}: h0..h{self.hosts - 1}")
        return int(text)

    def pairs(self) -> list[tuple[int, int]]:
        """Every link, as ``(i, j)`` with ``i < j``."""
        return [(i, j) for i in range(self.hosts) for j in range(i + 1, self.hosts)]

    def addr(self, i: int, j: int) -> str:
        """Address of host ``i`` on its link to host ``j``."""
        a, b = min(i, j), max(i, j)
        return f"10.13.{a * MAX_HOSTS + b}.{1 if i == a else 2}"

    def wrap(self, i: int, args: Sequence[str]) -> list[str]:
        """``args`` as a command run inside host ``i``."""
        return ["ip", "netns", "exec", self.ns(i), *args]

    # ------------------------------------------------------------ life
    def up(self) -> Testbed:
        """Create the namespaces and links (deleting what was made on failure)."""
        try:
            for i in range(self.hosts):
                _ip("netns", "add", self.ns(i))
                _ip("-n", self.ns(i), "link", "set", "lo", "up")
            for i, j in self.pairs():
                _ip("-n", self.ns(i), "link", "add", f"l{j}", "type", "veth",
                    "peer", "name", f"l{i}", "netns", self.ns(j))  # fmt: skip
                for a, b in ((i, j), (j, i)):
                    _ip("-n", self.ns(a), "addr", "add", f"{self.addr(a, b)}/24", "dev", f"l{b}")
                    _ip("-n", self.ns(a), "link", "set", f"l{b}", "up")
        except NetnsError:
            self.down()
            raise
        self._save()
        return self

    def down(self) -> None:
        """Delete the namespaces (their links go with them)."""
        for i in range(self.hosts):
            subprocess.run(["ip", "netns", "del", self.ns(i)], capture_output=True)
        (STATE / f"{self.name}.json").unlink(missing_ok=True)

    def __enter__(self) -> Testbed:
        return self.up()

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.down()

    def _save(self) -> None:
        STATE.mkdir(parents=True, exist_ok=True)
        state = {"hosts": self.hosts, "down": sorted(self.down_links)}
        (STATE / f"{self.name}.json").write_text(json.dumps(state))

    @classmethod
    def load(cls, name: str | None) -> Testbed:
        """The bed ``name`` built by ``up`` (without a name: the only one there is)."""
        if name is None:
            beds = sorted(STATE.glob("*.json")) if STATE.is_dir() else []
            if len(beds) != 1:
                raise NetnsError(f"{len(beds)} test beds are up: name one with --name")
            name = beds[0].stem
        path = STATE / f"{name}.json"
        if not path.is_file():
            raise NetnsError(f"no test bed {name!r} (python deploy/netns.py up first)")
        state = json.loads(path.read_text())
        bed = cls(int(state["hosts"]), name)
        bed.down_links = {(int(a), int(b)) for a, b in state["down"]}
        return bed

    # ------------------------------------------------------------ faults
    def _set(self, links: Iterable[tuple[int, int]], up: bool) -> list[tuple[int, int]]:
        changed = []
        for i, j in links:
            if ((i, j) in self.down_links) != up:
                continue  # already as asked
            for a, b in ((i, j), (j, i)):
                _ip("-n", self.ns(a), "link", "set", f"l{b}", "up" if up else "down")
            (self.down_links.discard if up else self.down_links.add)((i, j))
            changed.append((i, j))
        self._save()
        return changed

    def cut(self, host: int) -> list[tuple[int, int]]:
        """Cut every link of ``host``; returns the links this cut took down."""
        return self._set([p for p in self.pairs() if host in p], up=False)

    def split(self, groups: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
        """Cut every link between two different groups (hosts in no group: a group each)."""
        group = {h: g for g, hosts in enumerate(groups) for h in hosts}
        lone = iter(range(len(groups), len(groups) + self.hosts))
        for h in range(self.hosts):
            group.setdefault(h, next(lone))
        return self._set([(i, j) for i, j in self.pairs() if group[i] != group[j]], up=False)

    def restore(self, links: Iterable[tuple[int, int]]) -> None:
        """Set ``links`` up again."""
        self._set(links, up=True)

    def heal(self) -> None:
        """Every link up."""
        self._set(sorted(self.down_links), up=True)

    def blip(self, host: int, seconds: float) -> None:
        """Cut ``host`` for ``seconds``, then restore what the cut took down."""
        links = self.cut(host)
        time.sleep(seconds)
        self.restore(links)

    def parse_groups(self, text: str) -> list[list[int]]:
        """``h0,h1/h2`` as host groups."""
        groups = [[self.host(h) for h in part.split(",") if h.strip()] for part in text.split("/")]
        if len(groups) < 2 or not all(groups):
            raise NetnsError(f"bad split {text!r}: groups of hosts separated by '/', e.g. h0,h1/h2")
        return groups
