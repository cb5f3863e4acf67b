"""Tests for app/audit.py."""

from __future__ import annotations

import itertools
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest

from app.audit import (
    KINDS,
    AuditError,
    AuditLog,
    AuditRecord,
    AuditWriteError,
    InvalidAuditInput,
)

_REPO = Path(__file__).resolve().parents[2]
_TS = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}\+00:00$")


@pytest.fixture
def log(tmp_path: Path):
    with AuditLog(tmp_path / "audit.sqlite3") as audit:
        yield audit


def _fill(log: AuditLog, n: int) -> list[AuditRecord]:
    arms = ("left", "centre", "right")
    return [
        log.append(KINDS[i % len(KINDS)], client=f"c{i % 2}", arm=arms[i % 3], detail={"i": i})
        for i in range(n)
    ]


def test_round_trip_and_reopen(tmp_path: Path) -> None:
    path = tmp_path / "data" / "nested" / "audit.sqlite3"
    detail = {"reason": "ok", "q": [0.1, -2.5], "nested": {"n": 3, "flag": True, "x": None}}
    with AuditLog(path) as log:
        rec = log.append(
            "plan", client="console", arm="left", plan_id="p1", plan_hash="abc", detail=detail
        )
        assert log.page() == [rec]
    assert path.is_file()
    assert rec.kind == "plan" and rec.client == "console" and rec.arm == "left"
    assert rec.plan_id == "p1" and rec.plan_hash == "abc" and rec.detail == detail
    assert _TS.match(rec.timestamp), rec.timestamp
    stamp = datetime.fromisoformat(rec.timestamp)
    assert stamp.utcoffset().total_seconds() == 0
    assert abs((datetime.now(UTC) - stamp).total_seconds()) < 60
    with AuditLog(path) as again:
        assert again.page() == [rec]
        assert again.count() == 1


def test_defaults_and_frozen(log: AuditLog) -> None:
    rec = log.append("estop", client="system")
    assert (rec.arm, rec.plan_id, rec.plan_hash, rec.detail) == (None, None, None, {})
    with pytest.raises(AttributeError):
        rec.kind = "reset"  # type: ignore[misc]


def test_every_kind_is_accepted(log: AuditLog) -> None:
    for kind in KINDS:
        log.append(kind, client="c")
    assert [r.kind for r in log.page()] == list(reversed(KINDS))
    assert set(KINDS) == {
        "plan", "approve", "execute_start", "execute_end", "stop",
        "estop", "reset", "fault", "refused", "error", "zone",
        "service_start", "service_stop", "acknowledge", "target", "registration",
        "confirmation",
    }  # fmt: skip


def test_ids_increase_across_reopen(tmp_path: Path) -> None:
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path) as log:
        first = [r.id for r in _fill(log, 5)]
    with AuditLog(path) as log:
        second = [r.id for r in _fill(log, 5)]
    ids = first + second
    assert all(a < b for a, b in itertools.pairwise(ids))


def test_ids_never_reused_after_delete(tmp_path: Path) -> None:
    # AUTOINCREMENT: even if someone deletes the newest rows by hand, ids keep rising.
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path) as log:
        last = _fill(log, 3)[-1].id
    with sqlite3.connect(path) as raw:
        raw.execute("DELETE FROM audit WHERE id = ?", (last,))
    with AuditLog(path) as log:
        assert log.append("reset", client="c").id > last


def test_paging_covers_everything_exactly_once(log: AuditLog) -> None:
    ids = [r.id for r in _fill(log, 23)]
    seen: list[int] = []
    before = None
    while page := log.page(limit=5, before_id=before):
        assert len(page) <= 5
        seen.extend(r.id for r in page)
        before = page[-1].id
    assert seen == sorted(ids, reverse=True)
    assert log.count() == 23


def test_paging_is_stable_while_appending(log: AuditLog) -> None:
    ids = [r.id for r in _fill(log, 10)]
    first = log.page(limit=4)
    _fill(log, 3)  # newer records do not shift the cursor
    rest = log.page(limit=500, before_id=first[-1].id)
    assert [r.id for r in first + rest] == sorted(ids, reverse=True)


