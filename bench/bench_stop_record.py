"""Benchmark a stop's durable record: the front door's stop journal against the audit log.

Usage::

    python bench/bench_stop_record.py [--trials N] [--writers W] [--dir PATH]

What a stop's answer waits for, before and after app.gateway.stop_journal:

* **baseline**: ``AuditLog.append("estop", ...)`` on the front door's own connection to the
  service's log (``checkpoints=False``, as the front door had it): SQLite's write lock, then
  the WAL append and its fsync.
* **journal**: ``StopJournal.write("estop", ...)``: one preallocated slot, ``fdatasync``.

Each is timed idle, then with ``W`` writer processes appending ``plan`` records to the same
audit log as fast as the service's plan requests can (one append every 5 ms each, fsync'ed,
the log's own auto-checkpoints on), which is what held the lock in ``bench_safety``'s loaded
conditions. Trials alternate between the two in one run, so a drift of the machine's disk hits
both. The directory defaults to a temporary one on the same file system as the data
directory's default (``/tmp`` here; pass ``--dir`` for another disk). Prints median, p99 and
max per condition and the ratios baseline / journal. Exit code 0 whatever the figures.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.audit import AuditLog  # noqa: E402
from app.gateway.stop_journal import StopJournal  # noqa: E402
from bench.machine import load_average  # noqa: E402
from bench.tables import print_table  # noqa: E402

DETAIL = {"state": "EXECUTING", "during_execution": True, "via": "front_door"}


def _writer(path: str, stop: mp.synchronize.Event, period_s: float) -> None:
    with AuditLog(path) as log:
        while not stop.is_set():
            log.append("plan", client="load", arm="middle",
                       detail={"goal": [0.1, 0.2], "pad": "x" * 400})
            time.sleep(period_s)


def _quantiles(xs: list[float]) -> tuple[float, float, float]:
    s = sorted(xs)
    return s[len(s) // 2], s[min(len(s) - 1, int(0.99 * len(s)))], s[-1]


def _trials(audit: AuditLog, journal: StopJournal, n: int) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"baseline": [], "journal": []}
    for i in range(n):
        order = ("baseline", "journal") if i % 2 == 0 else ("journal", "baseline")
        for which in order:
            t0 = time.perf_counter()
            if which == "baseline":
                audit.append("estop", client="bench", detail=DETAIL)
            else:
                journal.write("estop", "bench", DETAIL)
            out[which].append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.02)  # stops are rare; do not measure a queue of our own
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="stops per condition and method")
    ap.add_argument("--writers", type=int, default=4, help="load processes appending plans")
    ap.add_argument("--period-ms", type=float, default=5.0, help="each writer's append period")
    ap.add_argument("--dir", type=Path, default=None, help="where the files go")
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench-stop-record-", dir=args.dir))
    print(f"bench_stop_record: {args.trials} stops per condition and method, in {base}; "
          f"load average {load_average()}")
    audit_path = base / "audit.sqlite3"
    AuditLog(audit_path).close()
    results: dict[str, dict[str, list[float]]] = {}
    with AuditLog(audit_path, checkpoints=False) as audit:
        journal = StopJournal(base / "stop_journal.bin", slots=max(256, 4 * args.trials),
                              copied=lambda e: True)
        try:
            results["idle"] = _trials(audit, journal, args.trials)
            stop = mp.Event()
            procs = [mp.Process(target=_writer, args=(str(audit_path), stop,
                                                      args.period_ms / 1e3), daemon=True)
                     for _ in range(args.writers)]
            for p in procs:
                p.start()
            time.sleep(1.0)
            try:
                results["loaded"] = _trials(audit, journal, args.trials)
            finally:
                stop.set()
                for p in procs:
                    p.join(10)
        finally:
            journal.close()
    print(f"\nA stop's durable record [ms] (loaded: {args.writers} processes appending to the "
          f"same audit log every {args.period_ms:g} ms)")
    rows = []
    for cond, by in results.items():
        b, j = _quantiles(by["baseline"]), _quantiles(by["journal"])
        for name, q in (("audit log (baseline)", b), ("stop journal", j)):
            rows.append([f"{cond:6s} {name}", f"{q[0]:.2f}", f"{q[1]:.2f}", f"{q[2]:.2f}"])
        rows.append([f"{cond:6s} ratio baseline / journal",
                     *(f"{x / max(y, 1e-9):.1f}x" for x, y in zip(b, j, strict=True))])
    print_table(["", "median", "p99", "max"], rows)
    print(f"load average at the end {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
