"""CanopenBridge against 18 simulated CiA 402 drives on python-can's virtual bus.

Every frame between the bridge (canopen RemoteNodes) and the drives (canopen LocalNodes) goes
over the virtual CAN channel: NMT, SDO, RPDO/TPDO on SYNC, heartbeats and EMCY.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import canopen
import numpy as np
import pytest
from conftest import (
    BusCycle,
    BusMonitor,
    Rig,
    fresh_channel,
    polyline_distance,
    smooth_move,
    wait_for,
)

from app.bridge import BridgeEvent, EStopLatched, EventKind, FaultLatched, Outcome
from app.bridge.base import ExecutionResult
from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    CanopenStartupError,
    SimulatedDriveBus,
)
from app.bridge.canopen.cia402 import SW_TARGET_REACHED, Controlword, State, decode_state
from app.bridge.errors import MotionBusy, NotConnected, TrajectoryRejected
from app.bridge.stop_policy import stop_step
from app.motion.trajectory import parameterise
from robot_description.parameters import load_parameters

J2 = "middle_j2_shoulder"
J3 = "middle_j3_elbow"
MIDDLE = [f"middle_{s}" for s in ("j1_lift", "j2_shoulder", "j3_elbow", "j4_wrist_yaw",
                                   "j5_wrist_pitch", "j6_wrist_roll")]


def _states(rig: Rig, joints: list[str] | None = None) -> set[State]:
    names = joints if joints is not None else list(rig.drives.drives)
    return {rig.drives.drive(n).snapshot().state for n in names}


def _start_move(rig: Rig, joint: str, delta: float) -> tuple[int, np.ndarray, np.ndarray]:
    q0 = rig.bridge.read_state().positions[joint]
    t, q = smooth_move(q0, q0 + delta)
    return rig.bridge.execute(t, q[:, None], [joint]), t, q


# -- start-up ----------------------------------------------------------------------------------
def test_enable_sequence_brings_every_drive_to_operation_enabled(rig: Rig) -> None:
    bridge = rig.bridge
    for name, drive in rig.drives.drives.items():
        snap = drive.snapshot()
        assert snap.nmt_state == "OPERATIONAL", name
        assert snap.state is State.OPERATION_ENABLED, name
        # What the bridge wrote by SDO is in the drive's object dictionary.
        node = drive.node
        assert node.sdo[0x6060].raw == 8  # cyclic synchronous position
        assert node.sdo[0x1017].raw == 100  # heartbeat producer [ms]
        assert node.sdo[0x605A].raw == 6  # quick stop: ramp, then hold in QSA
        assert node.sdo[0x1016][1].raw == (127 << 16) | 800  # consumes the bridge's heartbeat
        assert node.tpdo[1].enabled and node.tpdo[1].trans_type == 1
        assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x603F]
        assert [v.index for v in node.rpdo[1].map] == [0x6040, 0x607A]
        assert snap.syncs > 0
    status = bridge.drive_status()
    assert len(status) == 18 and all(s.state == "operation_enabled" for s in status)
    assert len({s.identity.serial for s in status if s.identity}) == 18
    assert all(s.identity and s.identity.device_type & 0xFFFF == 402 for s in status)
    state = bridge.read_state()
    assert set(state.positions) == set(bridge.joint_names) and len(state.positions) == 18
    assert not state.moving and state.fault is None and bridge.faults() == ()
    assert bridge.control_period == pytest.approx(0.01)


def test_preset_positions_come_back_from_the_encoders(config: CanopenConfig) -> None:
    channel = fresh_channel("preset")
    start = {J2: math.radians(-20.0), "left_j1_lift": 0.123, "right_j4_wrist_yaw": 0.5}
    drives = SimulatedDriveBus(config, channel, initial_positions=start)
    with CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        q = bridge.read_state().positions
        for name, value in start.items():
            assert q[name] == pytest.approx(value, abs=1e-6)
        assert q[J3] == 0.0
    with pytest.raises(NotConnected):
        bridge.read_state()


def test_a_drive_in_fault_at_start_up_is_reset_where_the_cause_is_gone(
        config: CanopenConfig) -> None:
    channel = fresh_channel("startfault")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive(J3).raise_fault(0x2310)
    drives.drive(J3).clear_fault()  # cause gone, fault still latched in the drive
    with CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        assert drives.drive(J3).snapshot().state is State.OPERATION_ENABLED
        assert bridge.faults() == ()


def test_start_up_refuses_while_a_drive_stays_in_fault(config: CanopenConfig) -> None:
    channel = fresh_channel("stuckfault")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive(J3).raise_fault(0x7305)  # cause stays
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    with pytest.raises(CanopenStartupError) as info:
        bridge.connect()
    msg = str(info.value)
    assert "node 23 (middle_j3_elbow) is fault" in msg and "0x7305" in msg
    with pytest.raises(NotConnected):
        bridge.read_state()


def test_start_up_refuses_when_a_drive_is_missing(config: CanopenConfig) -> None:
    channel = fresh_channel("missing")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive("right_j5_wrist_pitch").drop_out()
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    with pytest.raises(CanopenStartupError, match=r"node 35 \(right_j5_wrist_pitch\) does not "
                       "answer SDO"):
        bridge.connect()


# -- motion ------------------------------------------------------------------------------------
def test_trajectory_is_followed_to_the_goal(rig: Rig) -> None:
    bridge = rig.bridge
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    q0 = bridge.read_state().positions
    t2, p2 = smooth_move(q0[J2], q0[J2] + 0.4)
    p3 = q0[J3] - 0.2 * (1 - np.cos(np.pi * t2 / t2[-1])) / 2
    tl, pl = smooth_move(q0["right_j1_lift"], 0.02, v=0.05, a=0.1)
    pl = np.interp(t2, tl * t2[-1] / tl[-1], pl)  # stretched: slower than its limits
    eid = bridge.execute(t2, np.column_stack([p2, p3, pl]), [J2, J3, "right_j1_lift"])
    assert bridge.read_state().moving
    with pytest.raises(MotionBusy):
        bridge.execute(t2, np.column_stack([p2]), [J2])
    progress = bridge.progress()
    assert progress is not None and progress.execution_id == eid
    assert progress.duration == pytest.approx(t2[-1])
    result = bridge.wait(5.0)
    assert result is not None and result.execution_id == eid
    assert result.outcome is Outcome.DONE, result
    q = bridge.read_state().positions
    assert q[J2] == pytest.approx(q0[J2] + 0.4, abs=math.radians(0.01))
    assert q[J3] == pytest.approx(q0[J3] - 0.2, abs=math.radians(0.01))
    assert q["right_j1_lift"] == pytest.approx(0.02, abs=5e-5)
    assert q["left_j2_shoulder"] == q0["left_j2_shoulder"]  # other joints held
    assert bridge.flush_events()  # listeners get events from the bridge's event thread
    kinds = [e.kind for e in events]
    assert kinds == [EventKind.EXECUTION_STARTED, EventKind.EXECUTION_ENDED]
    assert not bridge.read_state().moving


def test_bad_trajectories_are_rejected(rig: Rig) -> None:
    bridge = rig.bridge
    q0 = bridge.read_state().positions[J2]
    t = np.array([0.0, 1.0])
    with pytest.raises(TrajectoryRejected, match="drive limits"):
        bridge.execute(t, np.array([[q0], [math.radians(171.0)]]), [J2])
    with pytest.raises(TrajectoryRejected, match="starts at"):
        bridge.execute(t, np.array([[q0 + 0.01], [q0 + 0.02]]), [J2])
    with pytest.raises(TrajectoryRejected, match="velocity limit"):
        bridge.execute(t, np.array([[q0], [q0 + 1.0]]), [J2])
    with pytest.raises(TrajectoryRejected, match="unknown joint"):
        bridge.execute(t, np.array([[0.0], [0.0]]), ["middle_passive_slide"])


@dataclass
class StopRecord:
    """What a controlled stop put on the wire (see _stop_mid_motion)."""

    result: ExecutionResult
    events: list[BridgeEvent]
    cycles: list[BusCycle]
    first: int  # first period computed after stop() (or the one in flight then)
    quick_stop: int  # first period with the quick stop controlword on the moving arm
    enabled: int  # first period after it with every moving-arm drive told to enable again
    od: list[dict[int, tuple[int, int]]]  # per SYNC: node -> (0x6041, 0x607A) of the arm


def _od_probe(rig: Rig, joints: list[str]) -> tuple[list[dict[int, tuple[int, int]]],
                                                     Callable[..., None]]:
    """A SYNC listener on the drives' own network, after the drives' (it subscribed later,
    and canopen calls the subscribers in order): right after every drive has processed a
    SYNC it reads statusword 0x6041 and latched target 0x607A from their object dictionaries."""
    drives = [rig.drives.drive(n) for n in joints]
    records: list[dict[int, tuple[int, int]]] = []

    def on_sync(can_id: int, data: bytearray, timestamp: float) -> None:
        records.append({
            d.node_id: (struct.unpack("<H", d.node.sdo.upload(0x6041, 0))[0],
                        struct.unpack("<i", d.node.sdo.upload(0x607A, 0))[0])
            for d in drives})

    return records, on_sync


def _stop_mid_motion(rig: Rig, times: np.ndarray, positions: np.ndarray, names: list[str],
                     stop_after: float) -> StopRecord:
    """Execute, stop() once the trajectory clock has passed ``stop_after`` [s], wait for the
    end; the bus analyser records every frame meanwhile, the OD probe the drives' state."""
    bridge = rig.bridge
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    monitor = BusMonitor(bridge.channel)
    od, on_sync = _od_probe(rig, MIDDLE)
    rig.drives.network.subscribe(0x080, on_sync)
    try:
        bridge.execute(times, positions, names)

        def passed() -> bool:
            p = bridge.progress()
            return p is None or p.t >= stop_after

        assert wait_for(passed, 10.0)
        assert bridge.progress() is not None, "the trajectory ended before the stop"
        bridge.stop()
        mark = time.time()  # the virtual bus stamps frames with time.time()
        result = bridge.wait(10.0)
        assert result is not None and result.outcome is Outcome.STOPPED, result
        assert wait_for(lambda: len([c for c in monitor.cycles() if c.sync_time > mark]) > 0,
                        1.0)
    finally:
        rig.drives.network.unsubscribe(0x080, on_sync)
        monitor.stop()
    assert bridge.flush_events()
    cycles = monitor.cycles()
    arm = [rig.config.drive(n).node_id for n in MIDDLE]
    first = next(k for k, c in enumerate(cycles) if c.sync_time > mark)
    qs = next(k for k in range(first, len(cycles))
              if any(cycles[k].rpdo[i][0] == Controlword.QUICK_STOP for i in arm))
    enabled = next(k for k in range(qs + 1, len(cycles))
                   if all(cycles[k].rpdo[i][0] == Controlword.ENABLE_OPERATION for i in arm))
    return StopRecord(result, events, cycles, first, qs, enabled, list(od))


