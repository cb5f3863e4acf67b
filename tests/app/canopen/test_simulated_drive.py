"""The simulated drive's motor model: it moves on the SYNCs' time stamps, not on when its
receive thread gets to them (a loaded host hands it SYNCs bunched together)."""

from __future__ import annotations

import math
import time

import pytest

from app.bridge.canopen import default_config_path
from app.bridge.canopen.cia402 import MODE_CSP, State
from app.bridge.canopen.simulated_drives import SimulatedDrive

TAU = 0.004  # [s] the drive's position time constant
PERIOD = 0.004  # [s] SYNC period
REL = 1e-4  # time.time() near 1.7e9 s resolves about 0.2 us


def _enabled_drive(target: int) -> SimulatedDrive:
    """A drive in Operation Enabled, CSP, at 0 counts with ``target`` latched (set directly:
    the enable sequence over the bus is tested elsewhere)."""
    drive = SimulatedDrive(5, default_config_path().with_name("drive.eds"), 0,
                           time_constant=TAU)
    drive.node.nmt.state = "OPERATIONAL"
    drive._state = State.OPERATION_ENABLED
    drive._mode = MODE_CSP
    drive._target = target
    return drive


def test_bunched_syncs_move_the_motor_by_their_time_stamps() -> None:
    # Twenty SYNCs sent a period apart, taken from the queue all at once: the motor has
    # had 19 periods to follow. Integrated over the time of taking them (microseconds), it
    # stayed near 0 and the bridge saw a following error the master never caused.
    target = 100_000
    drive = _enabled_drive(target)
    t0 = time.time()
    for k in range(20):
        drive._on_sync(0x80, bytearray(), t0 + PERIOD * k)
    expected = target * (1.0 - math.exp(-19 * PERIOD / TAU))
    assert drive.snapshot().position == pytest.approx(expected, rel=REL)


def test_syncs_sent_late_move_the_motor_for_as_long_as_they_were_late() -> None:
    # The master itself late by three periods: the motor moved for those three periods too
    # (a real drive's motor does not wait for the host).
    target = 100_000
    drive = _enabled_drive(target)
    t0 = time.time()
    drive._on_sync(0x80, bytearray(), t0)
    drive._on_sync(0x80, bytearray(), t0 + 3 * PERIOD)
    expected = target * (1.0 - math.exp(-3 * PERIOD / TAU))
    assert drive.snapshot().position == pytest.approx(expected, rel=REL)


def test_a_sync_taken_more_than_half_a_cycle_late_is_not_answered_while_moving() -> None:
    # The master would read that answer as the next SYNC's (it matches by time stamp) and see
    # a period's step as following error. The motion is still integrated. At rest a late
    # answer is harmless, and it is sent.
    target = 100_000
    drive = _enabled_drive(target)
    drive._cache(0x1006, 0, 10_000)  # 10 ms cycle, as commissioning writes it
    t = time.time()
    drive._on_sync(0x80, bytearray(), t - 0.030)  # the first: no motion yet (dt 0)
    assert drive.late_answers == 0
    drive._on_sync(0x80, bytearray(), t - 0.020)  # 20 ms late, moving: not answered
    assert drive.late_answers == 1
    drive._on_sync(0x80, bytearray(), time.time())  # on time
    assert drive.late_answers == 1
    assert drive.snapshot().position > 0.9 * target
