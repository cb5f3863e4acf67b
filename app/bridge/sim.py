"""SimulatedBridge: a real-time simulation of the 18 active joints behind the RobotBridge API.

A control-loop thread ticks at ``rate_hz`` (default 200 Hz). Each tick it advances the
trajectory clock by the measured wall-clock interval, interpolates the command linearly between
the trajectory's samples, moves every joint towards its command as a velocity-limited servo
(``|v| <= 1.5 * velocity limit``), and checks the joint limits and the following error.

Controlled stop. ``stop()`` keeps the joints on the planned (collision-checked) path and slows
the trajectory clock down: its rate r falls from 1 to 0 at a constant rate rho. A joint's
velocity is then ``q'(tau) * r`` and the deceleration term ``|q'(tau)| * rho`` is at most
``stop_accel_fraction * acceleration limit`` for every joint, because rho is chosen from the
peak path speed of the trajectory's remaining samples. (The path's own acceleration, scaled
by ``r**2 <= 1``, comes on top; it is within limits for a trajectory that was.)

Faults halt every joint at once (velocities zero, positions held) and latch until
``reset_fault()``; so does ``estop()``, which latches until ``reset_estop()``. Both end the
running execution with the reason. Tests can inject faults with ``inject_fault()``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

from app.bridge.base import (
    BridgeEvent,
    EStopLatched,
    EventKind,
    ExecutionProgress,
    ExecutionResult,
    Fault,
    FaultLatched,
    JointStates,
    MotionBusy,
    NotConnected,
    Outcome,
    RobotBridge,
    TrajectoryRejected,
)
from robot_description.parameters import ARM_NAMES, RobotParams, load_parameters

FaultKind = Literal["joint_stuck", "drive_dropout"]
FAULT_KINDS: tuple[str, ...] = ("joint_stuck", "drive_dropout")

_LIMIT_TOL = 1e-9  # [m or rad] slack on position limits (float round-off)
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
        stop_accel_fraction: Fraction (0, 1] of each joint's acceleration limit used by the
            controlled stop's deceleration term.
        initial_positions: Full joint name -> start position [m or rad]; others start at 0
            (or at the limit nearest to 0).
    """

    rate_hz: float = 200.0
    start_tolerance: float = 1e-3
    following_error_revolute: float = math.radians(0.5)
    following_error_prismatic: float = 1e-3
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


@dataclass(frozen=True)
class LoopStats:
    """Measured control-loop timing over the last ``samples`` ticks.

    Attributes:
        samples: Number of tick intervals measured.
        median_period, p99_period, max_period: Tick interval statistics [s].
        rate_hz: 1 / mean interval [Hz].
    """

    samples: int
    median_period: float
    p99_period: float
    max_period: float
    rate_hz: float


@dataclass
class _Execution:
    """A running trajectory (mutated only under the bridge lock)."""

    id: int
    times: np.ndarray  # (K,) [s]
    positions: np.ndarray  # (K, n) [m or rad]
    idx: np.ndarray  # (n,) int, columns -> bridge joint indices
    tau: float  # trajectory clock [s]
    rate: float = 1.0  # trajectory clock rate r, 1 while running, -> 0 in a controlled stop
    rho: float = 0.0  # [1/s] dr/dt magnitude during a controlled stop
    stopping: bool = False

    def command(self) -> np.ndarray:
        """Linear interpolation of the positions at tau; (n,)."""
        t = self.times
        if self.tau >= t[-1]:
            return self.positions[-1].copy()
        k = int(np.searchsorted(t, self.tau, side="right")) - 1
        k = min(max(k, 0), len(t) - 2)
        s = (self.tau - t[k]) / (t[k + 1] - t[k])
        return self.positions[k] + s * (self.positions[k + 1] - self.positions[k])