def _check_stop_on_path(rig: Rig, rec: StopRecord, times: np.ndarray, positions: np.ndarray,
                        names: list[str], path: list[str]) -> tuple[float, float, float]:
    """The stop's wire record against the planned path; returns the largest distance of the
    commanded and of the actual (path-joint) positions from the path polyline, and the largest
    commanded acceleration while stopping as a fraction of the joint's limit."""
    cfg = [rig.config.drive(n) for n in names]
    nodes = [d.node_id for d in cfg]
    scale = np.array([d.scale for d in cfg])
    amax = np.array([d.acceleration for d in cfg])
    period = rig.bridge.control_period
    cols = [names.index(n) for n in path]
    held = [c for c in range(len(names)) if c not in cols]
    polyline = positions[:, cols]
    cyc = rec.cycles

    def targets(k: int) -> np.ndarray:
        return np.array([cyc[k].rpdo[i][1] for i in nodes]) / scale

    # 1. Every target streamed from stop() until the quick stop lies on the path.
    streamed = np.array([targets(k) for k in range(rec.first - 2, rec.quick_stop)])
    cmd_dev = polyline_distance(streamed[:, cols], polyline)
    assert cmd_dev.max() <= 1e-6, cmd_dev.max()
    if held:
        assert np.all(np.abs(streamed[:, held] - positions[0, held]) <= 0.5 / np.abs(
            scale[held]) + 1e-12)
    # 2. Within every joint's acceleration limit (second difference of the SYNC targets over
    # the period squared; 2 counts of rounding), down to zero velocity before the quick stop.
    worst = 0.0
    for k in range(rec.first + 2, rec.quick_stop):
        acc = targets(k) - 2 * targets(k - 1) + targets(k - 2)
        assert np.all(np.abs(acc) <= amax * period**2 + 2.0 / np.abs(scale)), (k, acc)
        worst = max(worst, float(np.max(np.abs(acc) / (amax * period**2))))
    assert np.array_equal(targets(rec.quick_stop - 1), targets(rec.quick_stop - 2))
    # ... within the bound of a clock-rate ramp: 1 / rho, rho from the path's peak speeds.
    peak = np.max(np.abs(np.diff(positions, axis=0)) / np.diff(times)[:, None], axis=0)
    with np.errstate(divide="ignore"):
        rho = float(np.min(np.where(peak > 0, 0.5 * amax / peak, np.inf)))
    assert rec.quick_stop - rec.first <= math.ceil(1.0 / (rho * period)) + 3
    # 3. The moving arm followed the stream in Operation Enabled until then (no per-joint
    # quick stop while moving), then held in Quick Stop Active at rest, then was re-enabled.
    arm = [rig.config.drive(n).node_id for n in MIDDLE]
    others = [d.node_id for d in rig.config.drives if d.node_id not in arm]
    for k in range(rec.first, rec.quick_stop):
        assert all(cyc[k].rpdo[i][0] == Controlword.ENABLE_OPERATION for i in arm), k
        assert all(decode_state(sw) is State.OPERATION_ENABLED
                   for i, (sw, _) in cyc[k].tpdo.items() if i in arm), k
    for i in arm:
        seen = [sw for k in range(rec.quick_stop, rec.enabled + 1)
                for j, (sw, _) in cyc[k].tpdo.items() if j == i]
        assert any(decode_state(sw) is State.QUICK_STOP_ACTIVE and sw & SW_TARGET_REACHED
                   for sw in seen), (i, [hex(sw) for sw in seen])
    # ... and so did the drives' object dictionaries, SYNC by SYNC: Operation Enabled, then
    # Quick Stop Active at rest, on a latched target that had stopped changing, then enabled.
    moving = {rig.config.drive(n).node_id for n in names}
    for i in arm:
        states = [decode_state(r[i][0]) for r in rec.od]
        k_qs = states.index(State.QUICK_STOP_ACTIVE)
        assert set(states[:k_qs]) == {State.OPERATION_ENABLED}, (i, states[:k_qs])
        held = [k for k in range(k_qs, len(states)) if states[k] is State.QUICK_STOP_ACTIVE]
        assert held == list(range(k_qs, k_qs + len(held))), (i, held)
        assert any(rec.od[k][i][0] & SW_TARGET_REACHED for k in held), i  # at rest in QSA
        assert set(states[held[-1] + 1:]) <= {State.OPERATION_ENABLED}, i  # then enabled
        if i in moving:
            assert rec.od[k_qs - 2][i][1] == rec.od[k_qs - 1][i][1] == rec.od[k_qs][i][1], i
    for k in range(rec.first, rec.enabled + 1):  # the other arms never noticed
        assert all(cyc[k].rpdo[i][0] == Controlword.ENABLE_OPERATION for i in others), k
        assert all(decode_state(sw) is State.OPERATION_ENABLED
                   for i, (sw, _) in cyc[k].tpdo.items() if i in others), k
    # 4. The drives' actual positions stayed on the path within their following window.
    actual = np.array([[cyc[k].tpdo[i][1] for i in nodes] for k in range(rec.first, rec.enabled)
                       if all(i in cyc[k].tpdo for i in nodes)]) / scale
    act_dev = polyline_distance(actual[:, cols], polyline)
    window = min(d.following_error for d in cfg)
    assert act_dev.max() <= window, act_dev.max()
    return float(cmd_dev.max()), float(act_dev.max()), worst


