"""CiA 402 (drives and motion control) device profile: controlword commands, statusword states,
and which controlword moves a drive one step towards the state the bridge wants.

Only the power state machine and cyclic synchronous position mode are used. Bit numbers and
state encodings follow CiA 402 part 2 (IEC 61800-7-201).
"""

from __future__ import annotations

from enum import Enum, IntEnum

# -- object indices used by the bridge and the simulated drives --------------------------------
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
HEARTBEAT_CONSUMER = 0x1016
HEARTBEAT_PRODUCER = 0x1017
IDENTITY = 0x1018
ERROR_HISTORY = 0x1003  # pre-defined error field: sub 0 count, sub 1 the newest
COMM_CYCLE_PERIOD = 0x1006  # [us] SYNC interval
RPDO1_COMM = 0x1400  # sub 5: event timer = RPDO deadline [ms]
ABORT_CONNECTION_OPTION = 0x6007
FAULT_REACTION_OPTION = 0x605E
SOFTWARE_POSITION_LIMIT = 0x607D  # sub 1 min, sub 2 max [counts]
HOME_OFFSET = 0x607C  # [counts]
POLARITY = 0x607E
ENCODER_RESOLUTION = 0x608F  # sub 1 encoder increments, sub 2 motor revolutions
GEAR_RATIO = 0x6091  # sub 1 motor revolutions, sub 2 shaft revolutions
FEED_CONSTANT = 0x6092  # sub 1 feed [position units], sub 2 shaft revolutions
INTERPOLATION_PERIOD = 0x60C2  # sub 1 value, sub 2 index: value * 10**index [s]
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
TARGET_POSITION = 0x607A
QUICK_STOP_DECELERATION = 0x6085
FOLLOWING_ERROR_WINDOW = 0x6065  # [counts]
FOLLOWING_ERROR_TIMEOUT = 0x6066  # [ms]
SUPPORTED_DRIVE_MODES = 0x6502
# Manufacturer-specific (drive.eds): automatic holding-brake control. Sub 1: 1 = the drive
# sets its brake output on every transition that switches the power stage off and releases it
# on enabling; sub 2: brake engage delay [ms], the time it keeps the power stage on, holding
# the axis, after setting the brake output (see commissioning.py for why this mechanism).
BRAKE_CONTROL = 0x2100

PROFILE_402 = 402  # low 16 bits of the device type 0x1000
MODE_CSP = 8  # cyclic synchronous position mode (0x6060 / 0x6061)
SUPPORTED_CSP_BIT = 1 << 7  # 0x6502 bit for CSP
QUICK_STOP_OPTION_HOLD = 6  # 0x605A: ramp down on the quick-stop deceleration, stay in QSA
EMCY_HEARTBEAT_ERROR = 0x8130  # "life guard error or heartbeat error" (CiA 301)
EMCY_RPDO_TIMEOUT = 0x8250  # "RPDO time-out": the RPDO deadline (0x1400:5) passed (CiA 301)
EMCY_FOLLOWING_ERROR = 0x8611  # CiA 402: following error (0x6065 for longer than 0x6066)


class AbortConnection(IntEnum):
    """0x6007 abort connection option code: a drive's reaction to losing its master (heartbeat
    or RPDO deadline, bus-off). 0 (no action) is not allowed by the bridge."""

    NO_ACTION = 0
    FAULT = 1  # fault signal: then the fault reaction of 0x605E, FAULT state
    DISABLE_VOLTAGE = 2
    QUICK_STOP = 3


class FaultReaction(IntEnum):
    """0x605E fault reaction option code: what the drive does in Fault Reaction Active."""

    DISABLE_DRIVE = 0  # power stage off at once (brake)
    SLOW_DOWN_RAMP = 1
    QUICK_STOP_RAMP = 2  # decelerate on 0x6085, then FAULT


