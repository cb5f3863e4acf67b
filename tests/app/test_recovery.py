"""Tests for app/service/recovery.py: what the audit log says about the previous run's end."""

from __future__ import annotations

import json
import sqlite3
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.audit import AuditLog, AuditRecord
from app.motion.state_machine import Event, MotionStateMachine, State
from app.service.recovery import (
    RECOVERY_KEY,
    SERVICE_LOST,
    RecoveryFinding,
    assess,
    record_acknowledge,
    record_service_start,
    record_service_stop,
)

PLAN_HASH = "ab" * 32


@pytest.fixture
def log(tmp_path: Path) -> Iterator[AuditLog]:
    with AuditLog(tmp_path / "audit.sqlite3") as audit:
        yield audit


# -- writing what the service and the control process write -------------------------------
def start(log: AuditLog) -> tuple[AuditRecord, RecoveryFinding | None]:
    """A run's start as the service does it: assess first, then the marker."""
    finding = assess(log)
    return record_service_start(log, finding), finding


def motion(log: AuditLog, plan_id: str, outcome: str | None = "done", arm: str = "middle",
           duration_s: float = 4.25) -> AuditRecord:
    """plan, approve, execute_start and (unless ``outcome`` is None) execute_end."""
    log.append("plan", client="op", arm=arm, plan_id=plan_id, plan_hash=PLAN_HASH,
               detail={"duration_s": duration_s})
    log.append("approve", client="op", arm=arm, plan_id=plan_id, plan_hash=PLAN_HASH)
    rec = log.append("execute_start", client="op", arm=arm, plan_id=plan_id,
                     plan_hash=PLAN_HASH, detail={"duration_s": duration_s})
    if outcome is not None:
        log.append("execute_end", client="system", arm=arm, plan_id=plan_id,
                   plan_hash=PLAN_HASH, detail={"outcome": outcome, "reason": ""})
    return rec


def control_process_lost(log: AuditLog, plan_id: str | None, arm: str = "middle") -> AuditRecord:
    """What the control process writes after the service died (ending a running motion)."""
    if plan_id is not None:
        log.append("execute_end", client="control", arm=arm, plan_id=plan_id,
                   plan_hash=PLAN_HASH, detail={"outcome": "stopped", "reason": "service lost"})
    return log.append("stop", client="control", arm=arm if plan_id else None, plan_id=plan_id,
                      detail={"cause": SERVICE_LOST})


# -- the cases ----------------------------------------------------------------------------
def test_fresh_data_dir(tmp_path: Path) -> None:
    with AuditLog(tmp_path / "audit.sqlite3") as log:
        assert assess(log) is None
        rec, finding = start(log)
        assert finding is None and rec.detail == {RECOVERY_KEY: None}


def test_clean_runs(log: AuditLog) -> None:
    for run in range(3):
        assert start(log)[1] is None
        motion(log, f"p{run}a")
        log.append("stop", client="op", detail={"during_execution": False, "state": "DONE"})
        motion(log, f"p{run}b", outcome="stopped")
        record_service_stop(log)
        assert assess(log) is None


def test_unclean_without_motion(log: AuditLog) -> None:
    first, _ = start(log)
    last = log.append("zone", client="op", detail={"action": "add", "id": "z", "zone": {}})
    finding = assess(log)
    assert finding is not None
    assert finding.unclean_run_started_at == first.timestamp
    assert finding.last_record_at == last.timestamp
    assert finding.motion is None and not finding.unended_motion
    assert finding.service_lost_at is None
    assert finding.evidence_ids == (first.id,)
    assert finding.reason == (
        f"the previous run ended uncleanly at {last.timestamp} (started {first.timestamp}, no "
        "service stop recorded); no motion is on record: check the robot before planning")


def test_unclean_with_an_unended_motion(log: AuditLog) -> None:
    first, _ = start(log)
    motion(log, "p-earlier")
    rec = motion(log, "p-last", outcome=None, arm="middle", duration_s=3.5)
    finding = assess(log)
    assert finding is not None and finding.unended_motion
    m = finding.motion
    assert m is not None and not m.ended
    assert (m.plan_id, m.arm, m.plan_hash, m.started_at, m.duration_s, m.start_id) == (
        "p-last", "middle", PLAN_HASH, rec.timestamp, 3.5, rec.id)
    assert finding.evidence_ids == (first.id, rec.id)
    assert finding.reason == (
        f"the previous run ended uncleanly at {rec.timestamp} (started {first.timestamp}, no "
        f"service stop recorded); the last motion (plan p-last, middle arm, started "
        f"{rec.timestamp}, planned 3.5 s) has no recorded end: check the robot before planning")
    # The finding's detail is what goes into audit records: it must be storable as JSON.
    assert json.loads(json.dumps(finding.detail()))["plan_id"] == "p-last"