class SimulatedBridge(RobotBridge):
    """Simulated three-arm robot: 18 active joints, real-time control loop, fault injection.

    Args:
        params: The robot (default: robot_description's robot.toml).
        options: Loop rate, tolerances and initial positions (default: SimOptions()).
    """

    def __init__(self, params: RobotParams | None = None, options: SimOptions | None = None):
        super().__init__()
        params = params if params is not None else load_parameters()
        self.options = options if options is not None else SimOptions()
        joints = [j for arm in ARM_NAMES for j in params.arm(arm).joints if not j.passive]
        self._names: tuple[str, ...] = tuple(j.name for j in joints)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._lower = np.array([j.lower for j in joints])
        self._upper = np.array([j.upper for j in joints])
        self._vmax = np.array([j.velocity for j in joints])
        self._amax = np.array([j.acceleration for j in joints])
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
        self._v = np.zeros(len(joints))
        self._period = 1.0 / self.options.rate_hz

        self._lock = threading.Lock()
        self._done_cond = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._quit = threading.Event()
        self._connected = False
        self._t_state = time.perf_counter()
        self._exec: _Execution | None = None
        self._next_id = 1
        self._last_result: ExecutionResult | None = None
        self._faults: list[Fault] = []
        self._estop = False
        self._stuck: set[int] = set()
        self._dropout: set[int] = set()
        self._ticks: deque[float] = deque(maxlen=4096)

    # -- helpers -------------------------------------------------------------------------------
    def _joint_index(self, name: str, exc: type[Exception]) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise exc(f"unknown joint {name!r}; valid: {', '.join(self._names)}") from None

    @staticmethod
    def now() -> float:
        """The bridge clock [s] (time.perf_counter)."""
        return time.perf_counter()

    # -- life cycle ----------------------------------------------------------------------------
    def connect(self) -> None:
        with self._lock:
            if self._connected:
                return
            self._connected = True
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
            if self._exec is not None:
                fault = Fault("disconnected", None, "bridge closed during execution", self.now())
                events += self._end(Outcome.FAULT, fault.reason, fault)
            self._v[:] = 0.0
        if thread is not None:
            thread.join(timeout=2.0)
        self._emit(events)

    # -- state ---------------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def control_period(self) -> float:
        return self._period

    def read_state(self) -> JointStates:
        with self._lock:
            if not self._connected:
                raise NotConnected("read_state() before connect() or after close()")
            return JointStates(
                time=self._t_state,
                positions=MappingProxyType(dict(zip(self._names, self._q.tolist(), strict=True))),
                velocities=MappingProxyType(dict(zip(self._names, self._v.tolist(),
                                                     strict=True))),
                moving=self._exec is not None,
                fault=self._faults[0] if self._faults else None,
                estop_latched=self._estop,
            )

    def faults(self) -> tuple[Fault, ...]:
        with self._lock:
            return tuple(self._faults)

    def progress(self) -> ExecutionProgress | None:
        with self._lock:
            ex = self._exec
            if ex is None:
                return None
            t0 = float(ex.times[0])
            return ExecutionProgress(ex.id, ex.tau - t0, float(ex.times[-1]) - t0, ex.stopping)

    def loop_stats(self) -> LoopStats:
        """Timing of the last (up to 4095) control ticks; zeros before two ticks."""
        with self._lock:
            ticks = np.array(self._ticks)
        if len(ticks) < 2:
            return LoopStats(0, 0.0, 0.0, 0.0, 0.0)
        d = np.diff(ticks)
        return LoopStats(len(d), float(np.median(d)), float(np.percentile(d, 99)),
                         float(d.max()), float(1.0 / d.mean()))

    def tick_times(self) -> np.ndarray:
        """Start times [s] of the last (up to 4096) control ticks, bridge clock (now()).

        A copy taken under the bridge lock: read-only for the caller, safe while the loop runs.
        """
        with self._lock:
            return np.array(self._ticks)

    # -- motion --------------------------------------------------------------------------------
    def execute(
        self,
        trajectory_times: np.ndarray,
        positions: np.ndarray,
        joint_names: Sequence[str],
    ) -> int:
        times = np.array(trajectory_times, dtype=float)
        pos = np.array(positions, dtype=float)
        names = list(joint_names)
        if times.ndim != 1 or len(times) < 2:
            raise TrajectoryRejected(
                f"trajectory_times must have shape (K,) with K >= 2, got {times.shape}"
            )
        if not np.all(np.isfinite(times)):
            raise TrajectoryRejected("trajectory_times contains NaN or inf")
        dts = np.diff(times)
        if np.any(dts <= 0):
            k = int(np.argmax(dts <= 0))
            raise TrajectoryRejected(
                f"trajectory_times must be strictly increasing; times[{k + 1}]={times[k + 1]} "
                f"<= times[{k}]={times[k]}"
            )
        if pos.shape != (len(times), len(names)):
            raise TrajectoryRejected(
                f"positions must have shape (K, n) = ({len(times)}, {len(names)}) for "
                f"{len(times)} times and {len(names)} joint names, got {pos.shape}"
            )
        if len(names) == 0:
            raise TrajectoryRejected("joint_names is empty")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise TrajectoryRejected(f"joint_names repeats {dup}")
        idx = np.array([self._joint_index(n, TrajectoryRejected) for n in names])
        if not np.all(np.isfinite(pos)):
            raise TrajectoryRejected("positions contains NaN or inf")
        lo, hi = self._lower[idx], self._upper[idx]
        bad = (pos < lo - _LIMIT_TOL) | (pos > hi + _LIMIT_TOL)
        if bad.any():
            k, c = (int(a[0]) for a in np.nonzero(bad))
            raise TrajectoryRejected(
                f"joint {names[c]} sample {k} (t={times[k]:.4f} s): {pos[k, c]:.6g} outside "
                f"its limits [{lo[c]:.6g}, {hi[c]:.6g}]"
            )
        speed = np.abs(np.diff(pos, axis=0)) / dts[:, None]  # (K-1, n)
        vlim = self._vmax[idx] * (1.0 + self.options.velocity_tolerance)
        fast = speed > vlim
        if fast.any():
            k, c = (int(a[0]) for a in np.nonzero(fast))
            raise TrajectoryRejected(
                f"joint {names[c]} between samples {k} and {k + 1}: speed {speed[k, c]:.6g} "
                f"exceeds its velocity limit {self._vmax[idx][c]:.6g}"
            )
        with self._lock:
            if not self._connected:
                raise NotConnected("execute() before connect() or after close()")
            if self._estop:
                raise EStopLatched("e-stop is latched; call reset_estop() before executing")
            if self._faults:
                raise FaultLatched(
                    f"fault latched ({self._faults[0].reason}); clear it with reset_fault()"
                )
            if self._exec is not None:
                raise MotionBusy(f"execution {self._exec.id} is still running")
            gap = np.abs(pos[0] - self._q[idx])
            if np.any(gap > self.options.start_tolerance):
                c = int(np.argmax(gap))
                raise TrajectoryRejected(
                    f"trajectory starts at {names[c]} = {pos[0, c]:.6g} but the joint is at "
                    f"{self._q[idx][c]:.6g} (gap {gap[c]:.3g} > start tolerance "
                    f"{self.options.start_tolerance:.3g})"
                )
            ex = _Execution(self._next_id, times, pos, idx, tau=float(times[0]))
            self._next_id += 1
            self._exec = ex
            self._last_result = None
            event = BridgeEvent(EventKind.EXECUTION_STARTED, self.now(), ex.id,
                                f"{len(times)} samples, {times[-1] - times[0]:.3f} s")
        self._emit([event])
        return ex.id

    def stop(self) -> None:
        events: list[BridgeEvent] = []
        with self._lock:
            ex = self._exec
            if ex is not None and not ex.stopping:
                ex.stopping = True
                k = int(np.searchsorted(ex.times, ex.tau, side="right")) - 1
                k = min(max(k, 0), len(ex.times) - 2)
                seg = np.abs(np.diff(ex.positions[k:], axis=0)) / np.diff(ex.times[k:])[:, None]
                peak = seg.max(axis=0)  # (n,) peak path speed of the remaining samples
                amax = self._amax[ex.idx] * self.options.stop_accel_fraction
                with np.errstate(divide="ignore"):
                    ex.rho = float(np.min(np.where(peak > 0, amax / peak, np.inf)))
                events.append(BridgeEvent(EventKind.STOPPING, self.now(), ex.id,
                                          "controlled stop requested"))
        self._emit(events)

    def estop(self) -> None:
        events: list[BridgeEvent] = []
        with self._lock:
            self._estop = True
            self._v[:] = 0.0
            t = self.now()
            events.append(BridgeEvent(EventKind.ESTOP, t, self._exec.id if self._exec else None,
                                      "e-stop: all arms halted"))
            if self._exec is not None:
                events += self._end(Outcome.ESTOP, "e-stop: all arms halted")
        self._emit(events)

    def reset_estop(self) -> None:
        with self._lock:
            was = self._estop
            self._estop = False
        if was:
            self._emit([BridgeEvent(EventKind.ESTOP_RESET, self.now(), None, "e-stop reset")])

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
            self._emit([BridgeEvent(EventKind.FAULT_RESET, self.now(), None, "fault reset")])

    def wait(self, timeout: float | None = None) -> ExecutionResult | None:
        with self._done_cond:
            if self._exec is None:
                return self._last_result
            self._done_cond.wait_for(lambda: self._exec is None, timeout)
            return self._last_result if self._exec is None else None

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

    def clear_injected_faults(self) -> None:
        """Remove every injected fault cause (latched faults stay until reset_fault())."""
        with self._lock:
            self._stuck.clear()
            self._dropout.clear()

    # -- control loop --------------------------------------------------------------------------
    def _run(self) -> None:
        period = self._period
        last = self.now()
        deadline = last + period
        while not self._quit.is_set():
            delay = deadline - self.now()
            if delay > 0:
                time.sleep(delay)
            now = self.now()
            with self._lock:
                if self._quit.is_set():
                    break
                self._ticks.append(now)
                events = self._step(now, now - last)
            self._emit(events)
            last = now
            deadline += period
            if now - deadline > period:  # fell more than a period behind: resynchronise
                deadline = now + period

    def _fault(self, kind: str, joint: int | None, reason: str, t: float) -> list[BridgeEvent]:
        """Latch a fault, halt all joints and end the execution (lock held)."""
        fault = Fault(kind, self._names[joint] if joint is not None else None, reason, t)
        self._faults.append(fault)
        self._v[:] = 0.0
        events = [BridgeEvent(EventKind.FAULT, t, self._exec.id if self._exec else None,
                              reason, fault)]
        if self._exec is not None:
            events += self._end(Outcome.FAULT, reason, fault)
        return events

    def _end(self, outcome: Outcome, reason: str,
             fault: Fault | None = None) -> list[BridgeEvent]:
        """End the running execution (lock held)."""
        assert self._exec is not None
        t = self.now()
        result = ExecutionResult(self._exec.id, outcome, reason, fault, t)
        self._exec = None
        self._last_result = result
        self._done_cond.notify_all()
        return [BridgeEvent(EventKind.EXECUTION_ENDED, t, result.execution_id, reason, fault,
                            result)]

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
        # Advance the trajectory clock (trapezoidal rule on the clock rate while stopping).
        r0 = ex.rate
        if ex.stopping:
            ex.rate = max(0.0, r0 - ex.rho * dt)
        ex.tau = min(ex.tau + 0.5 * (r0 + ex.rate) * dt, float(ex.times[-1]))
        cmd = ex.command()
        lo, hi = self._lower[ex.idx], self._upper[ex.idx]
        out = (cmd < lo - _LIMIT_TOL) | (cmd > hi + _LIMIT_TOL)
        if out.any():
            c = int(np.argmax(out))
            i = int(ex.idx[c])
            return events + self._fault(
                "joint_limit", i, f"command {cmd[c]:.6g} for joint {self._names[i]} outside "
                f"its limits [{lo[c]:.6g}, {hi[c]:.6g}]", now)
        # Velocity-limited servo; stuck joints do not move.
        q_old = self._q.copy()
        step = cmd - self._q[ex.idx]
        max_step = self._vmax[ex.idx] * _SERVO_SPEED_FACTOR * dt
        new = np.where(np.abs(step) <= max_step, cmd,
                       self._q[ex.idx] + np.sign(step) * max_step)
        for c, i in enumerate(ex.idx):
            if int(i) in self._stuck:
                new[c] = self._q[i]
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
        at_end = ex.tau >= ex.times[-1] and bool(np.all(err == 0.0))
        if ex.stopping and (ex.rate == 0.0 or at_end):
            self._v[:] = 0.0  # at rest: the clock rate (or the trajectory) has reached its end
            events += self._end(Outcome.STOPPED, "controlled stop: at rest")
        elif at_end:
            self._v[:] = 0.0
            events += self._end(Outcome.DONE, "trajectory completed")
        return events
