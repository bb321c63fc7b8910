"""The acceptor's two-slot store: newest valid record wins, a torn write falls back."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from agents.slots import SlotFile


def test_newest_record_is_read_back_after_reopening(tmp_path: Path) -> None:
    s = SlotFile(tmp_path / "r1.acceptor")
    assert s.read() is None
    for i in range(5):
        s.write(f"state {i}".encode() * (10 - i))  # shorter records over longer ones
    s.close()
    again = SlotFile(tmp_path / "r1.acceptor")
    assert again.read() == b"state 4" * 6
    again.write(b"next")
    assert SlotFile(tmp_path / "r1.acceptor").read() == b"next"


def test_a_torn_write_leaves_the_previous_record(tmp_path: Path) -> None:
    s = SlotFile(tmp_path / "r1.acceptor")
    s.write(b"A" * 1000)
    s.write(b"B" * 1000)  # slot 1
    s.close()
    slot1 = tmp_path / "r1.acceptor.1"
    raw = slot1.read_bytes()
    slot1.write_bytes(raw[:500])  # killed in the middle of the write of B
    assert SlotFile(tmp_path / "r1.acceptor").read() == b"A" * 1000
    flipped = bytearray(raw)
    flipped[-1] ^= 1  # a record whose bytes do not match its checksum
    slot1.write_bytes(bytes(flipped))
    s2 = SlotFile(tmp_path / "r1.acceptor")
    assert s2.read() == b"A" * 1000
    s2.write(b"C")  # the next write goes after the newest valid record, into the other slot
    assert SlotFile(tmp_path / "r1.acceptor").read() == b"C"
    assert SlotFile(tmp_path / "r1.acceptor").read() == b"C"


def test_legacy_single_file_is_read_when_no_slot_is_valid(tmp_path: Path) -> None:
    (tmp_path / "r1.acceptor").write_bytes(b"old format")
    s = SlotFile(tmp_path / "r1.acceptor")
    assert s.read() == b"old format"
    s.write(b"new")
    assert SlotFile(tmp_path / "r1.acceptor").read() == b"new"


def test_a_read_says_when_it_fell_back_or_found_nothing(tmp_path: Path) -> None:
    fresh = SlotFile(tmp_path / "r1.acceptor")
    assert fresh.missing and not fresh.fell_back and not fresh.spoiled
    fresh.write(b"A" * 100)
    fresh.write(b"B" * 100)
    fresh.close()
    clean = SlotFile(tmp_path / "r1.acceptor")
    assert not clean.missing and not clean.fell_back and not clean.spoiled
    slot1 = tmp_path / "r1.acceptor.1"
    slot1.write_bytes(slot1.read_bytes()[:40])  # the write of B torn by a power cut
    torn = SlotFile(tmp_path / "r1.acceptor")
    assert torn.read() == b"A" * 100 and torn.fell_back and torn.spoiled
    (tmp_path / "r1.acceptor.0").write_bytes(b"")  # nothing valid at all
    gone = SlotFile(tmp_path / "r1.acceptor")
    assert gone.read() is None and gone.spoiled and not gone.fell_back and not gone.missing


def test_durable_writes_call_fdatasync(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[int] = []
    real = os.fdatasync
    monkeypatch.setattr(os, "fdatasync", lambda fd: (synced.append(fd), real(fd))[1])
    s = SlotFile(tmp_path / "r1.acceptor")
    s.write(b"x")
    s.write(b"y")
    assert len(synced) == 2
    lazy = SlotFile(tmp_path / "r2.acceptor", durable=False)
    lazy.write(b"z")
    assert len(synced) == 2 and SlotFile(tmp_path / "r2.acceptor").read() == b"z"
