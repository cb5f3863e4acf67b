"""CanopenBridge: the RobotBridge on CiA 402 servo drives over CANopen (python-can + canopen).

Start-up (:meth:`CanopenBridge.connect`): NMT Pre-Operational; for every drive over SDO its
device type and identity pinned by drives.toml, polarity and units, the drive-side protection
(heartbeat, quick stop, following-error window, software limits, abort connection and fault
reaction, interpolation and cycle period, RPDO deadline) written and read back, CSP mode and
the PDO layout, the error history (see :mod:`app.bridge.canopen.commissioning`); one heartbeat
from every drive, NMT Operational, then the CiA 402 enable sequence (shutdown, switch on,
enable operation; a logged fault reset first where allowed) through the cyclic controlword.
connect() returns only when all drives are in Operation Enabled (remote, following the
command), and raises CanopenStartupError naming the drives that are not, after disabling
every drive it had enabled. The commissioning report goes to the log and, as a COMMISSIONED
event, to the listeners.

Control loop (one thread, ``rate_hz`` of the configuration, 100 Hz by default): each period it
takes the latest TPDOs (statusword, actual position, error code), supervises (heartbeat age,
TPDO age, EMCY, drive fault state, a drive leaving Operation Enabled, following error against
the command that SYNC latched, statusword bits 11 and 13), advances the running trajectory,
then sends one RPDO per drive (controlword, target position), one SYNC and, every heartbeat
period, the bridge's heartbeat: a loop that stalls stops all three, and the drives fault by
themselves (RPDO deadline, heartbeat consumer). The drives latch the RPDO at the SYNC and
answer with their TPDO, which the loop reads in the next period.

Stop (controlled, path-preserving; the one stop policy of every streaming bridge,
:mod:`app.bridge.stop_policy`): the planned path was collision-checked, a per-joint stop
trajectory was not, so the command stream keeps following the path and only the trajectory
clock slows down (time-scaling) while the CSP targets stream as usual. Each period the clock
step is the smallest one for which every joint's commanded acceleration over the last three
SYNC targets, ``|c[k] - 2 c[k-1] + c[k-2]| / T**2``, is the path's own acceleration plus at
most ``stop_accel_fraction`` of the joint's acceleration limit for the braking, and never more
than the limit itself: see :func:`~app.bridge.stop_policy.stop_step`.
Every target lies on the path, and the commanded velocity reaches zero in about
``v / (stop_accel_fraction * acceleration limit)``. Once the commanded motion is at rest, every
drive of the arm(s) of the running trajectory gets a CiA 402 quick stop and holds in Quick Stop
Active; once each is at rest (its positions still) it is re-enabled (transition 16); then the
execution ends STOPPED and the next execute() can start.
Start position: with a position store (the data directory), the drives' positions after
commissioning (0x6064, with the home offset 0x607C written) are compared with the last known
ones; a joint that moved more than its start tolerance while off, or a missing or corrupt
file, refuses the start-up unless an operator accepted exactly that (positions.py). The
positions are saved when every drive is at rest and at a clean close.
E-stop (IEC 60204-1 stop category 1, per joint): quick stop on all drives at once (each on its
own ramp 0x6085: a halt off the planned path, not a path-following stop), then "disable
voltage" once each is at rest; latched. A drive with a holding brake (the lifts J1) then sets
its brake output and keeps holding the axis for its brake engage delay (0x2100:2, written at
commissioning) before its power stage goes off; close() waits for every drive to report it.
STOP is category 2 (power stays on, held in Quick Stop Active, then re-enabled).
Faults: the faulted drive is left in its fault state, every other drive gets a quick stop,
the execution ends in FAULT; the Fault names the node, the joint and the error code.

Threads: the control loop; the CAN notifier (TPDO, heartbeat and EMCY callbacks only copy
into a receive buffer, receive.py); and an event thread that delivers BridgeEvents to the
listeners in order, so that a slow or blocking listener never delays a control cycle
(app.bridge.dispatch, shared with SimulatedBridge through StreamingBridge).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

import canopen
import numpy as np
from canopen.emcy import EmcyError

from app.bridge.base import BridgeEvent, EventKind, Outcome, TrackingLimits
from app.bridge.canopen import cia402, commissioning
from app.bridge.canopen.cia402 import Controlword, Goal, State
from app.bridge.canopen.commissioning import DriveIdentity
from app.bridge.canopen.config import CanopenConfig
from app.bridge.canopen.drive_status import DriveStatus
from app.bridge.canopen.errors import CanopenStartupError
from app.bridge.canopen.execution import CspExecution
from app.bridge.canopen.options import CanopenOptions
from app.bridge.canopen.positions import (
    PositionSaver,
    PositionStore,
    StoredPosition,
    apply_ack,
    check_positions,
    refusal_message,
)
from app.bridge.canopen.receive import HISTORY, RxBuffer
from app.bridge.canopen.simulated_drives import SimulatedDriveBus
from app.bridge.errors import FaultLatched, MotionBusy, TrajectoryRejected
from app.bridge.stop_policy import PathStop
from app.bridge.streaming import (
    TICK_HISTORY,
    StreamingBridge,
    ValidatedTrajectory,
    paced_ticks,
)
from robot_description.parameters import ARM_NAMES

log = logging.getLogger(__name__)

_REST_PERIODS = 3  # TPDOs without motion before a quick-stopped drive counts as at rest
_NMT_OPERATIONAL = 5


class CanopenBridge(StreamingBridge):
    """The three-arm robot on 18 CiA 402 drives over one CANopen bus.

    Args:
        config: The validated drive configuration (:func:`~app.bridge.canopen.config.load_config`).
        interface: python-can interface, e.g. ``"socketcan"`` or ``"virtual"``.
        channel: Bus channel, e.g. ``"can0"``.
        options: Tolerances and timeouts (default: CanopenOptions()).
        simulated_drives: Simulated drives to start with the bridge and stop with it (a demo
            or a test on the virtual bus); None for real drives.
        bus_kwargs: Extra arguments for ``can.Bus`` (e.g. ``bitrate``).
        positions: Where the last known joint positions are kept (the data directory): the
            start-up then refuses a joint that moved while off (positions.py), and the
            positions are saved at rest and at close. None: not checked (simulated drives
            started with the bridge, which have no memory across processes).
    """

    _exec: CspExecution | None

    def __init__(self, config: CanopenConfig, interface: str, channel: str,
                 options: CanopenOptions | None = None,
                 simulated_drives: SimulatedDriveBus | None = None,
                 bus_kwargs: Mapping[str, Any] | None = None,
                 positions: PositionStore | None = None) -> None:
        drives = config.drives
        super().__init__(
            names=[d.joint for d in drives],
            lower=np.array([d.lower for d in drives]),
            upper=np.array([d.upper for d in drives]),
            vmax=np.array([d.velocity for d in drives]),
            amax=np.array([d.acceleration for d in drives]),
            period=config.bus.period,
            event_thread="canopen-bridge-events",
        )
        self.config = config
        self.options = options if options is not None else CanopenOptions()
        self.interface = interface
        self.channel = channel
        self.simulated_drives = simulated_drives
        self._bus_kwargs = dict(bus_kwargs or {})
        self._drives = drives
        n = len(drives)
        self._n = n
        self._scale = np.array([d.scale for d in drives])
        self._ferr = np.array([d.following_error for d in drives])
        self._inpos = np.array([d.in_position for d in drives])
        self._arm_of = {name: next(a for a in ARM_NAMES if name.startswith(f"{a}_"))
                        for name in self._names}

        # self._cond (StreamingBridge's) is signalled every cycle and at the end of an execution
        self._rx = RxBuffer(n)
        self._network: canopen.Network | None = None
        self._nodes: list[canopen.RemoteNode] = []
        self._identity: list[DriveIdentity | None] = [None] * n
        self._thread: threading.Thread | None = None
        self._quit = threading.Event()
        # self._connected: ready, all drives were enabled
        self._running = False  # the loop supervises (after start-up)
        self._cycle_no = 0

        self._cmd = np.zeros(n)  # commanded positions [m or rad]
        self._status = np.zeros(n, dtype=np.int64)
        self._states: list[State | None] = [None] * n
        self._goal: list[Goal] = [Goal.DISABLED] * n
        self._armed = np.zeros(n, dtype=bool)  # reached OE under goal ENABLED: leaving it trips
        self._reset_pulse = np.zeros(n, dtype=bool)  # send a fault-reset edge next cycle
        self._ferr_count = np.zeros(n, dtype=np.int64)
        self._last_seq = np.full(n, -1, dtype=np.int64)
        self._still = np.zeros(n, dtype=np.int64)  # consecutive TPDOs at rest (see _halted)
        self._hist = np.zeros((HISTORY, n))
        self._seq = 0

        self._fault_keys: set[tuple[str, int | None]] = set()
        self._busy: deque[float] = deque(maxlen=TICK_HISTORY)
        self._hb_sent = -math.inf  # [s] when the loop last sent the bridge's heartbeat
        self._report: commissioning.CommissioningReport | None = None
        self._seen: list[bool] = [False] * n  # answered SDO in this start-up
        self._startup_emcy: list[tuple[int, int, int]] = []  # (node, code, register)
        self._startup_resets: set[int] = set()  # drives given a fault reset at start-up
        self.positions = positions
        self._saver: PositionSaver | None = None
        self._saved = np.full(n, np.nan)  # [counts] positions last saved (nan: none)
        self._inpos_counts = np.array([d.in_position * abs(d.scale) for d in drives])
        # The longest brake engage delay: after "disable voltage" a drive holds its axis this
        # long before it reports the power stage off.
        self._brake_time = max((d.brake_engage_time for d in drives), default=0.0)

    # -- helpers -------------------------------------------------------------------------------
    def _who(self, i: int) -> str:
        return f"node {self._drives[i].node_id} ({self._names[i]})"

    # -- life cycle ----------------------------------------------------------------------------
    def connect(self) -> None:
        """Bring every drive up to Operation Enabled; idempotent.

        Raises:
            CanopenStartupError: a drive is missing, misconfigured or does not enable.
            can.CanError: the bus cannot be opened.
        """
        with self._lock:
            if self._connected:
                return
        try:
            self._start_up()
        except BaseException:
            try:
                self._power_down()
            except Exception:  # the refusal's own message is the one to raise
                log.exception("CANopen bridge: powering the drives down after a refused "
                              "start-up failed")
            finally:
                self._shut_down()
            raise

    def _power_down(self) -> None:
        """After a refused start-up: no drive stays powered. With the loop running, every
        drive is told to disable voltage and given a few periods to report it; without it
        (refused during commissioning), each drive that answered gets "disable voltage" by
        SDO. Then the drives stop watching our heartbeat and RPDOs (they are off)."""
        if self._thread is not None and self._thread.is_alive():
            with self._lock:
                self._goal = [Goal.DISABLED] * self._n
                self._armed[:] = False
            powered = {State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.SWITCHED_ON,
                       State.READY_TO_SWITCH_ON}
            self._wait_cycles(3)
            self._wait_quietly(lambda: not any(s in powered for s in self._states),
                               0.5 + self._brake_time)
        else:
            for i, node in enumerate(self._nodes):
                if not self._seen[i]:
                    continue
                try:
                    node.sdo[cia402.CONTROLWORD].raw = int(Controlword.DISABLE_VOLTAGE)
                except Exception as exc:  # best effort: it was not enabled by us
                    log.warning("drive %s: disable voltage by SDO failed: %s",
                                self._who(i), exc)
        self._stop_consumers()

    def _start_up(self) -> None:
        bus = self.config.bus
        with self._lock:
            # A fresh start-up re-checks every drive: forget what the last connection saw
            # (the e-stop latch stays; the drives then stay disabled until reset_estop()).
            self._rx = RxBuffer(self._n)
            self._faults.clear()
            self._fault_keys.clear()
            self._armed[:] = False
            self._reset_pulse[:] = False
            self._ferr_count[:] = 0
            self._last_seq[:] = -1
            self._still[:] = 0
            self._v[:] = 0.0
            self._hb_sent = -math.inf
        self._events.start()
        if self.simulated_drives is not None:
            self.simulated_drives.start()
        network = canopen.Network()
        self._nodes = []
        for i, d in enumerate(self._drives):
            node = canopen.RemoteNode(d.node_id, canopen.import_od(str(bus.eds), d.node_id))
            node.sdo.RESPONSE_TIMEOUT = bus.sdo_timeout
            network.add_node(node)
            node.tpdo[1].add_callback(self._tpdo_callback(i))
            node.nmt.add_heartbeat_callback(self._heartbeat_callback(i))
            node.emcy.add_callback(self._emcy_callback(i))
            self._nodes.append(node)
        self._network = network
        network.NOTIFIER_CYCLE = 0.1  # [s] receive-thread wake-up, so that close() is quick
        network.connect(interface=self.interface, channel=self.channel, **self._bus_kwargs)
        # NMT: every node to Pre-Operational (SDO only, no PDOs) while we configure it.
        network.nmt.state = "PRE-OPERATIONAL"
        # Our own heartbeat (state Operational), which every drive is set up to consume, is
        # sent by the control loop itself once it runs (no cycle, no heartbeat); a drive's
        # consumer starts watching at the first one.
        started_at = datetime.now(UTC).isoformat(timespec="seconds")
        self._seen = [False] * self._n
        self._startup_emcy = []
        self._startup_resets = set()
        entries: list[commissioning.DriveCommissioning] = []
        for i, (node, d) in enumerate(zip(self._nodes, self._drives, strict=True)):
            ident = self._identity[i] = commissioning.read_identity(node, d)
            self._seen[i] = True
            checks = (commissioning.identity_checks(ident, d)
                      + commissioning.check_units(node, d)
                      + commissioning.configure(node, d, bus))
            history = commissioning.read_error_history(node, d)
            entry = commissioning.DriveCommissioning(d.node_id, d.joint, ident, checks, history)
            entries.append(entry)
            log.info("CANopen %s", entry.log_line())
            if history:
                log.warning("drive %s: error history 0x1003 (newest first): %s", self._who(i),
                            ", ".join(f"0x{c:04X} ({cia402.describe_error(c)})"
                                      for c in history))
        positions = [commissioning.read_position(node, d)
                     for node, d in zip(self._nodes, self._drives, strict=True)]
        position_check = self._check_start_positions([c for _, c in positions])
        startup_faults = self._faults_found(positions)
        self._wait(lambda: bool(np.all(np.isfinite(self._rx.t_hb))), bus.heartbeat_timeout,
                   lambda: self._missing("no heartbeat within "
                                         f"{bus.heartbeat_timeout * 1000:.0f} ms from",
                                         ~np.isfinite(self._rx.t_hb)), poll=True)
        with self._lock:
            for i, (sw, counts) in enumerate(positions):
                self._q[i] = counts / self._scale[i] + 0.0
                self._status[i] = sw
                self._states[i] = cia402.decode_state(sw)
            with self._rx.lock:
                self._rx.counts[:] = [c for _, c in positions]
                self._rx.statusword[:] = [sw for sw, _ in positions]
                codes = dict(startup_faults)
                self._rx.error_code[:] = [codes.get(d.node_id, 0) for d in self._drives]
            self._cmd[:] = self._q
            self._goal = [Goal.DISABLED if self._estop else Goal.ENABLED] * self._n
            self._quit.clear()
            # NMT Operational first: the first RPDOs (a fault-reset edge) must not be dropped.
            network.nmt.state = "OPERATIONAL"
            self._thread = threading.Thread(target=self._run, name="canopen-bridge-loop",
                                            daemon=True)
            self._thread.start()
        self._wait(self._ready if not self._estop else self._all_disabled, bus.enable_timeout,
                   lambda: self._not_enabled("did not reach Operation Enabled within "
                                             f"{bus.enable_timeout:g} s"))
        with self._lock:
            self._connected = True
            self._running = True
            startup_emcy = tuple(self._startup_emcy)
        self._report = commissioning.CommissioningReport(
            started_at, self.interface, self.channel, bus.rate_hz, bus.heartbeat_period,
            tuple(entries), startup_faults, startup_emcy, bus.bitrate,
            self.config.bus_load.nominal, self.config.bus_load.worst, position_check,
            str(self.positions.path) if self.positions is not None else None)
        log.info("CANopen %s", self._report.summary())
        log.info("CANopen bridge up: %d drives enabled on %s/%s at %.0f Hz", self._n,
                 self.interface, self.channel, bus.rate_hz)
        # The report goes to the listeners there are now (the control process forwards it to
        # the service, GET /api/bridge), before connect() returns.
        self._post([BridgeEvent(EventKind.COMMISSIONED, self.now(), None,
                                "commissioning report", detail=self._report.as_dict())])
        self.flush_events()

    def _check_start_positions(self, counts: list[int]
                               ) -> tuple[commissioning.JointCheck, ...]:
        """Compare the drives' positions [counts] with the last known ones (positions.py):
        refuse a joint that moved while off, or a missing or corrupt file, unless an
        operator's acknowledgement covers it; start the saver.

        Raises:
            CanopenStartupError: naming every node and joint not plausible, and how to accept.
        """
        store = self.positions
        if store is None:
            return ()
        ack = store.pending_ack()
        checks = apply_ack(check_positions(self._drives, counts, store), self._drives, ack)
        if any(c.problem is not None and c.accepted_by is None for c in checks):
            try:
                store.write_refusal(checks)
            except OSError as exc:
                log.error("CANopen: writing the refusal to %s failed: %s", store.directory, exc)
            raise CanopenStartupError(refusal_message(checks, store, ack))
        accepted = [c for c in checks if c.accepted_by is not None]
        for c in accepted:
            log.warning("CANopen start-up position of node %d (%s) accepted by operator %s "
                        "(%s): %s", c.node_id, c.joint, c.accepted_by,
                        ack.get("reason") if ack else "", c.problem)
        if ack is not None and not accepted:
            # Not needed now: a stale acknowledgement must not accept a later refusal.
            log.warning("CANopen: the position acknowledgement by %s was not needed (every "
                        "joint plausible); discarded", ack.get("operator"))
            store.discard_ack()
        if accepted and ack is not None:
            store.consume_ack(ack, accepted)
            # What the operator accepted is the new last known position, at once.
            store.save({c.joint: StoredPosition(c.node_id, c.reported) for c in checks},
                       "accepted by operator " + str(ack["operator"]))
            self._saved = np.array([c.reported for c in checks], dtype=float)
        else:
            self._saved = np.array([c.stored for c in checks], dtype=float)
        self._saver = PositionSaver(store)
        return checks

    def _save_at_rest(self, counts: np.ndarray, alive: np.ndarray) -> None:
        """Submit the positions [counts] when every drive is alive and at rest, no trajectory
        runs, and a joint moved by more than its in-position window since the last save
        (lock held; the saver thread writes)."""
        if (self._saver is None or not self._running or self._exec is not None
                or not alive.all() or np.any(self._still < _REST_PERIODS)):
            return
        if np.all(np.abs(counts - self._saved) <= self._inpos_counts):
            return
        self._saved = counts.astype(float)
        self._saver.submit(self._stored(counts), "at rest")

    def _stored(self, counts: np.ndarray) -> dict[str, StoredPosition]:
        return {d.joint: StoredPosition(d.node_id, int(c))
                for d, c in zip(self._drives, counts, strict=True)}

    def _save_at_close(self) -> None:
        """A clean close: the drives' last positions, written before the bridge returns (a
        drive that stopped sending keeps the position saved before)."""
        saver = self._saver
        if saver is None:
            return
        with self._lock, self._rx.lock:
            alive = self.now() - self._rx.t_pdo < self.config.bus.pdo_timeout
            counts = np.where(alive, self._rx.counts, self._saved)
        keep = np.isfinite(counts)
        saver.submit({d.joint: StoredPosition(d.node_id, int(c))
                      for d, c, k in zip(self._drives, counts, keep, strict=True) if k},
                     "clean close")
        if not saver.flush():
            log.error("CANopen: saving the joint positions at close timed out")

    def _faults_found(self, positions: list[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
        """Every drive whose statusword says FAULT at start-up, logged with its error code
        (0x603F) before anything resets it; (node id, code)."""
        found: list[tuple[int, int]] = []
        for i, (sw, _) in enumerate(positions):
            if cia402.decode_state(sw) not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                continue
            try:
                code = int(self._nodes[i].sdo[cia402.ERROR_CODE].raw)
            except Exception:  # the fault itself is what matters; the code is a detail
                code = 0
            found.append((self._drives[i].node_id, code))
            log.warning("drive %s found in FAULT at start-up: error code 0x%04X (%s); %s",
                        self._who(i), code, cia402.describe_error(code),
                        "one fault reset every 100 ms is tried (fault_reset_at_startup)"
                        if self.config.bus.fault_reset_at_startup else
                        "not reset (fault_reset_at_startup = false): start-up will refuse")
        return tuple(found)

    def commissioning_report(self) -> commissioning.CommissioningReport | None:
        """What the last start-up wrote to and read back from every drive (None before)."""
        return self._report

    def _missing(self, what: str, mask: np.ndarray) -> str:
        return f"{what} " + ", ".join(self._who(i) for i in np.flatnonzero(mask).tolist())

    def _not_enabled(self, what: str) -> str:
        with self._lock:
            bad = []
            for i, s in enumerate(self._states):
                sw = int(self._status[i])
                if s is not State.OPERATION_ENABLED:
                    bad.append(f"{self._who(i)} is {s.value if s else 'unknown'}"
                               + (f" (error code 0x{int(self._rx.error_code[i]):04X})"
                                  if s is State.FAULT else ""))
                elif not sw & cia402.SW_REMOTE:
                    bad.append(f"{self._who(i)} is operation_enabled but not remote-controlled"
                               f" (statusword 0x{sw:04X}, bit 9 clear: local control)")
                elif not sw & cia402.SW_FOLLOWS_COMMAND:
                    bad.append(f"{self._who(i)} is operation_enabled but does not follow the "
                               f"command value (statusword 0x{sw:04X}, bit 12 clear in CSP)")
        return f"drives {what}: " + "; ".join(bad)

    def _all_enabled(self) -> bool:
        """Every drive Operation Enabled, remote-controlled (statusword bit 9) and, in CSP,
        following the command value (bit 12) (lock held)."""
        need = cia402.SW_REMOTE | cia402.SW_FOLLOWS_COMMAND
        return all(s is State.OPERATION_ENABLED and int(sw) & need == need
                   for s, sw in zip(self._states, self._status, strict=True))

    def _all_disabled(self) -> bool:
        return all(s is State.SWITCH_ON_DISABLED for s in self._states)

    def _ready(self) -> bool:
        """All drives in Operation Enabled and heartbeating as NMT Operational (lock held)."""
        with self._rx.lock:
            operational = bool(np.all(self._rx.hb_state == _NMT_OPERATIONAL))
        return operational and self._all_enabled()

    def _wait(self, predicate: Callable[[], bool], timeout: float,
              message: Callable[[], str], poll: bool = False) -> None:
        """Wait until ``predicate`` (read under the lock) holds; CanopenStartupError after
        ``timeout`` [s]. ``poll``: the loop is not running yet, so poll instead of waiting for
        its cycles."""
        deadline = time.perf_counter() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                if poll:
                    self._cond.release()
                    try:
                        time.sleep(min(0.01, left))
                    finally:
                        self._cond.acquire()
                else:
                    self._cond.wait(min(left, 0.1))
            ok = predicate()
        if not ok:
            raise CanopenStartupError(message())

    def close(self) -> None:
        """Quick stop and disable every drive, then leave the bus; idempotent."""
        events: list[BridgeEvent] = []
        with self._lock:
            was = self._connected
            self._connected = False
            events += self._end_on_close()
            if self._thread is not None:
                self._goal = [Goal.QUICK_STOP] * self._n
                self._armed[:] = False
        self._post(events)
        if was and self._thread is not None:
            # Let the drives ramp down, then switch them off, before the bus goes quiet.
            limit = float(np.max(np.abs(self._v) / self._amax)) + 0.5
            self._wait_quietly(self._all_halted, limit)
            with self._lock:
                self._goal = [Goal.DISABLED] * self._n
                target = self._cycle_no + 3
            # A drive with a brake holds its axis for the engage delay before its power stage
            # goes off: the bus stays up until every drive reports it.
            self._wait_quietly(lambda: self._cycle_no >= target and self._torque_off(),
                               0.5 + self._brake_time)
            self._save_at_close()
            self._stop_consumers()
        self._shut_down()

    def _torque_off(self) -> bool:
        """No drive that still sends TPDOs has its power stage on (lock held)."""
        with self._rx.lock:
            alive = self.now() - self._rx.t_pdo < self.config.bus.pdo_timeout
        return not any(alive[i] and self._states[i] in (State.OPERATION_ENABLED,
                                                        State.QUICK_STOP_ACTIVE)
                       for i in range(self._n))

    def _stop_consumers(self) -> None:
        """An orderly close: the drives, disabled, stop consuming our heartbeat and watching
        our RPDO deadline before the loop ends (else each would fault with EMCY 0x8130 or
        0x8250 a moment later)."""
        with self._rx.lock:
            alive = self.now() - self._rx.t_pdo < self.config.bus.pdo_timeout
        for i, node in enumerate(self._nodes):
            if not alive[i]:
                continue  # a drive that is gone would only cost SDO timeouts
            try:
                node.sdo[cia402.HEARTBEAT_CONSUMER][1].raw = 0
                node.sdo[cia402.RPDO1_COMM][5].raw = 0
            except Exception as exc:  # closing goes on; the drive will fault, which is safe
                log.warning("drive %s: disabling its heartbeat consumer and RPDO deadline "
                            "failed: %s", self._who(i), exc)

    def _wait_quietly(self, predicate: Callable[[], bool], timeout: float) -> None:
        try:
            self._wait(predicate, timeout, lambda: "")
        except CanopenStartupError:
            log.warning("CANopen bridge closing: drives did not come to rest in %.2f s",
                        timeout)

    def _shut_down(self) -> None:
        self._quit.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        self._events.stop(timeout=2.0)  # after the events already queued
        with self._lock:
            self._running = False
            self._connected = False
        saver, self._saver = self._saver, None
        if saver is not None:
            saver.close()
        network, self._network = self._network, None
        if network is not None:
            try:
                if network.bus is not None:
                    network.nmt.state = "PRE-OPERATIONAL"  # no more PDOs from the drives
                network.disconnect()
            except Exception:  # closing must not fail because the bus already went away
                log.exception("CANopen bridge: disconnecting from the bus failed")
        if self.simulated_drives is not None:
            self.simulated_drives.stop()

    # -- CAN callbacks (notifier thread: short, only the receive lock) ------------------------
    def _tpdo_callback(self, i: int) -> Callable[[canopen.pdo.PdoMap], None]:
        rx = self._rx

        def on_tpdo(pdo: canopen.pdo.PdoMap) -> None:
            sw, counts, err = int(pdo[0].raw), int(pdo[1].raw), int(pdo[2].raw)
            with rx.lock:
                rx.statusword[i] = sw
                rx.counts[i] = counts
                rx.error_code[i] = err
                rx.t_pdo[i] = time.perf_counter()
                # Matched by the frame's own timestamp, not by when this thread got to it:
                # a TPDO handled after the next cycle began still answers its own SYNC.
                rx.seq[i] = rx.answered(pdo.timestamp, self._seq)

        return on_tpdo

    def _heartbeat_callback(self, i: int) -> Callable[[int], None]:
        rx = self._rx

        def on_heartbeat(state: int) -> None:
            with rx.lock:
                rx.t_hb[i] = time.perf_counter()
                rx.hb_state[i] = state

        return on_heartbeat

    def _emcy_callback(self, i: int) -> Callable[[EmcyError], None]:
        rx = self._rx

        def on_emcy(error: EmcyError) -> None:
            with rx.lock:
                rx.emcy.append((i, error))

        return on_emcy

    # -- state ---------------------------------------------------------------------------------
    def _moving(self) -> bool:
        """A trajectory runs, or a drive told to stop has not reported rest yet (lock held).

        A drive that sends no TPDOs any more is left out: nothing is known about it (and a
        fault is latched for it)."""
        if self._exec is not None:
            return True
        with self._rx.lock:
            alive = self.now() - self._rx.t_pdo < self.config.bus.pdo_timeout
        return any(alive[i] and self._goal[i] is not Goal.ENABLED and not self._halted(i)
                   for i in range(self._n))

    def drive_status(self) -> tuple[DriveStatus, ...]:
        """Every drive's state, last statusword and error code, position and heartbeat age."""
        now = self.now()
        with self._lock:
            with self._rx.lock:
                t_hb = self._rx.t_hb.copy()
                err = self._rx.error_code.copy()
            return tuple(
                DriveStatus(d.node_id, d.joint, s.value if s else "unknown",
                            int(self._status[i]), int(err[i]), float(self._q[i]),
                            float(now - t_hb[i]), self._identity[i])
                for i, (d, s) in enumerate(zip(self._drives, self._states, strict=True)))

    def cycle_busy_times(self) -> np.ndarray:
        """Work time of the last (up to 4096) control cycles [s]: supervision, trajectory,
        RPDOs and SYNC, without the sleep."""
        with self._lock:
            return np.array(self._busy)

    # -- motion --------------------------------------------------------------------------------
    def execute(
        self,
        trajectory_times: np.ndarray,
        positions: np.ndarray,
        joint_names: Sequence[str],
    ) -> int:
        tr = self._validate(trajectory_times, positions, joint_names,
                            self.options.velocity_tolerance, limits_name="drive limits")
        self._check_acceleration(tr)
        arms = {self._arm_of[n] for n in tr.names}
        arm_idx = np.array([i for i, n in enumerate(self._names) if self._arm_of[n] in arms])
        with self._lock:
            self._refuse_motion()
            not_ready = [self._who(int(i)) for i in arm_idx
                         if self._states[i] is not State.OPERATION_ENABLED
                         or self._goal[i] is not Goal.ENABLED]
            if not_ready:
                raise MotionBusy(f"drives not in Operation Enabled yet: {', '.join(not_ready)}")
            tr.check_start(self._q, self.options.start_tolerance)
            ex = CspExecution(self._next_id, tr.times, tr.positions, tr.idx,
                            tau=float(tr.times[0]), arm_idx=arm_idx)
            event = self._begin(ex)
        self._post([event])
        return ex.id

    def _check_acceleration(self, tr: ValidatedTrajectory) -> None:
        """Refuse a trajectory whose commands, as the loop will send them (the samples
        interpolated at every period, from rest and back to rest), need more than a joint's
        acceleration limit: ``|c[k+1] - 2 c[k] + c[k-1]| / T**2`` [m/s^2 or rad/s^2].

        Raises:
            TrajectoryRejected: naming the joint, the acceleration and the limit.
        """
        period = self._period
        t0, t1 = float(tr.times[0]), float(tr.times[-1])
        steps = math.ceil((t1 - t0) / period - 1e-9)
        ts = np.minimum(t0 + period * np.arange(steps + 1), t1)
        c = np.column_stack([np.interp(ts, tr.times, tr.positions[:, j])
                             for j in range(tr.positions.shape[1])])
        c = np.vstack([c[:1], c[:1], c, c[-1:], c[-1:]])  # at rest before and after
        acc = np.max(np.abs(np.diff(c, 2, axis=0)), axis=0) / period**2
        limit = self._amax[tr.idx] * (1.0 + self.options.acceleration_tolerance)
        over = acc > limit
        if over.any():
            j = int(np.argmax(acc / limit))
            raise TrajectoryRejected(
                f"trajectory needs {acc[j]:.4g} of acceleration on {tr.names[j]} (sampled at "
                f"the {period * 1000:g} ms control period, from and to rest), over its "
                f"acceleration limit {self._amax[tr.idx][j]:.4g}")

    def stop(self) -> None:
        events: list[BridgeEvent] = []
        with self._lock:
            ex = self._exec
            if ex is not None and not ex.stopping:
                # The drives keep following the stream: the loop slows the trajectory clock
                # down along the path (app.bridge.stop_policy), quick-stops the arm at rest.
                ex.stopping = True
                # From the commands as sent; a period that caught up after a stall (a step of
                # up to two periods) is not a velocity (PathStop.begin takes it as one).
                ex.stop = PathStop.begin(ex, self._amax[ex.idx],
                                         self.options.stop_accel_fraction, self._period,
                                         last=(ex.c1, ex.c2, ex.step))
                # The ramp takes a bounded number of periods; twice its time in the deadline
                # lets a loaded host run them late without calling that a drive fault.
                ex.stop_deadline = self.now() + 2.0 * self._stop_time_bound(ex) \
                    + self.options.stop_margin
                arms = sorted({self._arm_of[self._names[i]] for i in ex.arm_idx})
                events.append(BridgeEvent(EventKind.STOPPING, self.now(), ex.id,
                                          "controlled stop: decelerating along the planned "
                                          "path, then CiA 402 quick stop on the drives of the "
                                          f"{', '.join(arms)} arm"))
        self._post(events)

    def _stop_time_bound(self, ex: CspExecution) -> float:
        """Upper bound [s] of the controlled stop's time to rest (lock held): the time a clock
        rate ramp from 1 to 0 takes at ``stop_accel_fraction`` of the limits for the peak path
        speeds of the remaining samples, plus two periods."""
        amax = self._amax[ex.idx] * self.options.stop_accel_fraction
        return ex.stop_ramp_time(amax) + 2.0 * self._period

    def estop(self) -> None:
        with self._lock:
            self._goal = [Goal.QUICK_STOP] * self._n  # then DISABLED once at rest (the loop)
            self._armed[:] = False
            events = self._latch_estop("e-stop: quick stop and disable on all drives")
        self._post(events)

    def reset_estop(self) -> None:
        """Release the e-stop latch and re-enable the drives (unless a fault is latched).

        Blocks until the drives are in Operation Enabled again (a few periods); a drive that
        does not enable within the configuration's enable timeout latches a fault."""
        with self._lock:
            was = self._estop
            self._estop = False
            if was and not self._faults:
                self._enable_all()
        if not was:
            return
        self._post([BridgeEvent(EventKind.ESTOP_RESET, self.now(), None, "e-stop reset")])
        if not self.faults():
            self._await_enabled("after the e-stop reset")

    def _enable_all(self) -> None:
        """Hold every drive where it is and run the enable sequence (lock held)."""
        self._cmd[:] = self._q
        self._goal = [Goal.ENABLED] * self._n
        self._ferr_count[:] = 0

    def _await_enabled(self, when: str) -> None:
        self._wait_cycles(3)
        try:
            self._wait(lambda: self._ready() or bool(self._faults),
                       self.config.bus.enable_timeout, lambda: "")
        except CanopenStartupError:
            reason = self._not_enabled(f"did not reach Operation Enabled {when}")
            with self._lock:
                events = self._fault("drive_enable", None, reason, self.now())
            self._post(events)

    def _wait_cycles(self, k: int) -> None:
        """Block until the loop has run ``k`` more periods, so the TPDOs show the drives'
        reaction to what was just commanded (and not a state from before)."""
        with self._lock:
            target = self._cycle_no + k
        self._wait(lambda: self._cycle_no >= target or not self._thread,
                   max(1.0, 50 * k * self._period), lambda: "the control loop is not running")

    def reset_fault(self) -> None:
        """Clear the latched faults: refused while a drive has no heartbeat; a drive that
        rebooted is set up again over SDO, a drive in FAULT gets fault resets (controlword
        bit 7), then every drive is enabled again. Blocks for a few periods.

        Raises:
            FaultLatched: a cause is still present; the message names node, joint and code.
        """
        with self._lock:
            if not self._faults:
                return
        bus = self.config.bus
        deadline = self.now() + bus.enable_timeout
        self._wait_cycles(2)
        with self._lock:
            now = self.now()
            with self._rx.lock:
                hb_age = now - self._rx.t_hb
                pdo_age = now - self._rx.t_pdo
                hb_state = self._rx.hb_state.copy()
            lost = [f"{self._who(i)}: no heartbeat for {hb_age[i] * 1000:.0f} ms"
                    for i in range(self._n) if hb_age[i] > bus.heartbeat_timeout]
            if lost:
                raise FaultLatched("cannot reset: " + "; ".join(lost))
            reboot = [i for i in range(self._n) if hb_state[i] != _NMT_OPERATIONAL
                      or pdo_age[i] > bus.pdo_timeout]
        for i in reboot:  # a drive that rebooted (or stopped its PDOs) is set up again
            self._recommission(i)
        if reboot:
            self._wait_cycles(2)
        while True:
            with self._lock:
                faulted = [i for i, s in enumerate(self._states)
                           if s in (State.FAULT, State.FAULT_REACTION_ACTIVE)]
                for i in faulted:
                    if self._states[i] is State.FAULT:
                        self._reset_pulse[i] = True  # a fresh rising edge of bit 7
                still = [f"{self._who(i)} error code 0x{int(self._rx.error_code[i]):04X}"
                         for i in faulted]
            if not faulted:
                break
            if self.now() > deadline:
                raise FaultLatched("cannot reset: drive fault still present on "
                                   + "; ".join(still))
            self._wait_cycles(3)
        with self._lock:
            enable = not self._estop  # under a latched e-stop the drives stay disabled
            if enable:
                self._enable_all()
        if enable:
            self._wait_cycles(3)
            try:
                self._wait(self._ready, max(0.1, deadline - self.now()), lambda: "")
            except CanopenStartupError:
                # A drive that went silent only just before the reset was not yet past its
                # heartbeat timeout at the check above, but it is the cause: name it first.
                with self._lock, self._rx.lock:
                    hb_age = self.now() - self._rx.t_hb
                silent = [f"{self._who(i)}: no heartbeat for {hb_age[i] * 1000:.0f} ms"
                          for i in range(self._n) if hb_age[i] > bus.heartbeat_timeout]
                raise FaultLatched("cannot reset: " + ("; ".join(silent) if silent else
                                   self._not_enabled("did not reach Operation Enabled"))
                                   ) from None
        with self._lock:
            self._faults.clear()
            self._fault_keys.clear()
            self._ferr_count[:] = 0
            with self._rx.lock:
                self._rx.emcy.clear()
        self._post([BridgeEvent(EventKind.FAULT_RESET, self.now(), None, "fault reset")])

    def _recommission(self, i: int) -> None:
        """Configure drive i again over SDO and start it (after a reboot)."""
        node, d = self._nodes[i], self._drives[i]
        try:
            node.nmt.state = "PRE-OPERATIONAL"
            ident = commissioning.read_identity(node, d)
            checks = (commissioning.identity_checks(ident, d)
                      + commissioning.check_units(node, d)
                      + commissioning.configure(node, d, self.config.bus))
            entry = commissioning.DriveCommissioning(
                d.node_id, d.joint, ident, checks, commissioning.read_error_history(node, d))
            sw, counts = commissioning.read_position(node, d)
        except CanopenStartupError as exc:
            raise FaultLatched(f"cannot reset: {exc}") from None
        with self._lock, self._rx.lock:
            last = int(self._rx.counts[i])  # its last TPDO before it went
        moved = abs(counts - last) / abs(d.scale)
        if moved > d.start_tolerance:
            # As at start-up: a joint that moved while its drive was off is not trusted.
            k, unit = (1000.0, "mm") if d.kind == "prismatic" else (180.0 / math.pi, "deg")
            raise FaultLatched(
                f"cannot reset: {self._who(i)} moved {moved * k:.4g} {unit} while its drive "
                f"was off (last known {last} counts, now {counts}; tolerance "
                f"{d.start_tolerance * k:.4g} {unit}); close and start up again to accept it")
        with self._lock:
            self._q[i] = counts / self._scale[i]
            self._cmd[i] = self._q[i]
            with self._rx.lock:
                self._rx.counts[i] = counts
                self._rx.statusword[i] = sw
        node.nmt.state = "OPERATIONAL"
        log.info("drive %s set up again after a reboot: CANopen %s", self._who(i),
                 entry.log_line())

    def tracking_limits(self) -> TrackingLimits:
        """The configured windows (written to every drive's 0x6065 at start-up); a following
        error trips after ``following_error_cycles`` periods over the window, and the drives
        then quick-stop at their quick-stop deceleration (0x6085 = the joint's acceleration
        limit)."""
        bus = self.config.bus
        return TrackingLimits(
            windows={d.joint: float(d.following_error) for d in self._drives},
            trip_delay_s=bus.following_error_cycles * bus.period,
            stop_decel={d.joint: float(d.acceleration) for d in self._drives})

    # -- control loop --------------------------------------------------------------------------
    def _run(self) -> None:
        failing = False
        for now, dt in paced_ticks(self._period, self._quit, self.now):
            try:
                events = self._cycle(now, dt)
                failing = False
            except Exception as exc:  # e.g. the CAN interface went down: fault, keep trying
                if not failing:
                    log.exception("CANopen bridge: control cycle failed")
                failing = True
                with self._lock:
                    events = self._fault("bus_error", None, f"CAN bus error: {exc}", now)
                    self._observe_tick()
            self._post(events)

    def _cycle(self, now: float, dt: float) -> list[BridgeEvent]:
        """One control period: feedback, supervision, trajectory, RPDOs and SYNC."""
        with self._lock:
            self._ticks.append(now)
            rx = self._rx
            with rx.lock:
                sw = rx.statusword.copy()
                counts = rx.counts.copy()
                seq = rx.seq.copy()
                t_pdo = rx.t_pdo.copy()
                t_hb = rx.t_hb.copy()
                hb_state = rx.hb_state.copy()
                emcy, rx.emcy = rx.emcy, []
            self._t_state = now
            q = counts / self._scale + 0.0  # + 0.0: no "-0.0" for the sign -1 joints
            fresh = seq > self._last_seq
            if fresh.any():
                steps = np.maximum(seq - self._last_seq, 1)
                slow = (self._last_seq >= 0) & (np.abs(q - self._q) <= 0.1 * self._inpos * steps)
                self._still = np.where(fresh, np.where(slow, self._still + 1, 0), self._still)
                v = np.where(fresh & (self._last_seq >= 0),
                             (q - self._q) / (steps * self._period), self._v)
                self._v = np.where(fresh, v, self._v)
                self._last_seq = np.where(fresh, seq, self._last_seq)
            self._q = q
            self._status = sw
            self._states = [cia402.decode_state(int(s)) for s in sw]
            events: list[BridgeEvent] = []
            if self._running:
                events += self._supervise(now, seq, t_pdo, t_hb, hb_state, emcy)
            else:
                self._note_startup_emcy(emcy)
            events += self._advance(now, dt)
            self._save_at_rest(counts, now - t_pdo < self.config.bus.pdo_timeout)
            cw = self._controlwords()
            self._seq += 1
            seq_now = self._seq
            self._hist[self._seq % HISTORY] = self._cmd
            targets = np.round(self._cmd * self._scale).astype(np.int64).tolist()
            self._cycle_no += 1
            self._cond.notify_all()
        # Send outside the lock: only this thread writes RPDOs and SYNC, in this order.
        for node, c, t in zip(self._nodes, cw, targets, strict=True):
            pdo = node.rpdo[1]
            pdo[0].raw = c
            pdo[1].raw = t
            pdo.transmit()
        assert self._network is not None
        with self._rx.lock:
            self._rx.syncs.append((seq_now, time.time()))
        self._network.sync.transmit()
        bus = self.config.bus
        if now - self._hb_sent >= bus.heartbeat_period - 0.5 * self._period:
            # The bridge's heartbeat comes from this loop: a stalled or dead loop stops it,
            # and every drive's consumer (0x1016) then faults it within heartbeat_timeout.
            self._network.send_message(0x700 + bus.master_node_id, bytes([_NMT_OPERATIONAL]))
            self._hb_sent = now
        with self._lock:
            self._busy.append(self.now() - now)
            self._observe_tick()
        return events

    def _note_startup_emcy(self, emcy: list[tuple[int, EmcyError]]) -> None:
        """EMCYs before the bridge supervises (start-up): logged and kept for the report,
        not dropped (lock held)."""
        for i, error in emcy:
            if error.code & 0xFF00 == 0:
                log.info("drive %s: EMCY error reset during start-up", self._who(i))
                continue
            log.warning("drive %s: EMCY error code 0x%04X (%s), error register 0x%02X during "
                        "start-up", self._who(i), error.code,
                        cia402.describe_error(error.code), error.register)
            self._startup_emcy.append((self._drives[i].node_id, error.code, error.register))

    def _halted(self, i: int) -> bool:
        """Drive i is at rest after a quick stop, or not powered (lock held).

        In Quick Stop Active "at rest" is read from the actual positions: the last
        ``_REST_PERIODS`` TPDOs each moved at most a tenth of the in-position window.
        Statusword bit 10 is not used: what it means in Quick Stop Active is vendor-specific
        in CSP."""
        s = self._states[i]
        if s is State.QUICK_STOP_ACTIVE:
            return bool(self._still[i] >= _REST_PERIODS)
        return s is not State.OPERATION_ENABLED

    def _all_halted(self) -> bool:
        """Every drive that still sends TPDOs is at rest or off (lock held)."""
        with self._rx.lock:
            alive = self.now() - self._rx.t_pdo < self.config.bus.pdo_timeout
        return all(self._halted(i) for i in range(self._n) if alive[i])

    def _controlwords(self) -> list[int]:
        """This period's controlword per drive, and the hold targets (lock held)."""
        out: list[int] = []
        for i, (s, g) in enumerate(zip(self._states, self._goal, strict=True)):
            if self._estop and g is Goal.QUICK_STOP and self._halted(i):
                self._goal[i] = g = Goal.DISABLED  # e-stop: disable once at rest
            if s is not State.OPERATION_ENABLED or g is not Goal.ENABLED:
                self._cmd[i] = self._q[i]  # not following: track, so enabling does not jump
            if g is Goal.ENABLED and s is State.OPERATION_ENABLED:
                self._armed[i] = True
            if (not self._running and s is State.FAULT and self._cycle_no % 10 == 0
                    and self.config.bus.fault_reset_at_startup):
                self._reset_pulse[i] = True  # start-up: "fault reset where allowed", 10 Hz
                if i not in self._startup_resets:
                    self._startup_resets.add(i)
                    log.warning("drive %s: fault reset at start-up (error code 0x%04X)",
                                self._who(i), int(self._rx.error_code[i]))
            if self._reset_pulse[i]:
                self._reset_pulse[i] = False
                out.append(int(Controlword.FAULT_RESET))  # rising edge of bit 7
            else:
                out.append(int(cia402.next_controlword(s, g)))
        return out

    def _supervise(self, now: float, seq: np.ndarray, t_pdo: np.ndarray, t_hb: np.ndarray,
                   hb_state: np.ndarray, emcy: list[tuple[int, EmcyError]]) -> list[BridgeEvent]:
        """Heartbeat, TPDO, EMCY, drive state and following-error checks (lock held)."""
        bus = self.config.bus
        events: list[BridgeEvent] = []
        for i, error in emcy:
            if error.code & 0xFF00 == 0:
                continue  # "error reset / no error": the drive left its fault
            events += self._fault(
                "drive_fault", i, f"{self._who(i)}: EMCY error code 0x{error.code:04X} "
                f"({cia402.describe_error(error.code)}), error register "
                f"0x{error.register:02X}",
                now)
        for i in range(self._n):
            hb_age = now - t_hb[i]
            if hb_age > bus.heartbeat_timeout:
                events += self._fault(
                    "heartbeat_lost", i, f"{self._who(i)}: heartbeat lost (none for "
                    f"{hb_age * 1000:.0f} ms, timeout {bus.heartbeat_timeout * 1000:.0f} ms)",
                    now)
            elif hb_state[i] != _NMT_OPERATIONAL:
                state = canopen.nmt.NMT_STATES.get(int(hb_state[i]), str(hb_state[i]))
                events += self._fault("nmt_state", i, f"{self._who(i)}: NMT state {state} "
                                      "(rebooted or stopped)", now)
            pdo_age = now - t_pdo[i]
            if pdo_age > bus.pdo_timeout:
                events += self._fault(
                    "pdo_timeout", i, f"{self._who(i)}: no TPDO for {pdo_age * 1000:.0f} ms "
                    f"(timeout {bus.pdo_timeout * 1000:.0f} ms)", now)
            s = self._states[i]
            if s in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                code = int(self._rx.error_code[i])
                events += self._fault("drive_fault", i, f"{self._who(i)}: drive fault, error "
                                      f"code 0x{code:04X} ({cia402.describe_error(code)})",
                                      now)
            elif self._armed[i] and s is not State.OPERATION_ENABLED:
                events += self._fault("drive_disabled", i, f"{self._who(i)} left Operation "
                                      f"Enabled by itself (now {s.value if s else 'unknown'}, "
                                      f"statusword 0x{int(self._status[i]):04X})", now)
            elif self._armed[i]:
                sw = int(self._status[i])
                if sw & cia402.SW_INTERNAL_LIMIT:
                    events += self._fault(
                        "internal_limit", i, f"{self._who(i)}: internal limit active "
                        f"(statusword 0x{sw:04X}, bit 11): the drive limits the command, e.g. "
                        "at its software position limit 0x607D", now)
                if sw & cia402.SW_FOLLOWING_ERROR:
                    events += self._fault(
                        "following_error", i, f"{self._who(i)}: the drive reports a following "
                        f"error (statusword 0x{sw:04X}, bit 13: over its window "
                        f"{self._ferr[i]:.4g} for longer than 0x6066)", now)
        # Following error: the actual position reported after SYNC k against the target that
        # SYNC k latched (not the newest command: that would count the bus delay as error).
        ok = (seq >= 0) & (self._seq - seq < HISTORY)
        for i in np.flatnonzero(ok & self._armed).tolist():
            err = abs(self._q[i] - self._hist[seq[i] % HISTORY, i])
            if err > self._ferr[i]:
                self._ferr_count[i] += 1
                if self._ferr_count[i] >= bus.following_error_cycles:
                    events += self._fault(
                        "following_error", int(i), f"{self._who(int(i))}: following error "
                        f"{err:.4g} > window {self._ferr[i]:.4g} for "
                        f"{int(self._ferr_count[i])} periods (joint not following)", now)
            else:
                self._ferr_count[i] = 0
        return events

    def _advance(self, now: float, dt: float) -> list[BridgeEvent]:
        """Advance the running execution (lock held)."""
        ex = self._exec
        if ex is None or dt <= 0:
            return []
        if ex.stopping and not ex.at_rest:
            # Controlled stop, first phase: slow the clock down along the path; the drives
            # keep following the CSP stream (and the following-error supervision stays on).
            if ex.rest_sent:
                # Last period's target equalled the one before (zero commanded velocity), and
                # the drives have latched it: quick stop, hold in Quick Stop Active.
                ex.at_rest = True
                ex.stop_deadline = now + self.options.stop_margin  # for the drives to hold
                for i in ex.arm_idx:
                    self._goal[i] = Goal.QUICK_STOP
                    self._armed[i] = False  # leaving Operation Enabled is intended now
                log.info("execution %d: commanded motion at rest on the path; CiA 402 quick "
                         "stop on %d drives", ex.id, len(ex.arm_idx))
            else:
                assert ex.stop is not None
                cmd = ex.stop.advance(ex)  # the shared stop policy: one period along the path
                self._cmd[ex.idx] = cmd
                ex.sent(cmd, ex.stop.step)
                ex.rest_sent = ex.stop.at_rest
            if now > ex.stop_deadline:
                return self._fault("stop_timeout", None, "controlled stop did not come to rest "
                                   "in time", now)
            return []
        if ex.stopping:
            if not ex.resuming:
                if all(self._halted(int(i)) for i in ex.arm_idx):
                    ex.resuming = True
                    for i in ex.arm_idx:
                        self._goal[i] = Goal.ENABLED  # transition 16 back to OE, at rest
            elif all(self._states[i] is State.OPERATION_ENABLED for i in ex.arm_idx):
                return self._end(Outcome.STOPPED, "controlled stop: at rest (quick stop)")
            if now > ex.stop_deadline:
                return self._fault("stop_timeout", None, "controlled stop did not come to rest "
                                   "in time", now)
            return []
        # One period of trajectory time per SYNC, whatever the wall clock did: a CSP drive
        # runs each target one interpolation period (0x60C2) after the last, so a late cycle
        # must not catch up (two periods' worth of path in one SYNC doubles the commanded
        # speed for a period: an acceleration step the check in execute() never saw). After
        # a stall the motion simply ends later.
        tau0 = ex.tau
        ex.tau = min(ex.tau + self._period, ex.end)
        cmd = ex.command()
        outside = self._command_outside_limits(ex, cmd)
        if outside is not None:
            return self._fault("joint_limit", *outside, now)
        self._cmd[ex.idx] = cmd
        ex.sent(cmd, ex.tau - tau0)
        if ex.tau >= ex.times[-1]:
            if not math.isfinite(ex.done_deadline):
                ex.done_deadline = now + self.options.settle_timeout
            err = np.abs(self._q[ex.idx] - cmd)
            if np.all(err <= self._inpos[ex.idx]):
                return self._end(Outcome.DONE, "trajectory completed")
            if now > ex.done_deadline:
                c = int(np.argmax(err / self._inpos[ex.idx]))
                i = int(ex.idx[c])
                return self._fault("not_in_position", i, f"{self._who(i)} did not reach its "
                                   f"goal: off by {err[c]:.4g} > {self._inpos[i]:.4g}", now)
        return []

    def _fault(self, kind: str, joint: int | None, reason: str, t: float) -> list[BridgeEvent]:
        """Latch a fault once per (kind, joint), quick-stop the other drives and end the
        execution (lock held)."""
        key = (kind, joint)
        if key in self._fault_keys:
            return []
        self._fault_keys.add(key)
        log.error("CANopen bridge fault: %s", reason)
        for i in range(self._n):
            if self._goal[i] is Goal.ENABLED:
                self._goal[i] = Goal.QUICK_STOP
            self._armed[i] = False
        return self._latch_fault(kind, joint, reason, t)
