"""The drive configuration: the shipped file, unit conversion, and refused configurations."""

from __future__ import annotations

import math
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pytest

from app.bridge.canopen import (
    CanopenConfigError,
    default_config_path,
    load_config,
    parse_config,
)
from app.bridge.canopen.busload import frame_bits
from app.bridge.sim import SimulatedBridge
from app.control import BridgeSpec, ControlClient, ControlError
from app.control.bridge_factory import make_bridge
from app.main import active_joint_names
from robot_description.parameters import load_parameters


def _data() -> dict[str, Any]:
    return tomllib.loads(default_config_path().read_text(encoding="utf-8"))


def _parse(data: dict[str, Any]) -> None:
    parse_config(data, default_config_path())


def test_shipped_config_maps_the_18_active_joints_in_bridge_order() -> None:
    cfg = load_config()
    assert cfg.joint_names == SimulatedBridge().joint_names
    ids = [d.node_id for d in cfg.drives]
    assert len(set(ids)) == 18
    assert sorted(ids) == [*range(11, 17), *range(21, 27), *range(31, 37)]
    params = load_parameters()
    for d in cfg.drives:
        lim = params.arm(d.joint.split("_")[0]).joint(d.joint)
        assert d.kind == lim.kind and not lim.passive
        assert lim.lower - 1e-9 <= d.lower < d.upper <= lim.upper + 1e-9
        assert d.velocity == lim.velocity and d.acceleration == lim.acceleration
    assert cfg.bus.rate_hz == 100.0 and cfg.bus.eds.is_file()
    assert cfg.bus.heartbeat_timeout == pytest.approx(0.3)


def test_the_shipped_start_tolerances_and_brakes() -> None:
    cfg = load_config()
    for d in cfg.drives:
        if d.kind == "prismatic":  # the vertical lifts: brake, 150 ms engage delay, 0.2 mm
            assert d.brake and d.brake_engage_time == 0.15
            assert d.start_tolerance == pytest.approx(0.0002)
        else:
            assert not d.brake and d.brake_engage_time == 0.0
            assert d.start_tolerance == pytest.approx(math.radians(0.1))


def test_counts_conversion_round_trips_with_sign_and_gear() -> None:
    cfg = load_config()
    yaw = cfg.drive("left_j4_wrist_yaw")  # sign -1, gear 50
    assert yaw.sign == -1
    assert yaw.to_counts(1.0) == round(-20860.756700940907 * 50)
    assert yaw.to_si(yaw.to_counts(0.123456)) == pytest.approx(0.123456, abs=1 / 1e6)
    lift = cfg.drive("middle_j1_lift")
    assert lift.to_counts(0.1) == 100_000  # 1 um per count
    assert lift.to_si(-12345) == pytest.approx(-0.012345)


def _mutate(path: list[str], value: Any) -> dict[str, Any]:
    data = _data()
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


