"""The CANopen bridge's fault paths that had no test (issue 14, defect 11): an EMCY on its own,
a bus error on send, a cable cut, and the stop-timeout, not-in-position, joint-limit and
drive-disabled faults. Every one on the virtual bus against the simulated drives; the
assertions are on states and fault kinds, with generous time bounds."""

from __future__ import annotations

import math
import time
from typing import Any

import can
import numpy as np
import pytest
from conftest import Rig, fresh_channel, smooth_move, wait_for

from app.bridge import FaultLatched, Outcome
from app.bridge.canopen import CanopenBridge, CanopenConfig, CanopenStartupError, SimulatedDriveBus
from app.bridge.canopen.cia402 import SW_FOLLOWING_ERROR, SW_FOLLOWS_COMMAND, SW_REMOTE, State

J2 = "middle_j2_shoulder"
J3 = "middle_j3_elbow"
SLOW = math.radians(10.0)  # [rad/s]: well inside the following-error window on a loaded host


def _states(rig: Rig, joints: list[str] | None = None) -> set[State]:
    names = joints if joints is not None else list(rig.drives.drives)
    return {rig.drives.drive(n).snapshot().state for n in names}


def _move(rig: Rig, joint: str, delta: float, v: float = SLOW) -> tuple[np.ndarray, np.ndarray]:
    q0 = rig.bridge.read_state().positions[joint]
    t, q = smooth_move(q0, q0 + delta, v=v)
    rig.bridge.execute(t, q[:, None], [joint])
    return t, q


def test_an_emcy_on_its_own_is_a_fault(rig: Rig) -> None:
    # The drive reports an error by EMCY but stays Operation Enabled (a warning-level
    # over-temperature, say): the bridge still trips and stops every drive.
    rig.drives.drive(J3).node.emcy.send(0x4310, 0x09)
    assert wait_for(lambda: bool(rig.bridge.faults()), 3.0)
    fault = rig.bridge.faults()[0]
    assert fault.kind == "drive_fault" and fault.joint == J3
    assert "node 23 (middle_j3_elbow): EMCY error code 0x4310 (excess temperature drive), " \
           "error register 0x09" in fault.reason
    assert wait_for(lambda: _states(rig) == {State.QUICK_STOP_ACTIVE}, 3.0), _states(rig)
    rig.bridge.reset_fault()  # no cause left in the drive
    assert rig.bridge.faults() == () and _states(rig) == {State.OPERATION_ENABLED}