def test_stop_decelerates_along_the_path_then_quick_stops_the_arm(rig: Rig) -> None:
    bridge = rig.bridge
    q0 = bridge.read_state().positions
    t, s = smooth_move(0.0, 0.5)  # a straight line in (J2, J3): J3 moves 0.6 times as far
    positions = np.column_stack([q0[J2] + s, q0[J3] - 0.6 * s])
    rec = _stop_mid_motion(rig, t, positions, [J2, J3], stop_after=0.6)  # in the cruise
    cmd_dev, act_dev, acc = _check_stop_on_path(rig, rec, t, positions, [J2, J3], [J2, J3])
    print(f"path deviation after stop(): commands {cmd_dev:.3g} rad, drives {act_dev:.3g} rad;"
          f" peak acceleration {acc:.2f} of the limit; {rec.quick_stop - rec.first} periods")
    after = bridge.read_state()
    assert not after.moving
    assert q0[J2] + 0.05 < after.positions[J2] < q0[J2] + 0.48  # halted on the way
    assert _states(rig, MIDDLE) == {State.OPERATION_ENABLED}  # re-enabled at rest
    assert [e.kind for e in rec.events] == [EventKind.EXECUTION_STARTED, EventKind.STOPPING,
                                            EventKind.EXECUTION_ENDED]
    reason = rec.events[1].reason
    assert "path" in reason and "quick stop" in reason and "middle" in reason
    _start_move(rig, J2, -0.05)  # and it moves again
    result = bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.DONE, result


