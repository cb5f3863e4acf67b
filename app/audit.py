"""The audit log: an append-only SQLite record of every command the motion service acts on.

The service appends a record *before* it acknowledges a command, so :meth:`AuditLog.append`
either stores the record durably or raises; there is no third outcome. Durability comes from
SQLite's write-ahead log with ``synchronous=FULL``: each append is its own transaction, and
the WAL is fsync'ed before the commit returns, so a record survives a killed process (and,
as far as the disk honours fsync, a power cut).

Records are never updated or deleted. Ids come from an ``AUTOINCREMENT`` key, so they rise
strictly with every append and are never reused; they are also the paging cursor.

One :class:`AuditLog` holds one connection, guarded by a lock, so it can be shared by the
service's request handlers and its control threads.
"""

from __future__ import annotations

import contextlib
import json
import math
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

from app.errors import AppError

KINDS: tuple[str, ...] = (
    "plan",
    "approve",
    "execute_start",
    "execute_end",
    "stop",
    "estop",
    "reset",
    "fault",
    "refused",
    "error",
    "zone",
    "service_start",
    "service_stop",
    "acknowledge",
    "target",
    "registration",
    "confirmation",
)
"""Every kind of record the log accepts.

``service_start`` and ``service_stop`` bracket one run of the service (a start without a later
stop is an unclean end), ``acknowledge`` is the operator's acknowledgement of the recovery
after one; app/service/recovery.py reads them and describes their detail. ``target`` and
``registration`` are proposed targets and fiducial registrations (app.service.targets).
"""

WRITE_WAIT_S = 5.0
"""Longest an append waits for another connection's write (then AuditWriteError)."""
_RETRY_S = 2e-4
"""Poll period while another connection writes. SQLite's own busy handler sleeps 1, 2, 5,
10 ms ... between tries, so a stop's record behind one fsync of another process's record
waited up to 8 ms more than the write itself; polling every 0.2 ms takes the lock within a
fraction of a millisecond of its release."""

URGENT_KINDS = frozenset({"stop", "estop", "fault", "execute_end"})
"""Records that go ahead of any waiting write: a stop's acknowledgement waits for at most the
one write in progress, not for a queue of refusals' fsyncs."""


