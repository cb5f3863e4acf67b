"""ControlClient: the service's handle on the control process, itself a RobotBridge.

The motion service commands the robot through this class exactly as it would a bridge in its
own process, but the bridge runs in the control process (app.control.core):

* ``read_state()`` and ``progress()`` read the shared-memory block (app.control.shared_state):
  no lock, no round trip, never waiting for planning or for the control loop;
* ``stop()``, ``estop()`` and ``renew()`` go over their own pipe, answered by a thread of the
  control process that does nothing else;
* ``execute()``, the resets and the queries go over a second pipe;
* a reader thread delivers the control process's events to the listeners (the service), and a
  heartbeat thread beats the service's heartbeat in shared memory for the control process's
  supervisor.

When the control process dies, stops publishing or stops answering, the client latches a
``control_lost`` fault (a FAULT event to the listeners): the service then reports FAULT and
every command is refused, since nothing commands the robot any more.

``mode="thread"`` runs the same ControlCore in a thread of this process instead, with the same
pipes and shared memory; only tests that must reach the simulated CANopen drives use it
(``local_bridge``).

Units: SI (m, rad, s).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import threading
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from app.bridge import base
from app.bridge import errors as berr
from app.bridge.base import (
    BridgeEvent,
    EventKind,
    ExecutionProgress,
    ExecutionResult,
    Fault,
    JointStates,
    RobotBridge,
    TrackingLimits,
)
from app.bridge.errors import FaultLatched, NotConnected
from app.control import errors as cerr
from app.control.bridge_factory import BridgeSpec
from app.control.core import ControlCore, ControlOptions
from app.control.shared_state import SharedState
from app.core.processes import PROCESS_CONTEXT

log = logging.getLogger(__name__)


_ERRORS: dict[str, type[Exception]] = {
    **{name: cls for name, cls in vars(berr).items()
       if isinstance(cls, type) and issubclass(cls, berr.BridgeError)},
    **{name: cls for name, cls in vars(cerr).items()
       if isinstance(cls, type) and issubclass(cls, berr.BridgeError)},
    "ValueError": ValueError, "KeyError": KeyError, "TypeError": TypeError,
    "AttributeError": AttributeError,
}

SAFETY_TIMEOUT_S = 1.0
"""A stop, e-stop or renewal unanswered for this long [s] means the control process is lost."""

STALE_AFTER_S = 1.0
"""No published tick for this long [s] while the process lives: its loop is stuck (lost)."""


def _raise(reply: tuple[Any, ...]) -> Any:
    if reply[0] == "ok":
        return reply[1]
    cls = _ERRORS.get(reply[1], cerr.ControlError)
    raise cls(reply[2])


class ControlClient(RobotBridge):
    """The control process as a RobotBridge (see the module docstring).

    Args:
        spec: The bridge the control process builds.
        joint_names: The N active joints, in the bridge's order (the layout of the shared
            block; checked against the bridge's own list at connect()).
        options: Control-process options.
        mode: ``"process"`` (default) or ``"thread"`` (tests that reach the bridge itself).
        start_timeout_s: Longest wait for the bridge to come up [s].
    """

    def __init__(self, spec: BridgeSpec, joint_names: Sequence[str],
                 options: ControlOptions | None = None,
                 mode: Literal["process", "thread"] = "process",
                 start_timeout_s: float = 60.0) -> None:
        super().__init__()
        self.spec = spec
        self.options = options or ControlOptions()
        self.mode = mode
        self._names = tuple(joint_names)
        self._start_timeout = start_timeout_s
        self._period = 0.0
        self._tracking: TrackingLimits | None = None
        self._shm: SharedState | None = None
        self._proc: Any = None
        self._core: ControlCore | None = None
        self._core_thread: threading.Thread | None = None
        self._safety: Connection | None = None
        self._commands: Connection | None = None
        self._events: Connection | None = None
        self._front_door: Connection | None = None
        self._safety_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self._quit = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lost: Fault | None = None
        self._lost_lock = threading.Lock()
        self._cond = threading.Condition()
        self._running: int | None = None
        self._last_result: ExecutionResult | None = None
        self._control_listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self._commissioning: dict[str, Any] | None = None

    # -- life cycle ------------------------------------------------------------------------------
    def connect(self) -> None:
        """Start the control process and wait until its bridge is connected.

        Raises:
            ControlError: the bridge could not be built or connected (the message says why),
                or it did not come up within the start timeout.
        """
        if self._shm is not None:
            return
        self._shm = SharedState(len(self._names))
        pairs = [PROCESS_CONTEXT.Pipe() if self.mode == "process" else multiprocessing.Pipe()
                 for _ in range(5)]
        (self._safety, safety_far), (self._commands, commands_far), \
            (self._events, events_far), (ready, ready_far), \
            (self._front_door, front_door_far) = pairs
        if self.mode == "process":
            from app.control.process import control_main

            self._proc = PROCESS_CONTEXT.Process(
                target=control_main, name="mandible-control",
                args=(self.spec, self.options, self._shm.name, len(self._names), safety_far,
                      commands_far, events_far, ready_far, front_door_far))
            self._proc.start()
            for far in (safety_far, commands_far, events_far, ready_far, front_door_far):
                far.close()  # ours are the near ends; the pipes close when the process dies
        else:
            from app.control.bridge_factory import make_bridge

            core = self._core = ControlCore(make_bridge(self.spec), self._shm, safety_far,
                                            commands_far, events_far, self.options,
                                            front_door_far)

            def announce(exc: BaseException | None) -> None:
                ready_far.send(("ok", None) if exc is None else
                               ("err", type(exc).__name__, str(exc)))

            t = threading.Thread(target=core.run, args=(announce,), name="control-core",
                                 daemon=True)
            t.start()
            self._core_thread = t
        try:
            if not ready.poll(self._start_timeout):
                raise cerr.ControlError(
                    f"the control process did not connect its bridge within "
                    f"{self._start_timeout:g} s")
            _raise(ready.recv())
            names, self._period = self._call("info")
            self._tracking = self._call("tracking")
        except (cerr.ControlError, EOFError, OSError, berr.BridgeError, ValueError) as exc:
            self._teardown()
            if isinstance(exc, berr.BridgeError | ValueError):
                raise
            raise cerr.ControlError(f"the control process failed to start: {exc}") from None
        finally:
            ready.close()
        if tuple(names) != self._names:
            self._teardown()
            raise cerr.ControlError("the bridge's joints differ from the expected layout")
        self._shm.beat_service()
        for name, target in (("control-events", self._read_events),
                             ("control-heartbeat", self._beat)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        """Halt the robot, end the control process and detach; idempotent."""
        if self._shm is None:
            return
        self._quit.set()
        if self._lost is None:
            try:
                self._call("shutdown", timeout=5.0)
            except (berr.BridgeError, OSError, EOFError):
                pass
        self._teardown()

    def _teardown(self) -> None:
        self._quit.set()
        if self._proc is not None:
            self._proc.join(timeout=10.0)
            if self._proc.is_alive():
                log.error("control process did not exit; terminating it")
                self._proc.terminate()
                self._proc.join(timeout=5.0)
        if self._core_thread is not None:
            if self._core is not None:
                self._core.shutdown()
            self._core_thread.join(timeout=10.0)
        for conn in (self._safety, self._commands, self._events, self._front_door):
            if conn is not None:
                conn.close()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        if self._shm is not None:
            self._shm.close()
            self._shm = None

    @property
    def pid(self) -> int | None:
        """The control process's pid (None in thread mode or before connect())."""
        return self._proc.pid if self._proc is not None else None

    @property
    def front_door_link(self) -> Connection:
        """The pipe end for the front door's stop and e-stop (tagged ``(tag, op)`` requests,
        ``(tag, reply)`` answers; app.gateway.desk), handed to each front door process."""
        if self._front_door is None:
            raise NotConnected("front_door_link before connect() or after close()")
        return self._front_door

    @property
    def local_bridge(self) -> RobotBridge:
        """The bridge itself, in thread mode only (tests reach the simulated drives)."""
        if self._core is None:
            raise RuntimeError("local_bridge exists only in thread mode")
        return self._core.bridge

    # -- calls -----------------------------------------------------------------------------------
    def _call(self, op: str, *args: Any, timeout: float = 10.0, safety: bool = False) -> Any:
        conn = self._safety if safety else self._commands
        lock = self._safety_lock if safety else self._command_lock
        if conn is None or self._shm is None:
            raise NotConnected(f"{op}() before connect() or after close()")
        with lock:
            if self._lost is not None:
                raise cerr.ControlLost(self._lost.reason)
            try:
                conn.send((op, *args))
                if not conn.poll(timeout):
                    self._lose(f"the control process did not answer {op!r} within "
                               f"{timeout:g} s")
                    raise cerr.ControlLost(self._lost.reason if self._lost else op)
                reply = conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                self._lose(f"the control process is gone ({type(exc).__name__})")
                raise cerr.ControlLost("the control process is gone") from None
        return _raise(reply)

    def _lose(self, reason: str) -> None:
        """Latch the control_lost fault once and tell the listeners."""
        with self._lost_lock:
            if self._lost is not None:
                return
            self._lost = Fault("control_lost", None, f"control process lost: {reason}",
                               time.perf_counter())
        log.error("%s", self._lost.reason)
        with self._cond:
            running, self._running = self._running, None
            if running is not None:
                self._last_result = ExecutionResult(running, base.Outcome.FAULT,
                                                    self._lost.reason, self._lost,
                                                    self._lost.time)
            self._cond.notify_all()
        events = [BridgeEvent(EventKind.FAULT, self._lost.time, running, self._lost.reason,
                              self._lost)]
        if running is not None:
            events.append(BridgeEvent(EventKind.EXECUTION_ENDED, self._lost.time, running,
                                      self._lost.reason, self._lost, self._last_result))
        self._emit(events)

    @property
    def lost(self) -> Fault | None:
        """The control_lost fault, once the control process is gone."""
        return self._lost

    # -- threads ---------------------------------------------------------------------------------
    def _read_events(self) -> None:
        conn = self._events
        assert conn is not None
        while not self._quit.is_set():
            try:
                if not conn.poll(0.1):
                    self._check_alive()
                    continue
                message = conn.recv()
            except (EOFError, OSError):
                if not self._quit.is_set():
                    self._lose("its event pipe closed")
                return
            try:
                self._dispatch(message)
            except Exception:  # a broken listener must not end event delivery
                log.exception("control event %r", message[:1])

    def _check_alive(self) -> None:
        if self._lost is not None or self._quit.is_set() or self._shm is None:
            return
        if self._proc is not None and not self._proc.is_alive():
            self._lose(f"it exited (exit code {self._proc.exitcode})")
            return
        snap = self._shm.read()
        if snap.alive and time.monotonic() - snap.heartbeat > STALE_AFTER_S:
            self._lose(f"its control loop published nothing for {STALE_AFTER_S:g} s")

    def _dispatch(self, message: tuple[Any, ...]) -> None:
        kind = message[0]
        if kind == "bridge":
            event: BridgeEvent = message[1]
            if event.kind is EventKind.COMMISSIONED:
                self._commissioning = dict(event.detail or {})  # GET /api/bridge shows it
                return
            if event.kind is EventKind.EXECUTION_ENDED and event.result is not None:
                with self._cond:
                    if self._running == event.result.execution_id:
                        self._running = None
                    self._last_result = event.result
                    self._cond.notify_all()
            self._emit([event])
        elif kind == "lease_expired":
            _, exec_id, since, timeout = message
            self._emit([BridgeEvent(EventKind.STOPPING, time.perf_counter(), exec_id,
                                    f"lease_expired after {since:.3f} s (timeout {timeout} s)")])
            for listener in list(self._control_listeners):
                listener("lease_expired", {"execution_id": exec_id,
                                           "since_last_renewal_s": since, "timeout_s": timeout})
        elif kind == "service_silent":
            _, exec_id, silent = message
            for listener in list(self._control_listeners):
                listener("service_silent", {"execution_id": exec_id, "silent_s": silent})

    def _beat(self) -> None:
        while not self._quit.wait(0.05):
            shm = self._shm
            if shm is None:
                return
            shm.beat_service()

    # -- control-process listeners ---------------------------------------------------------------
    def add_control_listener(self, listener: Callable[[str, dict[str, Any]], None]) -> None:
        """``listener(kind, detail)`` for ``lease_expired`` and ``service_silent`` (on the
        event thread; keep it short)."""
        self._control_listeners.append(listener)

    # -- state -----------------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def control_period(self) -> float:
        return self._period

    def read_state(self) -> JointStates:
        shm = self._shm
        if shm is None:
            raise NotConnected("read_state() before connect() or after close()")
        snap = shm.read()
        fault = self._lost
        if fault is None and snap.fault is not None:
            kind, joint, reason, t = snap.fault
            fault = Fault(kind, joint or None, reason, t)
        return JointStates(
            time=snap.t_state,
            positions=MappingProxyType(dict(zip(self._names, snap.positions.tolist(),
                                                strict=True))),
            velocities=MappingProxyType(dict(zip(self._names, snap.velocities.tolist(),
                                                 strict=True))),
            moving=snap.moving and self._lost is None,
            fault=fault,
            estop_latched=snap.estop,
        )

    def snapshot(self) -> Any:
        """The raw shared-memory snapshot (stop epoch, lease, heartbeat; see ControlSnapshot)."""
        if self._shm is None:
            raise NotConnected("snapshot() before connect() or after close()")
        return self._shm.read()

    def stop_epoch(self) -> int:
        """Stops and e-stops the control process has accepted so far."""
        return int(self.snapshot().stop_epoch)

    def tracking_limits(self) -> TrackingLimits:
        """The bridge's following-error windows, trip delay and halt deceleration (read once
        at connect(): they come from its configuration)."""
        if self._tracking is None:
            raise NotConnected("tracking_limits() before connect()")
        return self._tracking

    def faults(self) -> tuple[Fault, ...]:
        if self._lost is not None:
            return (self._lost,)
        return tuple(self._call("faults"))

    def progress(self) -> ExecutionProgress | None:
        snap = self.snapshot()
        if snap.exec_id == 0 or self._lost is not None:
            return None
        return ExecutionProgress(snap.exec_id, snap.prog_t, snap.prog_duration,
                                 snap.prog_stopping)

    def commissioning_report(self) -> dict[str, Any] | None:
        """The hardware bridge's start-up report (plain data), sent by the control process
        right after its bridge connected; None for the simulator, or before it arrived."""
        return self._commissioning

    def loop_stats(self) -> Any:
        """The control loop's timing (app.bridge.streaming.LoopStats)."""
        return self._call("loop_stats")

    def gc_report(self) -> dict[str, Any]:
        """The control process's collector figures (app.core.gc_pauses.GcReport.as_dict)."""
        return dict(self._call("gc"))

    # -- motion ----------------------------------------------------------------------------------
    def execute(self, trajectory_times: np.ndarray, positions: np.ndarray,
                joint_names: Sequence[str], *, lease_timeout: float | None = None,
                expected_epoch: int | None = None,
                tag: dict[str, Any] | None = None) -> int:
        """RobotBridge.execute, plus: arm a lease of ``lease_timeout`` [s] that the control
        process watches; refuse with StopRequested if a stop was accepted since
        ``expected_epoch``; ``tag`` (plan id, arm, hash) names the motion in the records the
        control process writes itself."""
        if lease_timeout is not None and not (math.isfinite(lease_timeout)
                                              and lease_timeout > 0):
            raise ValueError(f"lease_timeout must be > 0, got {lease_timeout}")
        with self._cond:  # an EXECUTION_ENDED may arrive before we record the id: order it
            exec_id = int(self._call("execute", np.asarray(trajectory_times, dtype=float),
                                     np.asarray(positions, dtype=float), list(joint_names),
                                     lease_timeout, expected_epoch, tag))
            if self._last_result is None or self._last_result.execution_id != exec_id:
                self._running = exec_id
        return exec_id

    def stop(self) -> None:
        self.stop_reporting()

    def stop_reporting(self) -> tuple[bool, int]:
        """Controlled stop; (a motion was running, its execution id or 0)."""
        running, exec_id = self._call("stop", timeout=SAFETY_TIMEOUT_S, safety=True)
        return bool(running), int(exec_id)

    def estop(self) -> None:
        self.estop_reporting()

    def estop_reporting(self) -> tuple[bool, int]:
        """E-stop; (a motion was running, its execution id or 0)."""
        running, exec_id = self._call("estop", timeout=SAFETY_TIMEOUT_S, safety=True)
        return bool(running), int(exec_id)

    def renew(self, execution_id: int) -> float:
        """Renew the armed lease of ``execution_id``; its deadline (time.monotonic() [s]).

        Raises:
            LeaseUnknown: no armed lease for it, or it expired.
        """
        return float(self._call("renew", int(execution_id), timeout=SAFETY_TIMEOUT_S,
                                safety=True))

    def reset_estop(self) -> None:
        self._call("reset_estop")

    def reset_fault(self) -> None:
        if self._lost is not None:
            raise FaultLatched(f"{self._lost.reason}; restart the service")
        self._call("reset_fault")

    def inject_fault(self, kind: str, joint: str) -> None:
        """SimulatedBridge.inject_fault in the control process (tests)."""
        self._call("inject_fault", kind, joint)

    def inject_lag(self, joint: str, offset: float) -> None:
        """SimulatedBridge.inject_lag in the control process (tests)."""
        self._call("inject_lag", joint, float(offset))

    def clear_injected_faults(self) -> None:
        """SimulatedBridge.clear_injected_faults in the control process (tests)."""
        self._call("clear_injected_faults")

    def wait(self, timeout: float | None = None) -> ExecutionResult | None:
        with self._cond:
            if self._running is None:
                return self._last_result
            self._cond.wait_for(lambda: self._running is None, timeout)
            return self._last_result if self._running is None else None
