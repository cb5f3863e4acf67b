"""The start-up position (issue 14, defect 4): the home offset 0x607C written and read back, the
last known joint positions kept in the data directory, and a start-up refused when a joint
moved while off (or the file is missing or corrupt) until an operator accepts it."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import fresh_channel, smooth_move, wait_for, write_test_config

from app.bridge.canopen import (
    CanopenBridge,
    CanopenConfig,
    CanopenStartupError,
    PositionStore,
    SimulatedDriveBus,
    load_config,
)
from app.bridge.canopen import positions as pos
from app.bridge.canopen.cia402 import State

J2 = "middle_j2_shoulder"
J3 = "middle_j3_elbow"


@pytest.fixture
def drives(config: CanopenConfig) -> Iterator[SimulatedDriveBus]:
    """Simulated drives that outlive the bridges connected to them (a robot switched off and
    on again keeps its encoders)."""
    bus = SimulatedDriveBus(config, fresh_channel("startpos")).start()
    try:
        yield bus
    finally:
        bus.stop()


def _counts(drives: SimulatedDriveBus) -> dict[str, pos.StoredPosition]:
    return {j: pos.StoredPosition(d.node_id, round(d.snapshot().position))
            for j, d in drives.drives.items()}


def _bridge(config: CanopenConfig, drives: SimulatedDriveBus, store: PositionStore
            ) -> CanopenBridge:
    return CanopenBridge(config, "virtual", drives.channel, positions=store)


def _all_off(drives: SimulatedDriveBus) -> bool:
    return all(d.snapshot().state is not State.OPERATION_ENABLED for d in drives.drives.values())


def test_a_plausible_start_is_accepted_and_the_positions_are_kept(
        config: CanopenConfig, drives: SimulatedDriveBus, tmp_path: Path) -> None:
    store = PositionStore(tmp_path)
    store.save(_counts(drives), "test")
    bridge = _bridge(config, drives, store)
    bridge.connect()
    try:
        report = bridge.commissioning_report()
        assert report is not None and report.positions_file == str(store.path)
        assert len(report.position_check) == 18
        assert all(c.problem is None and c.moved == 0.0 for c in report.position_check)
        assert report.as_dict()["position_check"][0]["joint"] == \
            config.drives[0].joint
        # A move, then at rest: the new position is saved (by the saver thread).
        q0 = bridge.read_state().positions[J2]
        t, q = smooth_move(q0, q0 + math.radians(5.0))
        bridge.execute(t, q[:, None], [J2])
        goal = config.drive(J2).to_counts(q0 + math.radians(5.0))
        assert wait_for(lambda: abs(store.load()[J2].counts - goal) < 400, 15.0)
    finally:
        bridge.close()
    saved = json.loads(store.path.read_text(encoding="utf-8"))
    assert saved["why"] == "clean close"
    assert store.load() == _counts(drives)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # no temp left
    # ... and the next start-up, with nothing moved, is plausible; an acknowledgement left
    # from before is not needed and is discarded (it must not accept a later refusal).
    pos.write_atomic(tmp_path / pos.ACK_FILE, {"operator": "old", "joints": [
        {"joint": J3, "node_id": 23, "reported": store.load()[J3].counts + 100_000}]})
    with _bridge(config, drives, store) as again:
        report = again.commissioning_report()
        assert report is not None and all(c.problem is None for c in report.position_check)
    assert not (tmp_path / pos.ACK_FILE).exists()


def test_a_joint_moved_while_off_is_refused_naming_node_and_joint_until_accepted(
        config: CanopenConfig, drives: SimulatedDriveBus, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    store = PositionStore(tmp_path)
    store.save(_counts(drives), "test")
    # J3 pushed 2 deg by hand while the robot was off (its brake released, say).
    drives.drive(J3).move_by_hand(config.drive(J3).to_counts(math.radians(2.0)))
    bridge = _bridge(config, drives, store)
    with pytest.raises(CanopenStartupError,
                       match=r"node 23 \(middle_j3_elbow\): moved 2 deg while off .*tolerance "
                       r"0\.1 deg.*positions accept --data-dir") as info:
        bridge.connect()
    assert "node 22" not in str(info.value)  # only the joint that moved
    assert _all_off(drives)
    refusal = json.loads((tmp_path / pos.REFUSAL_FILE).read_text(encoding="utf-8"))
    assert [j["joint"] for j in refusal["joints"]] == [J3]
    # Without an acknowledgement it stays refused.
    with pytest.raises(CanopenStartupError, match=r"node 23 \(middle_j3_elbow\)"):
        _bridge(config, drives, store).connect()
    # The operator accepts it, explicitly and by name.
    assert pos.main(["accept", "--data-dir", str(tmp_path), "--operator", "dr. a",
                     "--reason", "J3 checked against the fixture"]) == 0
    assert "node 23 (middle_j3_elbow)" in capsys.readouterr().out
    with _bridge(config, drives, store) as accepted:
        report = accepted.commissioning_report()
        assert report is not None
        j3 = next(c for c in report.position_check if c.joint == J3)
        assert j3.accepted_by == "dr. a" and j3.moved == pytest.approx(math.radians(2.0),
                                                                        rel=1e-4)
        assert "accepted by an operator: node 23 by dr. a" in report.summary()
    # Used once, recorded, and the accepted position is the new last known one.
    assert not (tmp_path / pos.ACK_FILE).exists() and not (tmp_path / pos.REFUSAL_FILE).exists()
    entries = [json.loads(x) for x in (tmp_path / pos.ACK_LOG).read_text().splitlines()]
    assert [(e["operator"], [a["joint"] for a in e["accepted"]]) for e in entries] == [
        ("dr. a", [J3])]
    with _bridge(config, drives, store) as again:
        assert again.commissioning_report() is not None


def test_an_acknowledgement_does_not_cover_an_arm_that_moved_again(
        config: CanopenConfig, drives: SimulatedDriveBus, tmp_path: Path) -> None:
    store = PositionStore(tmp_path)
    store.save(_counts(drives), "test")
    step = config.drive(J3).to_counts(math.radians(2.0))
    drives.drive(J3).move_by_hand(step)
    with pytest.raises(CanopenStartupError):
        _bridge(config, drives, store).connect()
    store.acknowledge("dr. a", "checked")
    drives.drive(J3).move_by_hand(step)  # ... and it moved again before the next start
    with pytest.raises(CanopenStartupError, match=r"does not cover these.*node 23 "
                       r"\(middle_j3_elbow\): moved 4 deg|node 23 \(middle_j3_elbow\): moved "
                       r"4 deg.*does not cover these"):
        _bridge(config, drives, store).connect()
    assert _all_off(drives)


@pytest.mark.parametrize(("content", "pattern"), [
    (None, r"no last known positions \(.*canopen_positions.json does not exist\)"),
    (b"\x00\x17{garbage", r"canopen_positions.json is unreadable or corrupt"),
    (b'{"version": 1, "joints": {"middle_j3_elbow": {"node_id": 23}}}',
     r"canopen_positions.json is corrupt \(not the layout"),
    (b'{"version": 1, "joints": {}}', r"no last known position in"),
])
def test_a_missing_or_corrupt_positions_file_is_refused(
        config: CanopenConfig, drives: SimulatedDriveBus, tmp_path: Path,
        content: bytes | None, pattern: str) -> None:
    store = PositionStore(tmp_path)
    if content is not None:
        store.path.write_bytes(content)
    with pytest.raises(CanopenStartupError, match=pattern) as info:
        _bridge(config, drives, store).connect()
    for d in config.drives:  # every joint is named
        assert f"node {d.node_id} ({d.joint})" in str(info.value)
    assert _all_off(drives)
    if content is None:  # a first installation: accepted once, explicitly
        store.acknowledge("installer", "first start-up, arm checked against the fixture")
        with _bridge(config, drives, store) as bridge:
            report = bridge.commissioning_report()
            assert report is not None
            assert {c.accepted_by for c in report.position_check} == {"installer"}
        assert store.load() == _counts(drives)


def test_saving_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    store = PositionStore(tmp_path)
    first = {J2: pos.StoredPosition(22, 100)}
    store.save(first, "first")

    def crash(fd: int) -> None:
        raise OSError("disk gone")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="disk gone"):
        store.save({J2: pos.StoredPosition(22, 200)}, "second")
    assert store.load() == first  # the old file, whole
    assert [p.name for p in tmp_path.iterdir()] == [pos.POSITIONS_FILE]  # no temp file left


def test_the_home_offset_is_written_and_read_back(tmp_path: Path) -> None:
    config = load_config(write_test_config(
        tmp_path, {"serial = 1022\n": "serial = 1022\nhome_offset_counts = 5000\n"}))
    assert config.drive(J2).home_offset == 5000
    channel = fresh_channel("offset")
    sims = SimulatedDriveBus(config, channel)
    encoder = round(sims.drive(J2).snapshot().position)  # the reading with offset 0
    with CanopenBridge(config, "virtual", channel, simulated_drives=sims) as bridge:
        report = bridge.commissioning_report()
        assert report is not None
        j2 = next(d for d in report.drives if d.joint == J2)
        offset = next(c for c in j2.objects if c.index == 0x607C)
        assert (offset.written, offset.value, offset.read_back) == (True, 5000, 5000)
        node = next(n for n in bridge._nodes if n.id == 22)
        assert int(node.sdo[0x607C].raw) == 5000
        # 0x6064 is the encoder reading plus the offset, and that is the joint position.
        assert bridge.read_state().positions[J2] == pytest.approx(
            config.drive(J2).to_si(encoder + 5000), abs=1e-9)
        other = next(d for d in report.drives if d.joint == J3)
        assert next(c for c in other.objects if c.index == 0x607C).read_back == 0