def test_filters(log: AuditLog) -> None:
    records = _fill(log, 3 * len(KINDS))  # every kind three times, whatever KINDS holds
    stops = [r for r in records if r.kind == "stop"]
    assert [r.id for r in log.page(kind="stop")] == [r.id for r in reversed(stops)]
    assert log.count(kind="stop") == len(stops) == 3
    left = [r for r in records if r.arm == "left"]
    assert [r.id for r in log.page(arm="left", limit=500)] == [r.id for r in reversed(left)]
    assert log.count(arm="left") == len(KINDS)
    both = [r for r in records if r.arm == "left" and r.kind == "plan"]
    assert [r.id for r in log.page(kind="plan", arm="left")] == [r.id for r in reversed(both)]
    assert log.page(kind="plan", arm="nobody") == []
    # Filters combine with the cursor.
    page1 = log.page(arm="left", limit=4)
    page2 = log.page(arm="left", limit=500, before_id=page1[-1].id)
    assert [r.id for r in page1 + page2] == [r.id for r in reversed(left)]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kind": "launch"}, "unknown audit kind 'launch'; expected one of: plan, approve,"),
        ({"kind": "PLAN"}, "unknown audit kind 'PLAN'"),
        ({"client": ""}, "client must be a non-empty string, got ''"),
        ({"client": None}, "client must be a non-empty string, got None"),
        ({"arm": 3}, "arm must be None or a non-empty string, got 3"),
        ({"plan_hash": ""}, "plan_hash must be None or a non-empty string"),
        ({"detail": {"v": float("nan")}}, "detail['v'] is nan; NaN and infinities"),
        ({"detail": {"q": [0.0, float("inf")]}}, "detail['q'][1] is inf; NaN and infinities"),
        ({"detail": {"a": {"b": -float("inf")}}}, "detail['a']['b'] is -inf"),
        ({"detail": {1: "x"}}, "detail has a non-string key 1"),
        ({"detail": {"s": {1, 2}}}, "detail['s'] is a set; allowed are dict, list"),
        ({"detail": ["not", "a", "dict"]}, "detail must be a dict or None, got list"),
    ],
)
def test_bad_append_raises_and_writes_nothing(log: AuditLog, kwargs: dict, message: str) -> None:
    log.append("plan", client="c")
    args = {"kind": "plan", "client": "c", **kwargs}
    kind = args.pop("kind")
    with pytest.raises(InvalidAuditInput) as info:
        log.append(kind, **args)
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(message)
    assert log.count() == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"limit": 0}, "limit must be an integer in 1..500, got 0"),
        ({"limit": 501}, "limit must be an integer in 1..500, got 501"),
        ({"limit": True}, "limit must be an integer in 1..500, got True"),
        ({"limit": 2.0}, "limit must be an integer in 1..500, got 2.0"),
        ({"before_id": 0}, "before_id must be None or an integer >= 1, got 0"),
        ({"before_id": "9"}, "before_id must be None or an integer >= 1, got '9'"),
        ({"kind": "nope"}, "unknown audit kind 'nope'"),
    ],
)
def test_bad_page_raises(log: AuditLog, kwargs: dict, message: str) -> None:
    with pytest.raises(InvalidAuditInput) as info:
        log.page(**kwargs)
    assert str(info.value).startswith(message)


def test_limit_bounds_are_inclusive(log: AuditLog) -> None:
    _fill(log, 3)
    assert len(log.page(limit=1)) == 1
    assert len(log.page(limit=500)) == 3


def test_concurrent_appends_lose_nothing(log: AuditLog) -> None:
    n_threads, per_thread = 8, 40
    barrier = threading.Barrier(n_threads)
    results: list[list[AuditRecord]] = [[] for _ in range(n_threads)]
    errors: list[BaseException] = []

    def worker(t: int) -> None:
        try:
            barrier.wait()
            for i in range(per_thread):
                results[t].append(log.append("plan", client=f"t{t}", detail={"t": t, "i": i}))
        except BaseException as err:  # reported below, not swallowed
            errors.append(err)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(n_threads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    returned = [r for rs in results for r in rs]
    assert len({r.id for r in returned}) == n_threads * per_thread
    assert log.count() == n_threads * per_thread
    stored = log.page(limit=500)
    assert sorted(stored, key=lambda r: r.id) == sorted(returned, key=lambda r: r.id)
    assert {(r.detail["t"], r.detail["i"]) for r in stored} == {
        (t, i) for t in range(n_threads) for i in range(per_thread)
    }
    for rs in results:  # within one thread, later appends get larger ids
        assert [r.id for r in rs] == sorted(r.id for r in rs)


def test_file_is_wal(tmp_path: Path) -> None:
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path):
        pass
    with sqlite3.connect(path) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_failed_write_raises_and_stores_nothing(tmp_path: Path) -> None:
    # A trigger stands in for any SQLite failure at commit time (disk full, I/O error).
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path) as log:
        log.append("plan", client="c")
        with sqlite3.connect(path) as raw:
            raw.execute(
                "CREATE TRIGGER no_stop BEFORE INSERT ON audit WHEN NEW.kind = 'stop' "
                "BEGIN SELECT RAISE(ABORT, 'disk says no'); END"
            )
        with pytest.raises(AuditWriteError, match="could not store the 'stop' audit record"):
            log.append("stop", client="c")
        assert log.count() == 1
        assert log.append("reset", client="c").kind == "reset"  # the log still works


def test_closed_log_raises(tmp_path: Path) -> None:
    log = AuditLog(tmp_path / "audit.sqlite3")
    log.close()
    log.close()  # idempotent
    with pytest.raises(AuditWriteError, match="is closed"):
        log.append("plan", client="c")
    with pytest.raises(AuditWriteError, match="is closed"):
        log.page()


