"""``python -m app.recordings``: the execution recordings of a data directory.

    python -m app.recordings list [--data-dir DIR]
    python -m app.recordings export ID --csv [--out FILE] [--data-dir DIR]

``ID`` is a recording's name without ``.mcap`` (or a unique prefix); the audit log's
``execute_start`` record names it (detail ``recording``). The CSV holds the planned and the
executed joints, SI units (s, m for J1, rad). Foxglove opens the files themselves.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.core.config import Settings
from app.recordings.store import RecordingError, export_csv, find, list_recordings, read


def main(argv: list[str] | None = None) -> int:
    """Run the command; the exit code."""
    ap = argparse.ArgumentParser(prog="python -m app.recordings", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=None,
                    help="the service's data directory (default: as the service's)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="one line per recording")
    ex = sub.add_parser("export", help="a recording's joints as CSV")
    ex.add_argument("id")
    ex.add_argument("--csv", action="store_true", required=True, help="CSV (the one format)")
    ex.add_argument("--out", type=Path, help="file to write (default: standard output)")
    args = ap.parse_args(argv)
    directory = (args.data_dir or Settings().data_dir) / "recordings"
    try:
        if args.cmd == "list":
            recs = list_recordings(directory)
            if not recs:
                print(f"no recordings in {directory}")
            for r in recs:
                plan = r.plan
                print(f"{r.id}  arm {plan.get('arm', '?')}  plan {plan.get('id', '?')}  "
                      f"{r.outcome}  {len(r.topic('/joints/executed'))} samples"
                      + ("" if r.complete else "  (cut off)"))
            return 0
        rec = read(find(directory, args.id))
        if args.out is None:
            export_csv(rec, sys.stdout)
        else:
            with args.out.open("w", newline="") as f:
                rows = export_csv(rec, f)
            print(f"{rows} rows written to {args.out}", file=sys.stderr)
        return 0
    except RecordingError as exc:
        print(f"python -m app.recordings: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
