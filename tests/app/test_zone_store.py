"""Tests for app/service/zone_store.py: zones in the data directory, checked against the audit."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.audit import AuditLog
from app.service.zone_store import (
    FORMAT,
    VERSION,
    ZONES_FILE,
    ZoneMismatch,
    ZoneStore,
    ZoneStoreCorrupt,
    ZoneStoreError,
    ZoneStoreWriteError,
    cross_check,
    zones_from_audit,
)
from robot_description.zones import MAX_ZONES, BoxZone, CylinderZone, SphereZone, Zone

_REPO = Path(__file__).resolve().parents[2]

BOX = BoxZone(label="table", center_m=(0.1, -0.2, 0.3), size_m=(0.4, 0.5, 0.6), yaw_deg=-30.5)
CYL = CylinderZone(label="retractor (left)", center_m=(-0.5, 0.25, 0.0), radius_m=0.05,
                   height_m=1.2)
SPH = SphereZone(center_m=(2.9, -3.0, 1.0 / 3.0), radius_m=1.5)


def zone(spec: BoxZone | CylinderZone | SphereZone, zid: str | None = None) -> Zone:
    return Zone(id=zid or uuid.uuid4().hex,
                created_at=datetime.now(UTC).isoformat(timespec="milliseconds"), zone=spec)


@pytest.fixture
def store(tmp_path: Path) -> ZoneStore:
    return ZoneStore.in_data_dir(tmp_path / "data")


@pytest.fixture
def log(tmp_path: Path) -> Iterator[AuditLog]:
    with AuditLog(tmp_path / "data" / "audit.sqlite3") as audit:
        yield audit


# -- the store ----------------------------------------------------------------------------
def test_round_trip_all_three_shapes(store: ZoneStore) -> None:
    assert store.path.name == ZONES_FILE
    assert store.load() == ()  # a fresh data directory
    zones = (zone(BOX), zone(CYL), zone(SPH))
    store.save(zones)
    assert store.load() == zones  # equal models, in order
    again = ZoneStore(store.path).load()  # a new process's view
    assert again == zones
    assert [z.zone.shape for z in again] == ["box", "cylinder", "sphere"]
    data = json.loads(store.path.read_text())
    assert (data["format"], data["version"]) == (FORMAT, VERSION)
    assert data["zones"][0]["zone"]["yaw_deg"] == -30.5
    store.save(zones[1:])
    assert store.load() == zones[1:]
    store.save(())
    assert store.load() == ()


def test_save_refuses_duplicates_and_too_many(store: ZoneStore) -> None:
    z = zone(BOX)
    with pytest.raises(ValueError, match="occurs twice"):
        store.save([z, z])
    with pytest.raises(ValueError, match=f"at most {MAX_ZONES}"):
        store.save([zone(SPH) for _ in range(MAX_ZONES + 1)])
    assert not store.path.exists()  # nothing written


def test_atomic_write_leaves_no_temporary_files(store: ZoneStore,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    for n in range(5):
        store.save([zone(SPH) for _ in range(n)])
    assert sorted(p.name for p in store.path.parent.iterdir()) == [ZONES_FILE]
    assert synced == ["file", "dir"] * 5  # the data, then the rename


def test_a_failed_write_keeps_the_old_file(store: ZoneStore,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    old = (zone(BOX),)
    store.save(old)

    def broken(*_: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(ZoneStoreWriteError, match="No space left"):
        store.save((zone(CYL), zone(SPH)))
    monkeypatch.undo()
    assert store.load() == old
    assert sorted(p.name for p in store.path.parent.iterdir()) == [ZONES_FILE]


_WRITER = """
import sys, uuid
from app.service.zone_store import ZoneStore
from robot_description.zones import SphereZone, Zone
store = ZoneStore(sys.argv[1])
sets = [[Zone(id=f"{k:032x}", created_at="t", zone=SphereZone(center_m=(0, 0, 0),
         radius_m=0.01 * (k + 1))) for k in range(n)] for n in (3, 40)]
print("ready", flush=True)
i = 0
while True:
    store.save(sets[i % 2])
    i += 1
