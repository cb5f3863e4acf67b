"""Fixtures of the CANopen bridge tests: 18 simulated CiA 402 drives on a fresh python-can
virtual channel per test, and a connected CanopenBridge talking to them over CAN frames."""

from __future__ import annotations

import math
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest

from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    SimulatedDriveBus,
    load_config,
)

# live_server.py (the real uvicorn server helper) lives one directory up.
_APP_TESTS = str(Path(__file__).resolve().parents[1])
if _APP_TESTS not in sys.path:
    sys.path.insert(0, _APP_TESTS)

from service_bridges import (  # noqa: E402 (shared with the service tests on both bridges)
    TEST_BUS,
    fresh_channel,
    write_test_config,
)

__all__ = ["TEST_BUS", "fresh_channel", "write_test_config"]

VMAX = math.radians(30.0)  # [rad/s] J2/J3 velocity limit (robot.toml)
AMAX = math.radians(60.0)  # [rad/s^2] J2/J3 acceleration limit


@dataclass
class Rig:
    """A connected bridge and the simulated drives behind it."""

    bridge: CanopenBridge
    drives: SimulatedDriveBus
    config: CanopenConfig


@pytest.fixture(scope="session")
def config_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_test_config(tmp_path_factory.mktemp("canopen"))


@pytest.fixture(scope="session")
def config(config_path: Path) -> CanopenConfig:
    return load_config(config_path)


@pytest.fixture
def rig(config: CanopenConfig) -> Iterator[Rig]:
    channel = fresh_channel("rig")
    drives = SimulatedDriveBus(config, channel)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    bridge.connect()
    try:
        yield Rig(bridge, drives, config)
    finally:
        bridge.close()


def _rig_with_window(directory: Path, window_deg: float) -> Iterator[Rig]:
    text = {"following_error_deg = 0.1": f"following_error_deg = {window_deg}",
            "following_error = 0.0002": f"following_error = {window_deg / 1000:.6g}"}
    config = load_config(write_test_config(directory, text))
    channel = fresh_channel("window")
    drives = SimulatedDriveBus(config, channel)
    bridge = CanopenBridge(config, "virtual", channel, simulated_drives=drives)
    bridge.connect()
    try:
        yield Rig(bridge, drives, config)
    finally:
        bridge.close()


@pytest.fixture
def loose(tmp_path: Path) -> Iterator[Rig]:
    """A rig whose following-error windows are 2 deg (2 mm) instead of 0.1 deg: for the tests
    whose subject is not tracking, so that a starved loop on a loaded machine does not end
    their motion in a following error first."""
    yield from _rig_with_window(tmp_path, 2.0)


@pytest.fixture
def half_deg(tmp_path: Path) -> Iterator[Rig]:
    """A rig with 0.5 deg windows (0.5 mm for the lifts)."""
    yield from _rig_with_window(tmp_path, 0.5)




def smooth_move(q0: float, q1: float, v: float = VMAX,
                a: float = AMAX, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Rest-to-rest cosine profile from q0 to q1 within the speed and acceleration limits:
    times (K,) [s] and positions (K,) [rad or m]."""
    d = abs(q1 - q0)
    duration = max(math.pi * d / (2 * v), math.pi * math.sqrt(d / (2 * a)), 2 * dt)
    t = np.append(np.arange(0.0, duration, dt), duration)
    q = q0 + (q1 - q0) * (1 - np.cos(np.pi * t / duration)) / 2
    return t, q


def wait_for(predicate: Callable[[], bool], timeout: float, poll: float = 0.005) -> bool:
    """Poll until predicate() holds; False after timeout [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


@dataclass
class BusCycle:
    """One control period as seen on the wire: the RPDOs before a SYNC and the TPDOs after it.

    Attributes:
        sync_time: time.time() at which the SYNC was sent (python-can virtual bus timestamp).
        rpdo: node id -> (controlword, target position [counts]) latched at this SYNC.
        tpdo: node id -> (statusword, actual position [counts]) the drive answered with.
    """

    sync_time: float
    rpdo: dict[int, tuple[int, int]] = field(default_factory=dict)
    tpdo: dict[int, tuple[int, int]] = field(default_factory=dict)


class BusMonitor:
    """A passive listener on a virtual CAN channel (a bus analyser): records every frame in
    the order it was sent and splits the stream into control periods at each SYNC."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self._frames: list[can.Message] = []
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-monitor", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._quit.is_set():
            msg = self._bus.recv(0.05)
            if msg is not None:
                self._frames.append(msg)

    def stop(self) -> None:
        """Stop listening; the frames still queued are kept."""
        self._quit.set()
        self._thread.join(timeout=2.0)
        while (msg := self._bus.recv(0.0)) is not None:
            self._frames.append(msg)
        self._bus.shutdown()

    def cycles(self) -> list[BusCycle]:
        """The recorded control periods, oldest first (frames before the first SYNC dropped)."""
        out: list[BusCycle] = []
        pending: dict[int, tuple[int, int]] = {}
        for msg in list(self._frames):
            cob = msg.arbitration_id
            if cob == 0x080:
                out.append(BusCycle(msg.timestamp, pending))
                pending = {}
            elif 0x201 <= cob <= 0x27F and len(msg.data) >= 6:
                cw, target = struct.unpack_from("<Hi", bytes(msg.data))
                pending[cob - 0x200] = (cw, target)
            elif 0x181 <= cob <= 0x1FF and len(msg.data) >= 6 and out:
                sw, counts = struct.unpack_from("<Hi", bytes(msg.data))
                out[-1].tpdo[cob - 0x180] = (sw, counts)
        return out


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Euclidean distance of each point (M, d) to a polyline (K, d); (M,)."""
    a, b = polyline[:-1], polyline[1:]  # (S, d)
    ab = b - a
    den = np.maximum(np.einsum("sd,sd->s", ab, ab), 1e-300)
    ap = points[:, None, :] - a[None, :, :]  # (M, S, d)
    u = np.clip(np.einsum("msd,sd->ms", ap, ab) / den, 0.0, 1.0)
    nearest = a[None] + u[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)
