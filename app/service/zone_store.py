"""Keep-out zones persisted in the data directory (``zones.json``), and their audit trail.

:class:`ZoneStore` keeps the zones of robot_description/zones.py in one JSON file, replaced
atomically on every change (a temporary file in the same directory, fsync'ed, ``os.replace``'d
over the old one, then the directory fsync'ed), so after a crash the file holds either the old
or the new set of zones, never a mix or a truncated file.

A missing file is an empty set (a fresh data directory). A file that exists but cannot be
read or is not a valid zones file raises :class:`ZoneStoreCorrupt`, naming the file and the
problem; it is never silently treated as "no zones". The service refuses to start on it
(with that message): starting without the zones would drop keep-out zones unnoticed, and
starting in RECOVERY would let an acknowledgement do the same. The operator repairs the file,
or moves it away after checking the zones against the audit log (:func:`zones_from_audit`).

The audit log records every change (``zone`` records, detail ``{"action": "add" | "delete",
"id", "zone"}``), so the zones restored at start can be checked against it:
:func:`cross_check` replays the trail and reports any difference as a :class:`ZoneMismatch`
(e.g. the file was replaced or lost, or the service died between the audit record and the
file write). Order of a change in the service: audit record, then :meth:`ZoneStore.save`,
then the in-memory set; a crash in between shows up as a mismatch at the next start.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from app.audit import MAX_PAGE, AuditLog, AuditRecord
from app.errors import AppError
from robot_description.zones import MAX_ZONES, Zone, ZoneSpec

ZONES_FILE = "zones.json"
"""The store's file name in the data directory."""

FORMAT = "keep-out-zones"
VERSION = 1
"""``format`` and ``version`` of the file; another version is refused as corrupt."""

_SPEC: TypeAdapter[Any] = TypeAdapter(ZoneSpec)


class ZoneStoreError(AppError):
    """Root of the zone store's errors."""


class ZoneStoreCorrupt(ZoneStoreError):
    """The zones file exists but cannot be read or is not a valid zones file.

    Attributes:
        path: The file.
        problem: What is wrong with it.
    """

    def __init__(self, path: Path, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"the keep-out zones file {path} is unusable: {problem}")


class ZoneStoreWriteError(ZoneStoreError):
    """The zones could not be written; the file still holds the previous set."""


class ZoneStore:
    """The keep-out zones in one JSON file.

    Args:
        path: The file, normally ``<data dir>/zones.json`` (:meth:`in_data_dir`). Its
            directory is created on the first :meth:`save` if missing.
    """

    def __init__(self, path: str | Path) -> None:
        self._path = Path(path)
        self._lock = threading.Lock()

    @classmethod
    def in_data_dir(cls, data_dir: str | Path) -> ZoneStore:
        """The store at ``<data_dir>/zones.json``."""
        return cls(Path(data_dir) / ZONES_FILE)

    @property
    def path(self) -> Path:
        """The zones file."""
        return self._path

    def load(self) -> tuple[Zone, ...]:
        """The stored zones, oldest first; () when the file does not exist.

        Raises:
            ZoneStoreCorrupt: The file exists but cannot be read, is not JSON, not of this
                format and version, holds an invalid or duplicate zone or more than
                MAX_ZONES.
        """
        try:
            raw = self._path.read_bytes()
        except FileNotFoundError:
            return ()
        except OSError as exc:
            raise ZoneStoreCorrupt(self._path, f"cannot be read ({exc})") from exc
        try:
            data = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ZoneStoreCorrupt(self._path, f"not valid JSON ({exc})") from exc
        return _parse(self._path, data)

    def save(self, zones: Sequence[Zone]) -> None:
        """Replace the stored zones with ``zones`` (oldest first), atomically and durably.

        Raises:
            ValueError: Two zones share an id, or there are more than MAX_ZONES.
            ZoneStoreWriteError: The file could not be written (the old one is unchanged).
        """
        zones = tuple(zones)
        dup = _duplicate_id(zones)
        if dup is not None:
            raise ValueError(f"zone id {dup!r} occurs twice")
        if len(zones) > MAX_ZONES:
            raise ValueError(f"{len(zones)} zones; at most {MAX_ZONES}")
        body = json.dumps(
            {"format": FORMAT, "version": VERSION,
             "zones": [z.model_dump(mode="json") for z in zones]},
            allow_nan=False, indent=1,
        ).encode("utf-8") + b"\n"
        with self._lock:
            try:
                _write_atomically(self._path, body)
            except OSError as exc:
                raise ZoneStoreWriteError(
                    f"could not write the keep-out zones to {self._path}: {exc}") from exc


