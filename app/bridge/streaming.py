"""What SimulatedBridge and CanopenBridge share: a bridge that streams a trajectory from its own
control-loop thread.

* :func:`validate_trajectory` checks a trajectory before execute() accepts it (shape, finite,
  strictly increasing times, known and distinct joints, position and velocity limits);
  :meth:`ValidatedTrajectory.check_start` checks its first sample against the joint positions.
* :class:`TrajectoryCursor` is a running trajectory: its clock ``tau``, the linear interpolation
  of the command at it, its progress, and a time bound of a controlled stop (the stop itself
  is :mod:`app.bridge.stop_policy`).
* :class:`StreamingBridge` is the bookkeeping both bridges do alike: joint names, state
  snapshot, the execution record and its end, wait(), progress(), loop timing, and the one
  event dispatch: events go to the listeners from the bridge's event thread
  (:class:`~app.bridge.dispatch.EventDispatcher`), never from the control loop.
* :func:`paced_ticks` paces a control loop; :func:`loop_stats_from` measures it.

Units as in :mod:`app.bridge.base`: [m] or [rad], [m/s] or [rad/s], [s] on the bridge clock.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from app.bridge.base import (
    BridgeEvent,
    EventKind,
    ExecutionProgress,
    ExecutionResult,
    Fault,
    JointStates,
    Outcome,
    RobotBridge,
)
from app.bridge.dispatch import EventDispatcher
from app.bridge.errors import (
    EStopLatched,
    FaultLatched,
    MotionBusy,
    NotConnected,
    TrajectoryRejected,
)

LIMIT_TOL = 1e-9  # [m or rad] slack on position limits (float round-off)
TICK_HISTORY = 4096  # control-tick start times remembered for loop_stats() / tick_times()


# ---------------------------------------------------------------------------------------------
# Loop timing
# ---------------------------------------------------------------------------------------------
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


def loop_stats_from(ticks: np.ndarray) -> LoopStats:
    """Timing of the tick start times ``ticks`` (M,) [s]; zeros for fewer than two ticks."""
    if len(ticks) < 2:
        return LoopStats(0, 0.0, 0.0, 0.0, 0.0)
    d = np.diff(ticks)
    return LoopStats(len(d), float(np.median(d)), float(np.percentile(d, 99)),
                     float(d.max()), float(1.0 / d.mean()))


def paced_ticks(period: float, quit_: threading.Event,
                now: Callable[[], float]) -> Iterator[tuple[float, float]]:
    """Yield ``(now, dt)`` once per ``period`` [s] until ``quit_`` is set.

    ``now`` is the tick's start time [s] and ``dt`` the time since the last tick's [s]. The
    deadlines are fixed (no drift); a loop that fell more than a period behind resynchronises
    instead of catching up with a burst of ticks.
    """
    last = now()
    deadline = last + period
    while not quit_.is_set():
        delay = deadline - now()
        if delay > 0:
            time.sleep(delay)
        t = now()
        yield t, t - last
        last = t
        deadline += period
        if t - deadline > period:  # fell more than a period behind: resynchronise
            deadline = t + period


# ---------------------------------------------------------------------------------------------
# Trajectory checks
# ---------------------------------------------------------------------------------------------
def joint_index(index: Mapping[str, int], name: str, exc: type[Exception]) -> int:
    """The bridge index of joint ``name``; ``exc`` naming the valid joints when unknown.

    ``index`` maps every joint name to its index, in the bridge's joint order."""
    try:
        return index[name]
    except KeyError:
        raise exc(f"unknown joint {name!r}; valid: {', '.join(index)}") from None