def test_stop_on_a_planned_path_keeps_every_joint_of_the_arm_on_it(rig: Rig) -> None:
    bridge = rig.bridge
    q0 = bridge.read_state().positions
    a = (q0[J2], q0[J3])
    path = [a, (a[0] + 0.3, a[1] + 0.25), (a[0] + 0.5, a[1] - 0.1)]
    held = {n: q0[n] for n in MIDDLE}
    traj = parameterise(load_parameters(), "middle", path, held, velocity_scale=1.0)
    names = list(traj.joint_names)
    stop_after = float(traj.times[-1]) * 0.7  # on the second segment
    rec = _stop_mid_motion(rig, traj.times, traj.positions, names, stop_after)
    cmd_dev, act_dev, acc = _check_stop_on_path(rig, rec, traj.times, traj.positions, names,
                                           [J2, J3])
    print(f"path deviation after stop(): commands {cmd_dev:.3g} rad, drives {act_dev:.3g} rad;"
          f" peak acceleration {acc:.2f} of the limit; {rec.quick_stop - rec.first} periods")
    _start_move(rig, J3, 0.05)
    result = bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.DONE, result


def test_estop_during_a_controlled_stop_halts_every_drive_at_once(rig: Rig) -> None:
    bridge = rig.bridge
    _start_move(rig, J2, 0.5)
    monitor = BusMonitor(bridge.channel)
    try:
        assert wait_for(lambda: (p := bridge.progress()) is None or p.t >= 0.5, 10.0)
        bridge.stop()  # decelerating along the path ...
        begun = bridge.progress()
        assert begun is not None and begun.stopping
        assert wait_for(lambda: (p := bridge.progress()) is None or p.t >= begun.t + 0.05,
                        10.0)
        progress = bridge.progress()
        assert progress is not None and progress.stopping
        bridge.estop()  # ... when the e-stop comes: it does not wait for the ramp
        mark = time.time()
        result = bridge.wait(1.0)
        assert result is not None and result.outcome is Outcome.ESTOP
        assert wait_for(lambda: _states(rig) == {State.SWITCH_ON_DISABLED}, 2.0), _states(rig)
    finally:
        monitor.stop()
    after = [c for c in monitor.cycles() if c.sync_time > mark]
    assert len(after) >= 2
    # The first period computed after estop() (the one after the one in flight) tells every
    # drive to quick stop (or already to disable voltage, once at rest).
    assert {cw for cw, _ in after[1].rpdo.values()} <= {Controlword.QUICK_STOP,
                                                        Controlword.DISABLE_VOLTAGE}
    assert len(after[1].rpdo) == 18
    bridge.reset_estop()
    _start_move(rig, J2, -0.05)
    result = bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.DONE, result