def test_foreign_schema_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "audit.sqlite3"
    with sqlite3.connect(path) as raw:
        raw.execute("PRAGMA user_version = 7")
    with pytest.raises(AuditError, match="schema version 7 is not supported"):
        AuditLog(path)


_CHILD = """
import sys
from app.audit import AuditLog
with AuditLog(sys.argv[1]) as log:
    for i in range(1_000_000):
        rec = log.append("execute_start", client="child", arm="left", detail={"i": i})
        sys.stdout.write(f"{rec.id}\\n")
        sys.stdout.flush()
"""


def test_every_acknowledged_record_survives_sigkill(tmp_path: Path) -> None:
    path = tmp_path / "audit.sqlite3"
    env = {**os.environ, "PYTHONPATH": str(_REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        printed: list[int] = []
        assert proc.stdout is not None
        while len(printed) < 200:
            line = proc.stdout.readline()
            assert line, f"child exited early: {proc.stderr.read() if proc.stderr else ''}"
            printed.append(int(line))
        os.kill(proc.pid, signal.SIGKILL)
        # Ids the child printed after we stopped reading are acknowledged too; a last line
        # cut short by the kill is not.
        tail, _ = proc.communicate(timeout=10)
        printed.extend(int(x) for x in tail.split("\n")[:-1] if x)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with AuditLog(path) as log:
        stored: set[int] = set()
        before = None
        while page := log.page(limit=500, before_id=before):
            stored.update(r.id for r in page)
            before = page[-1].id
        assert set(printed) <= stored
        assert log.count() >= len(printed)


def test_append_behind_another_process_write_polls_finely(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # The front door and the service write one file. A stop's record behind the other's
    # write must take the lock soon after its release: polled every 0.2 ms, not SQLite's
    # busy handler (sleeps of 1, 2, 5, 10 ms ... between tries).
    import app.audit as audit_mod

    sleeps: list[float] = []
    real_sleep = audit_mod.time.sleep
    monkeypatch.setattr(audit_mod.time, "sleep", lambda s: (sleeps.append(s), real_sleep(s)))
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path) as log:
        other = sqlite3.connect(path, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another connection is writing
        done = threading.Event()
        worker = threading.Thread(target=lambda: (log.append("estop", client="fd"),
                                                  done.set()))
        worker.start()
        assert not done.wait(0.1)  # it waits while the other holds the lock
        other.execute("COMMIT")
        other.close()
        worker.join(5.0)
        assert done.is_set()
        assert [r.kind for r in log.page()] == ["estop"]
    assert sleeps and max(sleeps) <= 1e-3


def test_append_gives_up_after_the_write_wait(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import app.audit as audit_mod

    monkeypatch.setattr(audit_mod, "WRITE_WAIT_S", 0.2)
    path = tmp_path / "audit.sqlite3"
    with AuditLog(path) as log:
        other = sqlite3.connect(path, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")
        try:
            with pytest.raises(AuditWriteError, match=r"could not store the 'stop'.*locked"):
                log.append("stop", client="fd")
        finally:
            other.execute("ROLLBACK")
            other.close()
        assert log.count() == 0
        assert log.append("stop", client="fd").kind == "stop"  # and works once free


def test_a_log_without_checkpoints_leaves_them_to_the_other(tmp_path: Path) -> None:
    # The front door's log (checkpoints=False) never checkpoints, so a stop's record never
    # pays for one; the service's log (default) does, and the WAL stays bounded.
    big = {"pad": "x" * 3000}

    def wal_pages_after(checkpoints: bool, sub: str) -> int:
        path = tmp_path / sub / "audit.sqlite3"
        with AuditLog(path, checkpoints=checkpoints) as log:
            for _ in range(1500):  # ~ 1500 pages, past the auto-checkpoint's 1000
                log.append("stop", client="fd", detail=big)
            with sqlite3.connect(path) as raw:
                return int(raw.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()[1])

    assert wal_pages_after(False, "front") > 1400
    assert wal_pages_after(True, "service") < 1000


def test_the_log_opens_while_another_connection_appends(tmp_path: Path) -> None:
    """Opening the log takes the write lock up front. Before, its schema script began
    deferred, read, then upgraded to a write; SQLite refuses that upgrade at once when
    another connection committed in between, so opening the log while another process
    appended to it (a restarted front door, a reader of the log) failed 98 times in 100."""
    path = tmp_path / "audit.sqlite3"
    other = AuditLog(path)
    stop = threading.Event()
    appended = []

    def append_often() -> None:
        while not stop.is_set():
            appended.append(other.append("plan", client="other").id)
            time.sleep(0.001)

    writer = threading.Thread(target=append_often)
    writer.start()
    try:
        for _ in range(40):
            AuditLog(path).close()
    finally:
        stop.set()
        writer.join(10)
        other.close()
    assert len(appended) >= 10  # the opens did overlap appends