@dataclass(frozen=True)
class ValidatedTrajectory:
    """A trajectory that passed :func:`validate_trajectory`.

    Attributes:
        times: (K,) float array [s], strictly increasing, K >= 2.
        positions: (K, n) float array [m or rad], within the joint limits.
        names: The n joint names, the columns of ``positions`` (distinct, all known).
        idx: (n,) int array, column -> bridge joint index.
    """

    times: np.ndarray
    positions: np.ndarray
    names: list[str]
    idx: np.ndarray

    def check_start(self, q: np.ndarray, tolerance: float) -> None:
        """Raise TrajectoryRejected unless the first sample is within ``tolerance`` [m or rad]
        of the current positions ``q`` (all bridge joints, (N,))."""
        pos, names, idx = self.positions, self.names, self.idx
        gap = np.abs(pos[0] - q[idx])
        if np.any(gap > tolerance):
            c = int(np.argmax(gap))
            raise TrajectoryRejected(
                f"trajectory starts at {names[c]} = {pos[0, c]:.6g} but the joint is at "
                f"{q[idx][c]:.6g} (gap {gap[c]:.3g} > start tolerance {tolerance:.3g})"
            )


def validate_trajectory(
    trajectory_times: np.ndarray,
    positions: np.ndarray,
    joint_names: Sequence[str],
    *,
    index: Mapping[str, int],
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    velocity_tolerance: float,
    limits_name: str = "limits",
) -> ValidatedTrajectory:
    """Check execute()'s arguments (see RobotBridge.execute) against the joint limits.

    Args:
        trajectory_times, positions, joint_names: As for RobotBridge.execute.
        index: Joint name -> bridge joint index, in the bridge's joint order.
        lower, upper: (N,) position limits [m or rad] per bridge joint (LIMIT_TOL slack).
        vmax: (N,) velocity limits [m/s or rad/s] per bridge joint.
        velocity_tolerance: Relative slack on ``vmax`` for the sampled segments' speeds.
        limits_name: What the position-limit message calls the limits ("limits",
            "drive limits").

    Returns:
        The trajectory as float arrays with its joints' bridge indices.

    Raises:
        TrajectoryRejected: the message names the joint, the sample and the bound.
    """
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
    idx = np.array([joint_index(index, n, TrajectoryRejected) for n in names])
    if not np.all(np.isfinite(pos)):
        raise TrajectoryRejected("positions contains NaN or inf")
    lo, hi = lower[idx], upper[idx]
    bad = (pos < lo - LIMIT_TOL) | (pos > hi + LIMIT_TOL)
    if bad.any():
        k, c = (int(a[0]) for a in np.nonzero(bad))
        raise TrajectoryRejected(
            f"joint {names[c]} sample {k} (t={times[k]:.4f} s): {pos[k, c]:.6g} outside "
            f"its {limits_name} [{lo[c]:.6g}, {hi[c]:.6g}]"
        )
    speed = np.abs(np.diff(pos, axis=0)) / dts[:, None]  # (K-1, n)
    fast = speed > vmax[idx] * (1.0 + velocity_tolerance)
    if fast.any():
        k, c = (int(a[0]) for a in np.nonzero(fast))
        raise TrajectoryRejected(
            f"joint {names[c]} between samples {k} and {k + 1}: speed {speed[k, c]:.6g} "
            f"exceeds its velocity limit {vmax[idx][c]:.6g}"
        )
    return ValidatedTrajectory(times, pos, names, idx)


