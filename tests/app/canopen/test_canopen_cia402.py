"""CiA 402 helpers: statusword decoding and the controlword sequence to Operation Enabled."""

from __future__ import annotations

import pytest

from app.bridge.canopen import cia402
from app.bridge.canopen.cia402 import Controlword, Goal, State


@pytest.mark.parametrize(("statusword", "state"), [
    (0x0000, State.NOT_READY_TO_SWITCH_ON),
    (0x0250, State.SWITCH_ON_DISABLED),  # + remote, voltage bits (ignored by the mask)
    (0x0231, State.READY_TO_SWITCH_ON),
    (0x0233, State.SWITCHED_ON),
    (0x1637, State.OPERATION_ENABLED),  # + target reached, CSP "follows command"
    (0x0617, State.QUICK_STOP_ACTIVE),
    (0x020F, State.FAULT_REACTION_ACTIVE),
    (0x0208, State.FAULT),
    (0x0228, State.FAULT),  # bit 5 is "don't care" in FAULT
])
def test_statusword_decoding(statusword: int, state: State) -> None:
    assert cia402.decode_state(statusword) is state
    assert cia402.decode_state(cia402.STATE_BITS[state]) is state


def test_enable_sequence_is_shutdown_switch_on_enable_operation() -> None:
    seq = [cia402.next_controlword(s, Goal.ENABLED) for s in (
        State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON,
        State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)]
    assert seq == [0x06, 0x07, 0x0F, 0x0F, 0x0F]
    assert cia402.next_controlword(State.FAULT, Goal.ENABLED) == 0x00  # needs a reset first
    assert cia402.next_controlword(State.OPERATION_ENABLED, Goal.QUICK_STOP) == 0x02
    assert cia402.next_controlword(State.QUICK_STOP_ACTIVE, Goal.DISABLED) == 0x00
    assert cia402.next_controlword(None, Goal.ENABLED) == 0x00


def test_drive_side_decoding_of_every_command() -> None:
    for cw in Controlword:
        assert cia402.command_of(int(cw)) is cw
    assert cia402.command_of(0x0F | 0x80) is Controlword.FAULT_RESET
    assert cia402.command_of(0x0B) is Controlword.QUICK_STOP  # bit 2 low with voltage on


def test_error_codes_are_described() -> None:
    assert "encoder" in cia402.describe_error(0x7305)
    assert cia402.describe_error(0x2399) == "current"
    assert cia402.describe_error(0xFF42) == "device specific"
