"""Simulated CiA 402 servo drives on the canopen stack, for tests, benches and demos.

Each :class:`SimulatedDrive` is a ``canopen.LocalNode`` whose object dictionary comes from
``drive.eds``: it answers SDOs from its object dictionary, produces heartbeats (0x1017) with
canopen's NMT slave, sends EMCYs, receives its RPDO (controlword + target position) and, on
every SYNC while OPERATIONAL, latches the RPDO, steps the CiA 402 power state machine and a
first-order position response, and sends its TPDO (statusword, actual position, error code).
The PDO layout is whatever the master wrote into 0x1400/0x1600/0x1800/0x1A00 by SDO: the drive
reads its own communication objects back when it is started, as a real drive does.

:class:`SimulatedDriveBus` starts one drive per configured joint on a python-can bus (the
``virtual`` interface by default, also ``socketcan`` on a vcan device) in its own
``canopen.Network``, so the bridge's network talks to them only through CAN frames.

Each drive enforces what a real drive would, on its own timers (50 Hz, also without SYNC):

* the master's heartbeat (0x1016:1) and the RPDO deadline (0x1400:5, event timer; armed by
  the first RPDO in OPERATIONAL): when either is overdue, EMCY 0x8130 / 0x8250 and the abort
  connection option 0x6007 (1 fault, 2 disable voltage, 3 quick stop on 0x6085; 0 nothing);
* the following-error window 0x6065 for longer than 0x6066 (motor time): EMCY 0x8611, fault;
* the software position limits 0x607D: a target outside them is clipped to the limit and
  statusword bit 11 (internal limit active) is set;
* the fault reaction 0x605E: 0 power off at once, 1-4 a ramp on 0x6085, then FAULT;
* the home offset 0x607C: 0x6064 is the encoder reading plus it (absolute encoder);
* the holding brake (0x2100, see commissioning.py): on every transition that switches the
  power stage off the drive sets its brake output, and with automatic brake control on
  (0x2100:1 = 1) holds the axis for the engage delay 0x2100:2 before the power stage goes off
  (it still reports the state it leaves meanwhile); otherwise at once. The brake itself takes
  ``brake_time`` to engage mechanically; an axis with ``gravity`` (the lifts) whose power
  stage is off before its brake holds drops meanwhile (free fall, down to its 0x607D limit).

Every EMCY error code is also entered into the error history 0x1003 (newest in sub-index 1).

Fault injection: :meth:`SimulatedDrive.drop_out` (stops heartbeat, PDOs and SDO answers),
:meth:`SimulatedDrive.silence_heartbeat`, :meth:`SimulatedDrive.raise_fault` (EMCY + FAULT
state + 0x603F), :meth:`SimulatedDrive.stop_following` (the motor stops moving),
:meth:`SimulatedDrive.refuse_enable` (never reaches Operation Enabled),
:meth:`SimulatedDrive.settle_short` (stops short of its target),
:meth:`SimulatedDrive.override_status` (statusword bits 9-13 as a real drive may report
them), :meth:`SimulatedDrive.switch_off` (disables itself without a fault),
:meth:`SimulatedDrive.refuse_quick_stop`,
:meth:`SimulatedDrive.set_identity` (another device type, vendor, product or serial),
:meth:`SimulatedDrive.move_by_hand` (the axis moved while off).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import canopen
from canopen.sdo import SdoAbortedError

from app.bridge.canopen import cia402
from app.bridge.canopen.cia402 import Controlword, State
from app.bridge.canopen.config import CanopenConfig, JointDrive

_SDO_VALUE_RANGE = 0x06090030  # SDO abort: "value range of parameter exceeded"
_MAX_DT = 0.1  # [s] longest SYNC interval integrated at once (after a pause, do not jump)
_VOLATILE = (0x1006, 0x1016, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x2100, 0x6007,
             0x605A, 0x605E, 0x6060, 0x6065, 0x6066, 0x607D, 0x6085, 0x60C2)
_WINDOW_OFF = 0xFFFFFFFF  # 0x6065: following-error supervision off
_HISTORY_DEPTH = 4  # sub-indices of 0x1003 in drive.eds
GRAVITY = 9.81  # [m/s^2]
_POWERED = {State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
            State.QUICK_STOP_ACTIVE}
# The power stage produces torque (holds the axis) only in these states.
_TORQUE = {State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE}


@dataclass(frozen=True)
class DriveSnapshot:
    """What a simulated drive is doing (for tests and demos).

    Attributes:
        node_id: CANopen node id.
        nmt_state: NMT state name, e.g. ``"OPERATIONAL"``.
        state: CiA 402 power state.
        position: Actual position [counts] (float, before rounding to the encoder).
        velocity: Actual velocity [counts/s].
        target: Latched target position [counts].
        error_code: 0x603F error code (0 when no fault).
        syncs: SYNCs processed since start.
    """

    node_id: int
    nmt_state: str
    state: State
    position: float
    velocity: float
    target: int
    error_code: int
    syncs: int


def _od_default(od: canopen.ObjectDictionary, index: int, subindex: int | None = None
                ) -> int | None:
    """The EDS default of object ``index`` (or of its ``subindex``), None when it has none."""
    obj = od[index]
    if subindex is not None:
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            raise TypeError(f"object 0x{index:04X} of the EDS has no sub-indices")
        obj = obj[subindex]
    if not isinstance(obj, canopen.objectdictionary.ODVariable):
        raise TypeError(f"object 0x{index:04X} of the EDS is a record or array; name a "
                        "sub-index")
    return obj.default


def _required_default(od: canopen.ObjectDictionary, index: int, subindex: int | None = None
                      ) -> int:
    """:func:`_od_default` as an int, for the objects drive.eds must give a default."""
    value = _od_default(od, index, subindex)
    if value is None:
        sub = "" if subindex is None else f":{subindex}"
        raise TypeError(f"object 0x{index:04X}{sub} of the EDS has no default")
    return int(value)


class SimulatedDrive:
    """One CiA 402 servo drive in cyclic synchronous position mode on a canopen LocalNode.

    Args:
        node_id: CANopen node id, 1..127.
        eds: Object dictionary file.
        initial_counts: Start position [counts] (an absolute encoder keeps it over reboots).
        time_constant: First-order position response time constant [s], > 0.
        serial: Serial number reported in 0x1018:4.
        encoder: 0x608F (encoder increments, motor revolutions).
        gear: 0x6091 (motor revolutions, shaft revolutions); 0x6092 is set so that the
            position unit is one encoder increment.
        gravity: Acceleration [counts/s^2] (signed: the direction it falls) of the axis when
            neither the power stage nor the brake holds it; 0.0: a horizontal axis.
        brake_time: The holding brake's mechanical engage time [s] after its output is set.
    """

    def __init__(self, node_id: int, eds: Path, initial_counts: int = 0,
                 time_constant: float = 0.004, serial: int = 0,
                 encoder: tuple[int, int] = (131072, 1),
                 gear: tuple[int, int] = (1, 1), gravity: float = 0.0,
                 brake_time: float = 0.05) -> None:
        if not time_constant > 0:
            raise ValueError(f"time_constant must be > 0, got {time_constant}")
        self.node = canopen.LocalNode(node_id, str(eds))
        self.node_id = node_id
        self._tau = time_constant
        self._serial = serial
        self._units = {cia402.ENCODER_RESOLUTION: encoder, cia402.GEAR_RATIO: gear,
                       cia402.FEED_CONSTANT: (encoder[0] * gear[0], encoder[1] * gear[1])}
        self._refuse_enable = False
        self._refuse_quick_stop = False
        self._override = (0, 0)  # statusword bits forced set, forced clear (fault injection)
        self._off_speeds: list[float] = []  # [counts/s] speed at each power-stage switch-off
        self._mode_delay = 0.0  # [s] 0x6061 shows a new 0x6060 only this long after
        self._mode_shown: tuple[float, int] = (0.0, 0)  # (perf_counter from when, mode before)
        self._short = 0.0  # [counts] the motor settles this far short of its target
        self._ferr_since: float | None = None  # motor time the following error began
        self._limit_active = False
        self._lost: set[int] = set()  # EMCY codes of the master-loss reactions in force
        self._own_clock = False  # a reaction ramps on the drive's timer (SYNCs may be gone)
        self._last_tick: float | None = None
        # RPDO deadline: time.time() from which RPDOs count (the CAN timestamps' clock); the
        # deadline is armed by the first RPDO after it, as CiA 301 says.
        self._armed_at = time.time()
        self._history: list[int] = []  # 0x1003, newest first
        self._gravity = gravity
        self._brake_time = brake_time
        self._home_offset = 0  # 0x607C [counts]: 0x6064 = encoder reading + it
        self._brake_auto = False  # 0x2100:1
        self._brake_delay = 0.0  # 0x2100:2 [s]
        # perf_counter time the brake output was set (None: released; -inf: set at power-on)
        self._brake_set_at: float | None = -math.inf
        self._off_at = -math.inf  # perf_counter time the power stage went off
        self._pending_off: tuple[State, float] | None = None  # (state, perf_counter when)
        self._fall_v = 0.0  # [counts/s] speed of an unheld axis falling
        self._brake_log: list[tuple[str, float, float]] = []  # (what, perf_counter, counts)
        self._lock = threading.Lock()
        self._state = State.NOT_READY_TO_SWITCH_ON
        self._mode = 0
        self._pos = float(initial_counts)
        self._vel = 0.0
        self._target = int(initial_counts)
        self._halted = False
        self._error_code = 0
        self._error_register = 0
        self._fault_cause: int | None = None
        self._reset_bit = False
        self._last_sync: float | None = None
        self._syncs = 0
        self._late_answers = 0  # SYNCs taken too late to answer (a loaded host, not a drive)
        self._dropped = False
        self._stuck = False
        self._pending_emcy_reset = False
        self._sim_time = 0.0  # [s] integrated motor time (sum of the SYNC intervals used)
        self._trail: deque[tuple[float, float]] = deque(maxlen=4)  # (motor time, position)
        # Heartbeat consumer (0x1016:1): the master's node id, timeout [s] (0: off), and the
        # perf_counter time of its last heartbeat (None: not seen yet, so not monitored).
        self._consumer_id = 0
        self._consumer_timeout = 0.0
        self._master_seen: float | None = None
        self._qs_decel = 0.0  # 0x6085 [counts/s^2], cached on write (read under our lock)
        self._qs_option = 2  # 0x605A
        self._window = _WINDOW_OFF  # 0x6065 [counts]
        self._window_time = 0.0  # 0x6066 [s]
        self._limits = (-(2**31), 2**31 - 1)  # 0x607D [counts]
        self._abort_option = 1  # 0x6007
        self._fault_reaction = 0  # 0x605E
        self._rpdo_deadline = 0.0  # 0x1400:5 [s] (0: off)
        self._load_defaults()
        # PDO variables as mapped by the master: (controlword, target), (statusword, position,
        # error code or None); None until the drive is started with a valid PDO layout.
        self._rx: tuple[Any, Any] | None = None
        self._tx: tuple[Any, Any, Any] | None = None
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)

    # -- network -------------------------------------------------------------------------------
    def attach(self, network: canopen.Network) -> None:
        """Join ``network`` (SDO server, NMT slave) and listen for NMT commands and SYNC."""
        network[self.node_id] = self.node
        network.subscribe(0, self._on_nmt)
        network.subscribe(canopen.sync.SyncProducer.cob_id, self._on_sync)

    def boot(self) -> None:
        """Power on: boot-up message, Pre-Operational, heartbeat at 0x1017, CiA 402 state
        Switch On Disabled."""
        self.node.set_data(0x1018, 4, struct.pack("<I", self._serial))
        for index, (a, b) in self._units.items():  # non-volatile drive parameters
            self.node.set_data(index, 1, struct.pack("<I", a))
            self.node.set_data(index, 2, struct.pack("<I", b))
        with self._lock:
            self._state = State.SWITCH_ON_DISABLED
            self._last_sync = None
        self.node.nmt.send_command(canopen.nmt.NMT_COMMANDS["INITIALISING"])  # boot-up frame
        self.node.nmt.send_command(canopen.nmt.NMT_COMMANDS["PRE-OPERATIONAL"])

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        cmd, node_id = struct.unpack_from("BB", data)
        if node_id not in (0, self.node_id) or self._dropped:
            return
        with self._lock:
            self._armed_at = time.time()  # the RPDO deadline is armed again by the next RPDO
        if cmd == canopen.nmt.NMT_COMMANDS["OPERATIONAL"]:
            # Apply the PDO configuration the master wrote by SDO (read back from our own OD).
            self.node.rpdo.read()
            self.node.tpdo.read()
            rpdo, tpdo = self.node.rpdo[1], self.node.tpdo[1]
            try:
                self._rx = ((rpdo[cia402.CONTROLWORD], rpdo[cia402.TARGET_POSITION])
                            if rpdo.enabled else None)
                err = _mapped(tpdo, cia402.ERROR_CODE)
                self._tx = ((tpdo[cia402.STATUSWORD], tpdo[cia402.POSITION_ACTUAL], err)
                            if tpdo.enabled else None)
            except KeyError:  # a layout without the objects a CSP drive needs: no PDOs
                self._rx = self._tx = None

    # -- object dictionary access (SDO) --------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            match index:
                case cia402.STATUSWORD:
                    return self._statusword()
                case cia402.POSITION_ACTUAL:
                    return round(self._pos)
                case cia402.ERROR_CODE:
                    return self._error_code
                case cia402.ERROR_REGISTER:
                    return self._error_register
                case cia402.MODES_DISPLAY:
                    since, before = self._mode_shown
                    return self._mode if time.perf_counter() >= since else before
                case cia402.TARGET_POSITION:
                    return self._target
                case cia402.ERROR_HISTORY:
                    if subindex == 0:
                        return len(self._history)
                    return self._history[subindex - 1] if subindex <= len(self._history) else 0
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == cia402.MODES_OF_OPERATION:
            mode = od.decode_raw(data)
            if mode != cia402.MODE_CSP:
                raise SdoAbortedError(_SDO_VALUE_RANGE)  # only CSP is implemented
            with self._lock:
                self._mode_shown = (time.perf_counter() + self._mode_delay, self._mode)
                self._mode = mode
        elif index == cia402.CONTROLWORD:
            with self._lock:
                self._apply_controlword(od.decode_raw(data))
        elif index == cia402.TARGET_POSITION:
            with self._lock:
                self._target = self._clip(od.decode_raw(data))
        elif index == cia402.HEARTBEAT_CONSUMER and subindex == 1:
            value = int(od.decode_raw(data))
            with self._lock:
                self._consumer_id = (value >> 16) & 0x7F
                self._consumer_timeout = (value & 0xFFFF) / 1000.0
                self._master_seen = None  # monitoring starts with the first heartbeat
            if self._consumer_id:
                self.node.network.subscribe(0x700 + self._consumer_id, self._on_master_heartbeat)
        elif index == cia402.QUICK_STOP_DECELERATION:
            with self._lock:
                self._qs_decel = float(od.decode_raw(data))
        elif index == cia402.QUICK_STOP_OPTION:
            with self._lock:
                self._qs_option = int(od.decode_raw(data))
        elif index == cia402.HOME_OFFSET:
            offset = int(od.decode_raw(data))
            with self._lock:
                # The encoder reading stays; what the drive reports shifts with the offset.
                delta = offset - self._home_offset
                self._home_offset = offset
                self._pos += delta
                self._target += delta
                self._trail.clear()
        elif index == cia402.ERROR_HISTORY and subindex == 0:
            if od.decode_raw(data) != 0:
                raise SdoAbortedError(0x06090030)  # only 0 (clear) may be written
            with self._lock:
                self._history.clear()
        else:
            with self._lock:
                self._cache(index, subindex, int(od.decode_raw(data)))

    def _cache(self, index: int, subindex: int, value: int) -> None:
        """Keep a protection setting the drive acts on (lock held)."""
        if index == cia402.FOLLOWING_ERROR_WINDOW:
            self._window = value
        elif index == cia402.FOLLOWING_ERROR_TIMEOUT:
            self._window_time = value / 1000.0
        elif index == cia402.SOFTWARE_POSITION_LIMIT and subindex in (1, 2):
            lo, hi = self._limits
            self._limits = (value, hi) if subindex == 1 else (lo, value)
        elif index == cia402.ABORT_CONNECTION_OPTION:
            self._abort_option = value
        elif index == cia402.FAULT_REACTION_OPTION:
            self._fault_reaction = value
        elif index == cia402.BRAKE_CONTROL and subindex == 1:
            self._brake_auto = value == 1
        elif index == cia402.BRAKE_CONTROL and subindex == 2:
            self._brake_delay = value / 1000.0
        elif index == cia402.COMM_CYCLE_PERIOD:
            self._cycle = value / 1e6
        elif index == cia402.RPDO1_COMM and subindex == 5:
            self._rpdo_deadline = value / 1000.0
            self._armed_at = time.time()  # armed by the next RPDO

    def _clip(self, target: int) -> int:
        """A target inside the software position limits 0x607D (lock held); sets bit 11."""
        lo, hi = self._limits
        self._limit_active = not lo <= target <= hi
        return min(max(target, lo), hi)

    def _rpdo_age(self) -> float | None:
        """Time since the last RPDO [s] (its CAN timestamp), None while the deadline is not
        armed (no RPDO since it was configured or the NMT state changed) (lock held)."""
        stamp = self.node.rpdo[1].timestamp
        if self._rpdo_deadline <= 0 or stamp is None or stamp < self._armed_at:
            return None
        return time.time() - stamp

    def _rpdo_check(self) -> bool:
        """The RPDO deadline passed (lock held); RPDOs flowing again clear that loss and its
        fault cause (a fault reset then works)."""
        age = self._rpdo_age()
        if age is None:
            return False
        if age <= self._rpdo_deadline:
            self._lost.discard(cia402.EMCY_RPDO_TIMEOUT)  # the master's cycle is back
            if self._fault_cause == cia402.EMCY_RPDO_TIMEOUT:
                self._fault_cause = None
            return False
        return True

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if can_id != 0x700 + self._consumer_id:
                return
            self._master_seen = time.perf_counter()
            self._lost.discard(cia402.EMCY_HEARTBEAT_ERROR)
            if self._fault_cause == cia402.EMCY_HEARTBEAT_ERROR:
                self._fault_cause = None  # the master is back: a fault reset will work

    def tick(self, now: float) -> None:
        """The drive's own timers (called at 50 Hz by the bus, also without SYNC): the fault
        reaction (0x605E) and a quick stop after losing the master ramp down, and the
        heartbeat consumer (0x1016) and the RPDO deadline (0x1400:5) react as 0x6007 says
        when the master's heartbeat or its RPDOs are overdue."""
        emcy: list[tuple[int, int]] = []
        with self._lock:
            last = self._last_tick
            dt = 0.0 if last is None else min(now - last, _MAX_DT)
            self._last_tick = now
            if self._pending_off is not None:
                state, when = self._pending_off
                if now >= when:  # the brake engage delay is over: power stage off
                    self._finish_off(state, now)
            elif self._state is State.FAULT_REACTION_ACTIVE:
                self._ramp(dt)
                if self._fault_reaction == 0 or self._vel == 0.0:
                    self._power_off_to(State.FAULT)  # transition 14: the reaction has ended
            elif self._own_clock and self._state is State.QUICK_STOP_ACTIVE:
                self._ramp(dt)
                self._halted = self._vel == 0.0
                if self._halted and self._qs_option in (1, 2, 3, 4):
                    self._power_off_to(State.SWITCH_ON_DISABLED)  # option codes 1-4
            self._fall(now if last is None else last, now)
            if not self._dropped:
                operational = self.node.nmt.state == "OPERATIONAL"
                if (self._consumer_timeout > 0 and self._master_seen is not None
                        and now - self._master_seen > self._consumer_timeout
                        and cia402.EMCY_HEARTBEAT_ERROR not in self._lost):
                    emcy += self._lose_master(cia402.EMCY_HEARTBEAT_ERROR)
                if (operational and self._rpdo_check()
                        and cia402.EMCY_RPDO_TIMEOUT not in self._lost):
                    emcy += self._lose_master(cia402.EMCY_RPDO_TIMEOUT)
        self._send_emcy(emcy)

    def _power_off_to(self, state: State, now: float | None = None) -> None:
        """Switch the power stage off into ``state`` (lock held): set the brake output, and
        with automatic brake control hold the axis for the engage delay first."""
        now = time.perf_counter() if now is None else now
        self._off_speeds.append(abs(self._vel))  # 0 unless switched off at speed
        self._vel = 0.0  # the power stage holds the axis until it goes off
        if self._brake_set_at is None:
            self._brake_set_at = now
            self._brake_log.append(("brake_set", now, self._pos))
        delay = self._brake_delay if self._brake_auto else 0.0
        if delay > 0.0:
            self._pending_off = (state, now + delay)
        else:
            self._finish_off(state, now)

    def _finish_off(self, state: State, now: float) -> None:
        """The power stage goes off (lock held)."""
        self._pending_off = None
        self._state = state
        self._vel = 0.0
        self._off_at = now
        self._fall_v = 0.0
        self._own_clock = False
        self._brake_log.append(("power_off", now, self._pos))

    def _release_brake(self) -> None:
        """The power stage is on again (transition 4): release the brake (lock held)."""
        if self._brake_set_at is not None:
            self._brake_set_at = None
            self._brake_log.append(("brake_released", time.perf_counter(), self._pos))

    def _fall(self, t0: float, t1: float) -> None:
        """Gravity on an axis held by neither power stage nor brake over [t0, t1] (perf_counter
        [s]; lock held): a fall from the power-off until the brake holds."""
        if self._gravity == 0.0 or self._state in _TORQUE or self._pending_off is not None:
            return
        held_from = (math.inf if self._brake_set_at is None
                     else self._brake_set_at + self._brake_time)
        a, b = max(t0, self._off_at), min(t1, held_from)
        if b > a:
            dt = b - a
            g = self._gravity
            self._pos += self._fall_v * dt + 0.5 * g * dt * dt
            self._fall_v += g * dt
            lo, hi = self._limits  # the mechanical end stops, at the software limits
            self._pos = min(max(self._pos, float(lo)), float(hi))
        if t1 >= held_from:
            self._fall_v = 0.0

    def _ramp(self, dt: float) -> None:
        """Decelerate on 0x6085 for ``dt`` [s] on the drive's own timer (lock held)."""
        v0, decel = self._vel, self._qs_decel
        v1 = math.copysign(max(abs(v0) - decel * dt, 0.0), v0) if decel > 0 else 0.0
        self._pos += 0.5 * (v0 + v1) * dt
        self._vel = v1

    def _lose_master(self, code: int) -> list[tuple[int, int]]:
        """The abort connection reaction (0x6007) to losing the master (lock held); returns
        the EMCY to send."""
        self._lost.add(code)
        option = self._abort_option
        if option == 1 and self._fault_cause is None:
            self._trip(code, 0x11, lasting=True)  # generic + communication error register
        elif option == 2 and self._state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if self._state in _TORQUE:
                self._power_off_to(State.SWITCH_ON_DISABLED)
            else:
                self._state = State.SWITCH_ON_DISABLED
                self._vel = 0.0
        elif option == 3 and self._state is State.OPERATION_ENABLED:
            self._state = State.QUICK_STOP_ACTIVE
            self._halted = False
            self._own_clock = True
        self._push_history(code)
        return [(code, 0x11)]

    def _trip(self, code: int, register: int, lasting: bool) -> None:
        """Enter Fault Reaction Active with ``code`` (lock held; the EMCY is the caller's).
        ``lasting``: the cause stays until it is gone (a fault reset is refused till then)."""
        self._fault_cause = code if lasting else None
        if self._pending_off is not None:  # already holding on its brake delay: keep it
            self._pending_off = (State.FAULT, self._pending_off[1])
            self._error_code = code
            self._error_register = register
            return
        self._error_code = code
        self._error_register = register
        if self._fault_reaction == 0 or self._state not in _POWERED:
            self._vel = 0.0
        self._state = State.FAULT_REACTION_ACTIVE
        self._ferr_since = None

    def _push_history(self, code: int) -> None:
        self._history.insert(0, code)
        del self._history[_HISTORY_DEPTH:]

    def _send_emcy(self, emcy: list[tuple[int, int]]) -> None:
        for code, register in emcy:
            self.node.emcy.send(code, register)

    def _load_defaults(self) -> None:
        od = self.node.object_dictionary
        self._qs_decel = float(_od_default(od, cia402.QUICK_STOP_DECELERATION) or 0)
        self._qs_option = int(_od_default(od, cia402.QUICK_STOP_OPTION) or 0)
        self._window = _required_default(od, cia402.FOLLOWING_ERROR_WINDOW)
        self._window_time = _required_default(od, cia402.FOLLOWING_ERROR_TIMEOUT) / 1000.0
        self._limits = (_required_default(od, cia402.SOFTWARE_POSITION_LIMIT, 1),
                        _required_default(od, cia402.SOFTWARE_POSITION_LIMIT, 2))
        self._abort_option = _required_default(od, cia402.ABORT_CONNECTION_OPTION)
        self._fault_reaction = _required_default(od, cia402.FAULT_REACTION_OPTION)
        self._rpdo_deadline = _required_default(od, cia402.RPDO1_COMM, 5) / 1000.0
        self._cycle = int(_od_default(od, cia402.COMM_CYCLE_PERIOD) or 0) / 1e6  # 0x1006 [s]
        self._brake_auto = _required_default(od, cia402.BRAKE_CONTROL, 1) == 1
        self._brake_delay = _required_default(od, cia402.BRAKE_CONTROL, 2) / 1000.0
        self._armed_at = time.time()

    # -- CiA 402 -------------------------------------------------------------------------------
    def _statusword(self) -> int:
        sw = cia402.STATE_BITS[self._state] | cia402.SW_REMOTE
        if self._state in _POWERED:
            sw |= cia402.SW_VOLTAGE_ENABLED
        if self._state is State.QUICK_STOP_ACTIVE and self._halted:
            sw |= cia402.SW_TARGET_REACHED
        if self._limit_active and self._state is State.OPERATION_ENABLED:
            sw |= cia402.SW_INTERNAL_LIMIT
        if self._state is State.OPERATION_ENABLED and self._mode == cia402.MODE_CSP:
            sw |= cia402.SW_FOLLOWS_COMMAND
            if abs(self._target - self._pos) < 1.0:
                sw |= cia402.SW_TARGET_REACHED
        set_bits, clear_bits = self._override
        return (sw | set_bits) & ~clear_bits & 0xFFFF

    def _apply_controlword(self, cw: int) -> None:
        """Device control (lock held): CiA 402 transitions 2-12, 15, 16."""
        reset_edge = bool(cw & 0x80) and not self._reset_bit
        self._reset_bit = bool(cw & 0x80)
        if self._pending_off is not None:
            return  # switching the power stage off after the brake engage delay
        if self._state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if reset_edge and self._fault_cause == cia402.EMCY_RPDO_TIMEOUT:
                self._rpdo_check()  # this very RPDO may be the master's first one back
            if reset_edge and self._state is State.FAULT and self._fault_cause is None:
                self._state = State.SWITCH_ON_DISABLED  # transition 15
                self._error_code = 0
                self._error_register = 0
                self._pending_emcy_reset = True
            return
        cmd = cia402.command_of(cw)
        s = self._state
        if cmd is None or cmd is Controlword.FAULT_RESET:
            return
        if cmd is Controlword.DISABLE_VOLTAGE or (
                cmd is Controlword.QUICK_STOP and s is not State.OPERATION_ENABLED
                and s is not State.QUICK_STOP_ACTIVE):
            self._state = State.SWITCH_ON_DISABLED  # transitions 7, 9, 10, 12
        elif s is State.SWITCH_ON_DISABLED and cmd is Controlword.SHUTDOWN:
            self._state = State.READY_TO_SWITCH_ON  # 2
        elif s is State.READY_TO_SWITCH_ON and cmd is Controlword.SWITCH_ON:
            self._state = State.SWITCHED_ON  # 3
        elif (s is State.SWITCHED_ON and cmd is Controlword.ENABLE_OPERATION
              and not self._refuse_enable):
            self._state = State.OPERATION_ENABLED  # 4
            self._target = round(self._pos)  # no jump until the next RPDO
            self._release_brake()
        elif s is State.SWITCHED_ON and cmd is Controlword.SHUTDOWN:
            self._state = State.READY_TO_SWITCH_ON  # 6
        elif s is State.OPERATION_ENABLED and cmd is Controlword.SWITCH_ON:
            self._state = State.SWITCHED_ON  # 5
        elif s is State.OPERATION_ENABLED and cmd is Controlword.SHUTDOWN:
            self._state = State.READY_TO_SWITCH_ON  # 8
        elif (s is State.OPERATION_ENABLED and cmd is Controlword.QUICK_STOP
              and not self._refuse_quick_stop):
            self._state = State.QUICK_STOP_ACTIVE  # 11
            self._halted = False
        elif s is State.QUICK_STOP_ACTIVE and cmd is Controlword.ENABLE_OPERATION:
            self._state = State.OPERATION_ENABLED  # 16 (quick stop option code 5-8)
            self._own_clock = False
        new = self._state
        if s in _TORQUE and new not in _TORQUE:
            self._state = s  # until the power stage is off (brake engage delay)
            self._power_off_to(new)
        elif new not in _POWERED:
            if s in _POWERED:
                self._off_speeds.append(abs(self._vel))  # 0 unless switched off at speed
            self._vel = 0.0  # power stage off: the holding brake keeps the axis still
        if self._state is not State.QUICK_STOP_ACTIVE:
            self._own_clock = False

    def _step(self, dt: float) -> list[tuple[int, int]]:
        """Advance the motor by ``dt`` [s] (lock held); returns the EMCY to send."""
        s = self._state
        if s is State.FAULT_REACTION_ACTIVE or dt <= 0:
            return []  # the fault reaction runs on the drive's own timer (tick)
        if s is State.QUICK_STOP_ACTIVE and self._own_clock:
            return []  # so does a quick stop after losing the master
        if self._pending_off is not None:
            return []  # holding still until the power stage goes off
        self._sim_time += dt
        now = self._sim_time  # motor time: consistent with the integrated motion
        if s is State.OPERATION_ENABLED and self._mode == cia402.MODE_CSP:
            if not self._stuck:
                # First-order response to the latched target (the drive's own position loop).
                goal = self._target - self._short
                self._pos += (goal - self._pos) * (1.0 - math.exp(-dt / self._tau))
            # Velocity over the last few SYNCs: a single interval can be very short when
            # SYNCs arrive bunched on a loaded host, and the quick stop ramps from this value.
            self._trail.append((now, self._pos))
            t0, p0 = self._trail[0]
            self._vel = (self._pos - p0) / (now - t0) if now > t0 else 0.0
            # Following error (0x6065 for longer than 0x6066), on the motor's clock.
            if self._window != _WINDOW_OFF and abs(self._target - self._pos) > self._window:
                if self._ferr_since is None:
                    self._ferr_since = now
                if now - self._ferr_since >= self._window_time - 1e-9:
                    # error register: generic + device profile specific; a reset clears it
                    self._trip(cia402.EMCY_FOLLOWING_ERROR, 0x21, lasting=False)
                    self._push_history(cia402.EMCY_FOLLOWING_ERROR)
                    return [(cia402.EMCY_FOLLOWING_ERROR, 0x21)]
            else:
                self._ferr_since = None
        elif s is State.QUICK_STOP_ACTIVE:
            decel = self._qs_decel
            v0 = self._vel
            v1 = math.copysign(max(abs(v0) - decel * dt, 0.0), v0) if decel > 0 else 0.0
            self._pos += 0.5 * (v0 + v1) * dt
            self._vel = v1
            if v1 == 0.0:
                self._halted = True
                if self._qs_option in (1, 2, 3, 4):
                    self._power_off_to(State.SWITCH_ON_DISABLED)  # option codes 1-4
        else:
            self._vel = 0.0
        if s is not State.OPERATION_ENABLED:
            self._trail.clear()
            self._trail.append((now, self._pos))
            self._ferr_since = None
        return []

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._dropped or self.node.nmt.state != "OPERATIONAL":
            return
        # The motor integrates over the SYNC's own time stamp (the virtual bus stamps a frame
        # when it is sent, SocketCAN when it is received): on a loaded host this thread may
        # take SYNCs from its queue bunched together, while a real drive sees them as the
        # master sent them. Integrating over the time of taking them made the simulated motors
        # lag by whole periods under load and trip following errors the master never caused.
        now = timestamp if timestamp > 0 else time.time()
        rx, tx = self._rx, self._tx
        with self._lock:
            if rx is not None and rx[0].pdo_parent.is_received:
                # Synchronous RPDO: the values received before this SYNC take effect now.
                self._apply_controlword(int(rx[0].raw))
                if self._state is State.OPERATION_ENABLED:
                    self._target = self._clip(int(rx[1].raw))
            dt = 0.0 if self._last_sync is None else min(now - self._last_sync, _MAX_DT)
            self._last_sync = now
            self._syncs += 1
            before = self._pos
            emcy = self._step(dt)
            # The master attributes a TPDO to the last SYNC sent before the frame's time stamp
            # (a real drive answers within microseconds). Taken from the queue more than half
            # a cycle (0x1006) late while the motor moves, this answer would be read as the
            # next SYNC's and show a period's step of following error the motor does not
            # have: it is not sent (a missing answer is what the master tolerates, up to its
            # TPDO time-out). At rest a late answer says the same whichever SYNC it is read
            # for, and is sent (dropping those too timed out idle drives on a loaded host).
            late = (self._cycle > 0 and time.time() - now > 0.5 * self._cycle
                    and self._pos != before)
            self._late_answers += late
            sw, pos, err = self._statusword(), round(self._pos), self._error_code
            emcy_reset, self._pending_emcy_reset = self._pending_emcy_reset, False
        self._send_emcy(emcy)
        if emcy_reset:
            self.node.emcy.reset()  # EMCY "error reset / no error" after a fault reset
        if tx is not None and not late:
            tx[0].raw = sw
            tx[1].raw = pos
            if tx[2] is not None:
                tx[2].raw = err
            tx[0].pdo_parent.transmit()

    # -- fault injection -----------------------------------------------------------------------
    def raise_fault(self, error_code: int, register: int = 0x01) -> None:
        """Trip a drive fault: EMCY with ``error_code`` (CiA 301/402, e.g. 0x7305 encoder),
        0x603F = error_code, Fault Reaction Active then FAULT. It stays until
        :meth:`clear_fault` and a fault reset (controlword bit 7) from the master."""
        with self._lock:
            self._trip(error_code, register, lasting=True)
            self._push_history(error_code)
        self.node.emcy.send(error_code, register)

    def clear_fault(self) -> None:
        """Remove the cause of an injected fault (the drive stays in FAULT until reset)."""
        with self._lock:
            self._fault_cause = None

    def drop_out(self) -> None:
        """The drive disappears (cable cut, power loss): no heartbeat, no PDOs, no SDO answers."""
        self._dropped = True
        self.node.nmt.stop_heartbeat()
        self.node.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)

    def silence_heartbeat(self) -> None:
        """Stop only the heartbeat (PDOs keep flowing)."""
        self.node.nmt.stop_heartbeat()

    def settle_short(self, counts: float) -> None:
        """Settle ``counts`` short of every target (friction, a slipping coupling): within
        the following-error window, outside the in-position window."""
        with self._lock:
            self._short = float(counts)

    def switch_off(self) -> None:
        """Leave Operation Enabled by itself without a fault (a local enable input opened):
        Switch On Disabled."""
        with self._lock:
            if self._state in _TORQUE:  # an enable input: no brake delay
                now = time.perf_counter()
                if self._brake_set_at is None:
                    self._brake_set_at = now
                    self._brake_log.append(("brake_set", now, self._pos))
                self._finish_off(State.SWITCH_ON_DISABLED, now)
            self._state = State.SWITCH_ON_DISABLED
            self._vel = 0.0

    def move_by_hand(self, counts: float) -> None:
        """Move the axis by ``counts`` while its power stage is off (pushed by hand with the
        brake released, say): the encoder sees it, the master does not know.

        Raises:
            RuntimeError: the power stage holds the axis.
        """
        with self._lock:
            if self._state in _TORQUE or self._pending_off is not None:
                raise RuntimeError(f"node {self.node_id}: the power stage holds the axis")
            self._pos += counts
            self._target = round(self._pos)

    def brake_log(self) -> tuple[tuple[str, float, float], ...]:
        """What the brake and the power stage did: ("brake_set" | "power_off" |
        "brake_released", perf_counter time [s], position [counts]), oldest first."""
        with self._lock:
            return tuple(self._brake_log)

    def brake_holding(self) -> bool:
        """The brake output is set and the brake has had its mechanical engage time."""
        with self._lock:
            return (self._brake_set_at is not None
                    and time.perf_counter() >= self._brake_set_at + self._brake_time)

    def delay_mode_display(self, seconds: float) -> None:
        """Show a newly written mode of operation in 0x6061 only ``seconds`` later (as drives
        that switch modes on their own cycle do)."""
        with self._lock:
            self._mode_delay = seconds

    def override_status(self, set_bits: int = 0, clear_bits: int = 0) -> None:
        """Report these statusword bits set / clear whatever the drive does (e.g. bit 9 clear:
        under local control; bit 13 set: a following error reported as a warning only). Do not
        touch the state bits (0-3, 5, 6)."""
        with self._lock:
            self._override = (set_bits, clear_bits)

    def refuse_quick_stop(self, refuse: bool = True) -> None:
        """Ignore the quick stop command and stay in Operation Enabled (a firmware fault)."""
        with self._lock:
            self._refuse_quick_stop = refuse

    def refuse_enable(self, refuse: bool = True) -> None:
        """Stay in Switched On on "enable operation" (e.g. a safe-torque-off input open)."""
        with self._lock:
            self._refuse_enable = refuse

    def set_identity(self, *, device_type: int | None = None, vendor_id: int | None = None,
                     product_code: int | None = None, serial: int | None = None) -> None:
        """Report another device type (0x1000) or identity (0x1018:1, 2, 4)."""
        if serial is not None:
            self._serial = serial
        for index, sub, value in ((0x1000, 0, device_type), (0x1018, 1, vendor_id),
                                  (0x1018, 2, product_code), (0x1018, 4, serial)):
            if value is not None:
                self.node.set_data(index, sub, struct.pack("<I", value))

    def set_units(self, index: int, values: tuple[int, int]) -> None:
        """Set 0x608F, 0x6091 or 0x6092 (sub-indices 1, 2) and keep it over reboots."""
        self._units[index] = values
        self.node.set_data(index, 1, struct.pack("<I", values[0]))
        self.node.set_data(index, 2, struct.pack("<I", values[1]))

    def switch_off_speeds(self) -> tuple[float, ...]:
        """The speed [counts/s] at each switch-off of the power stage by a controlword (0.0
        when the axis was at rest; more means it was dropped onto its brake moving)."""
        with self._lock:
            return tuple(self._off_speeds)

    def error_history(self) -> tuple[int, ...]:
        """0x1003: the error codes entered, newest first."""
        with self._lock:
            return tuple(self._history)

    def stop_following(self, stuck: bool = True) -> None:
        """Make the motor ignore its target (mechanically blocked), or follow again."""
        with self._lock:
            self._stuck = stuck

    def power_cycle(self) -> None:
        """Come back after :meth:`drop_out` (or restart): volatile settings (PDO layout, mode,
        heartbeat time) revert to the EDS defaults, the absolute position is kept, and the
        drive boots into Pre-Operational / Switch On Disabled."""
        self.node.nmt.stop_heartbeat()
        for index in _VOLATILE:
            self.node.data_store.pop(index, None)
        with self._lock:
            self._load_defaults()
            self._consumer_id = 0
            self._consumer_timeout = 0.0
            self._master_seen = None
            self._mode = 0
            self._vel = 0.0
            self._target = round(self._pos)
            self._stuck = False
            self._short = 0.0
            self._own_clock = False
            self._lost.clear()
            self._rx = self._tx = None
            now = time.perf_counter()
            if self._pending_off is not None:
                self._finish_off(self._pending_off[0], now)
            elif self._state in _TORQUE:  # power lost under torque: no brake delay
                self._finish_off(self._state, now)
            if self._brake_set_at is None:  # a fail-safe brake engages when unpowered
                self._brake_set_at = now
                self._brake_log.append(("brake_set", now, self._pos))
        if self._dropped:
            self._dropped = False
            self.node.network.subscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.boot()

    def heartbeat_thread(self) -> threading.Thread | None:
        """The thread of python-can's cyclic task sending our heartbeat, if any."""
        task = getattr(self.node.nmt, "_send_task", None)
        return getattr(getattr(task, "_task", None), "thread", None)

    @property
    def late_answers(self) -> int:
        """SYNCs this drive took from its queue too late to answer (see ``_on_sync``)."""
        with self._lock:
            return self._late_answers

    def snapshot(self) -> DriveSnapshot:
        """The drive's current state."""
        with self._lock:
            return DriveSnapshot(self.node_id, self.node.nmt.state, self._state, self._pos,
                                 self._vel, self._target, self._error_code, self._syncs)


