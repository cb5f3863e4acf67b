"""SimulatedBridge: a real-time simulation of the 18 active joints behind the RobotBridge API.

A control-loop thread ticks at ``rate_hz`` (default 200 Hz). Each tick it advances the
trajectory clock by the measured wall-clock interval, interpolates the command linearly between
the trajectory's samples, moves every joint towards its command as a velocity-limited servo
(``|v| <= 1.5 * velocity limit``), and checks the joint limits and the following error.

Controlled stop. ``stop()`` keeps the joints on the planned (collision-checked) path and slows
the trajectory clock down with the stop policy every streaming bridge shares
(:mod:`app.bridge.stop_policy`, as on the CANopen bridge): every control period the clock
advances by the step for which each joint's commanded acceleration (the second difference of
the last three commands over T**2) is the path's own plus at most ``stop_accel_fraction`` of
its acceleration limit for the braking, and never above the limit; at rest (a step of zero)
the execution ends STOPPED. The policy's clock values are one nominal period apart; a tick
takes the clock linearly between them at its own time, so a late or early tick (the loop's
ticks are not all one period apart) neither speeds the stop up nor slows it down, and the
command is on the path all the same.

Faults halt every joint at once (velocities zero, positions held) and latch until
``reset_fault()``; so does ``estop()``, which latches until ``reset_estop()``. Both end the
running execution with the reason. Tests can inject faults with ``inject_fault()``.

Events reach the listeners from the bridge's event thread (app.bridge.dispatch, as on the
CANopen bridge), never from the control loop or the caller of execute() / stop() / estop();
``flush_events()`` waits until the ones posted so far have been delivered.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from app.bridge.base import BridgeEvent, EventKind, Outcome, TrackingLimits
from app.bridge.errors import FaultLatched
from app.bridge.stop_policy import PathStop
from app.bridge.streaming import LoopStats, StreamingBridge, TrajectoryCursor, paced_ticks
from robot_description.parameters import ARM_NAMES, RobotParams, load_parameters

FaultKind = Literal["joint_stuck", "drive_dropout"]
FAULT_KINDS: tuple[str, ...] = ("joint_stuck", "drive_dropout")

# LoopStats lives in app.bridge.streaming; it stays importable from here.
__all__ = ["FAULT_KINDS", "FaultKind", "LoopStats", "SimOptions", "SimulatedBridge"]

_SERVO_SPEED_FACTOR = 1.5  # servo may exceed the velocity limit by this factor to catch up


@dataclass(frozen=True)
class SimOptions:
    """Options of the simulated bridge.

    Attributes:
        rate_hz: Control-loop rate [Hz], >= 1 (the service needs >= 100).
        start_tolerance: Largest allowed gap between a trajectory's first sample and the current
            joint positions [m or rad].
        following_error_revolute: Following-error fault threshold of revolute joints [rad].
        following_error_prismatic: Following-error fault threshold of the lift joints [m].
        velocity_tolerance: Relative slack on the velocity limits when a trajectory is checked
            (its sampled segments' speeds), dimensionless.
        stop_accel_fraction: Fraction (0, 1] of each joint's acceleration limit the controlled
            stop's braking may add to the path's own acceleration (app.bridge.stop_policy).
        initial_positions: Full joint name -> start position [m or rad]; others start at 0
            (or at the limit nearest to 0).
    """

    rate_hz: float = 200.0
    start_tolerance: float = 1e-3
    following_error_revolute: float = math.radians(0.1)
    following_error_prismatic: float = 2e-4
    velocity_tolerance: float = 1e-6
    stop_accel_fraction: float = 0.5
    initial_positions: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz >= 1.0):
            raise ValueError(f"rate_hz must be finite and >= 1 Hz, got {self.rate_hz}")
        for name in ("start_tolerance", "following_error_revolute",
                     "following_error_prismatic", "velocity_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not 0 < self.stop_accel_fraction <= 1:
            raise ValueError(
                f"stop_accel_fraction must lie in (0, 1], got {self.stop_accel_fraction}"
            )


@dataclass
class _Execution(TrajectoryCursor):
    """A running trajectory and its controlled stop (mutated only under the bridge lock)."""

    stop: PathStop | None = None  # the controlled stop, once stop() was called
    stop_clock: float = 0.0  # control periods elapsed since the stop began (wall time / T)
    stop_k: int = 0  # stop-policy periods computed
    tau_a: float = 0.0  # [s] the policy's trajectory clock after period stop_k - 1
    tau_b: float = 0.0  # [s] ... and after period stop_k


class SimulatedBridge(StreamingBridge):
    """Simulated three-arm robot: 18 active joints, real-time control loop, fault injection.

    Args:
        params: The robot (default: robot_description's robot.toml).
        options: Loop rate, tolerances and initial positions (default: SimOptions()).
    """

    _exec: _Execution | None

    def __init__(self, params: RobotParams | None = None, options: SimOptions | None = None):
        params = params if params is not None else load_parameters()
        options = options if options is not None else SimOptions()
        joints = [j for arm in ARM_NAMES for j in params.arm(arm).joints if not j.passive]
        super().__init__(
            names=[j.name for j in joints],
            lower=np.array([j.lower for j in joints]),
            upper=np.array([j.upper for j in joints]),
            vmax=np.array([j.velocity for j in joints]),
            amax=np.array([j.acceleration for j in joints]),
            period=1.0 / options.rate_hz,
            event_thread="sim-bridge-events",
        )
        self.options = options
        self._ferr = np.array([
            self.options.following_error_prismatic if j.kind == "prismatic"
            else self.options.following_error_revolute
            for j in joints
        ])
        self._q = np.clip(np.zeros(len(joints)), self._lower, self._upper)
        for name, value in self.options.initial_positions.items():
            i = self._joint_index(name, ValueError)
            if not (math.isfinite(value) and self._lower[i] <= value <= self._upper[i]):
                raise ValueError(
                    f"initial position of {name} = {value} must lie in "
                    f"[{self._lower[i]:.6g}, {self._upper[i]:.6g}]"
                )
            self._q[i] = float(value)

        self._thread: threading.Thread | None = None
        self._quit = threading.Event()
        self._stuck: set[int] = set()
        self._dropout: set[int] = set()
        self._lag: dict[int, float] = {}

    # -- life cycle ----------------------------------------------------------------------------
    def connect(self) -> None:
        with self._lock:
            if self._connected:
                return
            self._connected = True
            self._events.start()  # before the loop: no event is delivered on the loop thread
            self._quit.clear()
            self._t_state = self.now()
            self._thread = threading.Thread(target=self._run, name="sim-bridge-loop",
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        events: list[BridgeEvent] = []
        with self._lock:
            if not self._connected:
                return
            self._connected = False
            self._quit.set()
            thread = self._thread
            self._thread = None
            events += self._end_on_close()
            self._v[:] = 0.0
        if thread is not None:
            thread.join(timeout=2.0)
        self._post(events)
        self._events.stop(timeout=2.0)  # after the events already queued

    # -- motion --------------------------------------------------------------------------------
    def execute(
        self,
        trajectory_times: np.ndarray,
        positions: np.ndarray,
        joint_names: Sequence[str],
    ) -> int:
        tr = self._validate(trajectory_times, positions, joint_names,
                            self.options.velocity_tolerance)
        with self._lock:
            self._refuse_motion()
            tr.check_start(self._q, self.options.start_tolerance)
            ex = _Execution(self._next_id, tr.times, tr.positions, tr.idx,
                            tau=float(tr.times[0]))
            event = self._begin(ex)
        self._post([event])
        return ex.id

    def stop(self) -> None:
        events: list[BridgeEvent] = []
        with self._lock:
            ex = self._exec
            if ex is not None and not ex.stopping:
                ex.stopping = True
                ex.stop = PathStop.begin(ex, self._amax[ex.idx],
                                         self.options.stop_accel_fraction, self._period)
                ex.tau_a = ex.tau_b = ex.tau
                events.append(BridgeEvent(EventKind.STOPPING, self.now(), ex.id,
                                          "controlled stop requested"))
        self._post(events)

    def estop(self) -> None:
        with self._lock:
            self._v[:] = 0.0
            events = self._latch_estop("e-stop: all arms halted")
        self._post(events)

    def reset_estop(self) -> None:
        with self._lock:
            was = self._estop
            self._estop = False
        if was:
            self._post([BridgeEvent(EventKind.ESTOP_RESET, self.now(), None, "e-stop reset")])

    def reset_fault(self) -> None:
        with self._lock:
            if self._dropout:
                names = [self._names[i] for i in sorted(self._dropout)]
                raise FaultLatched(
                    f"drive of {', '.join(names)} still dropped out; clear_injected_faults() "
                    "before reset_fault()"
                )
            had = bool(self._faults)
            self._faults.clear()
        if had:
            self._post([BridgeEvent(EventKind.FAULT_RESET, self.now(), None, "fault reset")])

    def tracking_limits(self) -> TrackingLimits:
        """The windows of SimOptions; a fault trips on the first tick over the window and
        halts every joint at once (no deceleration travel)."""
        return TrackingLimits(windows=dict(zip(self._names, self._ferr.tolist(), strict=True)),
                              trip_delay_s=self._period,
                              stop_decel={n: math.inf for n in self._names})

    # -- fault injection -----------------------------------------------------------------------
    def inject_fault(self, kind: FaultKind, joint: str) -> None:
        """Inject a fault for tests.

        Args:
            kind: ``"joint_stuck"``: the joint stops following its command (it holds still), so
                a following-error fault trips once it is commanded to move.
                ``"drive_dropout"``: the joint's drive stops answering; a fault trips on the
                next control tick and reset_fault() is refused until clear_injected_faults().
            joint: Full joint name, e.g. ``"left_j2_shoulder"``.
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; valid: {FAULT_KINDS}")
        i = self._joint_index(joint, ValueError)
        with self._lock:
            (self._stuck if kind == "joint_stuck" else self._dropout).add(i)

    def inject_lag(self, joint: str, offset: float) -> None:
        """Make ``joint`` track its command with a constant error ``offset`` [m or rad] while
        a trajectory runs (tests of the tracking envelope; an offset within the window does
        not trip, one beyond it does)."""
        i = self._joint_index(joint, ValueError)
        if not math.isfinite(offset):
            raise ValueError(f"offset must be finite, got {offset}")
        with self._lock:
            self._lag[i] = float(offset)

    def clear_injected_faults(self) -> None:
        """Remove every injected fault cause (latched faults stay until reset_fault())."""
        with self._lock:
            self._stuck.clear()
            self._dropout.clear()
            self._lag.clear()

    # -- control loop --------------------------------------------------------------------------
    def _run(self) -> None:
        for now, dt in paced_ticks(self._period, self._quit, self.now):
            with self._lock:
                if self._quit.is_set():
                    break
                self._ticks.append(now)
                events = self._step(now, dt)
                self._observe_tick()
            self._post(events)

    def _fault(self, kind: str, joint: int | None, reason: str, t: float) -> list[BridgeEvent]:
        """Latch a fault, halt all joints and end the execution (lock held)."""
        self._v[:] = 0.0
        return self._latch_fault(kind, joint, reason, t)

    def _advance_stop(self, ex: _Execution, dt: float) -> None:
        """The trajectory clock of a controlled stop after ``dt`` [s] more (lock held): the
        stop policy's value for every whole period elapsed, linear between them."""
        assert ex.stop is not None
        ex.stop_clock += dt / self._period
        while ex.stop_k < ex.stop_clock and not ex.stop.at_rest:
            ex.tau = ex.tau_b
            ex.stop.advance(ex)
            ex.tau_a, ex.tau_b = ex.tau_b, ex.tau
            ex.stop_k += 1
        if ex.stop.at_rest:
            ex.tau = ex.tau_b
        else:
            frac = 1.0 - (ex.stop_k - ex.stop_clock)  # in (0, 1]: the part of period stop_k
            ex.tau = ex.tau_a + frac * (ex.tau_b - ex.tau_a)

    def _step(self, now: float, dt: float) -> list[BridgeEvent]:
        """One control tick (lock held); returns the events to emit."""
        self._t_state = now
        events: list[BridgeEvent] = []
        for i in sorted(self._dropout):
            name = self._names[i]
            if not any(f.kind == "drive_dropout" and f.joint == name for f in self._faults):
                events += self._fault("drive_dropout", i,
                                      f"drive of joint {name} dropped out (no response)", now)
        ex = self._exec
        if ex is None or dt <= 0:
            self._v[:] = 0.0
            return events
        # Advance the trajectory clock: by the elapsed time, or along the stop policy.
        if ex.stop is not None:
            self._advance_stop(ex, dt)
        else:
            ex.tau = min(ex.tau + dt, ex.end)
        cmd = ex.command()
        outside = self._command_outside_limits(ex, cmd)
        if outside is not None:
            return events + self._fault("joint_limit", *outside, now)
        # Velocity-limited servo; stuck joints do not move.
        q_old = self._q.copy()
        step = cmd - self._q[ex.idx]
        max_step = self._vmax[ex.idx] * _SERVO_SPEED_FACTOR * dt
        new = np.where(np.abs(step) <= max_step, cmd,
                       self._q[ex.idx] + np.sign(step) * max_step)
        lag = np.zeros(len(ex.idx))
        for c, i in enumerate(ex.idx):
            if int(i) in self._stuck:
                new[c] = self._q[i]
            elif int(i) in self._lag:  # a drive that tracks with a constant error
                lag[c] = self._lag[int(i)]
                new[c] = float(np.clip(cmd[c] + lag[c], self._lower[i], self._upper[i]))
        self._q[ex.idx] = new
        self._v = (self._q - q_old) / dt
        err = np.abs(cmd - new)
        over = err > self._ferr[ex.idx]
        if over.any():
            c = int(np.argmax(err / self._ferr[ex.idx]))
            i = int(ex.idx[c])
            return events + self._fault(
                "following_error", i, f"following error on joint {self._names[i]}: "
                f"{err[c]:.4g} > {self._ferr[i]:.4g} (joint not following its command)", now)
        at_end = ex.tau >= ex.times[-1] and bool(np.all(err <= np.abs(lag) + 1e-12))
        if ex.stop is not None and (ex.stop.at_rest or at_end):
            self._v[:] = 0.0  # at rest: the stop's command (or the trajectory) has ended
            events += self._end(Outcome.STOPPED, "controlled stop: at rest")
        elif at_end:
            self._v[:] = 0.0
            events += self._end(Outcome.DONE, "trajectory completed")
        return events
