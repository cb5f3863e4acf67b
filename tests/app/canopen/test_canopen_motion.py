"""What the CANopen bridge puts on the wire for a trajectory (issue 14, defect 6): no command
needs more than a joint's acceleration limit, and a late cycle does not catch up."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

import can
import numpy as np
import pytest
from conftest import (
    VMAX,
    BusMonitor,
    Rig,
    smooth_move,
    wait_for,
)

from app.bridge import Outcome
from app.bridge.canopen.cia402 import SW_TARGET_REACHED, State
from app.bridge.errors import TrajectoryRejected

J2 = "middle_j2_shoulder"


def _states(rig: Rig) -> set[State]:
    return {d.snapshot().state for d in rig.drives.drives.values()}


def test_a_trajectory_that_jumps_from_rest_is_refused(loose: Rig) -> None:
    # Two samples at 29 deg/s (under the 30 deg/s velocity limit): from rest, the first
    # period would command 0.5 rad/s in 10 ms, 48 times the 1.05 rad/s^2 limit.
    q0 = loose.bridge.read_state().positions[J2]
    t = np.array([0.0, 1.0])
    with pytest.raises(TrajectoryRejected, match=r"acceleration on middle_j2_shoulder .*over "
                       r"its acceleration limit 1.047"):
        loose.bridge.execute(t, np.array([[q0], [q0 + math.radians(29.0)]]), [J2])
    assert loose.bridge.progress() is None
    # The same move with a profile within the limits is accepted and done.
    t, q = smooth_move(q0, q0 + math.radians(29.0), v=VMAX / 3)
    loose.bridge.execute(t, q[:, None], [J2])
    result = loose.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.DONE, result


def test_a_late_cycle_does_not_catch_up(loose: Rig) -> None:
    # The loop stalls for 60 ms at the profile's top speed (a third of the limit, to stay well
    # inside the following-error window on a loaded host): afterwards the commanded step per
    # SYNC stays at most that speed times the period (it used to be up to twice that).
    bridge = loose.bridge
    drive = loose.config.drive(J2)
    q0 = bridge.read_state().positions[J2]
    v = VMAX / 3
    t, q = smooth_move(q0, q0 + 0.3, v=v)
    monitor = BusMonitor(bridge.channel)
    try:
        bridge.execute(t, q[:, None], [J2])
        assert wait_for(lambda: (p := bridge.progress()) is not None and p.t >= t[-1] / 2, 10.0)
        done = threading.Event()

        def stall() -> None:
            with bridge._lock:  # a late cycle, by hand
                time.sleep(0.06)
            done.set()

        threading.Thread(target=stall, daemon=True).start()
        assert done.wait(5.0)
        result = bridge.wait(15.0)
        assert result is not None and result.outcome is Outcome.DONE, result
    finally:
        monitor.stop()
    targets = np.array([c.rpdo[drive.node_id][1] for c in monitor.cycles()
                        if drive.node_id in c.rpdo], dtype=float)
    steps = np.abs(np.diff(targets)) / abs(drive.scale)  # [rad] per SYNC
    bound = v * bridge.control_period * (1 + 1e-6) + 1.0 / abs(drive.scale)
    assert steps.max() > 0.9 * v * bridge.control_period  # it did reach top speed
    assert steps.max() <= bound, (steps.max(), bound)


# -- rest after a quick stop, without statusword bit 10 (defect 10) -----------------------------
def test_a_stop_ends_on_a_drive_that_never_sets_bit_10(loose: Rig) -> None:
    # What bit 10 means in Quick Stop Active is vendor-specific in CSP: this drive never sets
    # it. The controlled stop still ends (rest read from the positions), not in a time-out.
    loose.drives.drive(J2).override_status(clear_bits=SW_TARGET_REACHED)
    q0 = loose.bridge.read_state().positions[J2]
    t, q = smooth_move(q0, q0 + 0.3, v=VMAX / 2)
    loose.bridge.execute(t, q[:, None], [J2])
    assert wait_for(lambda: (p := loose.bridge.progress()) is not None and p.t > 0.4, 10.0)
    loose.bridge.stop()
    result = loose.bridge.wait(10.0)
    assert result is not None and result.outcome is Outcome.STOPPED, result


def test_an_estop_disables_a_drive_only_once_it_is_at_rest(loose: Rig) -> None:
    # This drive sets bit 10 as soon as it enters Quick Stop Active, still moving. Voltage
    # must not be disabled at speed (onto the brake): the bridge waits for its positions to
    # stop, so it brakes over its whole quick-stop ramp, v**2 / (2 a).
    sim = loose.drives.drive(J2)
    sim.override_status(set_bits=SW_TARGET_REACHED)
    q0 = loose.bridge.read_state().positions[J2]
    t, q = smooth_move(q0, q0 + 0.4, v=VMAX / 2)
    loose.bridge.execute(t, q[:, None], [J2])
    assert wait_for(lambda: (p := loose.bridge.progress()) is not None and p.t >= t[-1] / 2, 10.0)
    assert sim.snapshot().velocity > 0.2 * VMAX * abs(loose.config.drive(J2).scale)  # moving
    loose.bridge.estop()
    assert wait_for(lambda: _states(loose) == {State.SWITCH_ON_DISABLED}, 5.0), _states(loose)
    # Every power stage was switched off at rest (J2's used to be, at its speed then).
    assert sim.switch_off_speeds() and set(sim.switch_off_speeds()) == {0.0}
    assert all(set(d.switch_off_speeds()) == {0.0} for d in loose.drives.drives.values())


# -- replies matched to their SYNC by their own timestamp (defect 10) ---------------------------
class DelayLine:
    """The bridge's receive path with a constant latency: every frame is handed to canopen
    ``delay`` [s] after it was sent (a busy host's receive thread, say). Throughput is kept;
    the frames' own timestamps are not changed."""

    def __init__(self, bus: Any, delay: float) -> None:
        self._recv = bus.recv
        self._delay = delay
        self._queue: deque[can.Message] = deque()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = time.time() + (timeout if timeout is not None else 0.1)
        while True:
            now = time.time()
            if self._queue and self._queue[0].timestamp + self._delay <= now:
                return self._queue.popleft()
            due = self._queue[0].timestamp + self._delay if self._queue else deadline
            if now >= deadline and not self._queue:
                return None
            msg = self._recv(timeout=max(0.0, min(due, deadline) - now))
            if msg is not None:
                self._queue.append(msg)


def test_late_handled_replies_still_answer_their_own_sync(half_deg: Rig,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    # Every TPDO reaches the bridge's callbacks 35 ms after it was sent, after the third next
    # SYNC. Matched by arrival, each answered a SYNC three or four periods later, and a motion
    # at 25 deg/s tripped a following error of those periods' steps (about 0.015 rad, over the
    # 0.5 deg = 0.0087 rad window of this rig); matched by its timestamp it is followed to the
    # end (the window leaves a loaded machine two periods of lag).
    rig = half_deg
    bus = rig.bridge._network.bus
    assert bus is not None
    monkeypatch.setattr(bus, "recv", DelayLine(bus, 0.035).recv)
    time.sleep(0.2)
    q0 = rig.bridge.read_state().positions[J2]
    t, q = smooth_move(q0, q0 + 0.5, v=math.radians(25.0))
    rig.bridge.execute(t, q[:, None], [J2])
    result = rig.bridge.wait(15.0)
    assert result is not None and result.outcome is Outcome.DONE, result
