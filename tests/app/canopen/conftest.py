"""Fixtures of the CANopen bridge tests: 18 simulated CiA 402 drives on a fresh python-can
virtual channel per test, and a connected CanopenBridge talking to them over CAN frames."""

from __future__ import annotations

import itertools
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    SimulatedDriveBus,
    default_config_path,
    load_config,
)

# live_server.py (the real uvicorn server helper) lives one directory up.
_APP_TESTS = str(Path(__file__).resolve().parents[1])
if _APP_TESTS not in sys.path:
    sys.path.insert(0, _APP_TESTS)

_channels = itertools.count()
VMAX = math.radians(30.0)  # [rad/s] J2/J3 velocity limit (robot.toml)
AMAX = math.radians(60.0)  # [rad/s^2] J2/J3 acceleration limit


def fresh_channel(tag: str) -> str:
    """A virtual-bus channel no other test uses (virtual channels are process-global)."""
    return f"test-{tag}-{os.getpid()}-{next(_channels)}"


@dataclass
class Rig:
    """A connected bridge and the simulated drives behind it."""

    bridge: CanopenBridge
    drives: SimulatedDriveBus
    config: CanopenConfig


# The tests share two cores with other test runs: supervision timeouts with room for a stalled
# process (the shipped values, 300 ms / 200 ms, are for a real-time host). The faults the
# tests inject still trip; they only take a little longer to be seen.
TEST_BUS = {"heartbeat_timeout_factor = 3.0": "heartbeat_timeout_factor = 8.0",
            "pdo_timeout_ms = 200": "pdo_timeout_ms = 600",
            "enable_timeout_s = 3.0": "enable_timeout_s = 2.0",
            "following_error_cycles = 3": "following_error_cycles = 5"}


def write_test_config(directory: Path) -> Path:
    """The shipped drives.toml with TEST_BUS applied, next to a copy of its EDS."""
    text = default_config_path().read_text(encoding="utf-8")
    for old, new in TEST_BUS.items():
        assert old in text, old
        text = text.replace(old, new)
    path = directory / "drives.toml"
    path.write_text(text, encoding="utf-8")
    shutil.copy(default_config_path().with_name("drive.eds"), directory / "drive.eds")
    return path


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
