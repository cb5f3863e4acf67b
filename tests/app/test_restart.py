"""An honest restart: after an unclean end the service starts in RECOVERY with the last known
motion and refuses plans until an operator acknowledges; keep-out zones survive restarts.
The shipped command (``python -m app --no-console``) in a subprocess, killed with SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
from live_server import free_port
from test_service_killed import ROOT, _exited

TOKEN = "test-token-restart-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
SMALL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}
LONG = {"kind": "joints", "j2_deg": -32.13, "j3_deg": 130.18}
ZONE = {"shape": "sphere", "label": "far", "center_m": [-2.0, -2.0, 0.3], "radius_m": 0.05}


class Service:
    """``python -m app --no-console`` on a data directory."""

    def __init__(self, data_dir: Path, log: Path) -> None:
        self.port = free_port()
        env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "MANDIBLE_LEASE_TIMEOUT_S": "60"}
        self._log = log.open("a")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", "--no-console", "--port", str(self.port),
             "--data-dir", str(data_dir)], cwd=ROOT, env=env, stdout=self._log,
            stderr=subprocess.STDOUT)
        self.c = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=30)
        deadline = time.monotonic() + 60
        while True:
            assert self.proc.poll() is None, log.read_text()
            try:
                if self.c.get("/api/state").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the service did not start"
            time.sleep(0.1)
        self.control_pid: int = self.c.get("/api/control").json()["pid"]

    def state(self) -> dict[str, Any]:
        return self.c.get("/api/state").json()

    def kill(self, control_too: bool) -> None:
        """SIGKILL the service (and, right after, the control process, before it can bring
        the motion to rest and record it: a power cut): an unclean end."""
        self.proc.send_signal(signal.SIGKILL)
        if control_too:
            os.kill(self.control_pid, signal.SIGKILL)
        self.proc.wait(10)
        deadline = time.monotonic() + 20
        while not _exited(self.control_pid):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        self.close()

    def stop(self) -> None:
        """SIGTERM: a clean end."""
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(30)
        self.close()

    def close(self) -> None:
        self.c.close()
        self._log.close()
        if self.proc.poll() is None:
            self.proc.kill()


@contextmanager
def service(data_dir: Path, log: Path) -> Iterator[Service]:
    s = Service(data_dir, log)
    try:
        yield s
    finally:
        s.close()


def _move(s: Service, goal: dict[str, Any]) -> dict[str, Any]:
    plan = s.c.post("/api/plans", json={"arm": "middle", "goal": goal}, headers=AUTH).json()
    assert "id" in plan, plan
    s.c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    r = s.c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    return plan


def test_unclean_end_starts_in_recovery_and_zones_are_restored(tmp_path: Path) -> None:
    data, log = tmp_path / "data", tmp_path / "service.log"
    with service(data, log) as s:
        assert s.state()["state"] == "IDLE" and s.state()["recovery"] is None
        zone = s.c.post("/api/zones", json=ZONE, headers=AUTH).json()
        plan = _move(s, LONG)
        time.sleep(0.5)
        s.kill(control_too=True)  # nothing could record the motion's end

    with service(data, log) as s:
        st = s.state()
        assert st["state"] == "RECOVERY", st
        assert plan["id"] in st["recovery"] and "no recorded end" in st["recovery"], st
        assert st["reason"] == st["recovery"]
        zones = s.c.get("/api/zones").json()["zones"]
        assert [z["id"] for z in zones] == [zone["id"]]
        assert zones[0]["zone"]["center_m"] == ZONE["center_m"]
        r = s.c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
        assert r.status_code == 409 and "RECOVERY" in r.json()["detail"], r.text
        # An e-stop and its reset do not skip the acknowledgement.
        assert s.c.post("/api/estop", headers=AUTH).status_code == 200
        assert s.c.post("/api/estop/reset", headers=AUTH).json()["state"] == "RECOVERY"
        r = s.c.post("/api/recovery/acknowledge", headers=AUTH)
        assert r.status_code == 200 and r.json()["state"] == "IDLE", r.text
        assert s.state()["recovery"] is None
        r = s.c.post("/api/recovery/acknowledge", headers=AUTH)
        assert r.status_code == 409  # nothing left to acknowledge
        r = s.c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
        assert r.status_code == 201, r.text
        kinds = [x["kind"] for x in s.c.get("/api/log").json()["records"]]
        assert "acknowledge" in kinds and "service_start" in kinds
        s.stop()  # clean

    with service(data, log) as s:  # after a clean end: IDLE, zones still there
        st = s.state()
        assert st["state"] == "IDLE" and st["recovery"] is None, st
        assert [z["id"] for z in s.c.get("/api/zones").json()["zones"]] == [zone["id"]]
        r = s.c.delete(f"/api/zones/{zone['id']}", headers=AUTH)
        assert r.status_code == 200
        s.stop()

    with service(data, log) as s:
        assert s.state()["state"] == "IDLE"
        assert s.c.get("/api/zones").json()["zones"] == []
        s.stop()


def test_service_lost_mid_motion_is_reported_at_restart(tmp_path: Path) -> None:
    data, log = tmp_path / "data", tmp_path / "service.log"
    with service(data, log) as s:
        plan = _move(s, LONG)
        time.sleep(0.5)
        s.kill(control_too=False)  # the control process stops the motion and records it
    with service(data, log) as s:
        st = s.state()
        assert st["state"] == "RECOVERY", st
        assert plan["id"] in st["recovery"] and "uncleanly" in st["recovery"], st
        assert s.c.post("/api/recovery/acknowledge", headers=AUTH).status_code == 200
        s.stop()