class Journaled(Protocol):
    """A record already stored durably elsewhere (app.gateway.stop_journal.JournalEntry)."""

    @property
    def seq(self) -> int: ...
    @property
    def rid(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def client(self) -> str: ...
    @property
    def ts(self) -> str: ...
    @property
    def detail(self) -> dict[str, Any]: ...


@dataclass
class _Pending:
    """A record waiting for its group commit."""

    row: tuple[Any, ...]  # (kind, client, arm, plan_id, plan_hash, detail_json)
    urgent: bool
    done: bool = False
    record: AuditRecord | None = None
    error: AuditWriteError | None = None


class _PriorityLock:
    """A lock whose urgent waiters are served before the others (one holder at a time)."""

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._held = False
        self._urgent = 0

    @contextlib.contextmanager
    def hold(self, urgent: bool = False) -> Iterator[None]:
        with self._cond:
            if urgent:
                self._urgent += 1
            try:
                while self._held or (not urgent and self._urgent):
                    self._cond.wait()
            finally:
                if urgent:
                    self._urgent -= 1
            self._held = True
        try:
            yield
        finally:
            with self._cond:
                self._held = False
                self._cond.notify_all()


MAX_PAGE = 500
"""Largest ``limit`` :meth:`AuditLog.page` accepts."""

SCHEMA_VERSION = 1
"""Stored in ``PRAGMA user_version``; a file with another non-zero version is refused."""

_KIND_SET = frozenset(KINDS)
_COLUMNS = "id, ts, kind, client, arm, plan_id, plan_hash, detail"
_SCHEMA = """
CREATE TABLE IF NOT EXISTS audit (
    id        INTEGER PRIMARY KEY AUTOINCREMENT,
    ts        TEXT NOT NULL,
    kind      TEXT NOT NULL,
    client    TEXT NOT NULL,
    arm       TEXT,
    plan_id   TEXT,
    plan_hash TEXT,
    detail    TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS audit_kind_id ON audit (kind, id);
CREATE INDEX IF NOT EXISTS audit_arm_id ON audit (arm, id);
CREATE INDEX IF NOT EXISTS audit_journal_rid ON audit (json_extract(detail, '$.journal.rid'));
"""


class AuditError(AppError):
    """Root of every error raised by the audit log."""


class InvalidAuditInput(AuditError, ValueError):
    """A malformed record or query (unknown kind, bad limit, NaN in detail, ...)."""


class AuditWriteError(AuditError):
    """The record could not be stored (disk full, file unwritable, log closed, ...).

    The command that wanted the record must not be acknowledged.
    """


@dataclass(frozen=True)
class AuditRecord:
    """One stored entry of the audit log.

    Attributes:
        id: Strictly increasing, never reused; the paging cursor.
        timestamp: UTC time of the append, ISO-8601 with milliseconds,
            e.g. ``2026-12-13T09:41:07.512+00:00``.
        kind: One of :data:`KINDS`.
        client: Who issued the command (token owner, ``"system"`` for the service itself).
        arm: The arm concerned, or None for commands on the whole robot (e-stop, reset).
        plan_id: The plan concerned, or None.
        plan_hash: That plan's hash as the client echoed it or the service computed it, or None.
        detail: Free-form JSON object (reason, limits, error message, ...); empty if none.
            Treat it as read-only.
    """

    id: int
    timestamp: str
    kind: str
    client: str
    arm: str | None
    plan_id: str | None
    plan_hash: str | None
    detail: dict[str, Any]


class AuditLog:
    """Append-only audit log in one SQLite file.

    Args:
        path: The database file (e.g. ``<data dir>/audit.sqlite3``). It and its parent
            directories are created if missing; an existing log is reopened and extended.
        checkpoints: Whether this connection's commits checkpoint the WAL into the database
            (SQLite's auto-checkpoint, every 1000 pages). The front door, whose appends are
            stops, passes False: a checkpoint (a copy and an fsync of the database file)
            then never lands on a stop's acknowledgement; the service's connection does them.

    Raises:
        AuditError: The file is not an audit log of this schema version, or SQLite cannot
            give the durability the log relies on (WAL journal, ``synchronous=FULL``).

    Use it as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | Path, checkpoints: bool = True) -> None:
        self._path = Path(path)
        self._lock = threading.Lock()  # the reading connection (and open/close)
        self._write_lock = _PriorityLock()  # the writing connection
        self._queue_lock = threading.Lock()
        self._queue: list[_Pending] = []  # appended, not yet committed
        self._path.parent.mkdir(parents=True, exist_ok=True)
        # Autocommit (isolation_level=None): each INSERT is one durable transaction.
        conn = sqlite3.connect(
            self._path, timeout=5.0, isolation_level=None, check_same_thread=False
        )
        try:
            self._init_schema(conn)
            # Waits for another connection's write are ours (_begin), not SQLite's.
            conn.execute("PRAGMA busy_timeout=0")
            if not checkpoints:
                conn.execute("PRAGMA wal_autocheckpoint=0")
            # Reads on a connection of their own: in WAL mode they never wait for a write
            # (nor a write for them), so log polling cannot delay a stop's record.
            reader = sqlite3.connect(self._path, timeout=5.0, isolation_level=None,
                                     check_same_thread=False)
        except BaseException:
            conn.close()
            raise
        self._conn: sqlite3.Connection | None = conn
        self._reader: sqlite3.Connection | None = reader

    @staticmethod
    def _init_schema(conn: sqlite3.Connection) -> None:
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise AuditError(
                f"SQLite refused the WAL journal (got journal_mode={mode!r}); "
                "put the data directory on a local file system"
            )
        conn.execute("PRAGMA synchronous=FULL")
        sync = conn.execute("PRAGMA synchronous").fetchone()[0]
        if sync < 2:  # 2 = FULL, 3 = EXTRA; both fsync the WAL on every commit
            raise AuditError(f"SQLite refused synchronous=FULL (got {sync})")
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, SCHEMA_VERSION):
            raise AuditError(
                f"audit log schema version {version} is not supported "
                f"(this code reads version {SCHEMA_VERSION})"
            )
        # IMMEDIATE: the write lock first (waiting for it like any write). A deferred BEGIN
        # reads the schema, then upgrades to a write; if another connection committed in
        # between, SQLite refuses the upgrade at once ("database is locked", no wait), so
        # opening the log while another process appended to it nearly always failed.
        conn.executescript(
            f"BEGIN IMMEDIATE; {_SCHEMA} PRAGMA user_version = {SCHEMA_VERSION}; COMMIT;")

    @property
    def path(self) -> Path:
        """The database file."""
        return self._path

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection. Idempotent; later calls to other methods raise."""
        with self._write_lock.hold(urgent=True), self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            if self._reader is not None:
                self._reader.close()
                self._reader = None

    def append(
        self,
        kind: str,
        *,
        client: str,
        arm: str | None = None,
        plan_id: str | None = None,
        plan_hash: str | None = None,
        detail: dict[str, Any] | None = None,
    ) -> AuditRecord:
        """Store one record durably and return it.

        When this returns, the record is committed and fsync'ed. Nothing is written if it
        raises.

        Args:
            kind: One of :data:`KINDS`.
            client: Non-empty name of the commanding client.
            arm: The arm concerned, or None.
            plan_id: The plan concerned, or None.
            plan_hash: The plan's hash, or None.
            detail: JSON-serialisable dict with string keys; NaN and infinities are refused.

        Raises:
            InvalidAuditInput: A bad argument (the message names what is allowed).
            AuditWriteError: SQLite could not store the record, or the log is closed.
        """
        _check_kind(kind)
        if not isinstance(client, str) or not client:
            raise InvalidAuditInput(f"client must be a non-empty string, got {client!r}")
        for name, value in (("arm", arm), ("plan_id", plan_id), ("plan_hash", plan_hash)):
            if value is not None and (not isinstance(value, str) or not value):
                raise InvalidAuditInput(f"{name} must be None or a non-empty string, got {value!r}")
        detail_json = _encode_detail(detail)
        urgent = kind in URGENT_KINDS
        mine = _Pending((kind, client, arm, plan_id, plan_hash, detail_json), urgent)
        with self._queue_lock:
            self._queue.append(mine)
        # Group commit: whoever holds the write lock stores every record queued by then in
        # one transaction (one fsync), urgent ones first; a caller whose record went with an
        # earlier batch finds it done. Each caller still returns only once its own record is
        # durable, but a burst of appends costs one fsync, not one each.
        with self._write_lock.hold(urgent=urgent):
            if not mine.done:
                self._commit_queue()
        if mine.error is not None:
            raise mine.error
        assert mine.record is not None
        return mine.record

    def _commit_queue(self) -> None:
        """Store every queued record in one transaction (write lock held)."""
        with self._queue_lock:
            batch = sorted(self._queue, key=lambda p: not p.urgent)  # stable: urgent first
            self._queue.clear()
        if not batch:
            return
        try:
            conn = self._require_open()
            _begin(conn)
            try:
                for p in batch:
                    ts = _utc_now()
                    row_id = conn.execute(
                        "INSERT INTO audit (ts, kind, client, arm, plan_id, plan_hash, detail) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?)", (ts, *p.row)).lastrowid
                    assert row_id is not None
                    p.record = _record((row_id, ts, *p.row))
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
        except (sqlite3.Error, AuditWriteError) as err:
            for p in batch:
                p.record = None
                p.error = AuditWriteError(
                    f"could not store the {p.row[0]!r} audit record: {err}")
                p.error.__cause__ = err
        finally:
            for p in batch:
                p.done = True

    def copy_journaled(self, entries: Sequence[Journaled]) -> list[AuditRecord]:
        """Copy records of the front door's stop journal into the log, each at most once.

        The copy keeps the journal's time as the record's timestamp (so it may be a few ms
        older than a record appended just before it) and carries ``detail.journal`` =
        ``{"rid", "seq"}``; an entry whose rid is already in the log is not copied again
        (the front door, and the service at its start, may both copy one). One transaction
        for all of them.

        Returns:
            The log's record of each entry (the existing one, or the new copy), in order.

        Raises:
            InvalidAuditInput: an entry of an unknown kind or with a bad detail.
            AuditWriteError: SQLite could not store them (none is stored then).
        """
        rows = []
        for e in entries:
            _check_kind(e.kind)
            rows.append((e, _encode_detail({**e.detail,
                                            "journal": {"rid": e.rid, "seq": e.seq}})))
        if not rows:
            return []
        out: list[AuditRecord] = []
        with self._write_lock.hold(urgent=False):
            try:
                conn = self._require_open()
                _begin(conn)
                try:
                    for e, detail_json in rows:
                        found = conn.execute(
                            f"SELECT {_COLUMNS} FROM audit WHERE "
                            "json_extract(detail, '$.journal.rid') = ?", (e.rid,)).fetchone()
                        if found is None:
                            row = (e.ts, e.kind, e.client, None, None, None, detail_json)
                            row_id = conn.execute(
                                "INSERT INTO audit (ts, kind, client, arm, plan_id, "
                                "plan_hash, detail) VALUES (?, ?, ?, ?, ?, ?, ?)",
                                row).lastrowid
                            found = (row_id, *row)
                        out.append(_record(found))
                    conn.execute("COMMIT")
                except BaseException:
                    conn.execute("ROLLBACK")
                    raise
            except sqlite3.Error as err:
                raise AuditWriteError(f"could not copy {len(rows)} journaled record(s) "
                                      f"into the audit log: {err}") from err
        return out

    def has_journaled(self, rid: str) -> bool:
        """Whether the journal record ``rid`` is in the log."""
        with self._lock:
            return self._require_reader().execute(
                "SELECT 1 FROM audit WHERE json_extract(detail, '$.journal.rid') = ?",
                (rid,)).fetchone() is not None

    def page(
        self,
        limit: int = 50,
        before_id: int | None = None,
        kind: str | None = None,
        arm: str | None = None,
    ) -> list[AuditRecord]:
        """Records newest first, at most ``limit`` of them.

        To walk the whole log, pass the last returned record's id as ``before_id`` of the
        next call until a call returns an empty list. Records appended meanwhile have larger
        ids, so a walk never repeats or skips a record.

        Args:
            limit: Page size, 1 to :data:`MAX_PAGE`.
            before_id: Only records with ``id < before_id``; None starts at the newest.
            kind: Only records of this kind (one of :data:`KINDS`), or None for all.
            arm: Only records for this arm, or None for all.

        Raises:
            InvalidAuditInput: A bad argument.
            AuditWriteError: The log is closed.
        """
        if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= MAX_PAGE:
            raise InvalidAuditInput(f"limit must be an integer in 1..{MAX_PAGE}, got {limit!r}")
        if before_id is not None and (
            isinstance(before_id, bool) or not isinstance(before_id, int) or before_id < 1
        ):
            raise InvalidAuditInput(f"before_id must be None or an integer >= 1, got {before_id!r}")
        where, params = _filters(kind, arm)
        if before_id is not None:
            where.append("id < ?")
            params.append(before_id)
        sql = f"SELECT {_COLUMNS} FROM audit"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY id DESC LIMIT ?"
        params.append(limit)
        with self._lock:
            rows = self._require_reader().execute(sql, params).fetchall()
        return [_record(row) for row in rows]

    def count(self, kind: str | None = None, arm: str | None = None) -> int:
        """Number of stored records, optionally only those of one kind and/or arm."""
        where, params = _filters(kind, arm)
        sql = "SELECT COUNT(*) FROM audit"
        if where:
            sql += " WHERE " + " AND ".join(where)
        with self._lock:
            return self._require_reader().execute(sql, params).fetchone()[0]

    def _require_open(self) -> sqlite3.Connection:
        if self._conn is None:
            raise AuditWriteError(f"the audit log {self._path} is closed")
        return self._conn

    def _require_reader(self) -> sqlite3.Connection:
        if self._reader is None:
            raise AuditWriteError(f"the audit log {self._path} is closed")
        return self._reader


def _begin(conn: sqlite3.Connection) -> None:
    """``BEGIN IMMEDIATE`` (take the write lock), polling every :data:`_RETRY_S` while
    another connection holds it, for at most :data:`WRITE_WAIT_S`.

    Raises:
        sqlite3.OperationalError: still locked after the wait, or another error.
    """
    deadline = time.monotonic() + WRITE_WAIT_S
    while True:
        try:
            conn.execute("BEGIN IMMEDIATE")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) and "busy" not in str(exc):
                raise
            if time.monotonic() >= deadline:
                raise
        time.sleep(_RETRY_S)


