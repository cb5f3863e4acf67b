"""Record one execution as an MCAP file: the plan, the scene, the planned and the executed
joint trajectories, the tool pose, and the events.

The recorder lives in the service process and never touches the control loop: a thread of
its own reads the control process's shared state (app.control.shared_state) at up to
:data:`SAMPLE_HZ` and writes each new tick it sees (its ``tick`` counter shows the ticks in
between; nothing is interpolated). Messages are written as they come
(MCAP chunks of :data:`CHUNK_BYTES`, flushed), so a recording of a service that died part-way
is readable up to its last chunk. The tool poses are the URDF FK of the executed joints at
:data:`TOOL_POSE_HZ`.

Time stamps: MCAP ``log_time`` is wall-clock UTC [ns], mapped from the bridge's monotonic
clock once at the start; each joint message also carries ``t_s``, the time since the
execution started [s], and ``tick``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import numpy as np
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

from app.recordings.schemas import CHANNELS, LEVELS

log = logging.getLogger(__name__)

TOOL_POSE_HZ = 20.0
"""Rate of the ``/tool_pose`` samples (and always the last one): each is an FK of the arm,
about 1 ms of Python in the service process, so not every control tick; computed as the
samples come (spread over the motion), never in a burst after it, when the service is
answering the stop and telemetry must show the arm at rest."""
SAMPLE_HZ = 100.0
"""Executed joints are sampled at up to this rate (each new control tick at most once; the
``tick`` field shows the ticks in between). A thread of the service's process polling at the
control rate (200 Hz on the simulator) cost the service enough to slow its telemetry under
load; 100 Hz keeps every CANopen tick and every other simulator tick."""
CHUNK_BYTES = 64 * 1024
"""MCAP chunk size: what a crash of the service can lose at most."""
PROFILE = "mandible.execution.v1"
"""The MCAP profile of these recordings (in the header; app.recordings.store checks it)."""


class Snapshot(Protocol):
    """What the recorder reads of the control state (app.control.shared_state.ControlSnapshot)."""

    t_state: float
    positions: np.ndarray
    velocities: np.ndarray
    moving: bool
    exec_id: int
    prog_t: float
    ticks: int


@dataclass(frozen=True)
class RecordingStart:
    """What a recording starts from.

    Attributes:
        execution_id: The control process's id of the execution.
        plan_id, plan_hash, arm: The plan executed.
        joint_names: The arm's six active joints J1..J6 (the columns below).
        plan: The plan as JSON-able data, SI units (see :func:`jsonable`).
        scene: The scene at the start: other arms' joints, zones (JSON-able, SI).
        planned_times: (K,) [s] of the planned trajectory, from 0.
        planned_positions: (K, 6) [m for J1, rad].
        planned_velocities: (K, 6) [m/s, rad/s].
    """

    execution_id: int
    plan_id: str
    plan_hash: str
    arm: str
    joint_names: tuple[str, ...]
    plan: Mapping[str, Any]
    scene: Mapping[str, Any]
    planned_times: np.ndarray
    planned_positions: np.ndarray
    planned_velocities: np.ndarray


def jsonable(value: Any) -> Any:
    """``value`` as JSON data: dataclasses and mappings as objects, arrays and tuples as lists,
    datetimes as ISO text, pydantic models by ``model_dump``; NaN and infinities as None."""
    if hasattr(value, "model_dump"):
        return jsonable(value.model_dump(mode="json"))
    if hasattr(value, "__dataclass_fields__"):
        return {k: jsonable(getattr(value, k)) for k in value.__dataclass_fields__}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, str | int | bool) or value is None:
        return value
    if hasattr(value, "isoformat"):
        return value.isoformat()
    return str(value)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class ExecutionRecording:
    """One open recording file (thread-safe); made by :class:`Recorder`."""

    def __init__(self, path: Path, start: RecordingStart, all_names: tuple[str, ...],
                 snapshot: Callable[[], Snapshot], period_s: float,
                 tool_pose: Callable[[Mapping[str, float]], np.ndarray]) -> None:
        self.path = path
        self.start = start
        self._names = all_names
        self._cols = [all_names.index(n) for n in start.joint_names]
        self._snapshot = snapshot
        self._period = period_s
        self._tool_pose = tool_pose
        self._lock = threading.Lock()
        self._file: BinaryIO = path.open("wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="mandible-robot app.recordings")
        self._channels: dict[str, int] = {}
        for topic, schema in CHANNELS.items():
            sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
        self._wall_minus_mono = time.time() - time.monotonic()
        self._t0_state: float | None = None
        self._last_pose_t = -math.inf
        self._executed: list[tuple[int, float, np.ndarray]] = []  # (tick, t_state, q (N,))
        self._ended = threading.Event()
        self._settle = True  # after the end, sample on until the arm is at rest
        self._closed = False
        self._end: tuple[str, str] | None = None
        now = time.time_ns()
        self._write("/plan", now, {"kind": "plan", "body": jsonable(start.plan)})
        self._write("/scene", now, {"kind": "scene", "body": jsonable(start.scene)})
        for t, q, v in zip(start.planned_times, start.planned_positions,
                           start.planned_velocities, strict=True):
            self._write("/joints/planned", now + int(float(t) * 1e9), {
                "t_s": float(t), "tick": -1, "name": list(start.joint_names),
                "position": [float(x) for x in q], "velocity": [float(x) for x in v]})
        self.event("start", f"execution {start.execution_id} of plan {start.plan_id} started",
                   {"plan_hash": start.plan_hash, "arm": start.arm})
        self._thread = threading.Thread(target=self._sample, name="recorder", daemon=True)
        self._thread.start()

    # -- writing ----------------------------------------------------------------------------
    def _write(self, topic: str, log_ns: int, message: dict[str, Any]) -> None:
        body = {"timestamp": _stamp(log_ns), **message}
        with self._lock:
            if self._closed:
                return
            self._writer.add_message(channel_id=self._channels[topic], log_time=log_ns,
                                     publish_time=log_ns, data=json.dumps(body).encode())

    def _wall_ns(self, t_mono: float) -> int:
        return int((t_mono + self._wall_minus_mono) * 1e9)

    def event(self, kind: str, message: str, detail: Mapping[str, Any] | None = None) -> None:
        """Record an event (``start``, ``stop``, ``estop``, ``lease_expired``, ``fault``,
        ``end``, ...) now."""
        self._write("/events", time.time_ns(), {
            "level": LEVELS.get(kind, 2), "message": message, "name": kind, "file": "",
            "line": 0, "detail": jsonable(dict(detail or {}))})

    # -- sampling -----------------------------------------------------------------------------
    def _sample(self) -> None:
        """Write every new tick of this execution, then the ticks until the arm is at rest
        after its end; then the tool poses and the end event; close."""
        last_tick = -1
        try:
            while True:
                snap = self._snapshot()
                mine = snap.exec_id == self.start.execution_id
                if snap.ticks != last_tick and (mine or self._t0_state is not None):
                    last_tick = snap.ticks
                    self._take(snap, mine)
                if self._ended.is_set() and (not self._settle or (
                        not snap.moving and snap.exec_id != self.start.execution_id)):
                    break
                time.sleep(max(self._period, 1.0 / SAMPLE_HZ))
        except Exception:  # a broken read ends the sampling, not the service
            log.exception("recording %s: sampling failed", self.path.name)
        finally:
            self._finish()

    def _take(self, snap: Snapshot, mine: bool) -> None:
        if self._t0_state is None:
            self._t0_state = snap.t_state - (snap.prog_t if mine else 0.0)
        q = np.array(snap.positions, dtype=float)
        v = np.array(snap.velocities, dtype=float)
        self._executed.append((snap.ticks, snap.t_state, q))
        self._write("/joints/executed", self._wall_ns(snap.t_state), {
            "t_s": snap.t_state - self._t0_state, "tick": int(snap.ticks),
            "name": list(self.start.joint_names),
            "position": [float(q[c]) for c in self._cols],
            "velocity": [float(v[c]) for c in self._cols]})
        if snap.t_state - self._last_pose_t >= 1.0 / TOOL_POSE_HZ:
            self._pose(snap.t_state, q)

    def _pose(self, t_state: float, q: np.ndarray) -> None:
        """Write the tool pose of the joints ``q`` (N,) at ``t_state`` (one FK, ~1 ms)."""
        self._last_pose_t = t_state
        T = self._tool_pose(dict(zip(self._names, q.tolist(), strict=True)))
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        p = T[:3, 3]
        self._write("/tool_pose", self._wall_ns(t_state), {
            "frame_id": "robot", "child": f"{self.start.arm}_tool", "pose": {
                "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                "orientation": {"x": float(x), "y": float(y), "z": float(z),
                                "w": float(w)}}})

    def _finish(self) -> None:
        try:
            if self._executed and self._last_pose_t != self._executed[-1][1]:
                self._pose(self._executed[-1][1], self._executed[-1][2])  # the last sample's
        except Exception:
            log.exception("recording %s: the last tool pose failed", self.path.name)
        outcome, reason = self._end or ("unknown", "the recording ended without an outcome")
        self.event("end", f"execution {self.start.execution_id} ended: {outcome}"
                   + (f" ({reason})" if reason else ""),
                   {"outcome": outcome, "reason": reason, "samples": len(self._executed)})
        with self._lock:
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()
        log.info("recording %s: %d executed samples", self.path.name, len(self._executed))

    def end(self, outcome: str, reason: str = "", settle: bool = True) -> None:
        """The execution ended: sample until the arm is at rest (unless not ``settle``), then
        close (asynchronously)."""
        self._end = (outcome, reason)
        self._settle = settle
        self._ended.set()

    def wait_closed(self, timeout_s: float) -> bool:
        """Wait until the file is complete; False on time-out."""
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


class Recorder:
    """Makes the recordings of one service, in ``directory``; at most one open at a time.

    Args:
        directory: Where the ``.mcap`` files go (created).
        all_names: The N active joints in the bridge's order (the snapshot's layout).
        snapshot: Reads the control state (ControlClient.snapshot).
        period_s: The control period [s].
        tool_pose: Joint name -> value (all joints) to the moving arm's tool transform
            (4, 4); the service passes the URDF FK.
    """

    def __init__(self, directory: Path, all_names: tuple[str, ...],
                 snapshot: Callable[[], Snapshot], period_s: float,
                 tool_pose: Callable[[str, Mapping[str, float]], np.ndarray]) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._names = all_names
        self._snapshot = snapshot
        self._period = period_s
        self._tool_pose = tool_pose
        self._current: ExecutionRecording | None = None

    def name_for(self, plan_id: str) -> str:
        """A new file name for an execution of ``plan_id``: ``<UTC time>_<plan id>.mcap``."""
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        name = f"{stamp}_{plan_id}.mcap"
        k = 1
        while (self.directory / name).exists():
            k += 1
            name = f"{stamp}_{plan_id}_{k}.mcap"
        return name

    def begin(self, name: str, start: RecordingStart) -> ExecutionRecording | None:
        """Open ``name`` and start recording; None (logged) when the file cannot be written:
        a recording never stops a motion."""
        try:
            arm = start.arm
            rec = ExecutionRecording(self.directory / name, start, self._names,
                                     self._snapshot, self._period,
                                     lambda values: self._tool_pose(arm, values))
        except Exception:
            log.exception("recording %s could not be started", name)
            return None
        self._current = rec
        return rec

    @property
    def current(self) -> ExecutionRecording | None:
        """The recording of the running execution, or None."""
        return self._current

    def event(self, kind: str, message: str, detail: Mapping[str, Any] | None = None) -> None:
        """An event for the open recording, if any."""
        rec = self._current
        if rec is not None:
            rec.event(kind, message, detail)

    def close(self, timeout_s: float = 5.0) -> None:
        """End the open recording (the service stops) and wait for its file."""
        rec, self._current = self._current, None
        if rec is not None:
            # Not waiting for rest: the control process halts the robot after the service.
            rec.end("service_stopped", "the service stopped during the execution", settle=False)
            rec.wait_closed(timeout_s)

    def end(self, execution_id: int, outcome: str, reason: str = "") -> None:
        """The execution ``execution_id`` ended."""
        rec = self._current
        if rec is not None and rec.start.execution_id == execution_id:
            self._current = None
            rec.end(outcome, reason)