def test_stop_step_brakes_along_a_curved_path_within_the_limits() -> None:
    # The clock step alone (no bus, no clock): a stop at many points of a circular arc
    # traversed with a cosine profile (its own acceleration well within the limits).
    period = 0.01
    t = np.arange(0.0, 2.0 + period / 2, period)
    theta = 1.5 * (1 - np.cos(np.pi * t / 2.0)) / 2
    arc = 0.3 * np.column_stack([np.cos(theta), np.sin(theta)])
    amax = np.array([1.0, 1.2])
    soft, hard = 0.5 * amax * period**2, amax * period**2
    for k_stop in range(1, 200, 9):
        tau, step = 0.0, 0.0
        c1 = c2 = arc[0]
        cmds = [c1]
        for k in range(10_000):
            if k < k_stop:
                step = min(period, float(t[-1]) - tau)  # running at the nominal rate
            else:
                step = stop_step(t, arc, tau, c1, c2, step, soft, hard)
                assert step >= 0.0
            tau = min(tau + step, float(t[-1]))
            c = np.array([np.interp(tau, t, arc[:, j]) for j in range(2)])
            c2, c1 = c1, c
            cmds.append(c)
            if k >= k_stop and step == 0.0:
                break
        else:
            raise AssertionError(f"stop at period {k_stop} never came to rest")
        c = np.array(cmds)
        assert polyline_distance(c, arc).max() <= 1e-12  # on the sampled path
        acc = np.abs(np.diff(c[k_stop - 1:], 2, axis=0))  # from the first stopping period
        assert np.all(acc <= hard * (1 + 1e-9)), (k_stop, acc.max(axis=0) / period**2)
        assert np.array_equal(c[-1], c[-2])  # at rest
        k0 = min(k_stop, len(t) - 2)
        peak = np.max(np.abs(np.diff(arc[k0:], axis=0)) / period, axis=0)
        assert len(c) - 1 - k_stop <= math.ceil(np.max(peak / (0.5 * amax)) / period) + 2


