"""The front door's stop journal (app.gateway.stop_journal) and its copy into the audit log."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.audit import AuditLog
from app.core.config import Settings
from app.gateway.stop_journal import (
    SLOT_BYTES,
    JournalEntry,
    StopJournal,
    StopJournalError,
    journal_path,
    read_entries,
)
from app.main import _restore


def test_records_survive_a_reopen_and_the_sequence_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "j.bin"
    j = StopJournal(path, slots=8)
    assert path.stat().st_size == 8 * SLOT_BYTES  # preallocated: writes never grow it
    a = j.write("estop", "alice", {"via": "front_door", "during_execution": True})
    b = j.write("stop", "bob", {})
    j.close()
    assert path.stat().st_size == 8 * SLOT_BYTES
    assert [(e.seq, e.kind, e.client, e.rid) for e in read_entries(path)] == [
        (a.seq, "estop", "alice", a.rid), (b.seq, "stop", "bob", b.rid)]
    assert read_entries(path)[0].detail == {"via": "front_door", "during_execution": True}
    j2 = StopJournal(path, slots=8)
    assert [e.rid for e in j2.entries()] == [a.rid, b.rid]
    c = j2.write("estop", "carol", {})
    assert c.seq == b.seq + 1 and len({a.rid, b.rid, c.rid}) == 3
    j2.close()


def test_a_torn_slot_holds_no_record(tmp_path: Path) -> None:
    """A crash mid-write leaves a slot whose checksum fails: it is not read as a record
    (that stop was never acknowledged), and the other records are intact."""
    path = tmp_path / "j.bin"
    j = StopJournal(path, slots=8)
    a = j.write("estop", "alice", {})
    b = j.write("estop", "bob", {"n": 1})
    j.close()
    data = bytearray(path.read_bytes())
    data[(b.seq % 8) * SLOT_BYTES + 40] ^= 0xFF  # a byte of b's payload
    path.write_bytes(bytes(data))
    assert [e.rid for e in read_entries(path)] == [a.rid]


def test_a_slot_is_reused_only_once_its_record_is_in_the_log(tmp_path: Path) -> None:
    """Writing past the end reuses the oldest slot: a record the log does not have yet is
    copied first; one the log has (asked, or marked) is not copied again."""
    copies: list[str] = []
    in_log: set[str] = set()
    j = StopJournal(tmp_path / "j.bin", slots=4, copied=lambda e: e.rid in in_log,
                    copy=lambda e: copies.append(e.rid))
    first = [j.write("stop", f"c{i}", {}) for i in range(4)]  # seqs 1-4: slots 1, 2, 3, 0
    assert copies == []
    j.write("stop", "c4", {})  # seq 5 into first[0]'s slot: not in the log, so copied first
    assert copies == [first[0].rid]
    in_log.add(first[1].rid)  # the log has it (the journal asks)
    j.mark_copied(first[2])  # the copier reported it
    j.write("stop", "c5", {})
    j.write("stop", "c6", {})
    assert copies == [first[0].rid]
    j.write("stop", "c7", {})  # into first[3]'s slot
    assert copies == [first[0].rid, first[3].rid]
    assert [e.client for e in j.entries()] == ["c4", "c5", "c6", "c7"]
    j.close()


def test_a_record_that_does_not_fit_a_slot_is_refused(tmp_path: Path) -> None:
    j = StopJournal(tmp_path / "j.bin", slots=4)
    with pytest.raises(StopJournalError, match="does not fit"):
        j.write("estop", "x", {"pad": "y" * SLOT_BYTES})
    assert j.entries() == []
    j.close()


def test_the_audit_log_takes_each_journaled_record_once(tmp_path: Path) -> None:
    j = StopJournal(tmp_path / "j.bin", slots=4)
    a = j.write("estop", "alice", {"via": "front_door"})
    b = j.write("stop", "bob", {})
    with AuditLog(tmp_path / "audit.sqlite3") as audit:
        audit.append("plan", client="x")
        first = audit.copy_journaled([a, b])
        again = audit.copy_journaled([b, a])
        assert [r.id for r in again] == [first[1].id, first[0].id]
        assert audit.count() == 3
        rec = audit.page(limit=1, kind="estop")[0]
        assert rec.timestamp == a.ts and rec.client == "alice"
        assert rec.detail == {"via": "front_door", "journal": {"rid": a.rid, "seq": a.seq}}
        assert audit.has_journaled(b.rid) and not audit.has_journaled("0" * 32)
        with pytest.raises(Exception, match="unknown audit kind"):
            audit.copy_journaled([JournalEntry(9, "f" * 32, "nonsense", "x", a.ts)])
        assert audit.count() == 3
    j.close()


def test_the_service_start_copies_what_a_dead_front_door_left_in_its_journal(
        tmp_path: Path) -> None:
    """A front door killed between a stop's answer and its copy: the stop is in the audit
    log before the service assesses the previous run."""
    j = StopJournal(journal_path(tmp_path))
    left = j.write("estop", "alice", {"via": "front_door", "during_execution": True})
    j.close()
    with AuditLog(tmp_path / "audit.sqlite3") as audit:
        assert audit.count(kind="estop") == 0
        _restore(audit, Settings(data_dir=tmp_path))
        estops = audit.page(kind="estop")
        assert [r.detail["journal"]["rid"] for r in estops] == [left.rid]
        _restore(audit, Settings(data_dir=tmp_path))  # and only once
        assert audit.count(kind="estop") == 1
