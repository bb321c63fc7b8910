"""The run marker: which boot wrote a robot's stored state, and whether it stopped cleanly.

The Zenoh agent keeps ``<fleet>-<robot>.run`` beside its journal and acceptor state (a
two-slot :class:`agents.slots.SlotFile`, synced): the machine's boot id
(``/proc/sys/kernel/random/boot_id``), ``clean`` (False while the agent runs; True once it
stopped on a signal, after its last write) and ``durable`` (its writes were
``fdatasync``'ed). At start :func:`judge` says how far the stored state can be trusted:

- nothing stored and no marker: **blank** (a first start, or a replaced disk; they look the
  same, so the acceptor recovers from a quorum either way, :mod:`token_protocol.acceptor`);
- a torn or corrupt slot, state without a marker, or an acceptor state gone while the
  journal is there: **amnesiac**;
- a stop that was not clean under another boot (a power cut or an OS crash) with writes
  that were not synced: **amnesiac** (the page cache died with the machine); with synced
  writes the state holds every answer given, but the body may have halted: **rebooted**.

A stop that was not clean under the same boot is a process crash: the page cache kept
every write, so the state is trusted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from agents.slots import SlotFile

BOOT_ID = Path("/proc/sys/kernel/random/boot_id")


def boot_id(path: Path = BOOT_ID) -> str:
    """This machine's boot id ("" where the kernel does not say)."""
    try:
        return path.read_text().strip()
    except OSError:
        return ""


@dataclass(frozen=True)
class Marker:
    """What the marker file holds."""

    boot: str
    clean: bool
    durable: bool


@dataclass(frozen=True)
class Trust:
    """How far a robot may trust what it stored (see the module docstring)."""

    blank: bool = False
    amnesiac: bool = False
    rebooted: bool = False
    why: str = "trusted"


def read_marker(store: SlotFile) -> Marker | None:
    """The stored marker (None: none, or unreadable)."""
    raw = store.read()
    if raw is None:
        return None
    try:
        d = json.loads(raw)
        return Marker(str(d["boot"]), bool(d["clean"]), bool(d["durable"]))
    except (ValueError, KeyError, TypeError):
        return None


def write_marker(store: SlotFile, marker: Marker) -> None:
    """Store ``marker`` (synced when the store is durable)."""
    data = {"boot": marker.boot, "clean": marker.clean, "durable": marker.durable}
    store.write(json.dumps(data).encode())


def judge(marker: Marker | None, journal: SlotFile, acceptor: SlotFile, boot: str) -> Trust:
    """How far the state in ``journal`` and ``acceptor`` (as they were opened) holds."""
    if journal.missing and acceptor.missing:
        if marker is None:
            return Trust(blank=True, why="no state stored")
        return Trust(amnesiac=True, why="the state is gone (the marker is there)")
    if journal.spoiled or acceptor.spoiled:
        return Trust(amnesiac=True, why="a torn or corrupt record")
    if marker is None:
        return Trust(amnesiac=True, why="state without a run marker")
    if acceptor.missing:
        return Trust(amnesiac=True, why="the acceptor state is gone")
    rebooted = not marker.clean and marker.boot != boot
    if rebooted and not marker.durable:
        return Trust(amnesiac=True, why="not stopped cleanly before a reboot, writes unsynced")
    if rebooted:
        return Trust(rebooted=True, why="not stopped cleanly before a reboot (writes synced)")
    return Trust()
