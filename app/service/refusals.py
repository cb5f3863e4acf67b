"""RefusalLimiter: refused lease renewals reach the audit log at a bounded rate, with counts.

A client sending renewals that are refused (bogus ids, another identity's lease, a lease that
ended) must not turn the audit log into its own write load: every durable record costs an
fsync that a stop's record could wait behind. The first refusal of a kind (a key such as the
client) is recorded at once; repeats within ``interval_s`` are counted, and the count goes
into the next record of that kind, or into a summary record that :meth:`drain` hands out once
the interval has passed. Nothing is dropped: the counts add up to the refusals answered.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.audit import AuditLog


class RefusalLimiter:
    """See the module docstring.

    Args:
        interval_s: Least time between two records of the same kind [s].
        max_keys: Kinds remembered at once (the oldest forgotten).
    """

    def __init__(self, interval_s: float = 1.0, max_keys: int = 1024) -> None:
        self._lock = threading.Lock()
        self._interval = interval_s
        self._max_keys = max_keys
        self._last: OrderedDict[tuple[str, ...], tuple[float, int]] = OrderedDict()

    def to_log(self, *key: str) -> int | None:
        """For a refusal of kind ``key``: None when it is only to be counted now, else the
        number of refusals the record to write stands for (this one and those counted)."""
        k = tuple(str(x)[:64] for x in key)
        now = time.monotonic()
        with self._lock:
            last, counted = self._last.get(k, (-float("inf"), 0))
            if now - last < self._interval:
                self._last[k] = (last, counted + 1)
                return None
            self._last[k] = (now, 0)
            self._last.move_to_end(k)
            return counted + 1

    def drain(self) -> list[tuple[tuple[str, ...], int]]:
        """The kinds whose counted repeats are older than the interval, with their counts
        (reset); the caller writes one summary record for each. Kinds quiet for longer are
        forgotten (at most ``max_keys`` are kept)."""
        now = time.monotonic()
        out: list[tuple[tuple[str, ...], int]] = []
        with self._lock:
            for k, (last, counted) in list(self._last.items()):
                if now - last >= self._interval:
                    if counted:
                        out.append((k, counted))
                    del self._last[k]
            while len(self._last) > self._max_keys:  # only keys inside their interval left
                k, (_, counted) = self._last.popitem(last=False)
                if counted:
                    out.append((k, counted))
        return out


def log_refused_renewal(limiter: RefusalLimiter, audit: AuditLog, client: str, code: str,
                        reason: str, arm: str | None, plan_id: str | None) -> None:
    """The ``refused`` record of a renewal, when the limiter says it is to be written now."""
    count = limiter.to_log(client, code)
    if count is not None:
        audit.append("refused", client=client, arm=arm, plan_id=plan_id, detail={
            "command": "renew", "error": code, "reason": reason, "count": count})


def write_summaries(limiter: RefusalLimiter, audit: AuditLog) -> None:
    """One summary record for each kind whose counted repeats are due (RefusalLimiter.drain)."""
    for (client, code), count in limiter.drain():
        audit.append("refused", client=client, detail={
            "command": "renew", "error": code, "count": count, "summary": True,
            "reason": f"{count} more renewal(s) refused ({code}) within a second"})
