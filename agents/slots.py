"""A small record kept on disk in two slots, overwritten in place: the acceptor's state.

Paxos needs an acceptor to store what it promised or accepted *before* it answers. The
old way (write a temporary file, rename it over the old one) costs about 4 ms on ext4:
replacing a file by rename starts writeback of the new data at once (``auto_da_alloc``),
and it came on every commit's critical path, three acceptors deep. Overwriting a file in
place costs about 0.01 ms, but a robot killed in the middle of a write would leave a torn
record. So there are two files, ``<path>.0`` and ``<path>.1``; write number ``k`` goes to
slot ``k % 2`` and carries a header (magic, ``k``, length, CRC-32). :func:`SlotFile.read`
returns the valid record with the highest ``k``. A torn write spoils only the slot being
written, whose answer was never sent, and the other slot holds the state before it.

Durable (issue 25): with ``durable`` (the default) every write ends with ``fdatasync``, so
a record is on the disk, not only in the page cache, when :meth:`SlotFile.write` returns,
and a power cut loses nothing that was answered or departed on (measured on this machine:
an in-place 33 kB overwrite plus ``fdatasync`` 0.32 ms p50, 1.1 ms p99). A slot file's
directory entry is synced once, when the file is made. :attr:`SlotFile.fell_back` says
whether the read found a spoiled slot beside the record it returns (a torn or corrupt
write: the reader took the older record), so the robot can treat its state as suspect.

A legacy single file at ``<path>`` (from before this module) is read when no slot is
valid.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

MAGIC = b"CBS1"
_HEAD = struct.Struct("<4sQII")  # magic, write number, length, crc32


class SlotFile:
    """Two-slot record store at ``path`` (``path.0``, ``path.1``)."""

    def __init__(self, path: str | Path, durable: bool = True) -> None:
        """``durable``: ``fdatasync`` every write before :meth:`write` returns."""
        self.path = Path(path)
        self.durable = durable
        self.fell_back = False
        """The newest valid record was read beside a spoiled slot (torn or corrupt)."""
        self.missing = True
        """Neither slot nor the legacy file existed when this store was opened."""
        self.spoiled = False
        """A slot held bytes that are not a valid record (with or without a valid one)."""
        self._slots = (self.path.with_name(self.path.name + ".0"),
                       self.path.with_name(self.path.name + ".1"))  # fmt: skip
        self._fds: list[int | None] = [None, None]
        found = self._newest()  # read once: :meth:`read` answers from it until a write
        self._found = found[1] if found is not None else None
        self._count = found[0] + 1 if found is not None else 0

    def _parse(self, raw: bytes) -> tuple[int, bytes] | None:
        if len(raw) < _HEAD.size:
            return None
        magic, k, n, crc = _HEAD.unpack_from(raw)
        body = raw[_HEAD.size : _HEAD.size + n]
        if magic != MAGIC or len(body) != n or zlib.crc32(body) != crc:
            return None
        return k, body

    def _newest(self) -> tuple[int, bytes] | None:
        best = None
        spoiled = False
        for p in self._slots:
            try:
                raw = p.read_bytes()
            except OSError:
                continue
            self.missing = False
            got = self._parse(raw)
            if got is None:
                spoiled = True  # created, then torn (or empty: killed before the write)
            elif best is None or got[0] > best[0]:
                best = got
        if self.path.exists():
            self.missing = False
        self.spoiled = spoiled
        self.fell_back = spoiled and best is not None
        return best

    def read(self) -> bytes | None:
        """The newest valid record (or the legacy file's bytes; None if there is none)."""
        if self._found is not None:
            return self._found
        try:
            return self.path.read_bytes()
        except OSError:
            return None

    def write(self, data: bytes) -> None:
        """Store ``data`` as the newest record (in place, into the older slot)."""
        i = self._count % 2
        fd = self._fds[i]
        if fd is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            made = not self._slots[i].exists()
            fd = os.open(self._slots[i], os.O_WRONLY | os.O_CREAT, 0o644)
            self._fds[i] = fd
            if made and self.durable:
                _sync_dir(self.path.parent)
        record = _HEAD.pack(MAGIC, self._count, len(data), zlib.crc32(data)) + data
        view = memoryview(record)
        off = 0
        while off < len(record):  # a short write is finished, not left torn
            off += os.pwrite(fd, view[off:], off)
        if self.durable:
            os.fdatasync(fd)  # on the disk before the answer (or the departure) leaves
        self._count += 1
        self._found = data

    def close(self) -> None:
        """Close the slot files (reopened by the next write)."""
        for i, fd in enumerate(self._fds):
            if fd is not None:
                os.close(fd)
                self._fds[i] = None


def _sync_dir(folder: Path) -> None:
    """Make a new file's directory entry durable (the file itself is synced per write)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