def _check_kind(kind: object) -> None:
    if not isinstance(kind, str) or kind not in _KIND_SET:
        raise InvalidAuditInput(f"unknown audit kind {kind!r}; expected one of: {', '.join(KINDS)}")


def _filters(kind: str | None, arm: str | None) -> tuple[list[str], list[Any]]:
    where: list[str] = []
    params: list[Any] = []
    if kind is not None:
        _check_kind(kind)
        where.append("kind = ?")
        params.append(kind)
    if arm is not None:
        if not isinstance(arm, str):
            raise InvalidAuditInput(f"arm must be None or a string, got {arm!r}")
        where.append("arm = ?")
        params.append(arm)
    return where, params


def _encode_detail(detail: dict[str, Any] | None) -> str:
    if detail is None:
        return "{}"
    if not isinstance(detail, dict):
        raise InvalidAuditInput(f"detail must be a dict or None, got {type(detail).__name__}")
    _check_json(detail, "detail")
    try:
        return json.dumps(detail, allow_nan=False, sort_keys=True, separators=(",", ":"))
    except (TypeError, ValueError) as err:  # defensive: _check_json should catch these first
        raise InvalidAuditInput(f"detail is not JSON-serialisable: {err}") from err


def _check_json(value: Any, where: str) -> None:
    """Refuse anything that would not read back as the same JSON value."""
    if value is None or isinstance(value, bool | int | str):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InvalidAuditInput(f"{where} is {value!r}; NaN and infinities are not allowed")
        return
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_json(item, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise InvalidAuditInput(f"{where} has a non-string key {key!r}")
            _check_json(item, f"{where}[{key!r}]")
        return
    raise InvalidAuditInput(
        f"{where} is a {type(value).__name__}; allowed are dict, list, str, int, float, "
        "bool and None"
    )


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _record(row: tuple[Any, ...]) -> AuditRecord:
    row_id, ts, kind, client, arm, plan_id, plan_hash, detail = row
    return AuditRecord(
        id=row_id,
        timestamp=ts,
        kind=kind,
        client=client,
        arm=arm,
        plan_id=plan_id,
        plan_hash=plan_hash,
        detail=json.loads(detail),
    )
