"""Drive-side protection: what the bridge writes to every drive at start-up (and reads back),
and the simulated drives enforcing it on their own, as real drives do: the following-error
window, the software position limits, the RPDO deadline, the master's heartbeat and the abort
connection option. A stalled host (the bridge's lock held mid-motion) ends with every drive
stopped by itself."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import canopen
import pytest
from conftest import Rig, fresh_channel, smooth_move, wait_for, write_test_config

from app.bridge import Outcome
from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    CanopenStartupError,
    SimulatedDriveBus,
    cia402,
    commissioning,
    load_config,
)
from app.bridge.canopen.busload import RPDO_BYTES, TPDO_BYTES
from app.bridge.canopen.cia402 import Controlword, State

J2 = "middle_j2_shoulder"
YAW = "left_j4_wrist_yaw"  # sign -1


# -- written and read back ---------------------------------------------------------------------
def test_protection_objects_are_written_to_every_drive_and_read_back(rig: Rig) -> None:
    bus = rig.config.bus
    for d in rig.config.drives:
        sim = rig.drives.drive(d.joint)
        node = sim.node
        lo, hi = node.sdo[0x607D][1].raw, node.sdo[0x607D][2].raw
        assert lo < hi
        if d.sign == 1:
            assert (lo, hi) == (d.to_counts(d.lower), d.to_counts(d.upper)), d.joint
        else:  # the joint's upper limit is the drive's minimum
            assert (lo, hi) == (d.to_counts(d.upper), d.to_counts(d.lower)), d.joint
        assert node.sdo[0x6007].raw == bus.abort_connection_option == 1
        assert node.sdo[0x605E].raw == bus.fault_reaction_option == 2
        assert (node.sdo[0x60C2][1].raw, node.sdo[0x60C2][2].raw) == (10, -3)  # 10 ms
        assert node.sdo[0x1006].raw == 10_000  # [us]
        assert node.sdo[0x1400][5].raw == round(bus.rpdo_timeout * 1000) == 600
        assert node.sdo[0x6085].raw == round(d.acceleration * abs(d.scale))
        # the layout the bus-load arithmetic counts (busload.py)
        assert sum(v.length for v in node.rpdo[1].map) == 8 * RPDO_BYTES
        assert sum(v.length for v in node.tpdo[1].map) == 8 * TPDO_BYTES
    yaw = rig.config.drive(YAW)
    assert yaw.sign == -1
    assert rig.drives.drive(YAW).node.sdo[0x607D][1].raw == yaw.to_counts(yaw.upper) < 0
    report = rig.bridge.commissioning_report()
    assert report is not None and len(report.drives) == 18
    assert report.bitrate == 1_000_000
    assert report.bus_load_worst == pytest.approx(rig.config.bus_load.worst)
    for entry in report.drives:
        written = {(c.index, c.subindex) for c in entry.objects if c.written}
        assert {(0x6065, 0), (0x6066, 0), (0x607D, 1), (0x607D, 2), (0x6007, 0), (0x605E, 0),
                (0x60C2, 1), (0x60C2, 2), (0x1006, 0), (0x1400, 5), (0x1016, 1),
                (0x1017, 0)} <= written
        assert all(c.read_back == c.value for c in entry.objects)


def test_a_value_the_drive_does_not_keep_refuses_start_up(config: CanopenConfig) -> None:
    channel = fresh_channel("readback")
    drives = SimulatedDriveBus(config, channel).start()
    # This drive accepts the write of 0x6007 but keeps its own value (reads back 0).
    drives.drive(J2).node.add_read_callback(
        lambda index, subindex, od: 0 if index == 0x6007 else None)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    with pytest.raises(CanopenStartupError, match=r"node 22 \(middle_j2_shoulder\): 0x6007:0 "
                       r"\(abort connection option code\) read back as 0, written 1"):
        bridge.connect()


@pytest.mark.parametrize(("old", "new", "message"), [
    ("abort_connection_option = 1", "abort_connection_option = 0",
     "abort_connection_option .0x6007. must be 1 .fault., 2"),
    ("fault_reaction_option = 2", "fault_reaction_option = 7",
     r"fault_reaction_option \(0x605E\) must be one of"),
    ("rpdo_timeout_ms = 100 ", "rpdo_timeout_ms = 15 ",
     "rpdo_timeout_ms must cover at least 2 control periods"),
])
def test_unsafe_protection_settings_are_refused(tmp_path: Path, old: str, new: str,
                                                message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_config(write_test_config(tmp_path, {old: new}))


# -- the simulated drives enforce it -----------------------------------------------------------
class Master:
    """A bare canopen master standing in for a host: one drive commissioned with the bridge's
    own code (commissioning.configure), then RPDO + SYNC cycles sent by hand."""

    def __init__(self, config: CanopenConfig, joint: str) -> None:
        self.channel = fresh_channel("master")
        self.drives = SimulatedDriveBus(config, self.channel).start()
        self.sim = self.drives.drive(joint)
        self.cfg = config.drive(joint)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.1
        self.node = self.network.add_node(canopen.RemoteNode(
            self.cfg.node_id, canopen.import_od(str(config.bus.eds), self.cfg.node_id)))
        self.network.connect(interface="virtual", channel=self.channel)
        commissioning.read_identity(self.node, self.cfg)
        commissioning.configure(self.node, self.cfg, config.bus)
        self.node.nmt.state = "OPERATIONAL"
        time.sleep(0.05)

    def cycle(self, controlword: int, target: int, period: float = 0.01) -> None:
        pdo = self.node.rpdo[1]
        pdo[0].raw = controlword
        pdo[1].raw = target
        pdo.transmit()
        self.network.sync.transmit()
        time.sleep(period)

    def cycle_until(self, controlword: int, target: int, done: Callable[[], bool],
                    timeout: float = 5.0) -> bool:
        """Cycles until ``done()`` holds (the drive may run behind on a loaded machine);
        False after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.cycle(controlword, target)
            if done():
                return True
        return done()

    def enable(self) -> int:
        """Shutdown, switch on, enable operation; returns the position held [counts]."""
        here = round(self.sim.snapshot().position)
        for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON):
            self.cycle(int(cw), here)
        assert self.cycle_until(int(Controlword.ENABLE_OPERATION), here,
                                lambda: self.sim.snapshot().state is State.OPERATION_ENABLED)
        return here

    def close(self) -> None:
        self.network.disconnect()
        self.drives.stop()


