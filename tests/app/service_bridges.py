"""The bridges the service-level tests run on: the simulator, and the CANopen bridge in front of
18 simulated CiA 402 drives on python-can's virtual bus (``--bridge canopen --can-interface
virtual``: the service starts the simulated drives itself).

A test takes a ``bridge`` parameter from :data:`BRIDGES` and starts the live server with
``**service_settings(bridge, data_dir)``; it plans at :data:`VELOCITY_SCALE` of its bridge.
"""

from __future__ import annotations

import itertools
import os
import shutil
from pathlib import Path
from typing import Any

from app.bridge.canopen import default_config_path

BRIDGES = ("sim", "canopen")

# At full speed the CANopen bridge's trip delay (3 periods) and quick-stop deviation make the
# tracking envelope larger than the preset's start clearance: its plans go at half speed.
VELOCITY_SCALE = {"sim": 1.0, "canopen": 0.5}

# The tests share two cores with other test runs: supervision timeouts with room for a stalled
# process (the shipped values, 300 ms / 200 ms, are for a real-time host). The faults the
# tests inject still trip; they only take a little longer to be seen.
TEST_BUS = {"heartbeat_timeout_factor = 3.0": "heartbeat_timeout_factor = 8.0",
            "pdo_timeout_ms = 200": "pdo_timeout_ms = 600",
            "enable_timeout_s = 3.0": "enable_timeout_s = 2.0",
            "following_error_cycles = 3": "following_error_cycles = 5",
            "rpdo_timeout_ms = 100 ": "rpdo_timeout_ms = 600 "}

_channels = itertools.count()


def fresh_channel(tag: str) -> str:
    """A virtual-bus channel no other test uses (virtual channels are process-global)."""
    return f"test-{tag}-{os.getpid()}-{next(_channels)}"


def write_test_config(directory: Path, extra: dict[str, str] | None = None) -> Path:
    """The shipped drives.toml with TEST_BUS (and ``extra``: old text -> new text) applied,
    next to a copy of its EDS."""
    text = default_config_path().read_text(encoding="utf-8")
    for old, new in {**TEST_BUS, **(extra or {})}.items():
        assert old in text, old
        text = text.replace(old, new)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "drives.toml"
    path.write_text(text, encoding="utf-8")
    shutil.copy(default_config_path().with_name("drive.eds"), directory / "drive.eds")
    return path


def service_settings(bridge: str, data_dir: Path) -> dict[str, Any]:
    """Settings of the live server for ``bridge`` (``"sim"``: the defaults)."""
    if bridge == "sim":
        return {}
    assert bridge == "canopen", bridge
    return {"bridge": "canopen", "can_interface": "virtual",
            "can_channel": fresh_channel("service"),
            "bridge_config": write_test_config(data_dir.parent / f"{data_dir.name}-drives"),
            # The control core runs in a thread of this process (same pipes, shared memory and
            # code as the process mode): the simulated drives are reachable from the test.
            "control_mode": "thread"}
