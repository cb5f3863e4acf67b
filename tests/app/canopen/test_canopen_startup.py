"""Start-up refusals of the CANopen bridge: identity pinning (0x1000, 0x1018), polarity and the
factor group (0x607E, 0x608F, 0x6091, 0x6092), and a refused start-up leaving no drive
powered."""

from __future__ import annotations

import logging
import math
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import fresh_channel

from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    CanopenStartupError,
    SimulatedDrive,
    SimulatedDriveBus,
    run_drives,
)
from app.bridge.canopen.cia402 import State
from app.bridge.errors import NotConnected

J2 = "middle_j2_shoulder"
J3 = "middle_j3_elbow"


def _refused(config: CanopenConfig, joint: str, change: Callable[[SimulatedDrive], None],
             pattern: str) -> SimulatedDriveBus:
    """Start the drives, ``change`` one, and check that connect() refuses with ``pattern``;
    returns the drives (stopped by the caller)."""
    channel = fresh_channel("refuse")
    drives = SimulatedDriveBus(config, channel).start()
    change(drives.drive(joint))
    bridge = CanopenBridge(config, "virtual", channel)
    try:
        with pytest.raises(CanopenStartupError, match=pattern):
            bridge.connect()
        with pytest.raises(NotConnected):
            bridge.read_state()
        assert all(d.snapshot().state is not State.OPERATION_ENABLED
                   for d in drives.drives.values())
    except BaseException:
        drives.stop()
        raise
    return drives


@pytest.mark.parametrize(("change", "pattern"), [
    ({"vendor_id": 0xDEADBEEF},
     r"node 23 \(middle_j3_elbow\): identity 0x1018:1 vendor id is 0xDEADBEEF .*expects "
     r"0x00000E11"),
    ({"product_code": 0x403},
     r"node 23 \(middle_j3_elbow\): identity 0x1018:2 product code is 0x00000403"),
    # J2's drive on J3's node id (same gear: only the serial tells them apart)
    ({"serial": 1022},
     r"node 23 \(middle_j3_elbow\): identity 0x1018:4 serial number is 0x000003FE \(1022\), "
     r"drives.toml \[joints.middle_j3_elbow\] expects 0x000003FF \(1023\)"),
    ({"device_type": 0x00020191},
     r"node 23 \(middle_j3_elbow\): device type 0x1000 is 0x00020191, profile 401: not a "
     r"CiA 402 drive"),
])
def test_a_node_with_another_identity_is_refused(config: CanopenConfig, change: dict[str, int],
                                                 pattern: str) -> None:
    _refused(config, J3, lambda d: d.set_identity(**change), pattern).stop()


def _set(index: int, values: tuple[int, int]) -> Callable[[SimulatedDrive], None]:
    return lambda d: d.set_units(index, values)


@pytest.mark.parametrize(("change", "pattern"), [
    (lambda d: d.node.set_data(0x607E, 0, struct.pack("<B", 0x80)),
     r"node 22 \(middle_j2_shoulder\): polarity 0x607E is 0x80, drives.toml "
     r"\[joints.middle_j2_shoulder\] expects 0x00"),
    # gear 50 instead of 100, position unit still one increment: the gear check
    (lambda d: (d.set_units(0x6091, (50, 1)), d.set_units(0x6092, (131072 * 50, 1))),
     r"node 22 \(middle_j2_shoulder\): gear ratio 0x6091 is 50/1 = 50, drives.toml "
     r"\[joints.middle_j2_shoulder\] gear_ratio is 100"),
    # position unit not one increment
    (_set(0x6092, (1000, 1)), r"node 22 \(middle_j2_shoulder\): position factor"),
    # a 16-bit encoder where drives.toml has a 17-bit one
    (lambda d: (d.set_units(0x608F, (65536, 1)), d.set_units(0x6092, (65536 * 100, 1))),
     r"node 22 \(middle_j2_shoulder\): encoder resolution 0x608F is 65536/1"),
])
def test_wrong_polarity_or_units_are_refused(config: CanopenConfig,
                                             change: Callable[[SimulatedDrive], None],
                                             pattern: str) -> None:
    _refused(config, J2, change, pattern).stop()


def test_the_shipped_units_pass(config: CanopenConfig) -> None:
    channel = fresh_channel("units")
    drives = SimulatedDriveBus(config, channel)
    with CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        report = bridge.commissioning_report()
        assert report is not None
        j2 = next(d for d in report.drives if d.joint == J2)
        checked = {(c.index, c.subindex): c for c in j2.objects if not c.written}
        assert checked[(0x6091, 1)].read_back == 100 and checked[(0x6091, 2)].read_back == 1
        assert checked[(0x608F, 1)].read_back == 131072
        assert checked[(0x1018, 4)].read_back == 1022


