"""Reading recordings back: list them, load one, export its joints to CSV.

Reads with the ``mcap`` package's own reader; a file whose summary is missing (the service
died while writing it) is read message by message up to its last complete chunk.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import NonSeekingReader, make_reader

from app.errors import AppError
from app.recordings.recorder import PROFILE


class RecordingError(AppError):
    """A recording that is missing or not one of ours."""


@dataclass(frozen=True)
class Recording:
    """One recording, read back.

    Attributes:
        id: The file's stem (what ``python -m app.recordings export`` takes).
        path: The file.
        complete: The file has its summary (it was closed, not cut off).
        messages: Topic -> the decoded JSON messages, in log-time order.
    """

    id: str
    path: Path
    complete: bool
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def topic(self, name: str) -> list[dict[str, Any]]:
        """The messages of ``name`` (empty when there are none)."""
        return self.messages.get(name, [])

    @property
    def plan(self) -> dict[str, Any]:
        """The plan document (SI), or {}."""
        docs = self.topic("/plan")
        return docs[0]["body"] if docs else {}

    @property
    def outcome(self) -> str:
        """The end event's outcome, or ``"incomplete"``."""
        ends = [e for e in self.topic("/events") if e.get("name") == "end"]
        return str(ends[-1]["detail"].get("outcome", "?")) if ends else "incomplete"


def _summary(f: IO[bytes]) -> Any:
    """The file's summary (a closed recording), or None (cut off, or not MCAP)."""
    try:
        return make_reader(f).get_summary()
    except Exception:  # mcap raises several kinds on a file without its summary
        return None
    finally:
        f.seek(0)


def read(path: Path) -> Recording:
    """Load a recording; one cut off (no summary) is read up to its last complete chunk.

    Raises:
        RecordingError: missing, not MCAP, or not an execution recording.
    """
    if not path.is_file():
        raise RecordingError(f"no recording {path}")
    messages: dict[str, list[dict[str, Any]]] = {}
    with path.open("rb") as f:
        complete = _summary(f) is not None
        try:
            if complete:
                reader = make_reader(f)
                profile = reader.get_header().profile
                stream = reader.iter_messages(log_time_order=True)
            else:
                nonseeking = NonSeekingReader(f)
                profile = nonseeking.get_header().profile
                f.seek(0)
                stream = NonSeekingReader(f).iter_messages(log_time_order=False)
        except Exception as exc:
            raise RecordingError(f"{path.name} is not a readable MCAP file ({exc})") from None
        if profile != PROFILE:
            raise RecordingError(f"{path.name} is not an execution recording (profile "
                                 f"{profile!r})")
        try:
            for _, channel, message in stream:
                messages.setdefault(channel.topic, []).append(json.loads(message.data))
        except Exception:
            if complete:
                raise RecordingError(f"{path.name} is damaged") from None
            # Cut off: the truncated last chunk ends the reading; what was read stands.
    if not complete:  # read in file order: put each topic in log-time order as a whole file
        for msgs in messages.values():
            msgs.sort(key=lambda m: (m["timestamp"]["sec"], m["timestamp"]["nsec"]))
    return Recording(path.stem, path, complete, messages)


def list_recordings(directory: Path) -> list[Recording]:
    """Every readable recording in ``directory``, oldest first (names start with UTC time)."""
    out = []
    for p in sorted(directory.glob("*.mcap")):
        try:
            out.append(read(p))
        except RecordingError:
            continue
    return out


def find(directory: Path, rec_id: str) -> Path:
    """The file of recording ``rec_id`` (its stem, or a unique prefix of it).

    Raises:
        RecordingError: none or several match.
    """
    exact = directory / f"{rec_id}.mcap"
    if exact.is_file():
        return exact
    hits = sorted(p for p in directory.glob("*.mcap") if p.stem.startswith(rec_id))
    if len(hits) != 1:
        raise RecordingError(f"{'no' if not hits else len(hits)} recordings match {rec_id!r} "
                             f"in {directory}")
    return hits[0]


def export_csv(rec: Recording, out: IO[str]) -> int:
    """Write the planned and executed joints as CSV rows ``kind, t_s, tick, <joint>...``
    [s; m for J1, rad]; returns the rows written."""
    planned, executed = rec.topic("/joints/planned"), rec.topic("/joints/executed")
    names = (planned or executed or [{"name": []}])[0]["name"]
    w = csv.writer(out)
    w.writerow(["kind", "t_s", "tick", *names])
    rows = 0
    for kind, msgs in (("planned", planned), ("executed", executed)):
        for m in msgs:
            w.writerow([kind, f"{m['t_s']:.6f}", m["tick"], *(f"{x:.9g}" for x in m["position"])])
            rows += 1
    return rows