def test_the_previous_run_s_stop_does_not_cover_the_next_run(log: AuditLog) -> None:
    start(log)
    record_service_stop(log)
    second, _ = start(log)  # ... and this run dies idle
    finding = assess(log)
    assert finding is not None and finding.evidence_ids == (second.id,)


def test_an_end_for_another_plan_does_not_end_the_last_motion(log: AuditLog) -> None:
    start(log)
    rec = motion(log, "p2", outcome=None)
    log.append("execute_end", client="control", arm="middle", plan_id="p1",
               detail={"outcome": "stopped", "reason": "late"})
    finding = assess(log)
    assert finding is not None and finding.unended_motion
    assert finding.motion is not None and finding.motion.start_id == rec.id
    assert not finding.motion.ended


def test_the_end_of_an_older_execution_of_the_same_plan_does_not_count(log: AuditLog) -> None:
    start(log)
    motion(log, "same")
    rec = motion(log, "same", outcome=None)
    finding = assess(log)
    assert finding is not None and finding.unended_motion
    assert finding.motion is not None and finding.motion.start_id == rec.id


def test_service_lost_by_the_control_process(log: AuditLog) -> None:
    start(log)
    rec = motion(log, "p1", outcome=None, arm="left")
    lost = control_process_lost(log, "p1", arm="left")
    finding = assess(log)
    assert finding is not None
    assert finding.service_lost_at == lost.timestamp
    assert not finding.unended_motion  # the control process ended it...
    m = finding.motion
    assert m is not None and m.ended and m.start_id == rec.id
    assert (m.outcome, m.end_reason, m.end_client) == ("stopped", "service lost", "control")
    assert lost.id in finding.evidence_ids  # ...but the service still died
    assert finding.reason.startswith(
        f"the previous run ended uncleanly: the control process lost the service at "
        f"{lost.timestamp}; the last motion (plan p1, left arm, started {rec.timestamp}, "
        f"planned 4.2 s) ended stopped at ")
    assert finding.reason.endswith(", service lost: check the robot before planning")


def test_service_lost_even_after_a_service_stop_counts(log: AuditLog) -> None:
    # A stop record from the control process is evidence on its own, whatever else the run
    # recorded (here an idle service that was lost and a stop written after all).
    start(log)
    lost = control_process_lost(log, None)
    record_service_stop(log)
    finding = assess(log)
    assert finding is not None and finding.evidence_ids == (lost.id,)
    assert finding.unclean_run_started_at is None and finding.motion is None


def test_an_ordinary_stop_is_no_evidence(log: AuditLog) -> None:
    start(log)
    log.append("stop", client="system", detail={"cause": "lease", "reason": "lease expired"})
    log.append("stop", client="op", detail={"during_execution": False})
    record_service_stop(log)
    assert assess(log) is None


def test_unended_motion_although_the_run_stopped(log: AuditLog) -> None:
    start(log)
    rec = motion(log, "p1", outcome=None)
    last = record_service_stop(log)
    finding = assess(log)
    assert finding is not None and finding.unended_motion
    assert finding.unclean_run_started_at is None
    assert finding.evidence_ids == (rec.id,)
    assert finding.reason.startswith(
        f"the audit log shows a motion that never ended (last record {last.timestamp}); "
        "the last motion (plan p1,")


def test_acknowledge_settles_the_evidence(log: AuditLog) -> None:
    start(log)
    motion(log, "p1", outcome=None)  # the service dies here
    _, finding = start(log)
    assert finding is not None
    record_acknowledge(log, finding, client="op")
    motion(log, "p2")
    record_service_stop(log)
    assert assess(log) is None


def test_an_unacknowledged_recovery_survives_a_clean_stop(log: AuditLog) -> None:
    first, _ = start(log)
    rec = motion(log, "p1", outcome=None)
    second, finding = start(log)
    assert finding is not None and second.detail[RECOVERY_KEY] == finding.reason
    record_service_stop(log)  # stopped cleanly, but nobody acknowledged
    again = assess(log)
    assert again is not None and again.unended_motion
    assert again.motion is not None and again.motion.start_id == rec.id
    assert again.unclean_run_started_at == first.timestamp
    assert again.reason.startswith(
        f"the run started {second.timestamp} stopped without acknowledging the recovery, and "
        "an earlier run ended uncleanly")
    # ... through any number of such runs, until acknowledged.
    for _ in range(3):
        _, f = start(log)
        assert f is not None and f.evidence_ids == again.evidence_ids
        record_service_stop(log)
    _, f = start(log)
    assert f is not None
    record_acknowledge(log, f, client="op")
    record_service_stop(log)
    assert assess(log) is None


