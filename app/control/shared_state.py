"""The control process's published state: one fixed-layout block in shared memory.

The control process is the only writer of the *control* region (joints, motion flags, e-stop
latch, fault, progress, stop epoch, lease, loop heartbeat); the service is the only writer of the
*service* region (its heartbeat). Readers never take a lock: the block is a seqlock. The writer
makes the sequence number odd, writes, and makes it even again; a reader copies the fields
between two reads of the sequence number and retries when it was odd or changed. That is what
ros2_control's RealtimeBuffer gives a real-time loop: the writer never waits for a reader.

Layout (little-endian, offsets in bytes): a float64 array ``f`` over the first
``8 * n_float`` bytes, then fixed-size UTF-8 text fields (fault kind, joint, reason). Times are
``time.monotonic()`` / ``time.perf_counter()`` [s] (both CLOCK_MONOTONIC on Linux, shared by
all processes of the machine).

Units: SI (m, rad, m/s, rad/s, s).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

_TEXT = {"fault_kind": 64, "fault_joint": 64, "fault_reason": 512}

# Scalar slots of the float64 array, after the two joint vectors.
_SCALARS = (
    "seq",            # seqlock sequence number (even: consistent)
    "t_state",        # bridge time of the joint snapshot [s]
    "moving",         # 1.0 while a trajectory runs or a controlled stop decelerates
    "estop",          # 1.0 while the e-stop is latched
    "fault",          # 1.0 while a fault is latched
    "fault_time",     # bridge time of the latched fault [s]
    "exec_id",        # running execution id (0: none)
    "prog_t",         # trajectory time reached [s]
    "prog_duration",  # trajectory duration [s]
    "prog_stopping",  # 1.0 while a controlled stop decelerates
    "stop_epoch",     # number of stops and e-stops the control process has accepted
    "lease_exec",     # execution the armed lease belongs to (0: none)
    "lease_deadline",  # monotonic deadline of the armed lease [s]
    "lease_expired",  # 1.0 once the armed lease ran out (the motion is stopping)
    "heartbeat",      # monotonic time of the control process's last publish [s]
    "ticks",          # control ticks published so far
    "svc_heartbeat",  # monotonic time of the service's last heartbeat [s] (service writes)
    "alive",          # 1.0 while the control process runs; 0.0 once it has shut down
)


@dataclass(frozen=True)
class ControlSnapshot:
    """One consistent read of the control region.

    Attributes:
        t_state: Bridge time of the joint snapshot [s].
        positions: (N,) joint positions [m or rad], bridge order.
        velocities: (N,) joint velocities [m/s or rad/s].
        moving: A trajectory runs or a controlled stop decelerates.
        estop: The e-stop is latched.
        fault: (kind, joint or "", reason, time) of the latched fault, or None.
        exec_id: The running execution's id, or 0.
        prog_t, prog_duration: Progress of the running execution [s].
        prog_stopping: A controlled stop decelerates.
        stop_epoch: Stops and e-stops accepted so far.
        lease_exec: Execution of the armed lease, or 0.
        lease_deadline: Its deadline, time.monotonic() [s].
        lease_expired: The armed lease ran out.
        heartbeat: time.monotonic() of the control process's last publish [s].
        ticks: Control ticks published so far.
        alive: The control process has not shut down.
    """

    t_state: float
    positions: np.ndarray
    velocities: np.ndarray
    moving: bool
    estop: bool
    fault: tuple[str, str, str, float] | None
    exec_id: int
    prog_t: float
    prog_duration: float
    prog_stopping: bool
    stop_epoch: int
    lease_exec: int
    lease_deadline: float
    lease_expired: bool
    heartbeat: float
    ticks: int
    alive: bool


class SharedState:
    """The seqlock block (see the module docstring).

    Args:
        n_joints: Number of joints N.
        name: Name of an existing block to attach to; None creates a new one (the owner
            unlinks it in close()).
    """

    def __init__(self, n_joints: int, name: str | None = None) -> None:
        self.n = int(n_joints)
        self._slot = {k: 2 * self.n + i for i, k in enumerate(_SCALARS)}
        self._n_float = 2 * self.n + len(_SCALARS)
        self._text_off: dict[str, int] = {}
        off = 8 * self._n_float
        for key, size in _TEXT.items():
            self._text_off[key] = off
            off += size
        self.size = off
        self._owner = name is None
        self._shm = shared_memory.SharedMemory(name=name, create=name is None, size=self.size)
        self.name = self._shm.name
        self._f = np.ndarray((self._n_float,), dtype="<f8", buffer=self._shm.buf)
        # The control process has two writer threads (the loop's publish, the command and
        # supervisor threads' set_fields): they take turns; readers never take this lock.
        self._wlock = threading.Lock()
        if self._owner:
            self._f[:] = 0.0

    def close(self) -> None:
        """Detach; the creator also removes the block."""
        self._f = np.zeros(0)  # drop the view before the buffer goes
        try:
            self._shm.close()
        except BufferError:  # a snapshot view still alive somewhere: the OS frees it later
            pass
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass

    # -- writing (control process) ---------------------------------------------------------------
    def publish(self, t_state: float, q: np.ndarray, v: np.ndarray, moving: bool, estop: bool,
                fault: tuple[str, str, str, float] | None,
                progress: tuple[int, float, float, bool] | None) -> None:
        """Write one joint snapshot with its flags (single writer: the control process)."""
        with self._wlock:
            self._publish(t_state, q, v, moving, estop, fault, progress)

    def _publish(self, t_state: float, q: np.ndarray, v: np.ndarray, moving: bool,
                 estop: bool, fault: tuple[str, str, str, float] | None,
                 progress: tuple[int, float, float, bool] | None) -> None:
        f, s = self._f, self._slot
        f[s["seq"]] += 1.0  # odd: being written
        f[: self.n] = q
        f[self.n: 2 * self.n] = v
        f[s["t_state"]] = t_state
        f[s["moving"]] = 1.0 if moving else 0.0
        f[s["estop"]] = 1.0 if estop else 0.0
        if fault is None:
            f[s["fault"]] = 0.0
        else:
            f[s["fault"]] = 1.0
            f[s["fault_time"]] = fault[3]
            self._write_text("fault_kind", fault[0])
            self._write_text("fault_joint", fault[1])
            self._write_text("fault_reason", fault[2])
        if progress is None:
            f[s["exec_id"]] = 0.0
        else:
            f[s["exec_id"]], f[s["prog_t"]], f[s["prog_duration"]] = progress[:3]
            f[s["prog_stopping"]] = 1.0 if progress[3] else 0.0
        f[s["heartbeat"]] = time.monotonic()
        f[s["ticks"]] += 1.0
        f[s["alive"]] = 1.0
        f[s["seq"]] += 1.0  # even: consistent

    def set_fields(self, **values: float) -> None:
        """Write scalar slots (stop_epoch, lease_*, alive) under the seqlock (control writer)."""
        f, s = self._f, self._slot
        with self._wlock:
            f[s["seq"]] += 1.0
            for key, value in values.items():
                f[s[key]] = float(value)
            f[s["seq"]] += 1.0

    def _write_text(self, key: str, text: str) -> None:
        size, off = _TEXT[key], self._text_off[key]
        raw = text.encode("utf-8")[: size - 2]
        buf = self._shm.buf
        assert buf is not None  # the block is open while this object lives
        buf[off: off + 2] = len(raw).to_bytes(2, "little")
        buf[off + 2: off + 2 + len(raw)] = raw

    def _read_text(self, key: str) -> str:
        off = self._text_off[key]
        buf = self._shm.buf
        assert buf is not None
        n = int.from_bytes(bytes(buf[off: off + 2]), "little")
        return bytes(buf[off + 2: off + 2 + min(n, _TEXT[key] - 2)]).decode("utf-8", "replace")

    # -- the service's region ----------------------------------------------------------------------
    def beat_service(self) -> None:
        """The service's heartbeat (single writer: the service). One aligned float64 store,
        atomic on its own, so it needs no sequence number."""
        self._f[self._slot["svc_heartbeat"]] = time.monotonic()

    def service_heartbeat(self) -> float:
        """time.monotonic() of the service's last heartbeat [s] (0 before the first)."""
        return float(self._f[self._slot["svc_heartbeat"]])

    # -- reading (any process, never waits for the writer) ---------------------------------------
    def read(self) -> ControlSnapshot:
        """A consistent snapshot of the control region (retries while the writer writes)."""
        f, s = self._f, self._slot
        for _ in range(10_000):
            seq = f[s["seq"]]
            if seq % 2.0 == 0.0:
                copy = f.copy()
                fault_text = ((self._read_text("fault_kind"), self._read_text("fault_joint"),
                               self._read_text("fault_reason")) if copy[s["fault"]] else None)
                if f[s["seq"]] == seq:
                    break
            time.sleep(0)  # let the writer finish (it holds no lock we could wait on)
        else:  # pragma: no cover - a writer that died mid-write: report what is there
            copy = f.copy()
            fault_text = None
        fault = (None if fault_text is None
                 else (*fault_text, float(copy[s["fault_time"]])))
        return ControlSnapshot(
            t_state=float(copy[s["t_state"]]),
            positions=copy[: self.n],
            velocities=copy[self.n: 2 * self.n],
            moving=bool(copy[s["moving"]]),
            estop=bool(copy[s["estop"]]),
            fault=fault,
            exec_id=int(copy[s["exec_id"]]),
            prog_t=float(copy[s["prog_t"]]),
            prog_duration=float(copy[s["prog_duration"]]),
            prog_stopping=bool(copy[s["prog_stopping"]]),
            stop_epoch=int(copy[s["stop_epoch"]]),
            lease_exec=int(copy[s["lease_exec"]]),
            lease_deadline=float(copy[s["lease_deadline"]]),
            lease_expired=bool(copy[s["lease_expired"]]),
            heartbeat=float(copy[s["heartbeat"]]),
            ticks=int(copy[s["ticks"]]),
            alive=bool(copy[s["alive"]]),
        )