def test_estop_quick_stops_and_disables_every_drive_and_latches(rig: Rig) -> None:
    bridge = rig.bridge
    _start_move(rig, J2, 0.5)
    time.sleep(0.4)
    bridge.estop()
    result = bridge.wait(1.0)
    assert result is not None and result.outcome is Outcome.ESTOP
    assert bridge.read_state().estop_latched
    assert wait_for(lambda: _states(rig) == {State.SWITCH_ON_DISABLED}, 2.0), _states(rig)
    assert wait_for(lambda: not bridge.read_state().moving, 1.0)
    halted = bridge.read_state().positions[J2]
    with pytest.raises(EStopLatched):
        _start_move(rig, J2, 0.1)
    time.sleep(0.1)
    assert bridge.read_state().positions[J2] == halted  # disabled: nothing drifts
    bridge.reset_estop()
    assert _states(rig) == {State.OPERATION_ENABLED}
    assert not bridge.read_state().estop_latched and bridge.faults() == ()
    _start_move(rig, J2, 0.05)
    result = bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.DONE


# -- faults ------------------------------------------------------------------------------------
def test_drive_dropping_out_mid_motion_faults_and_stops_the_others(rig: Rig) -> None:
    bridge = rig.bridge
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    q0 = bridge.read_state().positions
    t = np.linspace(0.0, 2.0, 201)
    p2 = q0[J2] + 0.4 * (1 - np.cos(np.pi * t / 2.0)) / 2
    p3 = q0[J3] + 0.4 * (1 - np.cos(np.pi * t / 2.0)) / 2
    bridge.execute(t, np.column_stack([p2, p3]), [J2, J3])
    time.sleep(0.4)
    rig.drives.drive(J3).drop_out()
    result = bridge.wait(3.0)
    assert result is not None and result.outcome is Outcome.FAULT, result
    fault = result.fault
    assert fault is not None and fault.joint == J3
    assert fault.kind in ("heartbeat_lost", "pdo_timeout")
    assert "node 23 (middle_j3_elbow)" in fault.reason
    # The other drives were quick-stopped and come to rest; the motion is over.
    assert wait_for(lambda: _states(rig, [J2]) == {State.QUICK_STOP_ACTIVE}, 1.0)
    assert wait_for(lambda: not bridge.read_state().moving, 2.0)
    rest = rig.drives.drive(J2).snapshot().position
    time.sleep(0.1)
    assert rig.drives.drive(J2).snapshot().position == rest
    assert rest < p2[-1] * abs(rig.config.drive(J2).scale) - 1000
    assert bridge.flush_events() and EventKind.FAULT in [e.kind for e in events]
    # The heartbeat consumer catches it too (the TPDO timeout may have been first).
    assert wait_for(lambda: any(f.kind == "heartbeat_lost" and f.joint == J3
                                for f in bridge.faults()), 1.0), bridge.faults()
    with pytest.raises(FaultLatched):
        _start_move(rig, J2, 0.01)
    with pytest.raises(FaultLatched, match=r"node 23 \(middle_j3_elbow\): no heartbeat"):
        bridge.reset_fault()
    # The drive comes back (power cycle: PDO layout lost); reset sets it up again.
    rig.drives.drive(J3).power_cycle()
    assert wait_for(lambda: rig.drives.drive(J3).snapshot().nmt_state == "PRE-OPERATIONAL", 1.0)
    time.sleep(0.15)  # a heartbeat arrives
    bridge.reset_fault()
    assert bridge.faults() == () and _states(rig) == {State.OPERATION_ENABLED}
    _start_move(rig, J3, -0.05)
    result = bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.DONE, result