def _parse(path: Path, data: Any) -> tuple[Zone, ...]:
    if not isinstance(data, dict):
        raise ZoneStoreCorrupt(path, f"expected a JSON object, got {type(data).__name__}")
    if data.get("format") != FORMAT or data.get("version") != VERSION:
        raise ZoneStoreCorrupt(
            path, f"format {data.get('format')!r} version {data.get('version')!r} is not "
            f"{FORMAT!r} version {VERSION}")
    extra = set(data) - {"format", "version", "zones"}
    if extra:
        raise ZoneStoreCorrupt(path, f"unexpected keys {sorted(extra)}")
    items = data.get("zones")
    if not isinstance(items, list):
        raise ZoneStoreCorrupt(path, "'zones' is missing or not a list")
    if len(items) > MAX_ZONES:
        raise ZoneStoreCorrupt(path, f"{len(items)} zones; at most {MAX_ZONES}")
    zones: list[Zone] = []
    for i, item in enumerate(items):
        try:
            zones.append(Zone.model_validate(item))
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            raise ZoneStoreCorrupt(
                path, f"zone {i} is invalid ({exc.error_count()} errors; {where}: "
                f"{first['msg']})") from exc
    dup = _duplicate_id(zones)
    if dup is not None:
        raise ZoneStoreCorrupt(path, f"zone id {dup!r} occurs twice")
    return tuple(zones)


def _duplicate_id(zones: Sequence[Zone]) -> str | None:
    seen: set[str] = set()
    for z in zones:
        if z.id in seen:
            return z.id
        seen.add(z.id)
    return None


def _write_atomically(path: Path, body: bytes) -> None:
    """Write ``body`` to a temporary file next to ``path``, fsync it, rename it over ``path``
    and fsync the directory. On failure the temporary file is removed."""
    directory = path.parent
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(body)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


# -- the audit trail ----------------------------------------------------------------------
@dataclass(frozen=True)
class ZoneMismatch:
    """How the stored zones differ from the audit trail's.

    Attributes:
        missing_from_store: Ids the audit trail has in effect but the store lacks.
        not_in_audit: Stored ids the audit trail does not have in effect.
        different: Ids in both whose geometry differs.
        unreadable: Ids of ``zone`` records whose detail could not be read.
    """

    missing_from_store: tuple[str, ...]
    not_in_audit: tuple[str, ...]
    different: tuple[str, ...]
    unreadable: tuple[str, ...] = ()

    @property
    def reason(self) -> str:
        """One sentence for the operator."""
        groups = (("in effect per the audit log but not stored", self.missing_from_store),
                  ("stored but not in effect per the audit log", self.not_in_audit),
                  ("stored with a geometry other than the audit log's", self.different),
                  ("with an unreadable audit record", self.unreadable))
        parts = [f"{label}: {', '.join(ids)}" for label, ids in groups if ids]
        return ("the stored keep-out zones disagree with the audit log (zones "
                + "; ".join(parts) + "): check the zones before planning")


def zones_from_audit(audit: AuditLog) -> tuple[Zone, ...]:
    """The zones in effect after replaying every ``zone`` record, oldest first.

    ``created_at`` is the timestamp of the zone's ``add`` record (the service creates the zone
    a moment before). Records whose detail is unreadable are skipped (:func:`cross_check`
    reports them).
    """
    return tuple(_replay(audit)[0].values())


def cross_check(zones: Sequence[Zone], audit: AuditLog) -> ZoneMismatch | None:
    """Compare the stored ``zones`` with the audit trail's; None when they agree.

    Ids and geometry (shape, label, dimensions) are compared; ``created_at`` is not (the
    audit records do not hold it). Reads only the ``zone`` records (one per change).
    """
    live, unreadable = _replay(audit)
    stored = {z.id: z for z in zones}
    missing = tuple(zid for zid in live if zid not in stored)
    extra = tuple(zid for zid in stored if zid not in live)
    different = tuple(zid for zid in stored if zid in live and stored[zid].zone != live[zid].zone)
    if not (missing or extra or different or unreadable):
        return None
    return ZoneMismatch(missing, extra, different, tuple(unreadable))


def _replay(audit: AuditLog) -> tuple[dict[str, Zone], list[str]]:
    live: dict[str, Zone] = {}
    unreadable: list[str] = []
    for rec in _oldest_first(audit, "zone"):
        detail = rec.detail
        zid, action = detail.get("id"), detail.get("action")
        if not isinstance(zid, str) or action not in ("add", "delete"):
            unreadable.append(f"record {rec.id}")
            continue
        if action == "delete":
            live.pop(zid, None)
            continue
        try:
            spec = _SPEC.validate_python(detail.get("zone"))
        except ValidationError:
            unreadable.append(zid)
            continue
        live[zid] = Zone(id=zid, created_at=rec.timestamp, zone=spec)
    return live, unreadable


def _oldest_first(audit: AuditLog, kind: str) -> Iterator[AuditRecord]:
    """Every record of ``kind``, oldest first (read newest first in pages of MAX_PAGE)."""
    pages: list[list[AuditRecord]] = []
    before: int | None = None
    while page := audit.page(limit=MAX_PAGE, kind=kind, before_id=before):
        pages.append(page)
        before = page[-1].id
    for page in reversed(pages):
        yield from reversed(page)
