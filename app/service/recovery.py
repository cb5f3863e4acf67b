"""An honest restart: what the audit log says about how the previous run of the service ended.

:func:`assess` reads the audit log at start-up and returns a :class:`RecoveryFinding` when the
log shows an unclean end, or None when the service may start IDLE. The evidence it looks for:

- a run that ended uncleanly: a ``service_start`` with no ``service_stop`` before the next
  ``service_start`` (or the end of the log), i.e. the service or its process died;
- a ``stop`` record whose detail has ``"cause": "service_lost"``: the control process wrote it
  after the service died (together with an ``execute_end`` with outcome ``"stopped"`` and
  reason ``"service lost"`` when a motion was running: that motion did end, but the service
  still died);
- a motion that never ended: the newest ``execute_start`` has no ``execute_end`` for the same
  plan after it.

Evidence is settled by the operator's ``acknowledge`` record (the service writes it when it
leaves RECOVERY), so only evidence after the newest acknowledgement counts. A run that was
started in RECOVERY and stopped again without an acknowledgement settles nothing: the next
start finds the same evidence again.

The start-up sequence the service follows::

    finding = assess(audit)                        # before anything of this run is logged
    record_service_start(audit, finding)           # the marker the next assess() relies on
    sm = MotionStateMachine(State.RECOVERY, finding.reason) if finding else MotionStateMachine()
    ...
    record_acknowledge(audit, finding, client)     # when the operator acknowledges; then
    sm.transition(Event.ACKNOWLEDGE, ...)          # RECOVERY -> IDLE
    ...
    record_service_stop(audit)                     # last thing of a clean shutdown

Cost: :func:`assess` pages backwards from the newest record with kind filters (the log's
``(kind, id)`` index) and stops at the newest acknowledgement or the newest run that started
clean (a ``service_start`` whose detail has ``"recovery": null``, as
:func:`record_service_start` writes it). It reads a few records per run since then and the
``stop`` records of those runs, never the whole log of a long-lived data directory.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

from app.audit import MAX_PAGE, AuditLog, AuditRecord

SERVICE_LOST = "service_lost"
"""``detail["cause"]`` of the ``stop`` record the control process writes after the service
died."""

RECOVERY_KEY = "recovery"
"""Key of a ``service_start`` record's detail: None for a clean start, else the reason the run
started in RECOVERY. A start without the key is not taken as a clean start."""

_FIRST_PAGE = 4


@dataclass(frozen=True)
class LastMotion:
    """The newest motion in the audit log, with its end if one is recorded.

    Attributes:
        plan_id: The executed plan.
        arm: The moving arm.
        plan_hash: The plan's hash.
        started_at: Timestamp of its ``execute_start`` record.
        duration_s: The planned duration [s] from that record, or None if it has none.
        start_id: Id of the ``execute_start`` record.
        ended_at: Timestamp of its ``execute_end`` record, or None if there is none.
        outcome: The end's outcome (``"done"``, ``"stopped"``, ``"fault"``, ...), or None.
        end_reason: The end's reason, or None.
        end_client: Who wrote the end (``"system"``, or the control process), or None.
    """

    plan_id: str | None
    arm: str | None
    plan_hash: str | None
    started_at: str
    duration_s: float | None
    start_id: int
    ended_at: str | None = None
    outcome: str | None = None
    end_reason: str | None = None
    end_client: str | None = None

    @property
    def ended(self) -> bool:
        """True when an ``execute_end`` for the motion is recorded."""
        return self.ended_at is not None

    def describe(self) -> str:
        """E.g. ``plan 3f2a..., middle arm, started 2026-...Z, planned 4.2 s``."""
        parts = [f"plan {self.plan_id or '?'}", f"{self.arm or 'unknown'} arm",
                 f"started {self.started_at}"]
        if self.duration_s is not None:
            parts.append(f"planned {self.duration_s:.1f} s")
        return ", ".join(parts)


@dataclass(frozen=True)
class RecoveryFinding:
    """Why the service must start in RECOVERY.

    Attributes:
        reason: For the operator: what happened and what to check (one sentence).
        unclean_run_started_at: Timestamp of the ``service_start`` of the newest run that has
            no ``service_stop``, or None when every run since the last acknowledgement
            stopped cleanly.
        last_record_at: Timestamp of that run's newest record (its last sign of life, or the
            control process's report), or None.
        service_lost_at: Timestamp of the newest ``service_lost`` stop by the control process,
            or None.
        motion: The newest motion in the log (ended or not), or None if there never was one.
        unended_motion: True when ``motion`` has no recorded end (and was not acknowledged).
        evidence_ids: Ids of the audit records the finding rests on, ascending.
    """

    reason: str
    unclean_run_started_at: str | None
    last_record_at: str | None
    service_lost_at: str | None
    motion: LastMotion | None
    unended_motion: bool
    evidence_ids: tuple[int, ...]

    def detail(self) -> dict[str, Any]:
        """A JSON object for audit records (``service_start``, ``acknowledge``)."""
        m = self.motion
        return {
            "reason": self.reason,
            "unclean_run_started_at": self.unclean_run_started_at,
            "service_lost_at": self.service_lost_at,
            "unended_motion": self.unended_motion,
            "plan_id": m.plan_id if m else None,
            "arm": m.arm if m else None,
            "evidence_ids": list(self.evidence_ids),
        }


def assess(audit: AuditLog) -> RecoveryFinding | None:
    """What the audit log says about the previous run; None when it ended cleanly.

    Call it once at start-up, before this run writes anything (in particular before
    :func:`record_service_start`: this run's own start has no stop yet). A fresh data
    directory (an empty log) gives None.

    Raises:
        AuditError: The log could not be read.
    """
    newest = _newest(audit)
    if newest is None:
        return None
    ack = _newest(audit, "acknowledge")
    ack_id = ack.id if ack is not None else 0

    # The runs still to judge, newest first: back to the run holding the acknowledgement or to
    # the newest run that started clean (everything before it was judged then).
    starts: list[AuditRecord] = []
    floor = ack_id
    for rec in _walk(audit, "service_start"):
        starts.append(rec)
        if rec.id <= ack_id:
            break
        if _started_clean(rec):
            floor = rec.id
            break

    evidence: list[int] = []
    unclean: AuditRecord | None = None  # the newest start whose run has no stop
    unclean_last: AuditRecord | None = None
    next_start_id: int | None = None
    for start in starts:
        stop = _newest(audit, "service_stop", before_id=next_start_id)
        if stop is None or stop.id < start.id:
            if unclean is None:
                unclean = start
                unclean_last = _newest(audit, None, before_id=next_start_id)
            evidence.append(start.id)
        next_start_id = start.id

    lost = next((r for r in _walk(audit, "stop", above=floor)
                 if r.detail.get("cause") == SERVICE_LOST), None)
    if lost is not None:
        evidence.append(lost.id)

    motion = _last_motion(audit)
    unended = False
    if motion is not None and not motion.ended and motion.start_id > floor:
        unended = True
        evidence.append(motion.start_id)

    if not evidence:
        return None
    # The newest run started in RECOVERY and stopped cleanly without an acknowledgement: the
    # evidence is from an earlier run.
    newest_start = starts[0] if starts else None
    pending = (newest_start is not None and unclean is not newest_start
               and isinstance(newest_start.detail.get(RECOVERY_KEY), str)
               and (lost is None or lost.id < newest_start.id))
    reason = _reason(unclean, unclean_last, lost, motion, unended, newest,
                     newest_start if pending else None)
    return RecoveryFinding(
        reason=reason,
        unclean_run_started_at=unclean.timestamp if unclean else None,
        last_record_at=unclean_last.timestamp if unclean_last else None,
        service_lost_at=lost.timestamp if lost else None,
        motion=motion,
        unended_motion=unended,
        evidence_ids=tuple(sorted(set(evidence))),
    )


def record_service_start(audit: AuditLog, finding: RecoveryFinding | None,
                         client: str = "system",
                         detail: dict[str, Any] | None = None) -> AuditRecord:
    """Append this run's ``service_start`` (after :func:`assess`).

    Its detail holds :data:`RECOVERY_KEY`: None for a clean start, else the finding's reason
    (plus the finding under ``"finding"``), merged over ``detail`` (e.g. version, bridge).
    """
    body = dict(detail or {})
    body[RECOVERY_KEY] = finding.reason if finding else None
    if finding is not None:
        body["finding"] = finding.detail()
    return audit.append("service_start", client=client, detail=body)


def record_service_stop(audit: AuditLog, client: str = "system",
                        detail: dict[str, Any] | None = None) -> AuditRecord:
    """Append this run's ``service_stop`` (the last record of a clean shutdown)."""
    return audit.append("service_stop", client=client, detail=detail)


def record_acknowledge(audit: AuditLog, finding: RecoveryFinding | None,
                       client: str) -> AuditRecord:
    """Append the operator's ``acknowledge`` of ``finding``; it settles all earlier evidence."""
    return audit.append("acknowledge", client=client,
                        detail={"finding": finding.detail() if finding else None})


# -- reading the log backwards -------------------------------------------------------------
def _newest(audit: AuditLog, kind: str | None = None,
            before_id: int | None = None) -> AuditRecord | None:
    page = audit.page(limit=1, kind=kind, before_id=before_id)
    return page[0] if page else None


def _walk(audit: AuditLog, kind: str, above: int = 0) -> Iterator[AuditRecord]:
    """Records of ``kind`` with ``id > above``, newest first, in pages that start small (most
    walks stop after a record or two) and grow to :data:`MAX_PAGE`."""
    before: int | None = None
    limit = _FIRST_PAGE
    while True:
        page = audit.page(limit=limit, kind=kind, before_id=before)
        for rec in page:
            if rec.id <= above:
                return
            yield rec
        if len(page) < limit:
            return
        before = page[-1].id
        limit = min(2 * limit, MAX_PAGE)


def _started_clean(rec: AuditRecord) -> bool:
    return RECOVERY_KEY in rec.detail and rec.detail[RECOVERY_KEY] is None


def _last_motion(audit: AuditLog) -> LastMotion | None:
    start = _newest(audit, "execute_start")
    if start is None:
        return None
    motion = LastMotion(
        plan_id=start.plan_id, arm=start.arm, plan_hash=start.plan_hash,
        started_at=start.timestamp, start_id=start.id,
        duration_s=_seconds(start.detail.get("duration_s")),
    )
    # Only one motion runs at a time, so the ends after the newest start are few.
    end = next((r for r in _walk(audit, "execute_end", above=start.id)
                if r.plan_id == start.plan_id), None)
    if end is None:
        return motion
    return replace(motion, ended_at=end.timestamp, outcome=_str(end.detail.get("outcome")),
                   end_reason=_str(end.detail.get("reason")), end_client=end.client)


def _seconds(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _str(value: object) -> str | None:
    return None if value is None else str(value)


def _reason(unclean: AuditRecord | None, unclean_last: AuditRecord | None,
            lost: AuditRecord | None, motion: LastMotion | None, unended: bool,
            newest: AuditRecord, pending: AuditRecord | None) -> str:
    """One sentence for the operator; ``pending`` is the start of a run that was in RECOVERY
    and stopped without an acknowledgement."""
    run = "an earlier run" if pending is not None else "the previous run"
    if lost is not None:
        head = f"{run} ended uncleanly: the control process lost the service at {lost.timestamp}"
    elif unclean is not None:
        at = unclean_last.timestamp if unclean_last is not None else unclean.timestamp
        head = (f"{run} ended uncleanly at {at} (started {unclean.timestamp}, "
                "no service stop recorded)")
    else:
        head = f"the audit log shows a motion that never ended (last record {newest.timestamp})"
    if pending is not None:
        head = (f"the run started {pending.timestamp} stopped without acknowledging the "
                f"recovery, and {head}")
    if motion is None:
        tail = "no motion is on record"
    elif unended:
        tail = f"the last motion ({motion.describe()}) has no recorded end"
    elif not motion.ended:
        tail = (f"the last motion ({motion.describe()}) has no recorded end, which was "
                "acknowledged before")
    else:
        why = f", {motion.end_reason}" if motion.end_reason else ""
        tail = (f"the last motion ({motion.describe()}) ended {motion.outcome or '?'} at "
                f"{motion.ended_at}{why}")
    return f"{head}; {tail}: check the robot before planning"