BAD = [
    pytest.param(["joints", "middle_j3_elbow"], KeyError, "no drive configured for "
                 "middle_j3_elbow", id="missing-joint"),
    pytest.param(["joints", "right_j2_shoulder", "node_id"], 11, "node_id 11 is already used "
                 "by", id="duplicate-node-id"),
    pytest.param(["joints", "left_j5_wrist_pitch", "node_id"], 128, "node_id must be an "
                 "integer in [1, 127]", id="node-id-range"),
    pytest.param(["joints", "left_j5_wrist_pitch", "node_id"], 0, "[joints.left_j5_wrist_pitch]",
                 id="node-id-zero"),
    pytest.param(["joints", "middle_j2_shoulder", "counts_per_unit"], -5.0, "counts_per_unit "
                 "must be > 0", id="negative-counts"),
    pytest.param(["joints", "middle_j2_shoulder", "gear_ratio"], 0, "gear_ratio must be > 0",
                 id="zero-gear"),
    pytest.param(["joints", "middle_j2_shoulder", "sign"], 0, "sign must be 1 or -1",
                 id="bad-sign"),
    pytest.param(["joints", "middle_j3_elbow", "upper_deg"], 175.0, "leave the robot model's "
                 "limits", id="limit-outside-model"),
    pytest.param(["joints", "middle_j1_lift", "lower"], -0.01, "[joints.middle_j1_lift]: limits",
                 id="lift-limit-outside-model"),
    pytest.param(["joints", "middle_j1_lift", "lower_deg"], 0.0, "unknown keys ['lower_deg']",
                 id="wrong-unit-key"),
    pytest.param(["joints", "middle_j2_shoulder", "in_position_deg"], 2.0, "in_position_deg "
                 "must be < following_error_deg", id="window-order"),
    pytest.param(["joints", "middle_j2_shoulder", "gear_ratio"], 1e6, "int32", id="int32"),
    pytest.param(["joints", "middle_j1_lift", "counts_per_unit"], 1.0, "resolution too coarse",
                 id="coarse"),
    pytest.param(["joints", "middle_passive_slide"], {"node_id": 40}, "passive joint",
                 id="passive-joint"),
    pytest.param(["joints", "middle_j7"], {"node_id": 40}, "no such active joint",
                 id="unknown-joint"),
    pytest.param(["bus", "rate_hz"], 5.0, "rate_hz must lie in [10, 1000]", id="rate"),
    pytest.param(["bus", "pdo_timeout_ms"], 10, "at least 2 control periods", id="pdo-timeout"),
    pytest.param(["bus", "heartbeat_timeout_factor"], 1.0, ">= 1.5", id="hb-factor"),
    pytest.param(["bus", "eds"], "nowhere.eds", "does not exist", id="eds-missing"),
    pytest.param(["bus"], KeyError, "missing [bus] table", id="no-bus"),
    pytest.param(["joints", "middle_j2_shoulder", "vendor_id"], KeyError,
                 "[joints.middle_j2_shoulder]: missing keys ['vendor_id']", id="no-vendor"),
    pytest.param(["joints", "middle_j2_shoulder", "serial"], -1, "serial must be an integer",
                 id="bad-serial"),
    pytest.param(["joints", "middle_j2_shoulder", "polarity"], 256, "polarity must be an "
                 "integer in [0, 255]", id="bad-polarity"),
    pytest.param(["joints", "middle_j1_lift", "brake"], False, "[joints.middle_j1_lift]: a "
                 "vertical lift needs its holding brake", id="lift-without-brake"),
    pytest.param(["joints", "middle_j1_lift", "brake_engage_ms"], KeyError, "brake = true needs "
                 "brake_engage_ms", id="brake-without-delay"),
    pytest.param(["joints", "middle_j1_lift", "brake_engage_ms"], 0, "brake_engage_ms must be "
                 "an integer in [1, 65535]", id="brake-delay-zero"),
    pytest.param(["joints", "middle_j2_shoulder", "brake_engage_ms"], 100, "brake_engage_ms is "
                 "given but brake is not true", id="delay-without-brake"),
    pytest.param(["joints", "middle_j2_shoulder", "brake"], "yes", "brake must be true or false",
                 id="brake-not-bool"),
    pytest.param(["joints", "middle_j2_shoulder", "start_tolerance_deg"], -1.0,
                 "start_tolerance_deg must be > 0", id="start-tolerance"),
    pytest.param(["joints", "middle_j1_lift", "start_tolerance"], 1e-9, "start_tolerance is "
                 "below one count", id="start-tolerance-coarse"),
    pytest.param(["bus", "abort_connection_option"], 0, "0 would let a drive keep moving",
                 id="abort-ignore"),
    pytest.param(["bus", "bitrate"], 999_999, "bitrate must be one of", id="bitrate"),
    pytest.param(["bus", "bus_load_budget"], 1.5, "bus_load_budget must lie in (0, 1]",
                 id="budget"),
    # 18 drives at 100 Hz on 500 kbit/s: 94 % worst case; at 200 Hz on 1 Mbit/s: 92 %
    pytest.param(["bus", "bitrate"], 500_000, "need 93.6% of 500000 bit/s with worst-case bit "
                 "stuffing (nominal 77.2%), over bus_load_budget 60%", id="bus-load-bitrate"),
    pytest.param(["bus", "rate_hz"], 200.0, "18 drives at 200 Hz need 92.3% of 1000000 bit/s",
                 id="bus-load-rate"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD)
def test_inconsistent_entries_are_refused_naming_the_entry(path: list[str], value: Any,
                                                          message: str) -> None:
    with pytest.raises(CanopenConfigError) as info:
        _parse(_mutate(path, value))
    assert message in str(info.value)
    assert str(default_config_path()) in str(info.value)


def test_unreadable_or_duplicated_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CanopenConfigError, match="cannot read drive configuration"):
        load_config(tmp_path / "none.toml")
    bad = tmp_path / "drives.toml"
    text = default_config_path().read_text(encoding="utf-8")
    bad.write_text(text + "\n[joints.middle_j3_elbow]\nnode_id = 99\n", encoding="utf-8")
    shutil.copy(default_config_path().with_name("drive.eds"), tmp_path / "drive.eds")
    with pytest.raises(CanopenConfigError, match="not valid TOML"):
        load_config(bad)


def test_the_service_refuses_to_build_a_bridge_from_a_bad_config(tmp_path: Path) -> None:
    data = default_config_path().read_text(encoding="utf-8")
    bad = tmp_path / "drives.toml"
    bad.write_text(data.replace("node_id = 26", "node_id = 25"), encoding="utf-8")
    shutil.copy(default_config_path().with_name("drive.eds"), tmp_path / "drive.eds")
    # The control process builds the bridge; its refusal reaches the service's start-up.
    spec = BridgeSpec(kind="canopen", can_interface="virtual", can_channel="unused",
                      bridge_config=bad)
    client = ControlClient(spec, active_joint_names())
    with pytest.raises(ControlError, match="node_id 25 is already used by"):
        client.connect()
    with pytest.raises(CanopenConfigError, match="node_id 25 is already used by"):
        make_bridge(spec)


def test_bus_load_of_the_pdo_layout() -> None:
    # Frame bits by hand: 47 + 8 n, plus at most (34 + 8 n - 1) // 4 stuff bits.
    assert (frame_bits(0, False), frame_bits(0, True)) == (47, 55)  # SYNC
    assert (frame_bits(6, False), frame_bits(6, True)) == (95, 115)  # RPDO
    assert (frame_bits(8, False), frame_bits(8, True)) == (111, 135)  # TPDO
    load = load_config().bus_load  # 18 drives, 100 Hz, 1 Mbit/s, heartbeats every 100 ms
    per_period = (47 + 18 * (95 + 111), 55 + 18 * (115 + 135))
    beats = (19 * 55 * 10, 19 * 65 * 10)
    assert load.bits_per_second_nominal == per_period[0] * 100 + beats[0]
    assert load.bits_per_second_worst == per_period[1] * 100 + beats[1]
    assert load.nominal == pytest.approx(0.386, abs=5e-4)  # the "about 39 %"
    assert load.worst == pytest.approx(0.468, abs=5e-4)  # ... "and 47 % worst case"
    assert load.worst <= load_config().bus.bus_load_budget
