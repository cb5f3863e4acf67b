"""Garbage-collector pauses of a process on the stop path: the start-up heap frozen, every
pause measured.

CPython's cyclic collector stops every thread of its process while it runs, and a full
(generation 2) pass walks every object the collector tracks. The service process holds the
web stack, the robot model and the planner's imports: bench_safety measured full passes of
51-223 ms there under load (2026-12-25), and 73-126 ms in a child process, which were the
outliers of the "arm at rest in telemetry" figure; a pass in the front door delays the e-stop
answer by as much.

:func:`freeze_startup_heap` is CPython's own remedy (``gc.freeze``, documented for exactly
this): once a process has started, everything it made so far (modules, routes, models, the
robot description) moves to a permanent generation that no pass walks, so a pass walks only
what was made since. The price: a frozen object that later becomes cyclic garbage is not
collected (reference counting still frees the rest); what start-up builds lives as long as
the process anyway. :class:`GcPauses` measures every pass with ``gc.callbacks`` so the
figure stays visible (GET /api/control, bench_safety) instead of assumed.
"""

from __future__ import annotations

import gc
import threading
import time
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class GcReport:
    """One process's collector figures since its pauses were first watched.

    Attributes:
        frozen_objects: Objects in the permanent generation (``gc.get_freeze_count()``; 0:
            the start-up heap was not frozen).
        passes: Collector passes per generation, (gen0, gen1, gen2).
        longest_pause_ms: Longest pass per generation [ms], (gen0, gen1, gen2).
        total_pause_ms: All passes together [ms].
    """

    frozen_objects: int
    passes: tuple[int, int, int]
    longest_pause_ms: tuple[float, float, float]
    total_pause_ms: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (pipes and notices carry plain data)."""
        return {"frozen_objects": self.frozen_objects, "passes": list(self.passes),
                "longest_pause_ms": list(self.longest_pause_ms),
                "total_pause_ms": self.total_pause_ms}


class GcPauses:
    """Times every collector pass of this process (``gc.callbacks``).

    No lock: the callback runs inside a pass, and a pass can start in any thread at any
    allocation, also in a thread that would hold such a lock (a reader building its report),
    which would then wait for itself for ever, and every later pass of the process behind it.
    The callback only assigns numbers under the interpreter lock; a report read while a pass
    ends may be one pass behind, never torn into an impossible value.
    """

    def __init__(self) -> None:
        self._start = 0.0
        self._passes = [0, 0, 0]
        self._longest = [0.0, 0.0, 0.0]
        self._total = 0.0

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._start = time.perf_counter()
            return
        ms = (time.perf_counter() - self._start) * 1e3
        g = min(max(int(info.get("generation", 2)), 0), 2)
        self._passes[g] += 1
        if ms > self._longest[g]:
            self._longest[g] = ms
        self._total += ms

    def reset(self) -> None:
        """Count from now on."""
        self._passes = [0, 0, 0]
        self._longest = [0.0, 0.0, 0.0]
        self._total = 0.0

    def report(self) -> GcReport:
        """The figures so far."""
        passes, longest = list(self._passes), list(self._longest)
        return GcReport(gc.get_freeze_count(), (passes[0], passes[1], passes[2]),
                        (longest[0], longest[1], longest[2]), self._total)


_watch: GcPauses | None = None
_watch_lock = threading.Lock()


def watch_gc_pauses() -> GcPauses:
    """This process's :class:`GcPauses`, installed on the first call."""
    global _watch
    with _watch_lock:
        if _watch is None:
            _watch = GcPauses()
            gc.callbacks.append(_watch._callback)
        return _watch


def freeze_startup_heap() -> int:
    """Collect once, then move every object this process has made so far to the permanent
    generation (``gc.freeze``); returns how many were frozen. Call when start-up is done;
    calling again freezes what was made since. The pauses are counted from here: the
    collection made here belongs to start-up, before the process serves anything."""
    watch = watch_gc_pauses()
    gc.collect()
    gc.freeze()
    watch.reset()
    return gc.get_freeze_count()
