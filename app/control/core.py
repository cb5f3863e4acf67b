"""ControlCore: the robot bridge, the e-stop latch, the controlled stop and the lease watchdog,
in a process whose threads do nothing else.

Threads of the control process (each waits on its own pipe or clock, none on the service):

* the bridge's own control loop (simulated or CANopen), which publishes every tick's joints and
  flags to shared memory (app.control.shared_state) through the bridge's tick observer;
* *safety*: serves ``stop``, ``estop`` and ``renew`` from their own pipe, so a stop is never
  queued behind a trajectory upload or a reset;
* *front-door safety*: serves ``stop``, ``estop`` and ``renew`` from the front door process
  (app.gateway), which answers them without the service. A front door that died is restarted
  on the same pipe; its requests are tagged, so a reply left behind by the dead one is never
  taken for the next one's. That pipe closing ends only this thread;
* *commands*: serves ``execute``, the resets and the queries from a second pipe;
* *supervisor* (``supervise_hz``): the operator-presence lease of the running motion, and the
  service's heartbeat; either lapsing during a motion brings it to a controlled stop;
* *events*: sends bridge events and the supervisor's findings to the service; a slow or dead
  service fills this thread's queue, never the control loop's.

Closing the race between STOP and EXECUTE. Every stop and e-stop increments ``stop_epoch``
(published). ``approve`` in the service records the epoch; ``execute`` carries it, and the
core starts the motion only if no stop was accepted since (``StopRequested`` otherwise). The
check and the start happen under ``_motion_lock``, which a stop also takes for its increment and
its bridge stop: a stop accepted before the execute reached the bridge cancels it, one accepted
after stops the motion that has started. The lease stays armed until the execution has ended
(the arm at rest), whatever stopped it.

The service lost. When the service's pipes close (it died) or its heartbeat lapses during a
motion, the motion ends in a controlled stop. After the service died, the core records what
happened in the audit log itself (``stop`` with cause ``service_lost``, then ``execute_end``),
waits for rest, and exits, as the drives do when their master's heartbeat stops.

Units: SI (m, rad, s); times are time.monotonic() / the bridge clock (both CLOCK_MONOTONIC).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from app.bridge.base import BridgeEvent, EventKind
from app.bridge.errors import BridgeError
from app.bridge.sim import SimulatedBridge
from app.bridge.streaming import StreamingBridge
from app.control.errors import LeaseUnknown, StopRequested
from app.control.shared_state import SharedState
from app.core.gc_pauses import watch_gc_pauses

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControlOptions:
    """Options of the control process.

    Attributes:
        supervise_hz: Rate of the lease and service supervision [Hz], >= 20.
        service_timeout_s: A motion whose service has not beaten its heartbeat for this long
            [s] is brought to a controlled stop.
        realtime_priority: SCHED_FIFO priority of the control process (1-99; 0: none), where
            the OS allows it.
        nice: Scheduling priority of the control process when SCHED_FIFO is refused
            (negative: ahead of the service and the planners; ignored where refused too).
        audit_path: The audit log the core writes to after the service died (None: no
            records).
        rest_timeout_s: Longest wait for rest after the service died before the core gives up
            waiting and halts the bridge [s].
    """

    supervise_hz: float = 100.0
    service_timeout_s: float = 0.5
    realtime_priority: int = 50
    nice: int = -10
    audit_path: Path | None = None
    rest_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.supervise_hz) and self.supervise_hz >= 20):
            raise ValueError(f"supervise_hz must be >= 20 Hz, got {self.supervise_hz}")
        if not (math.isfinite(self.service_timeout_s) and self.service_timeout_s > 0):
            raise ValueError(f"service_timeout_s must be > 0, got {self.service_timeout_s}")


@dataclass
class _Lease:
    """The armed operator-presence lease (mutated under ``_lease_lock``)."""

    execution_id: int
    timeout: float  # [s]
    deadline: float  # time.monotonic() [s]
    last_renewal: float  # time.monotonic() [s]
    expired: bool = False


Reply = tuple[Any, ...]
"""``("ok", value)`` or ``("err", exception class name, message)``."""


class ControlCore:
    """The control process's state and threads (see the module docstring).

    Args:
        bridge: The robot bridge (not yet connected): a streaming bridge, whose tick the core
            publishes.
        state: The shared state block (attached).
        safety: Pipe end for stop / estop / renew.
        commands: Pipe end for execute, resets and queries.
        events: Pipe end the events are sent on.
        options: Control options.
        front_door: Pipe end for the front door's stop / estop (tagged requests), or None.
    """

    def __init__(self, bridge: StreamingBridge, state: SharedState, safety: Connection,
                 commands: Connection, events: Connection, options: ControlOptions,
                 front_door: Connection | None = None) -> None:
        self.bridge = bridge
        self.state = state
        self.options = options
        self._safety = safety
        self._commands = commands
        self._events = events
        self._front_door = front_door
        self._motion_lock = threading.Lock()
        self._epoch = 0
        self._lease_lock = threading.Lock()
        self._lease: _Lease | None = None
        self._outbox: deque[tuple[Any, ...]] = deque(maxlen=10_000)
        self._outbox_ready = threading.Event()
        self._quit = threading.Event()
        self._service_lost = threading.Event()
        self._service_silent_for: int | None = None  # execution already stopped for silence
        self._tags: dict[int, dict[str, Any]] = {}  # execution id -> plan id, arm, hash
        self._threads: list[threading.Thread] = []

    # -- life cycle ------------------------------------------------------------------------------
    def run(self, on_connected: Callable[[BaseException | None], None] | None = None) -> None:
        """Connect the bridge, serve until shut down or until the service is lost, then halt
        the bridge. Blocks.

        ``on_connected`` is called with None once the bridge is connected, or with the error
        that kept it from connecting (run() then re-raises it)."""
        self.bridge.set_tick_observer(self._publish)
        self.bridge.add_listener(self._on_bridge_event)
        try:
            self.bridge.connect()
        except BaseException as exc:
            if on_connected is not None:
                on_connected(exc)
            raise
        self.state.set_fields(alive=1.0)
        if on_connected is not None:
            on_connected(None)
        threads = [("control-safety", self._serve_safety),
                   ("control-commands", self._serve_commands),
                   ("control-supervisor", self._supervise),
                   ("control-events", self._send_events)]
        if self._front_door is not None:
            threads.append(("control-front-door", self._serve_front_door))
        for name, target in threads:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self._quit.wait()
        if self._service_lost.is_set():
            self._end_without_service()
        self.bridge.close()
        self.state.set_fields(alive=0.0)
        self._outbox_ready.set()

    def shutdown(self) -> None:
        """Ask run() to return (the bridge is halted and closed there)."""
        self._quit.set()

    def lose_service(self, why: str) -> None:
        """The service is gone (pipe closed, SIGTERM): controlled stop, records, exit."""
        if not self._service_lost.is_set():
            log.warning("control: service lost (%s)", why)
            self._service_lost.set()
            self.bridge.stop()
            self._quit.set()

    # -- publishing ------------------------------------------------------------------------------
    def _publish(self, t_state: float, q: np.ndarray, v: np.ndarray, moving: bool, estop: bool,
                 fault: tuple[str, str, str, float] | None,
                 progress: tuple[int, float, float, bool] | None) -> None:
        self.state.publish(t_state, q, v, moving, estop, fault, progress)

    def _publish_lease(self) -> None:
        lease = self._lease
        if lease is None:
            self.state.set_fields(lease_exec=0.0, lease_deadline=0.0, lease_expired=0.0)
        else:
            self.state.set_fields(lease_exec=float(lease.execution_id),
                                  lease_deadline=lease.deadline,
                                  lease_expired=1.0 if lease.expired else 0.0)

    # -- events ----------------------------------------------------------------------------------
    def _post(self, message: tuple[Any, ...]) -> None:
        self._outbox.append(message)
        self._outbox_ready.set()

    def _on_bridge_event(self, event: BridgeEvent) -> None:
        if event.kind is EventKind.EXECUTION_ENDED and event.result is not None:
            with self._lease_lock:
                if self._lease is not None and self._lease.execution_id == event.execution_id:
                    self._lease = None  # the arm is at rest: the watchdog's job is done
                    self._publish_lease()
        self._post(("bridge", event))

    def _send_events(self) -> None:
        while not self._quit.is_set() or self._outbox:
            self._outbox_ready.wait(0.1)
            self._outbox_ready.clear()
            while self._outbox:
                message = self._outbox.popleft()
                if self._service_lost.is_set():
                    continue
                try:
                    self._events.send(message)
                except (OSError, EOFError, ValueError):
                    self.lose_service("event pipe closed")
                    break

    # -- safety channel --------------------------------------------------------------------------
    def _serve_safety(self) -> None:
        self._serve(self._safety, {"stop": self.stop, "estop": self.estop,
                                   "renew": self.renew, "ping": lambda: True})

    def _serve_front_door(self) -> None:
        """Tagged ``(tag, op, *args)`` requests, answered ``(tag, reply)``; EOF ends only
        this thread."""
        conn = self._front_door
        assert conn is not None
        ops: dict[str, Callable[..., Any]] = {"stop": self.stop, "estop": self.estop,
                                              "renew": self.renew, "ping": lambda: True}
        while not self._quit.is_set():
            try:
                tag, op, *args = conn.recv()
            except (EOFError, OSError):
                return
            except (ValueError, TypeError):  # not (tag, op, ...): nothing to answer to
                continue
            try:
                reply: Reply = ("ok", ops[op](*args))
            except (BridgeError, LeaseUnknown, KeyError, ValueError, TypeError) as exc:
                reply = ("err", type(exc).__name__, str(exc))
            except Exception as exc:  # keep serving: a broken request must not end control
                log.exception("control: front door %r failed", op)
                reply = ("err", type(exc).__name__, str(exc))
            try:
                conn.send((tag, reply))
            except (OSError, EOFError, ValueError):
                return

    def _serve_commands(self) -> None:
        self._serve(self._commands, {
            "execute": self.execute,
            "reset_estop": lambda: self._then_publish(self.bridge.reset_estop),
            "reset_fault": lambda: self._then_publish(self.bridge.reset_fault),
            "faults": self.bridge.faults,
            "wait": self.bridge.wait,
            "info": lambda: (tuple(self.bridge.joint_names), self.bridge.control_period),
            "tracking": self.bridge.tracking_limits,
            "loop_stats": lambda: self.bridge.loop_stats(),
            "gc": lambda: watch_gc_pauses().report().as_dict(),
            "inject_fault": lambda kind, joint: self._simulator().inject_fault(kind, joint),
            "clear_injected_faults": lambda: self._simulator().clear_injected_faults(),
            "inject_lag": lambda joint, offset: self._simulator().inject_lag(joint, offset),
            "shutdown": self.shutdown,
        })

    def _simulator(self) -> SimulatedBridge:
        """The bridge, for the simulator's fault-injection test hooks; another bridge has none
        and answers them with AttributeError (as calling the missing method did)."""
        if not isinstance(self.bridge, SimulatedBridge):
            raise AttributeError(f"{type(self.bridge).__name__} has no fault injection (a "
                                 "test hook of the simulated robot)")
        return self.bridge

    def _serve(self, conn: Connection, ops: dict[str, Callable[..., Any]]) -> None:
        while not self._quit.is_set():
            try:
                request = conn.recv()
            except (EOFError, OSError):
                self.lose_service("command pipe closed")
                return
            try:
                op, args = request[0], request[1:]
                reply: Reply = ("ok", ops[op](*args))
            except (BridgeError, StopRequested, LeaseUnknown, ValueError, KeyError,
                    AttributeError, TypeError) as exc:
                reply = ("err", type(exc).__name__, str(exc))
            except Exception as exc:  # keep serving: a broken request must not end control
                log.exception("control: %r failed", request[:1])
                reply = ("err", type(exc).__name__, str(exc))
            try:
                conn.send(reply)
            except (OSError, EOFError, ValueError):
                self.lose_service("reply pipe closed")
                return

    # -- commands --------------------------------------------------------------------------------
    def _then_publish(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn``, then publish the state it left before answering: whoever reads the
        shared state after the answer sees the command's effect (not the last tick's)."""
        try:
            return fn()
        finally:
            self.bridge.publish_now()

    def stop(self) -> tuple[bool, int]:
        """Controlled stop; returns (a motion was running, its execution id or 0)."""
        with self._motion_lock:
            self._epoch += 1
            self.state.set_fields(stop_epoch=float(self._epoch))
            progress = self.bridge.progress()
            self.bridge.stop()
        self.bridge.publish_now()
        return progress is not None, progress.execution_id if progress else 0

    def estop(self) -> tuple[bool, int]:
        """E-stop first, bookkeeping after; returns (a motion was running, its id or 0)."""
        progress = self.bridge.progress()
        self.bridge.estop()
        self.bridge.publish_now()
        with self._motion_lock:
            self._epoch += 1
            self.state.set_fields(stop_epoch=float(self._epoch))
        return progress is not None, progress.execution_id if progress else 0

    def execute(self, times: np.ndarray, positions: np.ndarray, names: list[str],
                lease_timeout: float | None, expected_epoch: int | None,
                tag: dict[str, Any] | None = None) -> int:
        """Start a trajectory unless a stop came since ``expected_epoch``; arm its lease.

        ``tag`` (plan id, arm, plan hash) goes into the records the core writes itself after
        the service died."""
        with self._motion_lock:
            if expected_epoch is not None and expected_epoch != self._epoch:
                raise StopRequested(
                    f"a stop was accepted after the approval (stop {self._epoch}, approval at "
                    f"stop {expected_epoch}); the motion was not started")
            exec_id = self.bridge.execute(times, positions, names)
            self.bridge.publish_now()
            self._tags = {exec_id: dict(tag or {})}
            if lease_timeout is not None:
                now = time.monotonic()
                with self._lease_lock:
                    self._lease = _Lease(exec_id, float(lease_timeout), now + lease_timeout, now)
                    self._publish_lease()
            self._service_silent_for = None
        return exec_id

    def renew(self, execution_id: int) -> float:
        """Extend the lease of ``execution_id``; its new deadline (time.monotonic() [s]).

        Raises:
            LeaseUnknown: no lease is armed for that execution, or it has expired (the message
                says which; a late renewal expires the lease itself).
        """
        with self._lease_lock:
            lease = self._lease
            if lease is None or lease.execution_id != int(execution_id):
                raise LeaseUnknown(f"no armed lease for execution {execution_id}")
            now = time.monotonic()
            if not lease.expired and now > lease.deadline:
                self._expire(lease, now)
            if lease.expired:
                raise LeaseUnknown(f"the lease of execution {execution_id} expired")
            lease.deadline = now + lease.timeout
            lease.last_renewal = now
            self._publish_lease()
            return lease.deadline

    def _expire(self, lease: _Lease, now: float) -> None:
        """The lease ran out: controlled stop first, then tell the service (lease lock held)."""
        lease.expired = True
        self.bridge.stop()
        self._publish_lease()
        self._post(("lease_expired", lease.execution_id, round(now - lease.last_renewal, 4),
                    lease.timeout))

    # -- supervision -----------------------------------------------------------------------------
    def _supervise(self) -> None:
        period = 1.0 / self.options.supervise_hz
        while not self._quit.wait(period):
            now = time.monotonic()
            with self._lease_lock:
                lease = self._lease
                if lease is not None and not lease.expired and now > lease.deadline:
                    self._expire(lease, now)
            progress = self.bridge.progress()
            beat = self.state.service_heartbeat()
            if (progress is not None and beat > 0
                    and now - beat > self.options.service_timeout_s
                    and self._service_silent_for != progress.execution_id):
                self._service_silent_for = progress.execution_id
                self.bridge.stop()
                self._post(("service_silent", progress.execution_id, round(now - beat, 4)))

    def _end_without_service(self) -> None:
        """After the service died: wait for rest, then record the stop and the motion's end."""
        progress = self.bridge.progress()
        result = None
        if progress is not None:
            result = self.bridge.wait(self.options.rest_timeout_s)
        if self.options.audit_path is None or progress is None:
            return
        from app.audit import AuditError, AuditLog  # only needed on this path

        try:
            snap = self.bridge.read_state()
            positions = {k: round(v, 9) for k, v in snap.positions.items()}
            tag = self._tags.get(progress.execution_id, {})
            where = {"arm": tag.get("arm"), "plan_id": tag.get("plan_id"),
                     "plan_hash": tag.get("plan_hash")}
            with AuditLog(self.options.audit_path) as audit:
                audit.append("stop", client="control", **where, detail={
                    "cause": "service_lost", "reason": "the motion service was lost",
                    "execution_id": progress.execution_id, "during_execution": True})
                audit.append("execute_end", client="control", **where, detail={
                    "outcome": result.outcome.value if result else "unknown",
                    "reason": "service lost: " + (result.reason if result else
                                                  "no rest within the timeout"),
                    "execution_id": progress.execution_id, "positions": positions})
        except (AuditError, BridgeError, OSError) as exc:
            log.error("control: could not record the end without the service: %s", exc)