def test_a_bus_error_on_send_is_a_fault(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    bus = rig.bridge._network.bus  # the bridge's own CAN interface
    assert bus is not None
    _move(rig, J2, 0.2)
    time.sleep(0.2)

    def failing(msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full")

    monkeypatch.setattr(bus, "send", failing)
    result = rig.bridge.wait(5.0)
    monkeypatch.undo()
    assert result is not None and result.outcome is Outcome.FAULT, result
    assert result.fault is not None and result.fault.kind == "bus_error"
    assert "CAN bus error" in result.fault.reason and "Transmit buffer full" in result.fault.reason
    # The interface works again: the drives get their quick stop and hold.
    assert wait_for(lambda: _states(rig) == {State.QUICK_STOP_ACTIVE}, 3.0), _states(rig)


def test_a_cable_cut_faults_both_sides(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    # Between the bridge and every drive: its frames are lost, nothing reaches it. The
    # drives stop by themselves (heartbeat and RPDO deadline), the bridge names every node.
    bus = rig.bridge._network.bus
    assert bus is not None
    _move(rig, J2, 0.2)
    time.sleep(0.2)

    def lost(msg: can.Message, timeout: float | None = None) -> None:
        return None

    def nothing(timeout: float | None = None) -> Any:
        time.sleep(min(timeout or 0.05, 0.05))
        return None

    monkeypatch.setattr(bus, "send", lost)
    monkeypatch.setattr(bus, "recv", nothing)
    try:
        result = rig.bridge.wait(5.0)
        assert result is not None and result.outcome is Outcome.FAULT, result
        assert wait_for(lambda: _states(rig) <= {State.FAULT, State.FAULT_REACTION_ACTIVE},
                        5.0), _states(rig)
        assert wait_for(lambda: {f.joint for f in rig.bridge.faults()
                                 if f.kind in ("pdo_timeout", "heartbeat_lost")}
                        == set(rig.bridge.joint_names), 5.0), rig.bridge.faults()
    finally:
        monkeypatch.undo()


def test_a_stop_that_does_not_come_to_rest_times_out(loose: Rig) -> None:
    rig = loose  # 2 deg windows: the stop, not the tracking, is under test
    rig.drives.drive(J2).refuse_quick_stop()
    _move(rig, J2, 0.2)
    assert wait_for(lambda: (p := rig.bridge.progress()) is not None and p.t > 0.3, 10.0)
    rig.bridge.stop()
    result = rig.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.FAULT, result
    assert result.fault is not None and result.fault.kind == "stop_timeout"
    assert "did not come to rest" in result.fault.reason


def test_a_joint_that_stops_short_of_its_goal_is_not_in_position(loose: Rig) -> None:
    rig = loose  # 2 deg windows: 1000 counts short is inside them, outside in-position
    # 1000 counts short: inside the following-error window (3641), outside the in-position
    # window (364) of J2.
    rig.drives.drive(J2).settle_short(1000)
    _move(rig, J2, 0.1)
    result = rig.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.FAULT, result
    assert result.fault is not None and result.fault.kind == "not_in_position"
    assert result.fault.joint == J2
    assert "node 22 (middle_j2_shoulder) did not reach its goal" in result.fault.reason


def test_a_command_beyond_the_joint_limit_is_a_fault(rig: Rig) -> None:
    # A trajectory is checked against the limits before it starts; the loop checks every
    # command again. Tightening the limit while the motion runs exercises that second check.
    i = rig.bridge.joint_names.index(J2)
    q0 = rig.bridge.read_state().positions[J2]
    _move(rig, J2, 0.2)
    with rig.bridge._lock:
        rig.bridge._upper[i] = q0 + 0.05
    result = rig.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.FAULT, result
    assert result.fault is not None and result.fault.kind == "joint_limit"
    assert result.fault.joint == J2 and "outside its limits" in result.fault.reason
    # halted near the limit: at most the quick-stop travel v**2 / (2 a) = 0.015 rad past it
    assert rig.bridge.read_state().positions[J2] < q0 + 0.05 + 0.02


def test_a_drive_that_disables_itself_is_a_fault(rig: Rig) -> None:
    rig.drives.drive(J3).switch_off()
    assert wait_for(lambda: bool(rig.bridge.faults()), 3.0)
    fault = rig.bridge.faults()[0]
    assert fault.kind == "drive_disabled" and fault.joint == J3
    assert "node 23 (middle_j3_elbow) left Operation Enabled by itself (now " \
           "switch_on_disabled" in fault.reason
    assert wait_for(lambda: _states(rig, [J2]) == {State.QUICK_STOP_ACTIVE}, 3.0)


def test_a_replacement_drive_of_another_identity_is_refused_at_reset(rig: Rig) -> None:
    # J3's drive drops out and comes back as another unit (J2's serial): the reset, which
    # commissions it again, refuses it by its identity, as start-up would.
    rig.drives.drive(J3).drop_out()
    assert wait_for(lambda: any(f.joint == J3 for f in rig.bridge.faults()), 3.0)
    rig.drives.drive(J3).set_identity(serial=1022)
    rig.drives.drive(J3).power_cycle()
    assert wait_for(lambda: rig.drives.drive(J3).snapshot().nmt_state == "PRE-OPERATIONAL",
                    2.0)
    time.sleep(0.15)  # a heartbeat arrives
    with pytest.raises(FaultLatched, match=r"cannot reset: node 23 \(middle_j3_elbow\): "
                       r"identity 0x1018:4 serial number is 0x000003FE \(1022\)"):
        rig.bridge.reset_fault()
    assert rig.bridge.faults()


def test_a_drive_that_rebooted_after_its_joint_moved_is_refused_at_reset(rig: Rig) -> None:
    # J3's drive loses power, its joint is pushed 1 deg meanwhile, and it comes back: the
    # reset compares its position with the last one it sent (as start-up does with the file).
    rig.drives.drive(J3).drop_out()
    assert wait_for(lambda: any(f.joint == J3 for f in rig.bridge.faults()), 3.0)
    rig.drives.drive(J3).power_cycle()
    rig.drives.drive(J3).move_by_hand(rig.config.drive(J3).to_counts(math.radians(1.0)))
    assert wait_for(lambda: rig.drives.drive(J3).snapshot().nmt_state == "PRE-OPERATIONAL",
                    2.0)
    time.sleep(0.15)  # a heartbeat arrives
    with pytest.raises(FaultLatched, match=r"cannot reset: node 23 \(middle_j3_elbow\) moved "
                       r"1 deg while its drive was off .*tolerance 0\.1 deg"):
        rig.bridge.reset_fault()
    assert rig.bridge.faults()


# -- statusword bits 9, 11, 12, 13 (defect 7) ---------------------------------------------------
@pytest.mark.parametrize(("clear", "pattern"), [
    (SW_REMOTE, r"node 23 \(middle_j3_elbow\) is operation_enabled but not remote-controlled "
                r"\(statusword 0x[0-9A-F]{4}, bit 9 clear: local control\)"),
    (SW_FOLLOWS_COMMAND, r"node 23 \(middle_j3_elbow\) is operation_enabled but does not "
                         r"follow the command value \(statusword 0x[0-9A-F]{4}, bit 12 clear"),
])
def test_ready_needs_remote_and_follows_command(config: CanopenConfig, clear: int,
                                                pattern: str) -> None:
    channel = fresh_channel("swbits")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive(J3).override_status(clear_bits=clear)
    bridge = CanopenBridge(config, "virtual", channel)
    try:
        with pytest.raises(CanopenStartupError, match=pattern):
            bridge.connect()
        assert State.OPERATION_ENABLED not in {d.snapshot().state
                                               for d in drives.drives.values()}
    finally:
        drives.stop()


def test_internal_limit_active_is_a_fault(rig: Rig) -> None:
    # The drive's own software limit (0x607D) is lowered under the running motion (set on the
    # drive's panel, say): it clips the target and reports bit 11; the bridge trips at once.
    sim = rig.drives.drive(J2)
    d = rig.config.drive(J2)
    q0 = rig.bridge.read_state().positions[J2]
    _move(rig, J2, 0.2)
    sim.node.sdo[0x607D][2].raw = d.to_counts(q0 + 0.02)
    result = rig.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.FAULT, result
    assert result.fault is not None and result.fault.kind == "internal_limit", result.fault
    assert result.fault.joint == J2 and "bit 11" in result.fault.reason


def test_a_following_error_the_drive_reports_is_a_fault(rig: Rig) -> None:
    rig.drives.drive(J3).override_status(set_bits=SW_FOLLOWING_ERROR)
    assert wait_for(lambda: bool(rig.bridge.faults()), 3.0)
    fault = rig.bridge.faults()[0]
    assert fault.kind == "following_error" and fault.joint == J3
    assert "node 23 (middle_j3_elbow): the drive reports a following error" in fault.reason
    assert "bit 13" in fault.reason