def test_death_after_the_acknowledgement(log: AuditLog) -> None:
    start(log)
    old = motion(log, "p1", outcome=None)
    second, f = start(log)
    assert f is not None
    record_acknowledge(log, f, client="op")  # ... and then the service dies again, idle
    finding = assess(log)
    assert finding is not None and finding.unclean_run_started_at == second.timestamp
    assert not finding.unended_motion  # the old unended motion was acknowledged
    assert finding.motion is not None and finding.motion.start_id == old.id
    assert old.id not in finding.evidence_ids
    assert finding.reason.endswith(
        f"the last motion (plan p1, middle arm, started {old.timestamp}, planned 4.2 s) has no "
        "recorded end, which was acknowledged before: check the robot before planning")


def test_a_start_without_the_marker_is_not_a_clean_start(log: AuditLog) -> None:
    first = log.append("service_start", client="system")  # no RECOVERY_KEY
    log.append("service_start", client="system")
    record_service_stop(log)
    finding = assess(log)  # the first run has no stop, and the second start vouches for nothing
    assert finding is not None and finding.unclean_run_started_at == first.timestamp


def test_the_clean_start_marker_is_trusted(log: AuditLog) -> None:
    # Everything before a start that assess() found clean was judged then, and is not re-read.
    log.append("service_start", client="system", detail={RECOVERY_KEY: None})
    motion(log, "p-old", outcome=None)
    log.append("service_start", client="system", detail={RECOVERY_KEY: None})
    record_service_stop(log)
    f = assess(log)
    assert f is None


def test_a_legacy_log_without_run_records(log: AuditLog) -> None:
    motion(log, "p1")
    assert assess(log) is None
    motion(log, "p2", outcome=None)
    finding = assess(log)
    assert finding is not None and finding.unended_motion and finding.motion is not None
    assert finding.motion.plan_id == "p2"


def test_the_state_machine_starts_in_recovery_with_the_reason(log: AuditLog) -> None:
    start(log)
    motion(log, "p1", outcome=None)
    finding = assess(log)
    assert finding is not None
    sm = MotionStateMachine(State.RECOVERY, finding.reason)
    assert sm.snapshot().reason == finding.reason and "plan p1" in sm.snapshot().reason
    assert not sm.can(Event.PLAN) and sm.can(Event.ACKNOWLEDGE)


# -- a huge log ---------------------------------------------------------------------------
class CountingAudit:
    """An AuditLog that counts what assess() reads."""

    def __init__(self, log: AuditLog) -> None:
        self.log, self.records, self.calls = log, 0, 0

    def page(self, *args: Any, **kwargs: Any) -> list[AuditRecord]:
        page = self.log.page(*args, **kwargs)
        self.calls += 1
        self.records += len(page)
        return page

    def count(self, *args: Any, **kwargs: Any) -> int:
        self.calls += 1
        return self.log.count(*args, **kwargs)