class Controlword(IntEnum):
    """Controlword (0x6040) device-control commands; the bridge sends them in every RPDO."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation"
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080  # acts on the rising edge of bit 7


# Statusword bits (0x6041) besides the state encoding.
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10  # in quick stop active: the quick-stop ramp has ended (at rest)
SW_INTERNAL_LIMIT = 1 << 11  # a software position limit (0x607D) clips the target
SW_FOLLOWS_COMMAND = 1 << 12  # CSP: the drive follows the target position
SW_FOLLOWING_ERROR = 1 << 13  # CSP: over the following-error window for longer than 0x6066


class State(Enum):
    """Power states of the CiA 402 state machine."""

    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"


# (mask, value, state): a statusword is in the first state whose masked bits match.
_DECODE: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

# The statusword state bits a drive reports in each state (bits 0-3, 5, 6).
STATE_BITS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}


def decode_state(statusword: int) -> State | None:
    """The power state a statusword reports, or None for an undefined bit pattern."""
    for mask, value, state in _DECODE:
        if statusword & mask == value:
            return state
    return None


class Goal(Enum):
    """What the bridge wants a drive to be doing."""

    ENABLED = "enabled"  # Operation Enabled, following the target position
    QUICK_STOP = "quick_stop"  # ramp down on the quick-stop deceleration and hold (QSA)
    DISABLED = "disabled"  # power stage off (Switch On Disabled)


def next_controlword(state: State | None, goal: Goal) -> int:
    """The controlword that moves a drive in ``state`` one transition towards ``goal``.

    A drive in FAULT is not reset here (that needs an explicit rising edge of bit 7, see
    :data:`Controlword.FAULT_RESET`); it gets DISABLE_VOLTAGE so it stays off once reset.
    """
    if goal is Goal.DISABLED or state is None:
        return Controlword.DISABLE_VOLTAGE
    if goal is Goal.QUICK_STOP:
        # From Operation Enabled this is transition 11 (to QSA); from Switched On / Ready to
        # Switch On it is transition 7/10 (to Switch On Disabled): an idle drive just stays off.
        return Controlword.QUICK_STOP
    # goal ENABLED: the enable sequence shutdown -> switch on -> enable operation.
    match state:
        case State.SWITCH_ON_DISABLED:
            return Controlword.SHUTDOWN  # transition 2
        case State.READY_TO_SWITCH_ON:
            return Controlword.SWITCH_ON  # transition 3
        case State.SWITCHED_ON | State.OPERATION_ENABLED | State.QUICK_STOP_ACTIVE:
            return Controlword.ENABLE_OPERATION  # transitions 4 and 16 (QSA -> OE)
        case _:
            return Controlword.DISABLE_VOLTAGE  # not ready / fault: wait


def command_of(controlword: int) -> Controlword | None:
    """Decode a received controlword into the device-control command it carries (drive side).

    FAULT_RESET is returned for bit 7 set; the caller detects its rising edge.
    """
    if controlword & 0x80:
        return Controlword.FAULT_RESET
    if controlword & 0x02 == 0:
        return Controlword.DISABLE_VOLTAGE
    if controlword & 0x06 == 0x02:
        return Controlword.QUICK_STOP
    if controlword & 0x07 == 0x06:
        return Controlword.SHUTDOWN
    if controlword & 0x0F == 0x07:
        return Controlword.SWITCH_ON
    if controlword & 0x0F == 0x0F:
        return Controlword.ENABLE_OPERATION
    return None


# A few CiA 402 / CiA 301 error codes (0x603F, EMCY) drives commonly report, for messages.
ERROR_CODES: dict[int, str] = {
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x5441: "safe torque off active",
    0x7121: "motor blocked",
    0x7305: "incremental sensor 1 fault (encoder)",
    0x7500: "communication error",
    0x8130: "life guard or heartbeat error",
    0x8250: "RPDO time-out (the master's cycle stopped)",
    0x8611: "following error",
    0x8612: "reference limit",
}
_ERROR_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0xF000, 0x2000, "current"), (0xF000, 0x3000, "voltage"), (0xF000, 0x4000, "temperature"),
    (0xFF00, 0x5000, "device hardware"), (0xF000, 0x6000, "device software"),
    (0xFF00, 0x7000, "additional modules"), (0xF000, 0x7000, "additional modules"),
    (0xF000, 0x8000, "monitoring"), (0xFF00, 0x9000, "external error"),
    (0xFF00, 0xFF00, "device specific"), (0xFF00, 0x1000, "generic error"),
)


def describe_error(code: int) -> str:
    """A short text for an error code: the known code, else its CiA 301 class."""
    if code in ERROR_CODES:
        return ERROR_CODES[code]
    for mask, value, text in _ERROR_CLASSES:
        if code & mask == value:
            return text
    return "unknown"
