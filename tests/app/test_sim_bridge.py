"""Tests for app/bridge/sim.py: following, loop rate, stop, e-stop, faults, refused commands."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from app.bridge import (
    BridgeEvent,
    EStopLatched,
    EventKind,
    FaultLatched,
    MotionBusy,
    NotConnected,
    Outcome,
    SimOptions,
    SimulatedBridge,
    TrajectoryRejected,
)

J = "left_j2_shoulder"
VMAX = math.radians(30.0)  # [rad/s] from robot.toml
AMAX = math.radians(60.0)  # [rad/s^2]


def trapezoid(q0: float, q1: float, v: float, a: float, dt: float = 0.01):
    """Rest-to-rest trapezoidal profile sampled every dt: times (K,), positions (K, 1)."""
    d = abs(q1 - q0)
    ta = min(v / a, math.sqrt(d / a))
    vp = a * ta
    tc = max(0.0, (d - a * ta * ta) / vp)
    T = 2 * ta + tc
    t = np.append(np.arange(0.0, T, dt), T)

    def s(x: float) -> float:
        if x < ta:
            return 0.5 * a * x * x
        if x < ta + tc:
            return 0.5 * a * ta * ta + vp * (x - ta)
        y = T - x
        return d - 0.5 * a * y * y

    q = np.array([q0 + math.copysign(s(x), q1 - q0) for x in t])
    q[-1] = q1
    return t, q[:, None]


@pytest.fixture
def bridge():
    b = SimulatedBridge(options=SimOptions(rate_hz=200.0))
    b.connect()
    yield b
    b.close()


def test_state_has_all_18_active_joints(bridge: SimulatedBridge) -> None:
    s = bridge.read_state()
    assert len(s.positions) == len(s.velocities) == 18
    assert set(s.positions) == set(bridge.joint_names)
    assert not s.moving and s.fault is None and not s.estop_latched
    with pytest.raises(TypeError):
        s.positions[J] = 1.0  # type: ignore[index]


def test_follows_trajectory_to_goal(bridge: SimulatedBridge) -> None:
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    before = bridge.read_state().positions
    t, q = trapezoid(0.0, 0.4, VMAX, AMAX)
    t2, q2 = trapezoid(0.0, 0.05, 0.05, 0.1)
    n = max(len(t), len(t2))
    times = np.linspace(0.0, max(t[-1], t2[-1]), n)
    pos = np.column_stack([np.interp(times, t, q[:, 0]), np.interp(times, t2, q2[:, 0])])
    eid = bridge.execute(times, pos, [J, "right_j1_lift"])
    assert bridge.read_state().moving
    with pytest.raises(MotionBusy):
        bridge.execute(times, pos, [J, "right_j1_lift"])
    result = bridge.wait(timeout=10.0)
    assert result is not None and result.outcome is Outcome.DONE and result.execution_id == eid
    s = bridge.read_state()
    assert abs(s.positions[J] - 0.4) <= 1e-6
    assert abs(s.positions["right_j1_lift"] - 0.05) <= 1e-6
    assert not s.moving and all(v == 0.0 for v in s.velocities.values())
    others = set(bridge.joint_names) - {J, "right_j1_lift"}
    assert all(s.positions[n] == before[n] for n in others)
    assert bridge.flush_events()  # listeners get events from the bridge's event thread
    kinds = [e.kind for e in events]
    assert kinds == [EventKind.EXECUTION_STARTED, EventKind.EXECUTION_ENDED]


def test_loop_rate(bridge: SimulatedBridge) -> None:
    time.sleep(1.0)
    st = bridge.loop_stats()
    print(f"\nloop: {st.samples} ticks, median {st.median_period * 1e3:.3f} ms, "
          f"p99 {st.p99_period * 1e3:.3f} ms, max {st.max_period * 1e3:.3f} ms, "
          f"{st.rate_hz:.1f} Hz")
    assert st.samples >= 50
    assert st.rate_hz >= 50.0
    assert st.median_period <= 2 * bridge.control_period


def _record(bridge: SimulatedBridge, until: float) -> list[tuple[float, float, float]]:
    """Poll (time, position, velocity) of J until the execution ends or ``until`` passes."""
    rows = []
    while time.perf_counter() < until:
        s = bridge.read_state()
        if not rows or s.time != rows[-1][0]:
            rows.append((s.time, s.positions[J], s.velocities[J]))
        if not s.moving:
            break
        time.sleep(0.001)
    return rows


def test_stop_decelerates_within_limits(bridge: SimulatedBridge) -> None:
    t, q = trapezoid(0.0, 1.0, VMAX, AMAX)
    bridge.execute(t, q, [J])
    time.sleep(1.2)  # cruising at VMAX by now (ramp 0.5 s)
    t_stop = time.perf_counter()
    bridge.stop()
    bridge.stop()  # a second stop is harmless
    rows = _record(bridge, time.perf_counter() + 5.0)
    result = bridge.wait(timeout=5.0)
    assert result is not None and result.outcome is Outcome.STOPPED
    s = bridge.read_state()
    assert not s.moving and s.velocities[J] == 0.0
    assert 0.0 < s.positions[J] < 1.0 - 1e-3  # stopped short of the goal
    tt, _, vv = (np.array(c) for c in zip(*rows, strict=True))
    assert np.all(np.abs(vv) <= VMAX * (1 + 1e-6))
    # Deceleration over 0.1 s windows: on a loaded machine a single late control tick makes a
    # one-sample velocity step look like a huge acceleration, which says nothing about braking.
    j = np.searchsorted(tt, tt + 0.1)
    ok = j < len(tt)
    i = np.flatnonzero(ok)
    acc = np.abs(vv[j[ok]] - vv[i]) / (tt[j[ok]] - tt[i])
    assert acc.size and acc.max() <= AMAX * 1.1
    assert tt[-1] - t_stop <= VMAX / (0.5 * AMAX) + 0.2  # rho = 0.5 a / v: ~1 s to rest
    bridge.stop()  # stop while idle: accepted, no-op


def test_estop_halts_and_latches(bridge: SimulatedBridge) -> None:
    t, q = trapezoid(0.0, 1.0, VMAX, AMAX)
    bridge.execute(t, q, [J])
    time.sleep(1.0)
    before = bridge.read_state().positions[J]
    bridge.estop()
    frozen = bridge.read_state()
    assert frozen.estop_latched and not frozen.moving
    assert abs(frozen.positions[J] - before) <= VMAX * 1.5 * bridge.control_period + 1e-12
    time.sleep(0.1)
    later = bridge.read_state()
    assert dict(later.positions) == dict(frozen.positions)
    assert all(v == 0.0 for v in later.velocities.values())
    result = bridge.wait(0.0)
    assert result is not None and result.outcome is Outcome.ESTOP
    here = frozen.positions[J]
    t2, q2 = trapezoid(here, here + 0.01, VMAX, AMAX)
    with pytest.raises(EStopLatched, match="reset_estop"):
        bridge.execute(t2, q2, [J])
    bridge.estop()  # accepted again while latched
    bridge.reset_estop()
    bridge.execute(t2, q2, [J])
    assert bridge.wait(5.0).outcome is Outcome.DONE


@pytest.mark.parametrize("kind", ["joint_stuck", "drive_dropout"])
def test_injected_fault_ends_in_fault(bridge: SimulatedBridge, kind: str) -> None:
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    t, q = trapezoid(0.0, 0.5, VMAX, AMAX)
    bridge.execute(t, q, [J])
    time.sleep(0.3)
    bridge.inject_fault(kind, J)  # type: ignore[arg-type]
    result = bridge.wait(timeout=5.0)
    assert result is not None and result.outcome is Outcome.FAULT
    assert result.fault is not None and result.fault.joint == J
    expected = "following error" if kind == "joint_stuck" else "dropped out"
    assert expected in result.reason and J in result.reason
    s = bridge.read_state()
    assert s.fault == result.fault and not s.moving
    assert bridge.flush_events() and EventKind.FAULT in [e.kind for e in events]
    here = s.positions[J]
    t2, q2 = trapezoid(here, here + 0.01, VMAX, AMAX)
    with pytest.raises(FaultLatched):
        bridge.execute(t2, q2, [J])
    if kind == "drive_dropout":
        with pytest.raises(FaultLatched, match="still dropped out"):
            bridge.reset_fault()
    bridge.clear_injected_faults()
    bridge.reset_fault()
    assert bridge.faults() == ()
    bridge.execute(t2, q2, [J])
    assert bridge.wait(5.0).outcome is Outcome.DONE


def test_dropout_while_idle_latches(bridge: SimulatedBridge) -> None:
    bridge.inject_fault("drive_dropout", "middle_j1_lift")
    deadline = time.perf_counter() + 2.0
    while not bridge.faults() and time.perf_counter() < deadline:
        time.sleep(0.005)
    (fault,) = bridge.faults()
    assert fault.kind == "drive_dropout" and fault.joint == "middle_j1_lift"


@pytest.mark.parametrize(
    ("times", "positions", "names", "match"),
    [
        ([0.0, 10.0], [[0.0], [3.2]], [J], r"outside its limits \[-2.96706, 2.96706\]"),
        ([0.0, 1.0], [[0.0], [-0.01]], ["left_j1_lift"], "left_j1_lift sample 1"),
        ([0.0, 1.0], [[0.0], [1.0]], [J], "exceeds its velocity limit 0.523599"),
        ([0.0, 1.0], [[0.1], [0.2]], [J], "trajectory starts at"),
        ([0.0, 1.0], [[0.0], [0.1]], ["left_j7"], "unknown joint 'left_j7'; valid: middle_j1"),
        ([0.0, 1.0], [[0.0], [math.nan]], [J], "NaN"),
        ([0.0, 0.0], [[0.0], [0.0]], [J], "strictly increasing"),
        ([0.0], [[0.0]], [J], "K >= 2"),
        ([0.0, 1.0], [[0.0, 0.0], [0.1, 0.1]], [J], r"shape \(K, n\)"),
        ([0.0, 1.0], [[0.0, 0.0], [0.1, 0.1]], [J, J], "repeats"),
    ],
)
def test_bad_commands_refused(bridge: SimulatedBridge, times, positions, names, match) -> None:
    before = bridge.read_state().positions
    with pytest.raises(TrajectoryRejected, match=match):
        bridge.execute(np.array(times), np.array(positions), names)
    time.sleep(2 * bridge.control_period)
    s = bridge.read_state()
    assert not s.moving and s.fault is None and dict(s.positions) == dict(before)


def test_not_connected() -> None:
    b = SimulatedBridge()
    with pytest.raises(NotConnected):
        b.read_state()
    with b:
        assert b.read_state().time > 0
    with pytest.raises(NotConnected):
        b.execute(np.array([0.0, 1.0]), np.zeros((2, 1)), [J])


def test_options_validated() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        SimOptions(rate_hz=0.0)
    with pytest.raises(ValueError, match=r"initial position of left_j1_lift = 0.5"):
        SimulatedBridge(options=SimOptions(initial_positions={"left_j1_lift": 0.5}))
