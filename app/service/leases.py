"""LeaseBook: the service's record of the operator-presence lease of the running motion.

The control process arms, renews and watches the lease itself (app.control.core): it brings
the motion to a controlled stop when renewals stop, whatever the service is doing. The service
keeps what the control process does not need: the lease's id (an unguessable capability handed
to the commanding client), its owner, and why ended leases ended. Only the identity that
started the execution (its bearer token) may renew its lease.

Refused renewals are audit-logged through the service's RefusalLimiter
(app.service.refusals): at most one record per lease id and second, with the count.

Everything here is behind one small lock that nothing slow ever holds. Observers learn of
every lease issued and retired: the front door (app.gateway) renews the current one itself.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger(__name__)

MAX_ENDED = 64
"""Ended leases remembered (so a late renewal learns why its lease ended)."""


@dataclass
class Lease:
    """The lease of one execution.

    Attributes:
        id: The capability (32 hex digits).
        execution_id: The control process's execution id.
        plan_id, arm, plan_hash: The plan executed.
        client: The audit name of the commanding client.
        owner: The identity that may renew: a digest of the bearer token that executed.
        timeout: [s] without a renewal before the controlled stop.
        issued: time.monotonic() of the execute [s].
        renewals: Renewals accepted so far.
        expired: The lease ran out (the motion is stopping).
    """

    id: str
    execution_id: int
    plan_id: str
    arm: str
    plan_hash: str
    client: str
    owner: str
    timeout: float
    issued: float
    renewals: int = 0
    expired: bool = False


class LeaseBook:
    """The running execution's lease and the ended ones (see the module docstring).

    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: Lease | None = None
        self._ended: OrderedDict[str, str] = OrderedDict()
        self._observers: list[Callable[[str, Lease], None]] = []

    def add_observer(self, observer: Callable[[str, Lease], None]) -> None:
        """Call ``observer("open" | "close", lease)`` after a lease is issued or retired (on
        that thread, outside the book's lock; keep it short). One that raises is logged."""
        self._observers.append(observer)

    def _tell(self, event: str, lease: Lease) -> None:
        for observer in self._observers:
            try:
                observer(event, lease)
            except Exception:
                log.exception("lease observer failed")

    def issue(self, execution_id: int, plan_id: str, arm: str, plan_hash: str, client: str,
              owner: str, timeout: float) -> Lease:
        """A new lease for ``execution_id``; it replaces any current one."""
        lease = Lease(secrets.token_hex(16), execution_id, plan_id, arm, plan_hash, client,
                      owner, timeout, time.monotonic())
        with self._lock:
            replaced, self._current = self._current, lease
        if replaced is not None:
            self._tell("close", replaced)
        self._tell("open", lease)
        return lease

    def current(self) -> Lease | None:
        """The lease of the running execution, or None."""
        with self._lock:
            return self._current

    def find(self, lease_id: str) -> tuple[Lease | None, str | None]:
        """(the current lease if its id is ``lease_id``, else None; why it ended, if it did)."""
        with self._lock:
            lease = self._current
            if lease is not None and secrets.compare_digest(lease.id, str(lease_id)):
                return lease, None
            return None, self._ended.get(str(lease_id))

    def renewed(self, lease: Lease) -> int:
        """Count an accepted renewal; the total."""
        with self._lock:
            lease.renewals += 1
            return lease.renewals

    def expire(self, execution_id: int) -> Lease | None:
        """Mark the lease of ``execution_id`` expired; it (None when not current)."""
        with self._lock:
            lease = self._current
            if lease is None or lease.execution_id != execution_id:
                return None
            lease.expired = True
            return lease

    def end(self, execution_id: int, why: str) -> Lease | None:
        """Retire the lease of ``execution_id``; it (None when not current)."""
        with self._lock:
            lease = self._current
            if lease is None or lease.execution_id != execution_id:
                return None
            self._current = None
            self._ended[lease.id] = "expired" if lease.expired else why
            while len(self._ended) > MAX_ENDED:
                self._ended.popitem(last=False)
        self._tell("close", lease)
        return lease
