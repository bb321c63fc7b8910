"""A small record kept on disk in two slots, overwritten in place: the acceptor's state.

Paxos needs an acceptor to store what it promised or accepted *before* it answers. The
old way (write a temporary file, rename it over the old one) costs about 4 ms on ext4:
replacing a file by rename starts writeback of the new data at once (``auto_da_alloc``),
and it came on every commit's critical path, three acceptors deep. Overwriting a file in
place costs about 0.01 ms, but a robot killed in the middle of a write would leave a torn
record. So there are two files, ``<path>.0`` and ``<path>.1``; write number ``k`` goes to
slot ``k % 2`` and carries a header (magic, ``k``, length, CRC-32). :func:`SlotFile.read`
returns the valid record with the highest ``k``. A torn write spoils only the slot being
written, whose answer was never sent, and the other slot holds the state before it. Like
the rename it replaces, it survives a process crash (the page cache keeps it), not a
power cut: nothing is fsync'ed.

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

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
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
        for p in self._slots:
            try:
                got = self._parse(p.read_bytes())
            except OSError:
                continue
            if got is not None and (best is None or got[0] > best[0]):
                best = got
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
            fd = os.open(self._slots[i], os.O_WRONLY | os.O_CREAT, 0o644)
            self._fds[i] = fd
        record = _HEAD.pack(MAGIC, self._count, len(data), zlib.crc32(data)) + data
        view = memoryview(record)
        off = 0
        while off < len(record):  # a short write is finished, not left torn
            off += os.pwrite(fd, view[off:], off)
        self._count += 1
        self._found = data

    def close(self) -> None:
        """Close the slot files (reopened by the next write)."""
        for i, fd in enumerate(self._fds):
            if fd is not None:
                os.close(fd)
                self._fds[i] = None