"""


def test_killed_while_writing_leaves_the_old_or_the_new_set(store: ZoneStore) -> None:
    store.save(())
    for delay in (0.05, 0.13, 0.21):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(store.path)], cwd=_REPO,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert len(store.load()) in (0, 3, 40)  # never a torn or truncated file


CORRUPT: dict[str, tuple[bytes | None, str]] = {
    "empty": (b"", "not valid JSON"),
    "truncated": (b'{"format": "keep-out-zones", "version": 1, "zones": [{"id":', "not valid JSON"),
    "binary": (b"\xff\xfe\x00garbage", "not valid JSON"),
    "a list": (b"[]", "expected a JSON object, got list"),
    "other version": (json.dumps({"format": FORMAT, "version": 2, "zones": []}).encode(),
                      "version 2 is not"),
    "other format": (json.dumps({"version": 1, "zones": []}).encode(), "format None"),
    "no zones": (json.dumps({"format": FORMAT, "version": 1}).encode(), "'zones' is missing"),
    "extra key": (json.dumps({"format": FORMAT, "version": 1, "zones": [], "x": 1}).encode(),
                  "unexpected keys ['x']"),
    "invalid zone": (None, "zone 1 is invalid"),
    "duplicate id": (None, "occurs twice"),
    "too many": (None, f"at most {MAX_ZONES}"),
}


def _file_body(case: str) -> bytes:
    body, _ = CORRUPT[case]
    if body is not None:
        return body
    good = [zone(BOX).model_dump(mode="json"), zone(SPH).model_dump(mode="json")]
    if case == "invalid zone":
        good[1]["zone"]["radius_m"] = -1.0
    elif case == "duplicate id":
        good[1]["id"] = good[0]["id"]
    else:
        good = [zone(SPH).model_dump(mode="json") for _ in range(MAX_ZONES + 1)]
    return json.dumps({"format": FORMAT, "version": VERSION, "zones": good}).encode()


@pytest.mark.parametrize("case", list(CORRUPT))
def test_a_corrupt_file_raises(store: ZoneStore, case: str) -> None:
    store.path.parent.mkdir(parents=True)
    store.path.write_bytes(_file_body(case))
    with pytest.raises(ZoneStoreCorrupt) as info:
        store.load()
    err = info.value
    assert err.path == store.path and CORRUPT[case][1] in err.problem
    assert str(store.path) in str(err) and isinstance(err, ZoneStoreError)


def test_an_unreadable_file_raises(store: ZoneStore) -> None:
    store.path.mkdir(parents=True)  # reading it fails (as a permission error would)
    with pytest.raises(ZoneStoreCorrupt, match="cannot be read"):
        store.load()


# -- the audit trail ----------------------------------------------------------------------
class Service:
    """Zone changes in the service's order: audit record, store, memory."""

    def __init__(self, log: AuditLog, store: ZoneStore) -> None:
        self.log, self.store, self.zones = log, store, dict[str, Zone]()

    def add(self, spec: BoxZone | CylinderZone | SphereZone, *, audit: bool = True,
            save: bool = True) -> Zone:
        z = zone(spec)
        if audit:
            self.log.append("zone", client="op", detail={
                "action": "add", "id": z.id, "zone": spec.model_dump(mode="json")})
        self.zones[z.id] = z
        if save:
            self.store.save(tuple(self.zones.values()))
        return z

    def delete(self, zid: str, *, audit: bool = True, save: bool = True) -> None:
        z = self.zones.pop(zid)
        if audit:
            self.log.append("zone", client="op", detail={
                "action": "delete", "id": z.id, "zone": z.zone.model_dump(mode="json")})
        if save:
            self.store.save(tuple(self.zones.values()))


def test_cross_check_agrees(log: AuditLog, store: ZoneStore) -> None:
    svc = Service(log, store)
    assert cross_check(store.load(), log) is None  # both empty
    a, b, c = svc.add(BOX), svc.add(CYL), svc.add(SPH)
    svc.delete(b.id)
    assert cross_check(store.load(), log) is None
    replayed = zones_from_audit(log)
    assert [z.id for z in replayed] == [a.id, c.id]
    assert [z.zone for z in replayed] == [BOX, SPH]
    times = [r.timestamp for r in reversed(log.page(kind="zone"))]
    assert [z.created_at for z in replayed] == [times[0], times[2]]