# ---------------------------------------------------------------------------------------------
# A running trajectory
# ---------------------------------------------------------------------------------------------
@dataclass
class TrajectoryCursor:
    """A running trajectory and its clock (mutated only under the bridge lock).

    Attributes:
        id: The execution id.
        times: (K,) [s], strictly increasing.
        positions: (K, n) [m or rad].
        idx: (n,) int, columns -> bridge joint indices.
        tau: Trajectory clock [s], from times[0] to times[-1].
        stopping: A controlled stop is slowing the clock down.
    """

    id: int
    times: np.ndarray
    positions: np.ndarray
    idx: np.ndarray
    tau: float
    stopping: bool = False

    @property
    def end(self) -> float:
        """The trajectory's last sample time [s]."""
        return float(self.times[-1])

    def segment(self, tau: float) -> int:
        """Index k in [0, K-2] of the segment [times[k], times[k+1]] that holds ``tau``."""
        k = int(np.searchsorted(self.times, tau, side="right")) - 1
        return min(max(k, 0), len(self.times) - 2)

    def command(self, tau: float | None = None) -> np.ndarray:
        """Linear interpolation of the positions at tau (default: the clock); (n,)."""
        t = self.times
        tau = self.tau if tau is None else tau
        if tau >= t[-1]:
            return self.positions[-1].copy()
        k = self.segment(tau)
        s = (tau - t[k]) / (t[k + 1] - t[k])
        return self.positions[k] + s * (self.positions[k + 1] - self.positions[k])

    def progress(self) -> ExecutionProgress:
        """Trajectory time reached and duration [s], both from the first sample."""
        t0 = float(self.times[0])
        return ExecutionProgress(self.id, self.tau - t0, self.end - t0, self.stopping)

    def remaining_peak_speed(self) -> np.ndarray:
        """(n,) peak path speed [m/s or rad/s] over the samples from the clock's segment on."""
        k = self.segment(self.tau)
        seg = np.abs(np.diff(self.positions[k:], axis=0)) / np.diff(self.times[k:])[:, None]
        return seg.max(axis=0)

    def stop_ramp_time(self, accel: np.ndarray) -> float:
        """A bound [s] of a controlled stop's time to rest: the time a clock rate ramp from 1
        to 0 takes when no joint's braking term ``|q_j'(tau)| * rate`` exceeds ``accel`` (n,)
        [m/s**2 or rad/s**2], for the remaining samples' peak path speeds (0.0 when nothing
        moves any more)."""
        return float(np.max(self.remaining_peak_speed() / accel))


TickObserver = Callable[[float, np.ndarray, np.ndarray, bool, bool,
                          "tuple[str, str, str, float] | None",
                          "tuple[int, float, float, bool] | None"], None]
"""``observer(t_state, q (N,), v (N,), moving, estop, fault, progress)``: ``fault`` is (kind,
joint or "", reason, time) or None; ``progress`` is (execution id, t, duration, stopping) or
None. Called with the bridge lock held; ``q`` and ``v`` are the bridge's own arrays (copy them)."""


