"""The RobotBridge interface: what the motion service needs from a robot, simulated or real.

Units are SI throughout: joint positions in [m] (J1 lift) or [rad] (the revolute joints),
velocities in [m/s] or [rad/s], times in [s] on the bridge's monotonic clock.
Joints are addressed by their full URDF name, e.g. ``"left_j2_shoulder"``.
The errors a bridge raises are in app.bridge.errors.
"""

from __future__ import annotations

import abc
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Self

import numpy as np

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# Value types
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Fault:
    """A latched fault.

    Attributes:
        kind: Short machine-readable kind, e.g. ``"following_error"``, ``"drive_dropout"``,
            ``"joint_limit"``.
        joint: Full name of the joint concerned, or None for a robot-wide fault.
        reason: Human-readable reason with the numbers that tripped it.
        time: Bridge time [s] at which the fault was detected.
    """

    kind: str
    joint: str | None
    reason: str
    time: float


@dataclass(frozen=True)
class JointStates:
    """One snapshot of the robot, consistent across all joints (taken in one control tick).

    Attributes:
        time: Bridge monotonic time [s] of the snapshot.
        positions: Full joint name -> position [m or rad], for all 18 active joints (read-only).
        velocities: Full joint name -> velocity [m/s or rad/s], same keys (read-only).
        moving: True while a trajectory runs or a controlled stop is decelerating.
        fault: The latched fault, or None.
        estop_latched: True while the e-stop is latched (until reset_estop()).
    """

    time: float
    positions: Mapping[str, float]
    velocities: Mapping[str, float]
    moving: bool
    fault: Fault | None
    estop_latched: bool = False


class Outcome(StrEnum):
    """How an execution ended."""

    DONE = "done"
    STOPPED = "stopped"
    FAULT = "fault"
    ESTOP = "estop"


@dataclass(frozen=True)
class ExecutionResult:
    """The end of one execution.

    Attributes:
        execution_id: The id execute() returned.
        outcome: DONE (reached the goal), STOPPED (controlled stop), FAULT, or ESTOP.
        reason: Human-readable reason (the fault's reason for FAULT).
        fault: The fault that ended it, for FAULT; else None.
        time: Bridge time [s] at which the execution ended.
    """

    execution_id: int
    outcome: Outcome
    reason: str
    fault: Fault | None
    time: float


@dataclass(frozen=True)
class ExecutionProgress:
    """Where the running execution is.

    Attributes:
        execution_id: The id execute() returned.
        t: Trajectory time reached [s] since the trajectory's first sample (it slows down and
            halts during a controlled stop).
        duration: The trajectory's duration [s].
        stopping: True while a controlled stop decelerates.
    """

    execution_id: int
    t: float
    duration: float
    stopping: bool


@dataclass(frozen=True)
class TrackingLimits:
    """How far the real robot may be off its command before the bridge trips, and how it
    stops then: what the tracking envelope of a plan is computed from (app.service.envelope).

    Attributes:
        windows: Full joint name -> following-error window [m or rad]: the largest
            |commanded - actual| that does not trip a fault.
        trip_delay_s: Longest time the error may exceed its window before the fault trips [s]
            (e.g. the consecutive cycles the CANopen bridge waits).
        stop_decel: Full joint name -> deceleration of the halt after a trip [m/s^2 or
            rad/s^2]; ``math.inf`` for a bridge that halts at once (the simulator).
    """

    windows: Mapping[str, float]
    trip_delay_s: float
    stop_decel: Mapping[str, float]

    def digest(self) -> tuple[tuple[str, float, float], ...]:
        """A hashable, rounded form (part of a plan's hash: a new window makes plans stale)."""
        rows = [(k, round(float(v), 12),
                 round(float(self.stop_decel[k]), 9) if math.isfinite(self.stop_decel[k])
                 else -1.0)
                for k, v in sorted(self.windows.items())]
        return (*rows, ("trip_delay_s", round(self.trip_delay_s, 9), 0.0))


class EventKind(StrEnum):
    """Kinds of bridge events delivered to listeners."""

    EXECUTION_STARTED = "execution_started"
    STOPPING = "stopping"
    EXECUTION_ENDED = "execution_ended"
    FAULT = "fault"
    FAULT_RESET = "fault_reset"
    ESTOP = "estop"
    ESTOP_RESET = "estop_reset"
    COMMISSIONED = "commissioned"  # a hardware bridge's start-up report (``detail``)


@dataclass(frozen=True)
class BridgeEvent:
    """An event from the bridge.

    Attributes:
        kind: What happened.
        time: Bridge time [s].
        execution_id: The execution concerned, or None.
        reason: Human-readable detail.
        fault: The fault, for FAULT events (and EXECUTION_ENDED after a fault).
        result: The result, for EXECUTION_ENDED.
        detail: Plain data (JSON types) of a COMMISSIONED event: the start-up report.
    """

    kind: EventKind
    time: float
    execution_id: int | None = None
    reason: str = ""
    fault: Fault | None = None
    result: ExecutionResult | None = None
    detail: Mapping[str, Any] | None = None