def test_lost_heartbeat_alone_is_a_fault(rig: Rig) -> None:
    rig.drives.drive("left_j6_wrist_roll").silence_heartbeat()
    assert wait_for(lambda: bool(rig.bridge.faults()), 2.0)
    fault = rig.bridge.faults()[0]
    assert fault.kind == "heartbeat_lost" and fault.joint == "left_j6_wrist_roll"
    assert "node 16" in fault.reason and "timeout 800 ms" in fault.reason
    assert rig.bridge.read_state().fault == fault


def test_drive_fault_code_is_surfaced_and_reset_waits_for_its_cause(rig: Rig) -> None:
    bridge = rig.bridge
    events: list[BridgeEvent] = []
    bridge.add_listener(events.append)
    _start_move(rig, J2, 0.4)
    time.sleep(0.3)
    rig.drives.drive(J3).raise_fault(0x7305)
    result = bridge.wait(2.0)
    assert result is not None and result.outcome is Outcome.FAULT
    fault = result.fault
    assert fault is not None and fault.kind == "drive_fault" and fault.joint == J3
    assert "node 23 (middle_j3_elbow)" in fault.reason and "0x7305" in fault.reason
    assert "encoder" in fault.reason
    assert bridge.flush_events()
    fault_events = [e for e in events if e.kind is EventKind.FAULT]
    assert fault_events and fault_events[0].fault == fault
    assert wait_for(lambda: _states(rig, [J2]) == {State.QUICK_STOP_ACTIVE}, 1.0)
    status = {s.joint: s for s in bridge.drive_status()}
    assert wait_for(lambda: {s.joint: s for s in bridge.drive_status()}[J3].error_code
                    == 0x7305, 1.0)
    assert status[J3].node_id == 23
    with pytest.raises(FaultLatched, match=r"node 23 \(middle_j3_elbow\) error code 0x7305"):
        bridge.reset_fault()
    rig.drives.drive(J3).clear_fault()
    bridge.reset_fault()
    assert bridge.faults() == () and _states(rig) == {State.OPERATION_ENABLED}
    assert bridge.flush_events() and events[-1].kind is EventKind.FAULT_RESET


def test_following_error_trips_when_a_joint_stops_following(rig: Rig) -> None:
    rig.drives.drive(J2).stop_following()
    _start_move(rig, J2, 0.3)
    result = rig.bridge.wait(5.0)
    assert result is not None and result.outcome is Outcome.FAULT
    assert result.fault is not None and result.fault.joint == J2
    assert "node 22" in result.fault.reason
    # The bridge's supervision and the drive's own (0x6065 for 0x6066 ms, EMCY 0x8611) trip
    # after the same time; whichever is seen first ends the motion.
    if result.fault.kind == "following_error":
        window = rig.config.drive(J2).following_error
        assert f"window {window:.4g}" in result.fault.reason
    else:
        assert result.fault.kind == "drive_fault" and "0x8611" in result.fault.reason


def test_following_error_window_and_timeout_are_written_to_every_drive(rig: Rig) -> None:
    """0x6065 (window, counts) and 0x6066 (time-out, ms) hold what the bridge supervises
    with, and tracking_limits() reports the same figures the envelope is computed from."""
    limits = rig.bridge.tracking_limits()
    period_ms = 1000 / rig.config.bus.rate_hz
    for d in rig.config.drives:
        node = rig.drives.drive(d.joint).node
        window = node.sdo[0x6065].raw
        assert window == max(1, round(d.following_error * abs(d.scale))), d.joint
        assert node.sdo[0x6066].raw == round(rig.config.bus.following_error_cycles
                                             * period_ms)
        assert limits.windows[d.joint] == d.following_error
        assert limits.stop_decel[d.joint] == d.acceleration
    assert limits.trip_delay_s == pytest.approx(rig.config.bus.following_error_cycles
                                                * rig.config.bus.period)


