"""The run marker: how far a restarted robot may trust what it stored."""

from __future__ import annotations

from pathlib import Path

from agents.marker import Marker, boot_id, judge, read_marker, write_marker
from agents.slots import SlotFile


def _stores(d: Path) -> tuple[SlotFile, SlotFile, SlotFile]:
    return SlotFile(d / "f-r1.json"), SlotFile(d / "f-r1.acceptor"), SlotFile(d / "f-r1.run")


def _ran(d: Path, marker: Marker | None) -> None:
    j, a, m = _stores(d)
    j.write(b'{"tasks": []}')
    a.write(b"acceptor state")
    if marker is not None:
        write_marker(m, marker)
    for s in (j, a, m):
        s.close()


def _judge(d: Path, boot: str = "B1") -> str:
    j, a, m = _stores(d)
    t = judge(read_marker(m), j, a, boot)
    assert t.blank + t.amnesiac + t.rebooted <= 1
    return "blank" if t.blank else "amnesiac" if t.amnesiac else "rebooted" if t.rebooted else "ok"


def test_boot_id_is_read_or_empty(tmp_path: Path) -> None:
    (tmp_path / "id").write_text("abc-123\n")
    assert boot_id(tmp_path / "id") == "abc-123"
    assert boot_id(tmp_path / "none") == ""
    assert boot_id() == Path("/proc/sys/kernel/random/boot_id").read_text().strip()


def test_first_start_is_blank_and_a_clean_stop_or_a_crash_is_trusted(tmp_path: Path) -> None:
    assert _judge(tmp_path) == "blank"
    _ran(tmp_path, Marker("B1", clean=True, durable=True))
    assert _judge(tmp_path) == "ok"
    assert _judge(tmp_path, boot="B2") == "ok"  # stopped cleanly, then a reboot
    _ran(tmp_path, Marker("B1", clean=False, durable=False))
    assert _judge(tmp_path) == "ok"  # a process crash: the page cache kept every write


def test_a_power_cut_is_amnesia_unsynced_and_a_halted_body_synced(
    tmp_path: Path,
) -> None:
    _ran(tmp_path, Marker("B1", clean=False, durable=False))
    assert _judge(tmp_path, boot="B2") == "amnesiac"
    _ran(tmp_path, Marker("B1", clean=False, durable=True))
    assert _judge(tmp_path, boot="B2") == "rebooted"


def test_torn_missing_or_unmarked_state_is_amnesia(tmp_path: Path) -> None:
    _ran(tmp_path, None)
    assert _judge(tmp_path) == "amnesiac"  # state without a marker
    _ran(tmp_path, Marker("B1", clean=True, durable=True))
    slot = tmp_path / "f-r1.acceptor.0"
    slot.write_bytes(slot.read_bytes()[:10])
    assert _judge(tmp_path) == "amnesiac"  # torn
    for p in tmp_path.glob("f-r1.acceptor*"):
        p.unlink()
    assert _judge(tmp_path) == "amnesiac"  # the acceptor state is gone
    for p in tmp_path.glob("f-r1.json*"):
        p.unlink()
    assert _judge(tmp_path) == "amnesiac"  # all state gone, the marker is there


def test_a_marker_round_trips_and_garbage_reads_as_none(tmp_path: Path) -> None:
    m = SlotFile(tmp_path / "x.run")
    write_marker(m, Marker("B9", clean=False, durable=True))
    assert read_marker(SlotFile(tmp_path / "x.run")) == Marker("B9", False, True)
    bad = SlotFile(tmp_path / "y.run")
    bad.write(b"not json")
    assert read_marker(SlotFile(tmp_path / "y.run")) is None
