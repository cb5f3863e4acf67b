"""Stop and e-stop without the service: the front door's stand-in for MotionService.

The stop routes (app.api.routes.safety ``stop_router``) call ``act_*`` on the event loop and
``record_*`` on a safety thread, on whatever ``app.state.service`` is. In the front door that
is a :class:`FrontDoorDesk`:

* ``act_stop`` / ``act_estop``: one tagged request on the front door's own pipe to the control
  process (app.control.core ``_serve_front_door``), answered by a thread there that does
  nothing else: (a motion was running, its execution id).
* ``record_stop`` / ``record_estop``: the ``stop`` / ``estop`` record, durable before the
  answer, in the front door's stop journal (app.gateway.stop_journal: a preallocated file of
  its own, so the record never waits behind the service's writes to the audit log); then a
  notice to the service, which settles its state machine and withdraws approvals
  (``MotionService.settle_stop``) on its own time. Safety never waits for that: the control
  process refuses any execute approved before a stop (its stop count). A thread of the desk
  copies each journaled record into the audit log right after (through the front door's
  own connection to it) and tells the service, which holds the requests that came after the
  stop until then, so that a client reading the log after a stop's answer finds the stop.

The answer's ``state`` is the state the service's machine reaches with that stop, computed
from the last state the service reported (a notice on every transition) with the same
transition table (app.motion.state_machine).

Lease renewals of the running execution (``POST /api/lease/{id}/renew``) are served here too:
the service tells the front door of every lease it issues and retires (id, owner digest,
execution), so :meth:`FrontDoorDesk.renew` checks the owner and renews the control process's
lease over the same pipe, and the dead-man lease holds however busy the service is. Refusals
are audit-logged at a bounded rate (app.service.refusals), as in the service.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from app.audit import AuditLog, AuditWriteError
from app.gateway.stop_journal import JournalEntry, StopJournal, StopJournalError
from app.motion.state_machine import TRANSITIONS, Event, State
from app.service import errors as err
from app.service.motion import Caller
from app.service.refusals import RefusalLimiter, log_refused_renewal, write_summaries
from app.service.results import CommandOutcome, LeaseRenewal

log = logging.getLogger(__name__)

REPLY_TIMEOUT_S = 1.0
"""Longest wait for the control process's answer to a stop [s] (as the service's)."""
COPY_RETRY_S = 0.5
"""Wait before the copier tries again to copy journaled records the audit log refused [s]."""


@dataclass
class FrontLease:
    """The running execution's lease as the service described it.

    Attributes:
        id: The lease id (capability).
        execution_id: The control process's execution id.
        plan_id: The plan executing.
        arm: Its arm.
        client: Audit name of the client that executed.
        owner: Digest of the token that may renew it.
        timeout: Lease timeout [s].
        renewals: Renewals accepted here.
    """

    id: str
    execution_id: int
    plan_id: str
    arm: str
    client: str
    owner: str
    timeout: float
    renewals: int = 0


class FrontDoorDesk:
    """Stop and e-stop for the front door's routes.

    ``record_stop`` / ``record_estop`` write one slot of the stop journal and queue its copy:
    bounded work that waits for no other process, so the routes run them on the event loop
    (``records_on_loop``).

    Args:
        link: The front door's pipe end to the control process (tagged requests).
        audit: The front door's own AuditLog on the service's file.
        notify: Sends a notice to the service (False when it could not be sent).
        journal_file: The stop journal's file (app.gateway.stop_journal.journal_path of the
            data directory). What it holds and the log lacks is copied at once.
    """

    records_on_loop = True

    def __init__(self, link: Connection, audit: AuditLog,
                 notify: Callable[[dict[str, Any]], bool], journal_file: Path) -> None:
        self._link = link
        self.audit = audit
        self._notify = notify
        self.journal = StopJournal(journal_file,
                                   copied=lambda e: audit.has_journaled(e.rid),
                                   copy=lambda e: self._copy([e]))
        self._to_copy: queue.SimpleQueue[JournalEntry | None] = queue.SimpleQueue()
        for entry in self.journal.entries():  # a front door before us may have died first
            if audit.has_journaled(entry.rid):  # a read: no write lock taken at start
                self.journal.mark_copied(entry)
            else:
                self._to_copy.put(entry)
        self._copier = threading.Thread(target=self._copy_loop, name="front-journal-copier",
                                        daemon=True)
        self._copier.start()
        self._lock = threading.Lock()
        self._tags = itertools.count(1)
        self._state = State.IDLE
        self._leases: dict[str, FrontLease] = {}
        self._leases_lock = threading.Lock()
        self.refusals = RefusalLimiter()
        self._drain()

    # -- the service's state, as it reports it ----------------------------------------------
    def note_state(self, value: str) -> None:
        """The service's state machine entered ``value``."""
        try:
            self._state = State(value)
        except ValueError:
            log.error("front door: unknown state %r from the service", value)

    def note_lease(self, notice: dict[str, Any]) -> None:
        """A ``lease_open`` / ``lease_close`` notice from the service."""
        try:
            if notice.get("kind") == "lease_open":
                lease = FrontLease(str(notice["lease_id"]), int(notice["execution_id"]),
                                   str(notice["plan_id"]), str(notice["arm"]),
                                   str(notice["client"]), str(notice["owner"]),
                                   float(notice["timeout"]))
                with self._leases_lock:
                    self._leases = {lease.id: lease}  # one execution at a time
            else:
                with self._leases_lock:
                    self._leases.pop(str(notice.get("lease_id")), None)
        except (KeyError, TypeError, ValueError):
            log.error("front door: malformed lease notice %r", notice)

    def knows_lease(self, lease_id: str) -> bool:
        """Whether renewals of ``lease_id`` are served here (the running execution's)."""
        with self._leases_lock:
            return lease_id in self._leases

    @property
    def service_state(self) -> State:
        """The last state the service reported."""
        return self._state

    # -- act -------------------------------------------------------------------------------
    def act_stop(self) -> tuple[bool, int]:
        """The controlled stop itself: (a motion was running, its execution id or 0)."""
        return self._call("stop", "the stop")

    def act_estop(self) -> tuple[bool, int]:
        """The e-stop itself: (a motion was running, its execution id or 0)."""
        return self._call("estop", "the e-stop")

    def _drain(self) -> None:
        """Drop replies a front door that died before us left in the pipe."""
        try:
            while self._link.poll(0):
                self._link.recv()
        except (EOFError, OSError):
            pass

    def _call(self, op: str, what: str) -> tuple[bool, int]:
        reply = self._request(op, what)
        if reply[0] != "ok":
            raise err.ControlUnavailable(f"{what} could not reach the robot: {reply[2]}")
        running, execution_id = reply[1]
        return bool(running), int(execution_id)

    def _request(self, op: str, what: str, *args: Any) -> tuple[Any, ...]:
        """The control process's reply to ``(op, *args)``: ``("ok", value)`` or ``("err",
        name, message)``.

        Raises:
            ControlUnavailable: no answer within REPLY_TIMEOUT_S, or the pipe is gone.
        """
        with self._lock:
            tag = next(self._tags)
            try:
                self._link.send((tag, op, *args))
                while True:
                    if not self._link.poll(REPLY_TIMEOUT_S):
                        raise err.ControlUnavailable(
                            f"{what} could not reach the robot: the control process did not "
                            f"answer within {REPLY_TIMEOUT_S:g} s")
                    got_tag, reply = self._link.recv()
                    if got_tag == tag:
                        break
            except (EOFError, OSError) as exc:
                raise err.ControlUnavailable(f"{what} could not reach the robot: the control "
                                             f"process is gone ({type(exc).__name__})") from None
        return tuple(reply)

    # -- the lease -------------------------------------------------------------------------
    def renew(self, lease_id: str, caller: Caller) -> LeaseRenewal:
        """Renew the running execution's lease, as MotionService.renew does.

        Raises:
            ServiceBusy: it is not the running lease (it ended since the request arrived, or
                the service could not take the request): the service answers for it.
            LeaseEnded: it expired.
            LeaseForbidden: ``caller`` is not the identity that executed.
            ControlUnavailable: the control process did not answer.
        """
        with self._leases_lock:
            lease = self._leases.get(lease_id)
        if lease is None:  # not the running lease (any more): only the service knows more
            raise err.ServiceBusy(f"lease {lease_id} is not the running execution's; the "
                                  f"service answers for it (retry)")
        try:
            if lease.owner != caller.identity:
                raise err.LeaseForbidden(
                    f"lease {lease_id} belongs to the client that started the execution "
                    f"({lease.client}); only its token can renew it")
            reply = self._request("renew", "the renewal", lease.execution_id)
            if reply[0] != "ok":
                if reply[1] == "LeaseUnknown":
                    raise err.LeaseEnded(f"lease {lease_id} expired; the motion is stopping")
                raise err.ControlUnavailable(f"the renewal could not reach the robot: "
                                             f"{reply[2]}")
        except err.ServiceError as exc:
            log_refused_renewal(self.refusals, self.audit, caller.name, exc.code, exc.message,
                                lease.arm if lease else None, lease.plan_id if lease else None)
            raise
        with self._leases_lock:
            lease.renewals += 1
            renewals = lease.renewals
        self._notify({"kind": "renewed", "lease_id": lease.id})
        return LeaseRenewal(lease_id=lease.id, plan_id=lease.plan_id,
                           execution_id=lease.execution_id, timeout_s=lease.timeout,
                           expires_in_s=max(0.0, float(reply[1]) - time.monotonic()),
                           renewals=renewals)

    def write_refusal_summaries(self) -> None:
        """The summary records of refused renewals that are due (call about once a second)."""
        write_summaries(self.refusals, self.audit)

    # -- record ----------------------------------------------------------------------------
    def record_stop(self, client: str, acted: tuple[bool, int]) -> CommandOutcome:
        """Log the stop ``act_stop`` made, tell the service; the answer."""
        moving = acted[0]
        entry = self._journal("stop", client, {
            "during_execution": moving, "state": self._state.value, "via": "front_door"})
        self._tell("stop", client, acted, entry)
        # While a motion runs the service stays EXECUTING until it has ended (at rest).
        state = self._state if moving else TRANSITIONS.get((self._state, Event.STOP),
                                                           self._state)
        return CommandOutcome(state=state.value,
                             detail="decelerating to rest" if moving else "nothing moving")

    def record_estop(self, client: str, acted: tuple[bool, int]) -> CommandOutcome:
        """Log the e-stop ``act_estop`` made, tell the service; the answer."""
        entry = self._journal("estop", client, {
            "state": self._state.value, "during_execution": acted[0], "via": "front_door"})
        self._tell("estop", client, acted, entry)
        return CommandOutcome(state=TRANSITIONS[(self._state, Event.ESTOP)].value,
                             detail="all arms halted, latched")

    def _journal(self, kind: str, client: str, detail: dict[str, Any]) -> JournalEntry:
        """The record, durable in the stop journal (``_tell`` queues its copy).

        Raises:
            AuditWriteError: the journal could not store it (the stop is not acknowledged).
        """
        try:
            entry = self.journal.write(kind, client, detail)
        except StopJournalError as exc:
            raise AuditWriteError(str(exc)) from exc
        return entry

    def _copy(self, entries: list[JournalEntry]) -> None:
        """Copy ``entries`` into the audit log and tell the service (raises AuditWriteError)."""
        self.audit.copy_journaled(entries)
        for e in entries:
            self.journal.mark_copied(e)
        self._notify({"kind": "journal_copied", "rids": [e.rid for e in entries]})

    def _copy_loop(self) -> None:
        """The copier thread: journaled records into the audit log, in order, until close."""
        while True:
            first = self._to_copy.get()
            if first is None:
                return
            batch = [first]
            while not self._to_copy.empty():
                more = self._to_copy.get()
                if more is None:
                    self._to_copy.put(None)
                    break
                batch.append(more)
            while True:
                try:
                    self._copy(batch)
                    break
                except AuditWriteError:
                    # Durable in the journal already; the log gets it when it takes writes.
                    log.exception("front door: copying %d stop record(s) into the audit "
                                  "log failed; retrying", len(batch))
                    time.sleep(COPY_RETRY_S)

    def close(self) -> None:
        """End the copier once it has copied what is queued (waits up to 5 s), close the
        journal. The audit log is the caller's."""
        self._to_copy.put(None)
        self._copier.join(timeout=5.0)
        self.journal.close()

    def _tell(self, kind: str, client: str, acted: tuple[bool, int],
              entry: JournalEntry) -> None:
        if not self._notify({"kind": kind, "client": client, "moving": acted[0],
                             "execution_id": acted[1], "rid": entry.rid}):
            # The robot stopped and the record is written; the service catches up from the
            # control process's flags (the e-stop latch) when it reads the state.
            log.warning("front door: could not tell the service about the %s", kind)
        # After the notice: the service then learns of the stop before of its copy.
        self._to_copy.put(entry)