def _bulk(path: Path, runs: int, motions_per_run: int) -> int:
    """Clean runs written straight into the SQLite file (one transaction: appending them one
    fsync at a time would take minutes); returns the number of records."""
    with AuditLog(path):
        pass  # the schema
    rows: list[tuple[Any, ...]] = []
    ts = "2026-01-01T00:00:00.000+00:00"
    start = json.dumps({RECOVERY_KEY: None})
    for run in range(runs):
        rows.append((ts, "service_start", "system", None, None, None, start))
        for k in range(motions_per_run):
            pid = f"r{run}m{k}"
            arm = ("left", "middle", "right")[k % 3]
            rows += [
                (ts, "plan", "op", arm, pid, PLAN_HASH, '{"duration_s":2.0}'),
                (ts, "approve", "op", arm, pid, PLAN_HASH, "{}"),
                (ts, "execute_start", "op", arm, pid, PLAN_HASH, '{"duration_s":2.0}'),
                (ts, "execute_end", "system", arm, pid, PLAN_HASH,
                 '{"outcome":"done","reason":""}'),
                (ts, "stop", "op", None, None, None, '{"during_execution":false}'),
                (ts, "refused", "op", arm, pid, None, '{"command":"plan"}'),
            ]
        rows.append((ts, "service_stop", "system", None, None, None, "{}"))
    with sqlite3.connect(path) as raw:
        raw.executemany("INSERT INTO audit (ts, kind, client, arm, plan_id, plan_hash, detail) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
    return len(rows)


@pytest.mark.parametrize("ending", ["clean", "unended_motion", "service_lost"])
def test_a_huge_log_is_not_read_in_full(tmp_path: Path, ending: str) -> None:
    path = tmp_path / "audit.sqlite3"
    n = _bulk(path, runs=400, motions_per_run=80)
    assert n > 190_000
    with AuditLog(path) as log:
        start(log)
        motion(log, "last", outcome=None if ending != "clean" else "done")
        if ending == "service_lost":
            control_process_lost(log, "last")
        if ending == "clean":
            record_service_stop(log)
        counting = CountingAudit(log)
        t0 = time.perf_counter()
        finding = assess(counting)  # type: ignore[arg-type]
        elapsed = time.perf_counter() - t0
    assert counting.records < 50 and counting.calls < 20, (counting.records, counting.calls)
    assert elapsed < 1.0
    if ending == "clean":
        assert finding is None
    else:
        assert finding is not None and finding.motion is not None
        assert finding.motion.plan_id == "last"
        assert finding.unended_motion == (ending == "unended_motion")
        assert (finding.service_lost_at is not None) == (ending == "service_lost")


def test_a_huge_unacknowledged_stretch_is_read_by_kind_only(tmp_path: Path) -> None:
    # 400 clean runs, but none with the clean-start marker (e.g. written by a service that did
    # not use record_service_start): assess() then judges every run, one probe each, and
    # still never reads the plan/approve/refused records.
    path = tmp_path / "audit.sqlite3"
    _bulk(path, runs=400, motions_per_run=80)
    with sqlite3.connect(path) as raw:
        raw.execute("UPDATE audit SET detail = '{}' WHERE kind = 'service_start'")
    with AuditLog(path) as log:
        counting = CountingAudit(log)
        assert assess(counting) is None  # type: ignore[arg-type]
    assert counting.calls < 1000 and counting.records < 400 * 3 + 50_000


# -- random histories against a forward replay of the whole log ---------------------------
@dataclass(frozen=True)
class Run:
    """One simulated run of the service."""

    acknowledge: bool
    outcomes: tuple[str, ...]
    ending: str


RUNS = st.builds(
    Run,
    acknowledge=st.booleans(),
    outcomes=st.lists(st.sampled_from(["done", "stopped", "fault"]), max_size=2).map(tuple),
    ending=st.sampled_from(["clean", "clean", "die_idle", "die_moving", "die_moving_lost",
                            "die_idle_lost"]),
)


def _simulate(log: AuditLog, runs: list[Run]) -> None:
    """The service's start-up and shutdown as documented, gated by the real state machine."""
    n = 0
    for run in runs:
        _, finding = start(log)
        sm = (MotionStateMachine(State.RECOVERY, finding.reason) if finding
              else MotionStateMachine())
        if finding is not None and run.acknowledge:
            record_acknowledge(log, finding, client="op")
            sm.transition(Event.ACKNOWLEDGE)
        moving = sm.can(Event.PLAN)  # in RECOVERY nothing is planned, so nothing moves
        assert moving == (sm.state is not State.RECOVERY)
        ending = run.ending
        if moving:
            for outcome in run.outcomes:
                n += 1
                motion(log, f"p{n}", outcome=outcome)
        elif ending.startswith("die_moving"):
            ending = ending.replace("die_moving", "die_idle")
        if ending == "clean":
            record_service_stop(log)
        elif ending == "die_idle_lost":
            control_process_lost(log, None)
        elif ending.startswith("die_moving"):
            n += 1
            motion(log, f"p{n}", outcome=None)
            if ending == "die_moving_lost":
                control_process_lost(log, f"p{n}")


def _oracle(log: AuditLog) -> tuple[bool, str | None, bool]:
    """(recovery expected, last plan, its motion unended), replaying every record forwards."""
    records: list[AuditRecord] = []
    before = None
    while page := log.page(limit=500, before_id=before):
        records.extend(page)
        before = page[-1].id
    pending = run_open = unended = False
    last_plan = None
    for r in reversed(records):
        if r.kind == "service_start":
            pending |= run_open
            run_open = True
        elif r.kind == "service_stop":
            run_open = False
        elif r.kind == "acknowledge":
            pending = unended = False
        elif r.kind == "execute_start":
            unended, last_plan = True, r.plan_id
        elif r.kind == "execute_end" and r.plan_id == last_plan:
            unended = False
        elif r.kind == "stop" and r.detail.get("cause") == SERVICE_LOST:
            pending = True
    return pending or run_open or unended, last_plan, unended


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(runs=st.lists(RUNS, min_size=1, max_size=6))
def test_random_histories_agree_with_a_full_replay(runs: list[Run]) -> None:
    with tempfile.TemporaryDirectory() as tmp, AuditLog(Path(tmp) / "audit.sqlite3") as log:
        _simulate(log, runs)
        finding = assess(log)
        expected, last_plan, unended = _oracle(log)
        assert (finding is not None) == expected, (runs, finding)
        if finding is not None:
            assert finding.unended_motion == unended
            assert (finding.motion.plan_id if finding.motion else None) == last_plan
            if last_plan is not None:
                assert f"plan {last_plan}," in finding.reason
            assert "None" not in finding.reason and "?" not in finding.reason, finding.reason
            assert finding.reason.endswith(": check the robot before planning")