Listener = Callable[[BridgeEvent], None]
"""An event callback. A streaming bridge runs it on its event thread (app.bridge.dispatch),
outside its lock and never on its control loop; keep it short all the same (the events wait
behind it)."""


# ---------------------------------------------------------------------------------------------
# The interface
# ---------------------------------------------------------------------------------------------
class RobotBridge(abc.ABC):
    """A robot the motion service can command.

    Contract for every implementation:

    * ``stop()`` and ``estop()`` are always accepted (also while idle, faulted or latched) and
      take effect within one control period.
    * ``estop()`` halts every joint of every arm at once and latches; every motion command is
      refused with EStopLatched until ``reset_estop()``.
    * A fault halts all motion, ends the running execution with Outcome.FAULT and latches until
      ``reset_fault()``.
    * Listeners receive BridgeEvents; a listener that raises is logged and otherwise ignored.
    """

    def __init__(self) -> None:
        self._listeners: list[Listener] = []

    # -- life cycle ----------------------------------------------------------------------------
    @abc.abstractmethod
    def connect(self) -> None:
        """Connect to the robot (or start the simulation); idempotent."""

    @abc.abstractmethod
    def close(self) -> None:
        """Halt any motion and disconnect; idempotent."""

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state ---------------------------------------------------------------------------------
    @property
    @abc.abstractmethod
    def joint_names(self) -> tuple[str, ...]:
        """Full names of all active joints, in a fixed order (18 for the three-arm robot)."""

    @property
    @abc.abstractmethod
    def control_period(self) -> float:
        """Nominal control period [s]."""

    @abc.abstractmethod
    def read_state(self) -> JointStates:
        """A consistent snapshot of all active joints.

        Raises:
            NotConnected: before connect() or after close().
        """

    @abc.abstractmethod
    def faults(self) -> tuple[Fault, ...]:
        """The latched faults (empty when none)."""

    def progress(self) -> ExecutionProgress | None:
        """The running execution's progress, or None when idle or when the bridge cannot tell
        (the default; the service then estimates it from the wall clock)."""
        return None

    @abc.abstractmethod
    def tracking_limits(self) -> TrackingLimits:
        """The following-error windows, the trip delay and the halt's deceleration."""

    # -- motion --------------------------------------------------------------------------------
    @abc.abstractmethod
    def execute(
        self,
        trajectory_times: np.ndarray,
        positions: np.ndarray,
        joint_names: Sequence[str],
    ) -> int:
        """Start streaming a trajectory at the control rate; returns at once.

        Joints not named hold their positions.

        Args:
            trajectory_times: (K,) float array [s], strictly increasing, K >= 2.
            positions: (K, n) float array [m or rad]; row k is the command at times[k]. Row 0
                must equal the current positions of the named joints (within the bridge's
                start tolerance).
            joint_names: n full joint names, the columns of ``positions``.

        Returns:
            An execution id, echoed in the events and in the ExecutionResult.

        Raises:
            TrajectoryRejected: malformed, outside limits, too fast, or a wrong start.
            EStopLatched, FaultLatched, MotionBusy, NotConnected.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Controlled stop: decelerate within the joint limits to rest; no-op when idle."""

    @abc.abstractmethod
    def estop(self) -> None:
        """Immediate halt of ALL arms, latched until reset_estop()."""

    @abc.abstractmethod
    def reset_estop(self) -> None:
        """Release the e-stop latch (the robot stays where it halted)."""

    @abc.abstractmethod
    def reset_fault(self) -> None:
        """Clear the latched fault.

        Raises:
            FaultLatched: when the fault's cause is still present (the message says which).
        """

    @abc.abstractmethod
    def wait(self, timeout: float | None = None) -> ExecutionResult | None:
        """Block until the latest execution has ended; its result, or None on timeout or when
        nothing was ever executed."""

    # -- events --------------------------------------------------------------------------------
    def add_listener(self, listener: Listener) -> Callable[[], None]:
        """Register an event callback; returns a function that removes it again."""
        self._listeners.append(listener)

        def remove() -> None:
            if listener in self._listeners:
                self._listeners.remove(listener)

        return remove

    def _emit(self, events: Sequence[BridgeEvent]) -> None:
        """Deliver events to the listeners (call without holding the bridge's lock)."""
        for event in events:
            for listener in list(self._listeners):
                try:
                    listener(event)
                except Exception:  # a broken listener must not stop the control loop
                    log.exception("bridge listener %r failed on %s", listener, event.kind)
