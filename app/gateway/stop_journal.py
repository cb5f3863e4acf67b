"""The front door's stop journal: a stop's durable record in well under a millisecond of disk.

Why not straight into the audit log: SQLite lets one connection write at a time, and the
service's connection holds that lock through the fsync of each of its own records (plans,
refusals, zones, ...). Under load the front door's ``estop`` record waited behind those and
behind the commit's own journal work: its p99 reached 19-54 ms in ``bench/bench_safety.py``.
Here a stop is written into a fixed, preallocated slot of a file of its own and
``fdatasync``'ed: the blocks already exist, the file's size never changes, so the file
system has no metadata to commit, and no other process writes this file. The record is then
copied into the audit log off the stop path (:meth:`app.audit.AuditLog.copy_journaled`,
which deduplicates by the record's id), so every reader of the log still finds it; the
service also imports what is left in the journal when it starts (a front door that died
before its copy).

File layout: ``slots`` slots of :data:`SLOT_BYTES` each, all written once (zeros) when the
file is created. A record goes to slot ``seq % slots``:

    magic  4 bytes  b"MSJ1"
    seq    8 bytes  big-endian, rises by one per record over the file's life
    length 4 bytes  of the payload
    crc32  4 bytes  of seq and payload
    payload         JSON: rid, kind, client, ts, detail

A slot that is zero, torn (a crash mid-write: the crc fails) or of another magic holds no
record. A torn slot can only be the record being written when the process died, and that
stop was never acknowledged. A slot is overwritten only after its record is in the audit log
(:meth:`StopJournal.write` copies it first otherwise), so the journal never loses a record
the log lacks.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import uuid
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.errors import AppError

SLOT_BYTES = 1024
"""Bytes per slot (a stop's record is about 250)."""
SLOTS = 256
"""Slots in a new journal: records not yet copied into the audit log it can hold."""
_MAGIC = b"MSJ1"
_HEADER = struct.Struct(">4sQII")  # magic, seq, payload length, crc32
MAX_PAYLOAD = SLOT_BYTES - _HEADER.size
FILE_NAME = "stop_journal.bin"
"""The journal's file name in the data directory, next to the audit log."""


class StopJournalError(AppError):
    """The journal could not store a record (disk full, file unwritable, record too big)."""


@dataclass(frozen=True)
class JournalEntry:
    """One stop record in the journal.

    Attributes:
        seq: Its sequence number in the journal.
        rid: Its unique id (hex); the audit log's copy carries it as ``detail.journal.rid``.
        kind: The audit kind (``stop`` or ``estop``).
        client: Who commanded it.
        ts: UTC time it was journaled, ISO-8601 with milliseconds (the audit record's time).
        detail: The audit record's detail.
    """

    seq: int
    rid: str
    kind: str
    client: str
    ts: str
    detail: dict[str, Any] = field(default_factory=dict)


def journal_path(data_dir: Path) -> Path:
    """The journal's file in ``data_dir``."""
    return Path(data_dir) / FILE_NAME


def read_entries(path: Path) -> list[JournalEntry]:
    """The valid records in the journal at ``path``, in seq order ([] if there is no file).

    Read-only: for the service's import at start and for tests."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return []
    found = (_decode(data[i:i + SLOT_BYTES]) for i in range(0, len(data), SLOT_BYTES))
    return sorted((e for e in found if e is not None), key=lambda e: e.seq)


class StopJournal:
    """The preallocated journal file, open for writing (one writer: the front door).

    Args:
        path: The file; created and filled with zeros (fsync'ed, and its directory) if it
            is missing or shorter than ``slots`` slots.
        slots: Slots of a new or short file.
        copied: Whether an entry's record is already in the audit log (asked only before
            its slot is reused, for entries not marked with :meth:`mark_copied`).
        copy: Copies an entry into the audit log (called, on the writer's thread, before
            its slot is reused if it was not copied yet).

    Raises:
        StopJournalError: the file cannot be created or read.
    """

    def __init__(self, path: Path, slots: int = SLOTS,
                 copied: Callable[[JournalEntry], bool] = lambda e: False,
                 copy: Callable[[JournalEntry], None] = lambda e: None) -> None:
        self.path = Path(path)
        self._copied = copied
        self._copy = copy
        self._lock = threading.RLock()  # write's slow path copies, which marks copied
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            size = os.fstat(self._fd).st_size
            self.slots = max(slots, -(-size // SLOT_BYTES))
            if size < self.slots * SLOT_BYTES:  # preallocate: writes never grow the file
                os.pwrite(self._fd, bytes(self.slots * SLOT_BYTES - size), size)
                os.fsync(self._fd)
                _fsync_dir(self.path.parent)
        except OSError as exc:
            raise StopJournalError(f"cannot open the stop journal {self.path}: {exc}") from exc
        entries = read_entries(self.path)
        # slot -> the entry in it and whether it is known to be in the audit log
        self._held: dict[int, tuple[JournalEntry, bool]] = {
            e.seq % self.slots: (e, False) for e in entries}
        self._next = entries[-1].seq + 1 if entries else 1

    def entries(self) -> list[JournalEntry]:
        """Every record the journal holds, in seq order."""
        with self._lock:
            return sorted((e for e, _ in self._held.values()), key=lambda e: e.seq)

    def write(self, kind: str, client: str, detail: dict[str, Any]) -> JournalEntry:
        """Store one record durably (written and ``fdatasync``'ed when this returns).

        Raises:
            StopJournalError: it could not be stored (nothing is acknowledged then).
        """
        with self._lock:
            seq = self._next
            slot = seq % self.slots
            held = self._held.get(slot)
            if held is not None and not held[1] and not self._copied(held[0]):
                self._copy(held[0])  # the slow path: never overwrite what the log lacks
            entry = JournalEntry(seq=seq, rid=uuid.uuid4().hex, kind=kind, client=client,
                                 ts=datetime.now(UTC).isoformat(timespec="milliseconds"),
                                 detail=dict(detail))
            payload = json.dumps({"rid": entry.rid, "kind": kind, "client": client,
                                  "ts": entry.ts, "detail": entry.detail},
                                 allow_nan=False, sort_keys=True,
                                 separators=(",", ":")).encode()
            if len(payload) > MAX_PAYLOAD:
                raise StopJournalError(f"a {kind} record of {len(payload)} bytes does not fit "
                                       f"a journal slot ({MAX_PAYLOAD})")
            crc = zlib.crc32(struct.pack(">Q", seq) + payload)
            block = _HEADER.pack(_MAGIC, seq, len(payload), crc) + payload
            try:
                os.pwrite(self._fd, block.ljust(SLOT_BYTES, b"\0"), slot * SLOT_BYTES)
                os.fdatasync(self._fd)
            except OSError as exc:
                raise StopJournalError(f"could not store the {kind} record in the stop "
                                       f"journal {self.path}: {exc}") from exc
            self._next = seq + 1
            self._held[slot] = (entry, False)
            return entry

    def mark_copied(self, entry: JournalEntry) -> None:
        """``entry`` is in the audit log: its slot may be reused without asking."""
        with self._lock:
            slot = entry.seq % self.slots
            held = self._held.get(slot)
            if held is not None and held[0].rid == entry.rid:
                self._held[slot] = (entry, True)

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


def _decode(slot: bytes) -> JournalEntry | None:
    if len(slot) < _HEADER.size or slot[:4] != _MAGIC:
        return None
    _, seq, length, crc = _HEADER.unpack_from(slot)
    payload = slot[_HEADER.size:_HEADER.size + length]
    if length > MAX_PAYLOAD or len(payload) != length \
            or zlib.crc32(struct.pack(">Q", seq) + payload) != crc:
        return None  # torn: the write a crash interrupted (never acknowledged)
    try:
        body = json.loads(payload)
        return JournalEntry(seq=seq, rid=str(body["rid"]), kind=str(body["kind"]),
                            client=str(body["client"]), ts=str(body["ts"]),
                            detail=dict(body["detail"]))
    except (ValueError, KeyError, TypeError):
        return None


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