# ---------------------------------------------------------------------------------------------
# The shared bookkeeping
# ---------------------------------------------------------------------------------------------
class StreamingBridge(RobotBridge):
    """A RobotBridge that streams trajectories from a control-loop thread.

    It keeps, under ``_lock`` (``_cond`` is its condition, notified when an execution ends):
    the joint names and limits, the state snapshot (``_t_state``, ``_q``, ``_v``), the
    running execution ``_exec`` (a TrajectoryCursor), the last result, the latched faults, the
    e-stop latch, ``_connected`` and the control-tick start times ``_ticks``. Subclasses
    fill ``_q`` and ``_v`` and run the loop.

    Events: subclasses hand them to :meth:`_post` (never to ``_emit`` directly), without
    holding the lock; the event thread (``_events``) delivers them in order. A subclass
    starts it in connect() before its loop runs and stops it in close() after the loop ended.

    Args:
        names: Full names of the bridge's joints, in order (N).
        lower, upper: (N,) position limits [m or rad].
        vmax: (N,) velocity limits [m/s or rad/s].
        amax: (N,) acceleration limits [m/s**2 or rad/s**2].
        period: Nominal control period [s].
        event_thread: Name of the event thread.
    """

    def __init__(self, names: Sequence[str], lower: np.ndarray, upper: np.ndarray,
                 vmax: np.ndarray, amax: np.ndarray, period: float,
                 event_thread: str = "bridge-events") -> None:
        super().__init__()
        # Events go to the listeners from one dispatcher thread, in order (dispatch.py).
        self._events = EventDispatcher(self._emit, event_thread)
        self._names: tuple[str, ...] = tuple(names)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._lower = lower
        self._upper = upper
        self._vmax = vmax
        self._amax = amax
        self._period = period
        n = len(self._names)
        self._q = np.zeros(n)  # actual positions [m or rad]
        self._v = np.zeros(n)  # velocities [m/s or rad/s]
        self._t_state = time.perf_counter()

        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._connected = False
        self._exec: TrajectoryCursor | None = None
        self._next_id = 1
        self._last_result: ExecutionResult | None = None
        self._faults: list[Fault] = []
        self._estop = False
        self._ticks: deque[float] = deque(maxlen=TICK_HISTORY)
        self._tick_observer: TickObserver | None = None

    # -- events ------------------------------------------------------------------------------
    def _post(self, events: Sequence[BridgeEvent]) -> None:
        """Hand events to the event thread (call without holding the lock; delivered at
        once, on this thread, while the event thread is not running)."""
        self._events.post(events)

    def flush_events(self, timeout: float = 2.0) -> bool:
        """Block until every event posted so far has reached the listeners; False on timeout."""
        return self._events.flush(timeout)

    @property
    def dropped_events(self) -> int:
        """Events dropped because a listener did not return (see app.bridge.dispatch)."""
        return self._events.dropped

    # -- tick observer ---------------------------------------------------------------------------
    def set_tick_observer(self, observer: TickObserver | None) -> None:
        """Call ``observer`` at the end of every control tick, on the loop's thread with the
        bridge lock held (the control process publishes the state to shared memory from it).
        It must be quick and must not call back into the bridge."""
        with self._lock:
            self._tick_observer = observer

    def publish_now(self) -> None:
        """Hand the current state to the tick observer now (after a command changed a latch
        or started a motion: a reader must not see the state from before it)."""
        with self._lock:
            if self._connected:
                self._observe_tick()

    def _observe_tick(self) -> None:
        """Hand this tick's state to the observer (lock held; the loops call it last)."""
        observer = self._tick_observer
        if observer is None:
            return
        fault = self._faults[0] if self._faults else None
        ex = self._exec
        progress = (None if ex is None else
                    (ex.id, *(lambda p: (p.t, p.duration, p.stopping))(ex.progress())))
        # moving as read_state() says it (a CANopen drive still ramping down after an e-stop
        # or a fault moves, with no execution running).
        observer(self._t_state, self._q, self._v, self._moving(), self._estop,
                 None if fault is None else (fault.kind, fault.joint or "", fault.reason,
                                             fault.time),
                 progress)

    # -- helpers -------------------------------------------------------------------------------
    @staticmethod
    def now() -> float:
        """The bridge clock [s] (time.perf_counter)."""
        return time.perf_counter()

    def _joint_index(self, name: str, exc: type[Exception]) -> int:
        return joint_index(self._index, name, exc)

    def _validate(self, trajectory_times: np.ndarray, positions: np.ndarray,
                  joint_names: Sequence[str], velocity_tolerance: float,
                  limits_name: str = "limits") -> ValidatedTrajectory:
        """:func:`validate_trajectory` against this bridge's joints and limits."""
        return validate_trajectory(trajectory_times, positions, joint_names, index=self._index,
                                   lower=self._lower, upper=self._upper, vmax=self._vmax,
                                   velocity_tolerance=velocity_tolerance,
                                   limits_name=limits_name)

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
                moving=self._moving(),
                fault=self._faults[0] if self._faults else None,
                estop_latched=self._estop,
            )

    def _moving(self) -> bool:
        """JointStates.moving (lock held): a trajectory runs or decelerates."""
        return self._exec is not None

    def faults(self) -> tuple[Fault, ...]:
        with self._lock:
            return tuple(self._faults)

    def progress(self) -> ExecutionProgress | None:
        with self._lock:
            return self._exec.progress() if self._exec is not None else None

    def loop_stats(self) -> LoopStats:
        """Timing of the last (up to 4095) control ticks; zeros before two ticks."""
        return loop_stats_from(self.tick_times())

    def tick_times(self) -> np.ndarray:
        """Start times [s] of the last (up to 4096) control ticks, bridge clock (now()).

        A copy taken under the bridge lock: read-only for the caller, safe while the loop runs.
        """
        with self._lock:
            return np.array(self._ticks)

    # -- executions ----------------------------------------------------------------------------
    def _refuse_motion(self) -> None:
        """Raise why a new execution cannot start now, if it cannot (lock held)."""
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

    def _begin(self, ex: TrajectoryCursor) -> BridgeEvent:
        """Make ``ex`` (built with id ``_next_id``) the running execution (lock held); its
        EXECUTION_STARTED event."""
        self._next_id += 1
        self._exec = ex
        self._last_result = None
        times = ex.times
        return BridgeEvent(EventKind.EXECUTION_STARTED, self.now(), ex.id,
                           f"{len(times)} samples, {times[-1] - times[0]:.3f} s")

    def _end(self, outcome: Outcome, reason: str,
             fault: Fault | None = None) -> list[BridgeEvent]:
        """End the running execution (lock held)."""
        assert self._exec is not None
        t = self.now()
        result = ExecutionResult(self._exec.id, outcome, reason, fault, t)
        self._exec = None
        self._last_result = result
        self._cond.notify_all()
        return [BridgeEvent(EventKind.EXECUTION_ENDED, t, result.execution_id, reason, fault,
                            result)]

    def _latch_fault(self, kind: str, joint: int | None, reason: str,
                     t: float) -> list[BridgeEvent]:
        """Latch a Fault (``joint``: bridge index or None) and end the running execution with it
        (lock held); the FAULT event and the execution's end."""
        fault = Fault(kind, self._names[joint] if joint is not None else None, reason, t)
        self._faults.append(fault)
        events = [BridgeEvent(EventKind.FAULT, t, self._exec.id if self._exec else None,
                              reason, fault)]
        if self._exec is not None:
            events += self._end(Outcome.FAULT, reason, fault)
        return events

    def _latch_estop(self, reason: str) -> list[BridgeEvent]:
        """Latch the e-stop and end the running execution with ESTOP (lock held); the ESTOP
        event (with ``reason``) and the execution's end."""
        self._estop = True
        events = [BridgeEvent(EventKind.ESTOP, self.now(), self._exec.id if self._exec else None,
                              reason)]
        if self._exec is not None:
            events += self._end(Outcome.ESTOP, "e-stop: all arms halted")
        return events

    def _end_on_close(self) -> list[BridgeEvent]:
        """End a running execution with a "disconnected" fault (lock held; close())."""
        if self._exec is None:
            return []
        fault = Fault("disconnected", None, "bridge closed during execution", self.now())
        return self._end(Outcome.FAULT, fault.reason, fault)

    def _command_outside_limits(self, ex: TrajectoryCursor,
                                cmd: np.ndarray) -> tuple[int, str] | None:
        """(joint index, reason) when the command ``cmd`` (n,) of ``ex`` leaves the position
        limits (beyond LIMIT_TOL), else None."""
        lo, hi = self._lower[ex.idx], self._upper[ex.idx]
        out = (cmd < lo - LIMIT_TOL) | (cmd > hi + LIMIT_TOL)
        if not out.any():
            return None
        c = int(np.argmax(out))
        i = int(ex.idx[c])
        return i, (f"command {cmd[c]:.6g} for joint {self._names[i]} outside its limits "
                   f"[{lo[c]:.6g}, {hi[c]:.6g}]")

    def wait(self, timeout: float | None = None) -> ExecutionResult | None:
        with self._cond:
            if self._exec is None:
                return self._last_result
            self._cond.wait_for(lambda: self._exec is None, timeout)
            return self._last_result if self._exec is None else None