def test_close_leaves_the_drives_disabled_and_pre_operational(config: CanopenConfig) -> None:
    channel = fresh_channel("close")
    drives = SimulatedDriveBus(config, channel).start()
    bridge = CanopenBridge(config, "virtual", channel)  # drives not owned by the bridge
    bridge.connect()
    bridge.connect()  # idempotent
    bridge.close()
    bridge.close()
    try:
        def nmt_states() -> set[str]:
            return {d.snapshot().nmt_state for d in drives.drives.values()}

        # The last frames are in flight when close() returns: the drives see them shortly.
        assert wait_for(lambda: nmt_states() == {"PRE-OPERATIONAL"}, 1.0), nmt_states()
        assert {d.snapshot().state for d in drives.drives.values()} == {
            State.SWITCH_ON_DISABLED}
        # The drives were told to stop consuming the bridge's heartbeat: no 0x8130 fault
        # once its timeout (800 ms) has passed.
        time.sleep(1.0)
        assert {d.snapshot().state for d in drives.drives.values()} == {
            State.SWITCH_ON_DISABLED}
    finally:
        drives.stop()


def test_reconnect_after_close_starts_afresh(rig: Rig) -> None:
    rig.drives.drive(J2).silence_heartbeat()
    assert wait_for(lambda: bool(rig.bridge.faults()), 2.0)
    rig.bridge.close()
    rig.drives.stop()  # power off; connect() powers them on again (heartbeats from all 18)
    rig.bridge.connect()
    assert rig.bridge.faults() == ()
    assert _states(rig) == {State.OPERATION_ENABLED}


def test_control_loop_never_waits_for_a_listener(rig: Rig) -> None:
    # The service's listener takes the service's lock, and the service holds that lock while
    # it calls reset_fault(), which waits for control cycles: a fault event during the reset
    # must not stall the loop (it used to, until the reset gave up).
    service_lock = threading.RLock()
    seen: list[BridgeEvent] = []

    def listener(event: BridgeEvent) -> None:
        with service_lock:
            seen.append(event)

    rig.bridge.add_listener(listener)
    rig.drives.drive(J3).raise_fault(0x4310)  # its cause stays: the reset must refuse
    assert wait_for(lambda: bool(rig.bridge.faults()), 2.0)
    with service_lock:
        rig.drives.drive("right_j3_elbow").silence_heartbeat()  # a new fault during the reset
        ticks = len(rig.bridge.tick_times())
        with pytest.raises(FaultLatched, match=r"node 23 \(middle_j3_elbow\) error code 0x4310"):
            rig.bridge.reset_fault()
        assert len(rig.bridge.tick_times()) > ticks + 50  # the loop kept its rate meanwhile
        assert any(f.joint == "right_j3_elbow" for f in rig.bridge.faults())
    assert rig.bridge.flush_events()
    assert any(e.fault is not None and e.fault.joint == "right_j3_elbow" for e in seen)


def test_a_drive_faults_when_the_hosts_heartbeat_stops(config: CanopenConfig) -> None:
    # A bare canopen master stands in for a host that dies: it sets up the heartbeat
    # consumer of one drive the way the bridge does, beats, then goes silent.
    channel = fresh_channel("consumer")
    drives = SimulatedDriveBus(config, channel).start()
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.1
    node = network.add_node(canopen.RemoteNode(22, canopen.import_od(str(config.bus.eds), 22)))
    network.connect(interface="virtual", channel=channel)
    beat = network.send_periodic(0x700 + 127, bytes([5]), 0.05)
    try:
        node.sdo[0x1016][1].raw = (127 << 16) | 300
        time.sleep(0.5)
        assert drives.drive(J2).snapshot().state is State.SWITCH_ON_DISABLED  # beating: fine
        beat.stop()
        emcy = node.emcy.wait(0x8130, timeout=3.0)
        assert emcy is not None and emcy.register & 0x10
        assert wait_for(lambda: drives.drive(J2).snapshot().state is State.FAULT, 1.0)
        assert node.sdo[0x603F].raw == 0x8130
        beat = network.send_periodic(0x700 + 127, bytes([5]), 0.05)  # the host is back
        time.sleep(0.2)
        node.sdo[0x6040].raw = 0x80  # fault reset (rising edge of bit 7)
        assert drives.drive(J2).snapshot().state is State.SWITCH_ON_DISABLED
    finally:
        beat.stop()
        time.sleep(0.1)  # let python-can's sender thread see the stop before the bus closes
        network.disconnect()
        drives.stop()
