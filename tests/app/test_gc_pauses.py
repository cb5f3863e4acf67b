"""The collector watch and the start-up freeze (app.core.gc_pauses), in a process of their own
(freezing the test runner's heap would change every other test's collections)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_PROBE = r"""
import gc, json
from app.core.gc_pauses import freeze_startup_heap, watch_gc_pauses
import fastapi, numpy, scipy.spatial  # a heap of the size the service has
watch = watch_gc_pauses()
keep = [[i] for i in range(50_000)]  # made during start-up, lives as long as the process
gc.collect()
before = len(gc.get_objects(generation=2))
frozen = freeze_startup_heap()
after_freeze = watch.report()
after = len(gc.get_objects(generation=2))
gc.collect()
gc.collect(0)
r = watch.report()
print(json.dumps({"before": before, "after": after, "frozen": frozen,
                  "passes_after_freeze": list(after_freeze.passes),
                  "passes": list(r.passes), "longest": list(r.longest_pause_ms),
                  "total": r.total_pause_ms, "report_frozen": r.frozen_objects}))
"""


def test_the_freeze_takes_the_startup_heap_out_of_every_full_pass_and_passes_are_counted(
        ) -> None:
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    # What a full pass walks: the whole start-up heap before, almost nothing after.
    assert got["before"] > 50_000
    assert got["frozen"] >= 0.99 * got["before"] and got["report_frozen"] == got["frozen"]
    assert got["after"] < 1_000
    # The freeze's own collection belongs to start-up: counting starts after it.
    assert got["passes_after_freeze"] == [0, 0, 0]
    assert got["passes"][2] == 1 and got["passes"][0] >= 1
    assert all(x >= 0.0 for x in got["longest"]) and got["total"] >= max(got["longest"])


_REPORT_UNDER_COLLECTIONS = r"""
import gc, threading
from app.core.gc_pauses import watch_gc_pauses
watch = watch_gc_pauses()
gc.set_threshold(1, 1, 1)  # a collection at almost every allocation, in every thread
keep = []
for i in range(100_000):  # a reader (GET /api/control) building reports as passes run
    keep.append(watch.report())
    if len(keep) > 50:
        keep.clear()

def churn():
    junk = []
    for i in range(20_000):
        junk.append([i])
        if len(junk) > 100:
            junk.clear()

t = threading.Thread(target=churn)  # and passes in another thread meanwhile
t.start()
for _ in range(20_000):
    keep.append(watch.report())
    keep.clear()
t.join()
print("done", sum(watch.report().passes))
"""


def test_reading_the_figures_while_collections_run_never_hangs() -> None:
    # The callback took the watch's lock, and report() allocated while holding it: a collection
    # triggered there ran the callback in the same thread, which waited for its own lock for
    # ever (and then every later pass of the process waited behind it).
    try:
        out = subprocess.run([sys.executable, "-c", _REPORT_UNDER_COLLECTIONS], cwd=ROOT,
                             capture_output=True, text=True, timeout=120, check=True)
    except subprocess.TimeoutExpired:
        raise AssertionError("reading the collector figures deadlocked the process") from None
    assert out.stdout.startswith("done")
