"""The service process killed (SIGKILL) during a motion: the control process notices (its pipes
close), brings the motion to a controlled stop along the path, records the stop and the
motion's end in the audit log itself, and exits. The shipped command, in a subprocess."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from live_server import free_port

from app.audit import AuditLog
from robot_description.presets import PAPER_TARGET_DEG

TOKEN = "test-token-killed-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
ROOT = Path(__file__).resolve().parents[2]


def _exited(pid: int) -> bool:
    """True once ``pid`` is gone or a zombie (an orphan's reaper may be slow in a container)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):  # gone (also while being read)
        return True
    return "State:\tZ" in status


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (children, grandchildren, ...)."""
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(x) for x in (task / "children").read_text().split()]
            except OSError:
                continue
            todo += [k for k in kids if k not in out]
            out.update(kids)
    return out


def test_service_killed_during_a_motion_ends_in_a_controlled_stop(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "MANDIBLE_LEASE_TIMEOUT_S": "60"}
    log = (tmp_path / "service.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "--no-console", "--port", str(port),
         "--data-dir", str(tmp_path / "data")],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    control_pid = None
    try:
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, (tmp_path / "service.log").read_text()
            try:
                if c.get("/api/state").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the service did not start"
            time.sleep(0.1)
        control_pid = c.get("/api/control").json()["pid"]
        assert control_pid and control_pid != proc.pid
        goal = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
        plan = c.post("/api/plans", json={"arm": "middle", "goal": goal}, headers=AUTH).json()
        assert plan["trajectory"]["duration_s"] > 5.0
        c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
        r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
        assert r.status_code == 202, r.text
        time.sleep(1.0)
        assert c.get("/api/state").json()["moving"]
        c.close()
        helpers = _descendants(proc.pid)  # fork server, control, front door, planners
        assert control_pid in helpers and len(helpers) >= 4, helpers
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(10)
        while not _exited(control_pid):
            assert time.monotonic() < t_kill + 20, "the control process did not end"
            time.sleep(0.05)
        ended_after = time.monotonic() - t_kill
        # Nothing of the service outlives it: not the front door, not the planning workers
        # (they used to wait on their queue for ever), not the fork server.
        while [p for p in helpers if not _exited(p)]:
            assert time.monotonic() < t_kill + 20, [
                (p, Path(f"/proc/{p}/cmdline").read_bytes()[:80]) for p in helpers
                if not _exited(p)]
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
        if control_pid is not None and not _exited(control_pid):
            os.kill(control_pid, signal.SIGKILL)
    with AuditLog(tmp_path / "data" / "audit.sqlite3") as audit:
        records = audit.page(limit=20)
    stop = next(r for r in records if r.kind == "stop")
    end = next(r for r in records if r.kind == "execute_end")
    assert stop.client == "control" and stop.detail["cause"] == "service_lost", stop
    assert stop.plan_id == plan["id"] and end.plan_id == plan["id"]
    assert end.detail["outcome"] == "stopped", end
    assert "service lost" in end.detail["reason"]
    # Stopped part-way along the path (well before its 20 s end), not run to the goal.
    j2 = math.degrees(end.detail["positions"]["middle_j2_shoulder"])
    assert abs(j2 - PAPER_TARGET_DEG[0]) > 1.0, j2
    assert ended_after < 10.0
