"""TelemetryHub: thread-safe snapshots of the robot for the /api/telemetry WebSocket.

A sampler thread reads the bridge at twice the telemetry rate and stores the latest joint-state
message (already serialised to JSON) and the execution progress behind a small lock; bridge
events and the service's state changes are appended to a bounded, numbered event list. The
WebSocket connections only copy these strings on their own asyncio loop: they never touch the
bridge's lock or the service's lock, so any number of clients cannot slow the control loop.

Messages (JSON objects, field ``type``):

* ``joints``: ``seq``, ``time`` (bridge clock [s]), ``state``, ``moving``, ``estop_latched``,
  ``fault``, ``positions`` and ``velocities`` of all active joints (SI: m, rad, m/s, rad/s).
* ``progress``: ``plan_id``, ``execution_id``, ``t``, ``duration`` [s], ``stopping``.
* ``event``: ``seq``, ``kind`` (``state_change``, ``lease_expired`` or a bridge event kind such
  as ``fault``, ``estop``, ``execution_started``, ``stopping``, ``execution_ended``), details.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from typing import Any

from app.bridge.base import BridgeEvent, RobotBridge
from app.service.motion import MotionService

log = logging.getLogger(__name__)


def _dumps(obj: dict[str, Any]) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class TelemetryHub:
    """Latest robot snapshot and recent events, shared by all telemetry connections.

    Args:
        bridge: The connected robot bridge.
        service: The motion service (state, progress, state-change events).
        rate_hz: Joint-state message rate per connection [Hz]; the sampler runs at twice it.
        max_events: Events kept for connections that fall behind.
        max_clients: Connections served at once (join() refuses more).
        frame_budget_hz: Joint-state frames per second over all connections: each gets
            ``rate_hz`` while that fits (200 clients at 60 Hz), less when more are connected
            (send_period()).
    """

    def __init__(self, bridge: RobotBridge, service: MotionService, rate_hz: float = 60.0,
                 max_events: int = 1000, max_clients: int = 300,
                 frame_budget_hz: float = 12000.0) -> None:
        if not rate_hz >= 1.0:
            raise ValueError(f"rate_hz must be >= 1, got {rate_hz}")
        self.bridge = bridge
        self.service = service
        self.rate_hz = float(rate_hz)
        self.joint_names: tuple[str, ...] = tuple(bridge.joint_names)
        self._lock = threading.Lock()
        self._max_clients = max_clients
        self._budget = float(frame_budget_hz)
        self._clients = 0
        self._joints = ""
        self._joint_seq = 0
        self._progress: str | None = None
        self._events: deque[tuple[int, str]] = deque(maxlen=max_events)
        self._event_seq = 0
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._removers = [bridge.add_listener(self._on_bridge_event),
                          service.add_event_listener(self.publish)]

    # -- life cycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Take a first sample and start the sampler thread."""
        self._sample()
        self._thread = threading.Thread(target=self._run, name="telemetry-sampler", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the sampler and unsubscribe."""
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for remove in self._removers:
            remove()

    # -- connections ---------------------------------------------------------------------------
    def join(self) -> bool:
        """Count a new connection in; False when ``max_clients`` are already served."""
        with self._lock:
            if self._clients >= self._max_clients:
                return False
            self._clients += 1
            return True

    def send_period(self) -> float:
        """The period [s] at which each connection sends joint states now."""
        with self._lock:
            clients = self._clients
        return max(1.0 / self.rate_hz, clients / self._budget)

    def leave(self) -> None:
        """Count a connection out."""
        with self._lock:
            self._clients = max(0, self._clients - 1)

    # -- reading (any thread, never blocks on the robot) ---------------------------------------
    def latest(self) -> tuple[int, str, str | None]:
        """(sample number, joint-state message, progress message or None)."""
        with self._lock:
            return self._joint_seq, self._joints, self._progress

    def event_seq(self) -> int:
        """Number of the newest event (0 before any)."""
        with self._lock:
            return self._event_seq

    def events_after(self, seq: int) -> tuple[int, list[str]]:
        """Events numbered above ``seq`` (oldest first) and the newest number."""
        with self._lock:
            newest = self._event_seq
            if seq >= newest:  # the common case, every tick of every connection: nothing new
                return newest, []
            # Numbered consecutively: the last (newest - seq) kept ones are the new ones.
            missed = min(newest - seq, len(self._events))
            return newest, [text for _, text in list(self._events)[-missed:]]

    # -- writing -------------------------------------------------------------------------------
    def publish(self, event: dict[str, Any]) -> None:
        """Append an event (thread-safe; called by the service and the bridge listener)."""
        with self._lock:
            self._event_seq += 1
            msg = {"type": "event", "seq": self._event_seq, "time": time.time(), **event}
            self._events.append((self._event_seq, _dumps(msg)))

    def _on_bridge_event(self, event: BridgeEvent) -> None:
        msg: dict[str, Any] = {"kind": event.kind.value, "execution_id": event.execution_id,
                               "reason": event.reason}
        if event.fault is not None:
            msg["fault"] = {"kind": event.fault.kind, "joint": event.fault.joint,
                            "reason": event.fault.reason}
        if event.result is not None:
            msg["outcome"] = event.result.outcome.value
        self.publish(msg)

    def _sample(self) -> None:
        js = self.bridge.read_state()
        progress = self.service.progress()
        msg = {"type": "joints", "time": js.time, "state": self.service.current_state(),
               "moving": js.moving, "estop_latched": js.estop_latched,
               "fault": js.fault.reason if js.fault else None,
               "positions": dict(js.positions), "velocities": dict(js.velocities)}
        ptext = _dumps({"type": "progress", **progress}) if progress is not None else None
        with self._lock:
            self._joint_seq += 1
            msg["seq"] = self._joint_seq
            self._joints = _dumps(msg)
            self._progress = ptext

    def _run(self) -> None:
        period = 0.5 / self.rate_hz
        deadline = time.monotonic() + period
        while not self._quit.is_set():
            delay = deadline - time.monotonic()
            if delay > 0 and self._quit.wait(delay):
                break
            try:
                self._sample()
            except Exception:  # e.g. the bridge closed during shutdown
                log.debug("telemetry sample failed", exc_info=True)
            deadline += period
            now = time.monotonic()
            if now - deadline > period:
                deadline = now + period