@pytest.fixture
def master(config: CanopenConfig) -> Iterator[Master]:
    m = Master(config, J2)
    yield m
    m.close()


def test_the_drive_faults_by_itself_on_a_following_error(master: Master) -> None:
    here = master.enable()
    master.sim.stop_following()
    window = commissioning.following_error_counts(master.cfg)
    target = here + 3 * window  # held, never reached: the error stays over the window
    # 0x6066 is 50 ms: cycles until the drive has faulted (5 s at most)
    master.cycle_until(int(Controlword.ENABLE_OPERATION), target,
                       lambda: master.sim.snapshot().state is State.FAULT)
    snap = master.sim.snapshot()
    assert snap.state is State.FAULT and snap.error_code == cia402.EMCY_FOLLOWING_ERROR
    assert master.sim.error_history()[0] == 0x8611
    assert master.node.sdo[0x1003][0].raw >= 1 and master.node.sdo[0x1003][1].raw == 0x8611


def test_the_drive_follows_within_its_window_without_faulting(master: Master) -> None:
    here = master.enable()
    window = commissioning.following_error_counts(master.cfg)
    for k in range(30):  # steps of a quarter window per period: it keeps up
        master.cycle(int(Controlword.ENABLE_OPERATION), here + k * window // 4)
    assert master.sim.snapshot().state is State.OPERATION_ENABLED


def test_the_drive_clips_a_target_beyond_its_software_limit(master: Master) -> None:
    master.enable()
    _lo, hi = commissioning.software_limits_counts(master.cfg)
    assert master.node.sdo[0x607D][2].raw == hi
    master.sim.stop_following(False)
    master.cycle_until(int(Controlword.ENABLE_OPERATION), hi + 50_000,
                       lambda: abs(master.sim.snapshot().position - hi) < 1.0)
    snap = master.sim.snapshot()
    assert snap.target == hi and snap.position <= hi + 0.5
    assert master.node.sdo[0x6041].raw & cia402.SW_INTERNAL_LIMIT


def test_the_drive_reacts_when_its_rpdos_stop(master: Master) -> None:
    master.enable()
    deadline = master.node.sdo[0x1400][5].raw / 1000.0
    # The host stops sending (SYNCs and RPDOs); its heartbeat was never sent, so only the
    # RPDO deadline can catch it.
    assert wait_for(lambda: master.sim.snapshot().state is State.FAULT, deadline + 3.0)
    assert master.sim.snapshot().error_code == cia402.EMCY_RPDO_TIMEOUT
    # The host comes back: its RPDOs clear the cause, and a fault reset works.
    here = round(master.sim.snapshot().position)

    def reset() -> bool:  # a rising edge of bit 7 per try
        master.cycle(0, here)
        master.cycle(int(Controlword.FAULT_RESET), here)
        return master.sim.snapshot().state is State.SWITCH_ON_DISABLED

    assert wait_for(reset, 5.0, poll=0.0)


# -- a stalled host: the drives stop by themselves ---------------------------------------------
def _stalled_rig(tmp_path: Path, extra: dict[str, str]) -> Rig:
    config = load_config(write_test_config(tmp_path, extra))
    channel = fresh_channel("stall")
    drives = SimulatedDriveBus(config, channel)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    bridge.connect()
    return Rig(bridge, drives, config)


def _stall_mid_motion(rig: Rig, seconds: float, stopped: set[State]) -> set[State]:
    """Start a motion of J2, then hold the bridge's lock (the control loop cannot run) for
    ``seconds``, and longer (up to 5 s more, for a loaded machine) until every drive is in
    ``stopped``; returns the drives' states at the end of the stall."""
    q0 = rig.bridge.read_state().positions[J2]
    t, q = smooth_move(q0, q0 + 0.3, v=math.radians(10.0))  # slow: no tracking trip first
    rig.bridge.execute(t, q[:, None], [J2])
    assert wait_for(lambda: (p := rig.bridge.progress()) is not None and p.t > 0.3, 10.0)
    released = threading.Event()

    def hold() -> None:
        with rig.bridge._lock:  # a hung host, by hand
            released.wait(30.0)  # until the test lets go

    def states() -> set[State]:
        return {d.snapshot().state for d in rig.drives.drives.values()}

    holder = threading.Thread(target=hold, daemon=True)
    holder.start()
    time.sleep(seconds)
    wait_for(lambda: states() <= stopped, 5.0)
    assert holder.is_alive(), "the stall ended early"
    at_end = states()
    released.set()
    holder.join(timeout=5.0)
    return at_end


@pytest.mark.parametrize(("option", "stopped"), [
    (1, {State.FAULT, State.FAULT_REACTION_ACTIVE}),
    (3, {State.QUICK_STOP_ACTIVE}),
    (2, {State.SWITCH_ON_DISABLED}),
])
def test_a_stalled_host_is_caught_by_the_rpdo_deadline(tmp_path: Path, option: int,
                                                      stopped: set[State]) -> None:
    # The heartbeat consumer is set far beyond the stall (40 s): only the RPDO deadline
    # (600 ms) can stop the drives, each as its abort connection option 0x6007 says.
    rig = _stalled_rig(tmp_path, {"heartbeat_timeout_factor = 3.0":
                                  "heartbeat_timeout_factor = 400.0",
                                  "abort_connection_option = 1":
                                  f"abort_connection_option = {option}"})
    try:
        states = _stall_mid_motion(rig, 1.5, stopped)
        assert states <= stopped, states
        sim = rig.drives.drive(J2)
        assert cia402.EMCY_RPDO_TIMEOUT in sim.error_history()
        # The bridge, running again, sees the drives' reaction and ends the motion in FAULT.
        result = rig.bridge.wait(5.0)
        assert result is not None and result.outcome is Outcome.FAULT, result
    finally:
        rig.bridge.close()


def test_a_stalled_loop_stops_the_bridges_heartbeat(tmp_path: Path) -> None:
    # The RPDO deadline is set beyond the stall (60 s): only the heartbeat the control loop
    # sends can stop the drives (consumer time-out 800 ms). With a heartbeat from a timer
    # thread, all 18 stayed Operation Enabled through the stall.
    rig = _stalled_rig(tmp_path, {"rpdo_timeout_ms = 100 ": "rpdo_timeout_ms = 60000 "})
    try:
        faulted = {State.FAULT, State.FAULT_REACTION_ACTIVE}
        states = _stall_mid_motion(rig, 1.5, faulted)
        assert states <= faulted, states
        for d in rig.drives.drives.values():
            assert cia402.EMCY_HEARTBEAT_ERROR in d.error_history(), d.node_id
        result = rig.bridge.wait(5.0)
        assert result is not None and result.outcome is Outcome.FAULT, result
        assert wait_for(lambda: any("0x8130" in f.reason for f in rig.bridge.faults()), 2.0)
    finally:
        rig.bridge.close()


def test_a_fault_ramps_down_on_the_quick_stop_deceleration(master: Master) -> None:
    # 0x605E = 2: Fault Reaction Active decelerates on 0x6085, then FAULT, at rest.
    here = master.enable()
    step = round(math.radians(0.05) * abs(master.cfg.scale))  # 5 deg/s at 100 Hz
    for k in range(1, 40):
        master.cycle(int(Controlword.ENABLE_OPERATION), here + k * step)
    v = master.sim.snapshot().velocity
    assert v > 0.5 * step / 0.01
    at_fault = master.sim.snapshot().position
    master.sim.raise_fault(0x2310)
    assert wait_for(lambda: master.sim.snapshot().state is State.FAULT, 3.0)
    travel = master.sim.snapshot().position - at_fault
    decel = master.node.sdo[0x6085].raw
    # v**2 / (2 a) of braking, give or take a tick of the drive's 50 Hz timer
    assert 0.5 * v * v / (2 * decel) < travel < v * v / (2 * decel) + v * 0.05