def _encoder_of(d: JointDrive) -> tuple[int, int]:
    """0x608F of a simulated drive: increments per motor revolution (revolute), or per metre
    for the lift's linear encoder."""
    per = d.counts_per_unit * (2.0 * math.pi if d.kind == "revolute" else 1.0)
    return round(per), 1


def _gear_of(d: JointDrive) -> tuple[int, int]:
    """0x6091 of a simulated drive: the configured gear ratio as motor : shaft revolutions."""
    ratio = Fraction(d.gear_ratio).limit_denominator(1000)
    return ratio.numerator, ratio.denominator


def _mapped(pdo: canopen.pdo.PdoMap, index: int) -> Any:
    """The PDO variable of object ``index`` in ``pdo``, or None when it is not mapped."""
    try:
        return pdo[index]
    except KeyError:
        return None


class SimulatedDriveBus:
    """One simulated drive per configured joint, on a python-can bus in its own canopen Network.

    Args:
        config: The drive configuration (node ids and count scaling per joint).
        channel: Bus channel (a name of your choice for the virtual interface).
        interface: python-can interface, ``"virtual"`` by default.
        initial_positions: Full joint name -> start position [m or rad]; others start at 0
            (or at the limit nearest to 0).
        time_constant: First-order response of every drive [s].
        brake_time: Mechanical engage time of every holding brake [s] (the shipped
            brake_engage_ms, 150 ms, has a margin over it).
    """

    def __init__(self, config: CanopenConfig, channel: str, interface: str = "virtual",
                 initial_positions: Mapping[str, float] | None = None,
                 time_constant: float = 0.004, brake_time: float = 0.05) -> None:
        self.config = config
        self.channel = channel
        self.interface = interface
        self.network = canopen.Network()
        self.drives: dict[str, SimulatedDrive] = {}
        start = dict(initial_positions or {})
        for d in config.drives:
            q = start.get(d.joint, min(max(0.0, d.lower), d.upper))
            # The lifts are vertical: unheld, they fall (q decreasing) at g.
            gravity = -GRAVITY * d.scale if d.kind == "prismatic" else 0.0
            self.drives[d.joint] = SimulatedDrive(
                d.node_id, config.bus.eds, d.to_counts(q), time_constant,
                serial=1000 + d.node_id, encoder=_encoder_of(d), gear=_gear_of(d),
                gravity=gravity, brake_time=brake_time)
        self._started = False
        self._quit = threading.Event()
        self._watch: threading.Thread | None = None

    def _watch_consumers(self) -> None:
        while not self._quit.wait(0.02):  # 50 Hz: the drives' own timers
            now = time.perf_counter()
            for drive in self.drives.values():
                drive.tick(now)

    def start(self) -> Self:
        """Connect to the bus and power every drive on; idempotent."""
        if not self._started:
            self.network.NOTIFIER_CYCLE = 0.1  # [s] so that disconnect() returns quickly
            self.network.connect(interface=self.interface, channel=self.channel,
                                 receive_own_messages=False)
            for drive in self.drives.values():
                drive.attach(self.network)
            for drive in self.drives.values():
                drive.boot()
            self._quit.clear()
            self._watch = threading.Thread(target=self._watch_consumers, daemon=True,
                                           name="sim-drives-consumer")
            self._watch.start()
            self._started = True
        return self

    def stop(self) -> None:
        """Power every drive off and leave the bus; idempotent."""
        if self._started:
            self._started = False
            self._quit.set()
            if self._watch is not None:
                self._watch.join(timeout=1.0)
            threads = [drive.heartbeat_thread() for drive in self.drives.values()]
            for drive in self.drives.values():
                drive.node.nmt.stop_heartbeat()
            # python-can's cyclic-send threads notice the stop only after their sleep; wait
            # for them, or one may send on the closed bus.
            for thread in threads:
                if thread is not None:
                    thread.join(timeout=1.0)
            self.network.disconnect()

    def drive(self, joint: str) -> SimulatedDrive:
        """The drive of a joint (full name)."""
        return self.drives[joint]

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
