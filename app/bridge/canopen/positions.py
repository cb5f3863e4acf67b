"""The last known joint positions of the CANopen robot, kept in the data directory, and the
start-up check against them (issue 14, defect 4).

The drives have absolute encoders and are not homed: at start-up 0x6064 (encoder reading plus
the home offset 0x607C written at commissioning) is taken as the joint position. That is only
right if nothing changed while the robot was off: a joint pushed by hand with its brake
released, a replaced motor or encoder, a lost offset. So the bridge keeps each drive's last
known position (``canopen_positions.json``: written when the robot is at rest and at a clean
close, atomically: temp file, fsync, rename, fsync of the directory) and at connect compares
every drive's reported position with it. A joint that moved more than its ``start_tolerance``
(drives.toml), a node id that differs, or a missing or unreadable file refuses the start-up,
naming node and joint, unless an operator has accepted exactly what was refused:

1. The refused start-up writes ``canopen_position_refusal.json`` (what was found per joint).
2. The operator checks the arm and accepts it::

       python3 -m app.bridge.canopen.positions accept --data-dir DIR --operator NAME \\
           --reason "arm checked against the fixture after the motor swap"

   which writes ``canopen_position_ack.json`` (the refusal, the operator, the reason, the time).
3. The next start-up accepts each refused joint only if the acknowledgement covers it and the
   drive still reports the position that was refused (within its tolerance): an arm that moved
   again since is refused again. The acknowledgement is used once (deleted), appended to
   ``canopen_position_acks.jsonl`` (fsynced, append-only), logged as a warning and shown in
   the commissioning report (``position_check``). An acknowledgement the next start-up does
   not need (every joint plausible) is discarded, so it cannot accept a later refusal.

``python3 -m app.bridge.canopen.positions show --data-dir DIR`` prints the stored positions and
a pending refusal.

Positions are kept in counts (what the drive reports): a changed ``home_offset_counts`` or
scale in drives.toml is then a moved joint, to be accepted as such. A joint that moved by less
than its in-position window since the last save is not saved again, so that a slow creep over
many starts, each within the tolerance, adds up against the first position and is caught.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import tempfile
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.bridge.canopen.config import JointDrive
from app.errors import AppError

log = logging.getLogger(__name__)

POSITIONS_FILE = "canopen_positions.json"
REFUSAL_FILE = "canopen_position_refusal.json"
ACK_FILE = "canopen_position_ack.json"
ACK_LOG = "canopen_position_acks.jsonl"
_VERSION = 1


class PositionFileError(AppError):
    """The positions file is missing, unreadable or malformed (the message says which)."""


@dataclass(frozen=True)
class StoredPosition:
    """One joint's last known position: its drive's node id and 0x6064 [counts]."""

    node_id: int
    counts: int


@dataclass(frozen=True)
class JointCheck:
    """The start-up check of one joint.

    Attributes:
        joint, node_id: Which drive.
        reported: The drive's 0x6064 at start-up [counts].
        stored: The last known position [counts], or None (no file, no entry, other node).
        moved: |reported - stored| as a joint motion [m or rad], or None.
        tolerance: The joint's start_tolerance [m or rad].
        problem: Why the start-up would be refused, or None: plausible.
        accepted_by: The operator whose acknowledgement accepted the problem, or None.
    """

    joint: str
    node_id: int
    reported: int
    stored: int | None
    moved: float | None
    tolerance: float
    problem: str | None = None
    accepted_by: str | None = None

    def as_dict(self) -> dict[str, object]:
        """Plain data (JSON types only)."""
        return {"joint": self.joint, "node_id": self.node_id, "reported": self.reported,
                "stored": self.stored, "moved": self.moved, "tolerance": self.tolerance,
                "problem": self.problem, "accepted_by": self.accepted_by}


def _unit(drive: JointDrive) -> tuple[float, str]:
    return (1000.0, "mm") if drive.kind == "prismatic" else (180.0 / math.pi, "deg")


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not every platform opens directories; the rename is then what we have
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` so that a crash leaves the old file or the new one,
    never a torn one: a temp file in the same directory, fsync, rename, fsync of the directory.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class PositionStore:
    """The files of the position check in ``directory`` (the service's data directory)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    @property
    def path(self) -> Path:
        """The positions file."""
        return self.directory / POSITIONS_FILE

    def load(self) -> dict[str, StoredPosition]:
        """The last known positions, by joint.

        Raises:
            PositionFileError: no file, not readable, not JSON, or not the expected layout.
        """
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise PositionFileError(f"no last known positions ({self.path} does not exist)"
                                    ) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise PositionFileError(f"{self.path} is unreadable or corrupt ({exc})") from None
        try:
            if data["version"] != _VERSION:
                raise ValueError(f"version {data['version']!r}")
            out = {}
            for joint, entry in data["joints"].items():
                node, counts = entry["node_id"], entry["counts"]
                if not (isinstance(node, int) and isinstance(counts, int)) or isinstance(
                        node, bool) or isinstance(counts, bool):
                    raise ValueError(f"{joint}: node_id and counts must be integers")
                out[str(joint)] = StoredPosition(node, counts)
            return out
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise PositionFileError(f"{self.path} is corrupt (not the layout it should have: "
                                    f"{exc})") from None

    def save(self, positions: Mapping[str, StoredPosition], why: str) -> None:
        """Write the positions atomically (``why``: at rest, at close, ...)."""
        write_atomic(self.path, {
            "version": _VERSION, "saved_at": _now(), "why": why,
            "joints": {j: {"node_id": p.node_id, "counts": p.counts}
                       for j, p in positions.items()}})

    # -- refusal and acknowledgement ---------------------------------------------------------
    def write_refusal(self, checks: Sequence[JointCheck]) -> None:
        """Keep what a refused start-up found, for ``accept``."""
        write_atomic(self.directory / REFUSAL_FILE, {
            "version": _VERSION, "refused_at": _now(),
            "joints": [c.as_dict() for c in checks if c.problem is not None]})

    def acknowledge(self, operator: str, reason: str) -> dict[str, Any]:
        """Turn the pending refusal into an acknowledgement by ``operator`` (used once by the
        next start-up); returns it.

        Raises:
            PositionFileError: no pending refusal, or it is unreadable.
            ValueError: empty operator or reason.
        """
        if not operator.strip() or not reason.strip():
            raise ValueError("an acknowledgement needs the operator's name and a reason")
        path = self.directory / REFUSAL_FILE
        try:
            refusal = json.loads(path.read_text(encoding="utf-8"))
            joints = refusal["joints"]
        except FileNotFoundError:
            raise PositionFileError(f"no refused start-up to accept ({path} does not exist)"
                                    ) from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise PositionFileError(f"{path} is unreadable ({exc})") from None
        ack = {"version": _VERSION, "operator": operator.strip(), "reason": reason.strip(),
               "acknowledged_at": _now(), "refused_at": refusal.get("refused_at"),
               "joints": joints}
        write_atomic(self.directory / ACK_FILE, ack)
        return ack

    def pending_ack(self) -> dict[str, Any] | None:
        """The operator's acknowledgement waiting for the next start-up, or None (also when it
        is unreadable: then nothing is accepted, and the refusal says so)."""
        path = self.directory / ACK_FILE
        try:
            ack = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(ack["operator"], str) or not isinstance(ack["joints"], list):
                raise ValueError("layout")
            return ack
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("CANopen position check: acknowledgement %s is unreadable (%s); "
                      "ignored", path, exc)
            return None

    def discard_ack(self) -> None:
        """Delete an acknowledgement (and its refusal) that was not needed."""
        (self.directory / ACK_FILE).unlink(missing_ok=True)
        (self.directory / REFUSAL_FILE).unlink(missing_ok=True)

    def consume_ack(self, ack: Mapping[str, Any], accepted: Sequence[JointCheck]) -> None:
        """Record that ``ack`` accepted ``accepted`` (append-only log, fsynced), then delete it
        and the refusal it answered."""
        entry = {"used_at": _now(), "operator": ack["operator"], "reason": ack.get("reason"),
                 "acknowledged_at": ack.get("acknowledged_at"),
                 "accepted": [c.as_dict() for c in accepted]}
        self.directory.mkdir(parents=True, exist_ok=True)
        with open(self.directory / ACK_LOG, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        (self.directory / ACK_FILE).unlink(missing_ok=True)
        (self.directory / REFUSAL_FILE).unlink(missing_ok=True)
        _fsync_dir(self.directory)


def check_positions(drives: Sequence[JointDrive], reported: Sequence[int],
                    store: PositionStore) -> tuple[JointCheck, ...]:
    """Compare each drive's reported 0x6064 [counts] with its last known position; a check
    with ``problem`` set would refuse the start-up."""
    try:
        stored: dict[str, StoredPosition] | None = store.load()
        file_problem = ""
    except PositionFileError as exc:
        stored, file_problem = None, str(exc)
    out = []
    for d, counts in zip(drives, reported, strict=True):
        k, unit = _unit(d)
        entry = stored.get(d.joint) if stored is not None else None
        if stored is None:
            out.append(JointCheck(d.joint, d.node_id, counts, None, None, d.start_tolerance,
                                  f"{file_problem}: the position cannot be checked"))
        elif entry is None:
            out.append(JointCheck(d.joint, d.node_id, counts, None, None, d.start_tolerance,
                                  f"no last known position in {store.path}"))
        elif entry.node_id != d.node_id:
            out.append(JointCheck(
                d.joint, d.node_id, counts, None, None, d.start_tolerance,
                f"the last known position is of node {entry.node_id}, not {d.node_id}"))
        else:
            moved = abs(counts - entry.counts) / abs(d.scale)
            problem = None
            if moved > d.start_tolerance:
                problem = (f"moved {moved * k:.4g} {unit} while off (last known "
                           f"{entry.counts} counts, now {counts}; tolerance "
                           f"{d.start_tolerance * k:.4g} {unit})")
            out.append(JointCheck(d.joint, d.node_id, counts, entry.counts, moved,
                                  d.start_tolerance, problem))
    return tuple(out)


def apply_ack(checks: Sequence[JointCheck], drives: Sequence[JointDrive],
              ack: Mapping[str, Any] | None) -> tuple[JointCheck, ...]:
    """The checks with every problem the operator's acknowledgement covers accepted: the same
    joint and node, still at the position that was refused (within the joint's tolerance)."""
    if ack is None:
        return tuple(checks)
    covered: dict[str, Mapping[str, Any]] = {}
    for entry in ack.get("joints", []):
        if isinstance(entry, dict) and isinstance(entry.get("joint"), str):
            covered[entry["joint"]] = entry
    scale = {d.joint: abs(d.scale) for d in drives}
    out = []
    for c in checks:
        entry = covered.get(c.joint)
        if (c.problem is not None and entry is not None and entry.get("node_id") == c.node_id
                and isinstance(entry.get("reported"), int)
                and abs(c.reported - entry["reported"]) / scale[c.joint] <= c.tolerance):
            out.append(JointCheck(c.joint, c.node_id, c.reported, c.stored, c.moved,
                                  c.tolerance, c.problem, accepted_by=str(ack["operator"])))
        else:
            out.append(c)
    return tuple(out)


def refusal_message(checks: Sequence[JointCheck], store: PositionStore,
                    ack: Mapping[str, Any] | None) -> str:
    """The start-up refusal: every joint not plausible, and how to accept it."""
    grouped: dict[str, list[str]] = {}  # a problem of the file is the same for every joint
    for c in checks:
        if c.problem is not None and c.accepted_by is None:
            grouped.setdefault(c.problem, []).append(f"node {c.node_id} ({c.joint})")
    lines = "; ".join(f"{', '.join(who)}: {problem}" for problem, who in grouped.items())
    unmatched = (" The acknowledgement on file does not cover these (another joint, or the "
                 "arm moved again since it was refused)." if ack is not None else "")
    return (f"start-up position not plausible, not enabled: {lines}.{unmatched} Check the arm; "
            "to accept the positions found, run: python3 -m app.bridge.canopen.positions "
            f"accept --data-dir {store.directory} --operator NAME --reason TEXT")


class PositionSaver:
    """Writes the positions off the control loop (fsync takes milliseconds): the loop submits
    the latest at-rest positions, a thread writes the newest one."""

    def __init__(self, store: PositionStore) -> None:
        self.store = store
        self._cond = threading.Condition()
        self._pending: tuple[dict[str, StoredPosition], str] | None = None
        self._quit = False
        self._busy = False
        self._thread = threading.Thread(target=self._run, name="canopen-positions",
                                        daemon=True)
        self._thread.start()

    def submit(self, positions: Mapping[str, StoredPosition], why: str) -> None:
        """Queue ``positions`` (a newer submission replaces one not yet written)."""
        with self._cond:
            self._pending = (dict(positions), why)
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._quit:
                    self._cond.wait()
                if self._pending is None:
                    return
                item, self._pending = self._pending, None
                self._busy = True
            try:
                self.store.save(*item)
            except OSError as exc:  # a full disk must not stop the robot; the next start refuses
                log.error("CANopen: saving the joint positions to %s failed: %s",
                          self.store.path, exc)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def flush(self, timeout: float = 2.0) -> bool:
        """Block until every submission is written; False on timeout [s]."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy,
                                       timeout)

    def close(self) -> None:
        """Write what is pending, then end the thread."""
        with self._cond:
            self._quit = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)


def main(argv: list[str] | None = None) -> int:
    """``show`` the stored positions and a pending refusal, or ``accept`` the refusal."""
    parser = argparse.ArgumentParser(prog="python3 -m app.bridge.canopen.positions",
                                     description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("show", "accept"):
        p = sub.add_parser(name)
        p.add_argument("--data-dir", type=Path, required=True,
                       help="the service's data directory (MANDIBLE_DATA_DIR)")
        if name == "accept":
            p.add_argument("--operator", required=True, help="who checked the arm")
            p.add_argument("--reason", required=True, help="what was checked, and why")
    args = parser.parse_args(argv)
    store = PositionStore(args.data_dir)
    if args.command == "accept":
        try:
            ack = store.acknowledge(args.operator, args.reason)
        except (PositionFileError, ValueError) as exc:
            print(f"not accepted: {exc}", file=sys.stderr)
            return 1
        for j in ack["joints"]:
            print(f"accepted for the next start-up: node {j['node_id']} ({j['joint']}) at "
                  f"{j['reported']} counts: {j['problem']}")
        print(f"by {ack['operator']}: {ack['reason']}")
        return 0
    try:
        for joint, stored in store.load().items():
            print(f"{joint}: node {stored.node_id}, {stored.counts} counts")
    except PositionFileError as exc:
        print(exc)
    refusal = store.directory / REFUSAL_FILE
    if refusal.exists():
        print(f"pending refusal ({refusal}):\n{refusal.read_text(encoding='utf-8')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