def test_cross_check_reports_every_difference(log: AuditLog, store: ZoneStore) -> None:
    svc = Service(log, store)
    kept = svc.add(BOX)
    lost = svc.add(CYL, save=False)  # the audit record is written, the file write fails
    del svc.zones[lost.id]
    unlogged = svc.add(SPH, audit=False)
    stored = list(store.load())
    assert [z.id for z in stored] == [kept.id, unlogged.id]
    moved = stored[0].model_copy(update={"zone": BOX.model_copy(update={"yaw_deg": 10.0})})
    log.append("zone", client="op", detail={"action": "add", "id": "bad", "zone": {"x": 1}})
    odd = log.append("zone", client="op", detail={"action": "resize"})
    mismatch = cross_check([moved, stored[1]], log)
    assert mismatch == ZoneMismatch(missing_from_store=(lost.id,), not_in_audit=(unlogged.id,),
                                    different=(kept.id,), unreadable=("bad", f"record {odd.id}"))
    assert mismatch.reason.startswith("the stored keep-out zones disagree with the audit log")
    for zid in (lost.id, unlogged.id, kept.id, "bad"):
        assert zid in mismatch.reason
    assert mismatch.reason.endswith("check the zones before planning")


def test_a_lost_file_is_a_mismatch(log: AuditLog, store: ZoneStore) -> None:
    svc = Service(log, store)
    z = svc.add(SPH)
    store.path.unlink()  # e.g. a data directory restored without it
    mismatch = cross_check(store.load(), log)
    assert mismatch is not None and mismatch.missing_from_store == (z.id,)


COORD = st.floats(-3.0, 3.0, allow_nan=False)
SIZE = st.floats(0.0, 3.0, exclude_min=True)
RADIUS = st.floats(0.0, 1.5, exclude_min=True)
LABEL = st.text(alphabet="abcXYZ019 _.,:()/+-", max_size=64)
CENTRE = st.tuples(COORD, COORD, COORD)
SPECS = st.one_of(
    st.builds(BoxZone, label=LABEL, center_m=CENTRE, size_m=st.tuples(SIZE, SIZE, SIZE),
              yaw_deg=st.floats(-360.0, 360.0)),
    st.builds(CylinderZone, label=LABEL, center_m=CENTRE, radius_m=RADIUS, height_m=SIZE),
    st.builds(SphereZone, label=LABEL, center_m=CENTRE, radius_m=RADIUS),
)
OPS = st.lists(st.one_of(st.tuples(st.just("add"), SPECS),
                         st.tuples(st.just("delete"), st.integers(0, 63))), max_size=12)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=OPS, lose=st.sampled_from(["nothing", "last audit record", "last file write"]))
def test_random_changes_store_and_audit_replay_agree(ops: list[tuple[str, Any]],
                                                      lose: str) -> None:
    with tempfile.TemporaryDirectory() as tmp, AuditLog(Path(tmp) / "audit.sqlite3") as log:
        store = ZoneStore.in_data_dir(tmp)
        svc = Service(log, store)
        changed = False
        for i, (action, arg) in enumerate(ops):
            last = i == len(ops) - 1
            kwargs = {"audit": not (last and lose == "last audit record"),
                      "save": not (last and lose == "last file write")}
            if action == "add":
                svc.add(arg, **kwargs)
                changed = last
            elif svc.zones:
                svc.delete(list(svc.zones)[arg % len(svc.zones)], **kwargs)
                changed = last
        restored = ZoneStore.in_data_dir(tmp).load()  # the next start
        mismatch = cross_check(restored, log)
        if lose == "nothing" or not changed:
            assert restored == tuple(svc.zones.values())
            assert mismatch is None
            assert [(z.id, z.zone) for z in zones_from_audit(log)] == [
                (z.id, z.zone) for z in restored]
        else:  # a change that reached only one of the two is always caught
            assert mismatch is not None
