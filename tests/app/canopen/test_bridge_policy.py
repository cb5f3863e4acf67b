"""The two streaming bridges behind one interface behave alike (issue 16, item 8): one event
dispatch (a listener never runs on the control loop, nor on the caller of execute()) and one
controlled-stop policy (the same stop trajectory from the same state, within the limits).

Here, next to the CANopen fixtures, because every test runs on both bridges: the simulator and
the CANopen bridge on 18 simulated CiA 402 drives on the virtual bus.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import fresh_channel, polyline_distance, smooth_move

from app.bridge import BridgeEvent, Outcome, SimOptions, SimulatedBridge
from app.bridge.canopen import CanopenBridge, CanopenConfig, SimulatedDriveBus
from app.bridge.canopen.execution import CspExecution
from app.bridge.sim import _Execution
from app.bridge.streaming import StreamingBridge
from app.motion.trajectory import parameterise
from robot_description.parameters import load_parameters

J2 = "middle_j2_shoulder"
J3 = "middle_j3_elbow"
MIDDLE = [f"middle_{s}" for s in ("j1_lift", "j2_shoulder", "j3_elbow", "j4_wrist_yaw",
                                   "j5_wrist_pitch", "j6_wrist_roll")]


@pytest.fixture(params=["sim", "canopen"])
def bridge(request: pytest.FixtureRequest, config: CanopenConfig) -> Iterator[StreamingBridge]:
    """A connected bridge of either kind."""
    b: StreamingBridge
    if request.param == "sim":
        b = SimulatedBridge()
    else:
        channel = fresh_channel("policy")
        b = CanopenBridge(config, "virtual", channel,
                          simulated_drives=SimulatedDriveBus(config, channel))
    b.connect()
    try:
        yield b
    finally:
        b.close()


# -- one event dispatch ----------------------------------------------------------------------
def test_a_blocking_listener_delays_neither_the_loop_nor_the_caller(
        bridge: StreamingBridge) -> None:
    release = threading.Event()
    threads: set[str] = set()
    seen: list[BridgeEvent] = []

    def listener(event: BridgeEvent) -> None:
        threads.add(threading.current_thread().name)
        release.wait(5.0)  # blocks every event until the test lets go
        seen.append(event)

    bridge.add_listener(listener)
    q0 = bridge.read_state().positions[J2]
    t, q = smooth_move(q0, q0 + 0.05)
    try:
        t0 = time.monotonic()
        bridge.execute(t, q[:, None], [J2])  # EXECUTION_STARTED goes to the blocked listener
        assert time.monotonic() - t0 < 0.5, "execute() waited for a listener"
        result = bridge.wait(timeout=5.0)  # EXECUTION_ENDED too (on the sim, from its loop)
        assert result is not None and result.outcome is Outcome.DONE, result
        t_end = bridge.now()
        time.sleep(0.5)
        ticks = bridge.tick_times()
        # The loop kept its rate while the listener blocked (at least half of it: a loaded
        # machine runs late, a blocked loop does not run at all).
        assert np.sum(ticks > t_end) >= 0.5 * 0.5 / bridge.control_period, len(ticks)
        t1 = time.monotonic()
        bridge.stop()  # idle: a no-op, and it must not wait either
        bridge.estop()  # ESTOP to the blocked listener
        assert time.monotonic() - t1 < 0.5, "stop() / estop() waited for a listener"
        assert bridge.read_state().estop_latched
    finally:
        release.set()
    assert bridge.flush_events()
    assert [e.kind.value for e in seen] == ["execution_started", "execution_ended", "estop"]
    loops = {"sim-bridge-loop", "canopen-bridge-loop", "MainThread"}
    assert threads and not threads & loops, threads  # the event thread, nothing else
    bridge.reset_estop()


# -- one stop policy ---------------------------------------------------------------------------
def _run_stop(b: SimulatedBridge | CanopenBridge, ex: _Execution | CspExecution,
              stop_at: int) -> np.ndarray:
    """Tick the bridge's own motion code one control period at a time (no loop thread: the
    same clock for both): ``stop_at`` periods of motion, stop(), then until the commanded
    motion is at rest. The commands of every period from the stop on, (M, n)."""
    period = b.control_period
    commands = []
    with b._lock:
        b._exec = ex
    for k in range(100_000):
        if k == stop_at:
            b.stop()
        with b._lock:
            now = b.now()
            if isinstance(b, SimulatedBridge):
                b._step(now, period)
                done = b._exec is None
            else:
                b._advance(now, period)
                assert isinstance(ex, CspExecution)
                done = ex.rest_sent
                b._q[ex.idx] = b._cmd[ex.idx]  # the drives follow their targets
            assert not b._faults, b._faults
        if k >= stop_at - 2:
            commands.append(ex.command())
        if k > stop_at and done:
            return np.array(commands)
    raise AssertionError("the stop did not come to rest")


def test_both_bridges_stop_alike_on_the_path_within_the_limits(config: CanopenConfig) -> None:
    period = config.bus.period
    sim = SimulatedBridge(options=SimOptions(rate_hz=1.0 / period))
    can = CanopenBridge(config, "virtual", fresh_channel("stop-policy"))
    assert sim.control_period == pytest.approx(can.control_period)
    assert sim.options.stop_accel_fraction == can.options.stop_accel_fraction
    q0 = {n: 0.0 for n in MIDDLE}
    path = [(0.0, 0.0), (0.3, 0.25), (0.5, -0.1)]
    traj = parameterise(load_parameters(), "middle", path, q0, velocity_scale=1.0)
    names = list(traj.joint_names)
    times, pos = np.asarray(traj.times), np.asarray(traj.positions)
    stop_at = int(0.7 * (times[-1] - times[0]) / period)  # on the second segment, moving
    runs = []
    for b in (sim, can):
        idx = np.array([b.joint_names.index(n) for n in names])
        if isinstance(b, SimulatedBridge):
            ex: _Execution | CspExecution = _Execution(1, times, pos, idx, tau=float(times[0]))
        else:
            ex = CspExecution(1, times, pos, idx, tau=float(times[0]), arm_idx=idx)
        runs.append(_run_stop(b, ex, stop_at))
    a, c = runs
    assert a.shape == c.shape, (a.shape, c.shape)  # the same number of periods to rest
    assert np.max(np.abs(a - c)) <= 1e-9, np.max(np.abs(a - c))
    amax = np.array([can.config.drive(n).acceleration for n in names])
    for cmds in runs:
        # On the planned path, within every joint's acceleration limit, and at rest.
        cols = [names.index(J2), names.index(J3)]
        assert polyline_distance(cmds[:, cols], pos[:, cols]).max() <= 1e-9
        acc = np.abs(np.diff(cmds, 2, axis=0)) / period**2
        assert np.all(acc <= amax * (1 + 1e-9)), (acc.max(axis=0), amax)
        assert np.array_equal(cmds[-1], cmds[-2])
        assert np.abs(cmds[-1] - pos[-1]).max() > 1e-3  # stopped short of the goal
        lo = np.array([can.config.drive(n).lower for n in names])
        hi = np.array([can.config.drive(n).upper for n in names])
        assert np.all((cmds >= lo) & (cmds <= hi))