def test_a_refused_start_up_leaves_no_drive_powered(config: CanopenConfig) -> None:
    # One drive never enables (its safe-torque-off input open, say): connect() is refused
    # after the enable time-out, and the 17 others, which were Operation Enabled, are
    # disabled before it returns.
    channel = fresh_channel("noenable")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive(J3).refuse_enable()
    bridge = CanopenBridge(config, "virtual", channel)
    try:
        with pytest.raises(CanopenStartupError,
                           match=r"node 23 \(middle_j3_elbow\) is switched_on") as info:
            bridge.connect()
        assert "did not reach Operation Enabled" in str(info.value)
        states = {n: d.snapshot().state for n, d in drives.drives.items()}
        assert set(states.values()) == {State.SWITCH_ON_DISABLED}, states
        # Orderly: the drives were told to stop watching the bridge's heartbeat and RPDOs,
        # so none faults once their time-outs (800 / 600 ms) have passed.
        time.sleep(1.2)
        assert {d.snapshot().state for d in drives.drives.values()} == {
            State.SWITCH_ON_DISABLED}
    finally:
        drives.stop()


def test_the_commissioning_report_goes_to_the_log(config: CanopenConfig,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    channel = fresh_channel("report")
    drives = SimulatedDriveBus(config, channel)
    with caplog.at_level(logging.INFO, logger="app.bridge.canopen.bridge"), \
            CanopenBridge(config, "virtual", channel, simulated_drives=drives):
        pass
    lines = [r.getMessage() for r in caplog.records if "CANopen node " in r.getMessage()]
    assert len(lines) == 18
    j3 = next(m for m in lines if "node 23 (middle_j3_elbow)" in m)
    assert "vendor 0x00000E11" in j3 and "serial 1023" in j3
    assert "0x6065:0 following error window [counts] written" in j3
    assert "0x607D:2 software position limit max [counts] written" in j3


# -- faults at start-up are reset only loudly ----------------------------------------------------
def test_a_fault_found_at_start_up_is_logged_with_its_code_and_history(
        config: CanopenConfig, caplog: pytest.LogCaptureFixture) -> None:
    channel = fresh_channel("faultlog")
    drives = SimulatedDriveBus(config, channel).start()
    drives.drive(J3).raise_fault(0x2310)
    drives.drive(J3).clear_fault()  # cause gone, fault latched: start-up resets it
    with caplog.at_level(logging.INFO, logger="app.bridge.canopen.bridge"), \
            CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        report = bridge.commissioning_report()
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("node 23 (middle_j3_elbow) found in FAULT at start-up: error code 0x2310 "
               "(continuous over-current)" in m for m in warnings), warnings
    assert any("node 23 (middle_j3_elbow): error history 0x1003 (newest first): 0x2310"
               in m for m in warnings), warnings
    assert any("node 23 (middle_j3_elbow): fault reset at start-up (error code 0x2310)" in m
               for m in warnings), warnings
    assert report is not None and report.startup_faults == ((23, 0x2310),)
    j3 = next(d for d in report.drives if d.joint == J3)
    assert j3.error_history == (0x2310,)
    assert all(d.error_history == () for d in report.drives if d.joint != J3)
    assert report.as_dict()["startup_faults"] == [
        {"node_id": 23, "error_code": 0x2310, "description": "continuous over-current"}]


def test_an_emcy_during_start_up_is_logged_not_dropped(
        config: CanopenConfig, caplog: pytest.LogCaptureFixture) -> None:
    channel = fresh_channel("emcylog")
    drives = SimulatedDriveBus(config, channel).start()
    j3 = drives.drive(J3)

    def on_nmt(can_id: int, data: bytearray, timestamp: float) -> None:
        if data[0] == 0x01 and data[1] in (0, 23):  # start remote node: a transient fault
            j3.raise_fault(0x7305, register=0x81)
            j3.clear_fault()

    drives.network.subscribe(0, on_nmt)
    with caplog.at_level(logging.INFO, logger="app.bridge.canopen.bridge"), \
            CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        report = bridge.commissioning_report()
        assert bridge.faults() == ()  # reset at start-up (fault_reset_at_startup), not hidden
    assert any("node 23 (middle_j3_elbow): EMCY error code 0x7305 (incremental sensor 1 "
               "fault (encoder)), error register 0x81 during start-up" in r.getMessage()
               for r in caplog.records if r.levelno >= logging.WARNING)
    assert report is not None and (23, 0x7305, 0x81) in report.startup_emcy


_TPDO2 = """
[1801]
ParameterName=TPDO2 communication parameter
ObjectType=0x9
SubNumber=3

[1801sub0]
ParameterName=Highest sub-index supported
ObjectType=0x7
DataType=0x0005
AccessType=ro
DefaultValue=2
PDOMapping=0

[1801sub1]
ParameterName=COB-ID used by TPDO
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x280
PDOMapping=0

[1801sub2]
ParameterName=Transmission type
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=1
PDOMapping=0

[1A01]
ParameterName=TPDO2 mapping parameter
ObjectType=0x9
SubNumber=2

[1A01sub0]
ParameterName=Number of mapped objects
ObjectType=0x7
DataType=0x0005
AccessType=rw
DefaultValue=1
PDOMapping=0

[1A01sub1]
ParameterName=Mapping entry 1
ObjectType=0x7
DataType=0x0007
AccessType=rw
DefaultValue=0x60640020
PDOMapping=0
"""


def test_a_pdo_the_eds_does_not_list_is_disabled(config: CanopenConfig, tmp_path: Path) -> None:
    # The drive on J2 has a TPDO2, valid by default (as many real drives do); the bridge's EDS
    # does not list it. Start-up disables it (COB-ID bit 31) and reads that back.
    eds = tmp_path / "drive_tpdo2.eds"
    eds.write_text(config.bus.eds.read_text(encoding="utf-8") + _TPDO2, encoding="utf-8")
    channel = fresh_channel("tpdo2")
    drives = SimulatedDriveBus(config, channel)
    d = config.drive(J2)
    old = drives.drives[J2]
    drives.drives[J2] = SimulatedDrive(d.node_id, eds, d.to_counts(0.0), serial=1022,
                                       encoder=(131072, 1), gear=(100, 1))
    del old
    sim = drives.drives[J2]
    assert sim.node.sdo[0x1801][1].raw == 0x280 + 22  # valid before start-up
    with CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        assert sim.node.sdo[0x1801][1].raw == (1 << 31) | (0x280 + 22)
        report = bridge.commissioning_report()
        assert report is not None
        entry = next(e for e in report.drives if e.joint == J2)
        check = next(c for c in entry.objects if c.index == 0x1801)
        assert check.written and check.read_back == check.value == (1 << 31) | (0x280 + 22)
        assert all(c.index != 0x1801 for e in report.drives if e.joint != J2
                   for c in e.objects)


def test_a_mode_display_that_follows_a_moment_later_is_waited_for(
        config: CanopenConfig) -> None:
    # 0x6061 shows CSP 50 ms after 0x6060 was written: start-up polls it instead of
    # refusing on the first read.
    channel = fresh_channel("modedelay")
    drives = SimulatedDriveBus(config, channel)
    drives.drive(J2).delay_mode_display(0.05)
    with CanopenBridge(config, "virtual", channel, simulated_drives=drives) as bridge:
        assert bridge.faults() == ()
        assert drives.drive(J2).node.sdo[0x6061].raw == 8


def test_the_simulated_drives_run_on_their_own(config_path: Path,
                                               config: CanopenConfig) -> None:
    # run_drives.main() is the separate process's entry point (on SocketCAN with vcan); here
    # in a thread on the virtual bus: the bridge finds all 18 drives through CAN frames only.
    channel = fresh_channel("rundrives")
    stop = threading.Event()
    runner = threading.Thread(target=run_drives.main, daemon=True, kwargs={
        "argv": ["--interface", "virtual", "--channel", channel, "--config", str(config_path)],
        "stop": stop})
    runner.start()
    try:
        time.sleep(0.3)  # the drives boot
        bridge = CanopenBridge(config, "virtual", channel)
        bridge.connect()
        try:
            assert {s.state for s in bridge.drive_status()} == {"operation_enabled"}
        finally:
            bridge.close()
    finally:
        stop.set()
        runner.join(timeout=5.0)
    assert not runner.is_alive()
    out = subprocess.run([sys.executable, "-m", "app.bridge.canopen.run_drives", "--help"],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0 and "--channel" in out.stdout


def test_a_start_up_position_outside_the_limits_is_refused(config: CanopenConfig) -> None:
    # 0x6064 is the absolute joint position only while encoder and home offset are intact: a
    # drive that reports 175 deg on a joint limited to 170 deg is not enabled.
    channel = fresh_channel("implausible")
    drives = SimulatedDriveBus(config, channel, initial_positions={J2: math.radians(175.0)})
    drives.start()
    bridge = CanopenBridge(config, "virtual", channel)
    try:
        with pytest.raises(CanopenStartupError, match=r"node 22 \(middle_j2_shoulder\): actual "
                           r"position 0x6064 = \d+ counts = 175 deg lies outside the joint's "
                           r"limits \[-170, 170\] deg"):
            bridge.connect()
        assert {d.snapshot().state for d in drives.drives.values()} == {
            State.SWITCH_ON_DISABLED}
    finally:
        drives.stop()
