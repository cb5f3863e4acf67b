"""The front door (app.gateway): stop and e-stop served without the service, every other
request handed to it intact, and a front door that dies restarted.

The shipped command (``python -m app --no-console``) in a subprocess, driven over HTTP and raw
sockets; the front door's protocol and app also in-process, on a channel with no service.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from multiprocessing import Pipe
from pathlib import Path

import httpx
import pytest
import uvicorn
from live_server import free_port

from app.api.deps import token_identity
from app.audit import AuditLog
from app.core.config import Settings
from app.gateway import handoff
from app.gateway.desk import FrontDoorDesk
from app.gateway.front_app import create_front_door_app
from app.gateway.protocol import front_door_protocol, served_here
from app.gateway.stop_journal import journal_path, read_entries
from robot_description.presets import PAPER_TARGET_DEG

TOKEN = "test-token-front-door-0123456789"
BOB = "test-token-of-bob-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
ROOT = Path(__file__).resolve().parents[2]


class Service:
    """``python -m app --no-console`` on a free port, with its data directory."""

    def __init__(self, tmp: Path, **env_extra: str) -> None:
        self.port = free_port()
        self.data = tmp / "data"
        self.log_path = tmp / "service.log"
        self._log = self.log_path.open("w")
        env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "MANDIBLE_LEASE_TIMEOUT_S": "60",
               **env_extra}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", "--no-console", "--port", str(self.port),
             "--data-dir", str(self.data)], cwd=ROOT, env=env, stdout=self._log,
            stderr=subprocess.STDOUT)
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while True:
            assert self.proc.poll() is None, self.log_path.read_text()
            try:
                if httpx.get(self.url + "/api/state", timeout=5).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the service did not start"
            time.sleep(0.1)

    def client(self, timeout: float = 30.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=timeout, trust_env=False)

    def records(self, kind: str) -> list[dict]:
        with AuditLog(self.data / "audit.sqlite3") as audit:
            return [{"client": r.client, **r.detail}
                    for r in audit.page(limit=500) if r.kind == kind]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._log.close()


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    s = Service(tmp_path)
    try:
        yield s
    finally:
        s.close()


def _plan_and_approve(c: httpx.Client) -> dict:
    goal = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
    plan = c.post("/api/plans", json={"arm": "middle", "goal": goal}, headers=AUTH).json()
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    return plan


def test_estop_is_answered_and_logged_while_the_service_is_frozen(service: Service) -> None:
    """SIGSTOP the service mid-motion: the e-stop is still acknowledged (by the front door),
    the arm halts, and the record is in the audit log before the answer. Before the front
    door the request waited for the service (for ever, here)."""
    with service.client() as c:
        plan = _plan_and_approve(c)
        assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
        time.sleep(0.5)
        assert c.get("/api/state").json()["moving"]
    service.proc.send_signal(signal.SIGSTOP)
    try:
        with service.client(timeout=5.0) as c:
            t0 = time.monotonic()
            r = c.post("/api/estop", headers=AUTH)
            took = time.monotonic() - t0
        assert r.status_code == 200, r.text
        assert r.json() == {"state": "ESTOP", "detail": "all arms halted, latched"}
        assert r.headers["connection"] == "close"
        stages = dict((m.split(";dur=")[0].strip(), float(m.split(";dur=")[1]))
                      for m in r.headers["server-timing"].split(","))
        assert set(stages) == {"app", "wait", "ctl", "rec"}  # the server's share, by stage
        assert 0.0 < stages["ctl"] + stages["rec"] <= stages["app"] < 5000.0
        # Durable before the answer: in the front door's stop journal ...
        journaled = [e for e in read_entries(journal_path(service.data)) if e.kind == "estop"]
        assert [(e.client, e.detail["via"]) for e in journaled] == [("pytest", "front_door")]
        # ... and copied into the audit log by the front door, the service still frozen.
        deadline = time.monotonic() + 5.0
        while not (estops := service.records("estop")):
            assert time.monotonic() < deadline, "the e-stop never reached the audit log"
            time.sleep(0.02)
        assert [e["client"] for e in estops] == ["pytest"]
        assert estops[0]["via"] == "front_door" and estops[0]["during_execution"] is True
        assert estops[0]["journal"]["rid"] == journaled[0].rid
        assert took < 5.0
    finally:
        service.proc.send_signal(signal.SIGCONT)
    with service.client() as c:
        deadline = time.monotonic() + 10
        while True:
            st = c.get("/api/state").json()
            if not st["moving"]:
                break
            assert time.monotonic() < deadline, "the arm did not halt"
            time.sleep(0.05)
        assert st["state"] == "ESTOP" and st["estop_latched"]
        # The service settled its own state: plans are refused until the reset.
        goal = {"kind": "joints", "j2_deg": 0.0, "j3_deg": 0.0}
        r = c.post("/api/plans", json={"arm": "middle", "goal": goal}, headers=AUTH)
        assert r.status_code == 409, r.text


def test_renewals_hold_the_lease_while_the_service_is_frozen(tmp_path: Path) -> None:
    """The lease is renewed by the front door: a service frozen for longer than the lease
    timeout (but not its heartbeat timeout, raised here) does not let the lease lapse. Before,
    every renewal waited for the service and the motion stopped with "lease expired"."""
    service = Service(tmp_path, MANDIBLE_LEASE_TIMEOUT_S="0.6",
                      MANDIBLE_SERVICE_HEARTBEAT_TIMEOUT_S="10")
    answers: list[int] = []
    stop = threading.Event()
    try:
        with service.client() as c:
            plan = _plan_and_approve(c)
            r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
            assert r.status_code == 202, r.text
            lease_id = r.json()["lease_id"]

            def renew() -> None:
                with service.client(timeout=5.0) as rc:
                    while not stop.wait(0.15):
                        answers.append(rc.post(f"/api/lease/{lease_id}/renew",
                                               headers=AUTH).status_code)

            renewer = threading.Thread(target=renew, daemon=True)
            renewer.start()
            time.sleep(0.5)
            other = {"Authorization": "Bearer not-the-token", "X-Client": "intruder"}
            assert c.post(f"/api/lease/{lease_id}/renew", headers=other).status_code == 403
            service.proc.send_signal(signal.SIGSTOP)
            time.sleep(1.5)
            service.proc.send_signal(signal.SIGCONT)
            time.sleep(0.3)
            st = c.get("/api/state").json()
            assert st["state"] == "EXECUTING" and st["moving"], st
            stop.set()
            renewer.join(5)
            assert answers and set(answers) == {200}, answers
            assert c.post("/api/stop", headers=AUTH).status_code == 200
        assert not [r for r in service.records("stop") if r.get("cause") == "lease_expired"]
    finally:
        stop.set()
        service.close()


def test_a_stop_through_the_front_door_withdraws_the_approval(service: Service) -> None:
    with service.client() as c:
        plan = _plan_and_approve(c)
        r = c.post("/api/stop", headers=AUTH)
        assert r.status_code == 200, r.text
        assert r.json() == {"state": "PLANNED", "detail": "nothing moving"}
        r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
        assert r.status_code == 409, r.text
        deadline = time.monotonic() + 5
        while c.get("/api/state").json()["approved_plan"] is not None:
            assert time.monotonic() < deadline, "the service kept the approval"
            time.sleep(0.05)
        assert not c.get("/api/state").json()["moving"]
    stops = service.records("stop")
    assert len(stops) == 1 and stops[0]["via"] == "front_door"


def test_other_requests_reach_the_service_intact(service: Service) -> None:
    """A request whose first line arrives in pieces, a body, a WebSocket: all served by the
    service after the hand-off, with nothing lost or read twice."""
    with socket.create_connection(("127.0.0.1", service.port), timeout=10) as s:
        for piece in (b"GE", b"T /api/sta", b"te HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n" % service.port,
                      b"\r\n"):
            s.sendall(piece)
            time.sleep(0.05)
        reply = b""
        while b"\r\n\r\n" not in reply:
            reply += s.recv(65536)
        assert reply.startswith(b"HTTP/1.1 200"), reply[:200]
        assert b"connection: close" in reply.lower()
    with service.client() as c:
        spec = {"kind": "box", "center_mm": [0, 0, 0], "size_mm": [10, 10, 10]}
        r = c.post("/api/zones", json=spec, headers=AUTH)
        assert r.status_code in (200, 201, 422), r.text  # reached the service's validation
        assert c.post("/api/estop/reset", headers=AUTH).status_code == 409  # nothing latched
    from websockets.sync.client import connect
    with connect(f"ws://127.0.0.1:{service.port}/api/telemetry") as ws:
        assert '"hello"' in ws.recv(timeout=10)


@pytest.mark.parametrize("how", ["died", "hung"])
def test_a_front_door_that_died_or_hung_is_restarted(service: Service, how: str) -> None:
    with service.client() as c:
        status = c.get("/api/control").json()
        pid = status["front_door_pid"]
        assert pid and pid != service.proc.pid and status["front_door_restarts"] == 0
        os.kill(pid, signal.SIGKILL if how == "died" else signal.SIGSTOP)
        deadline = time.monotonic() + 30
        while True:  # connections wait in the listen backlog meanwhile
            try:
                status = c.get("/api/control").json()
                if status["front_door_pid"] not in (None, pid):
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "no new front door"
            time.sleep(0.1)
        assert status["front_door_restarts"] == 1
        r = c.post("/api/estop", headers=AUTH)
        assert r.status_code == 200 and r.json()["state"] == "ESTOP", r.text
    restarts = [e for e in service.records("error") if e.get("what") == "front_door_restart"]
    assert [e["why"] for e in restarts] == [how]


def test_idle_connections_at_the_cap_cannot_keep_an_estop_out(tmp_path: Path) -> None:
    """More idle sockets than the connection cap: the front door drops the longest-waiting
    ones, and an e-stop on a new connection is answered (it used to be closed unread)."""
    service = Service(tmp_path, MANDIBLE_MAX_CONNECTIONS="16")
    idle: list[socket.socket] = []
    try:
        for _ in range(40):
            idle.append(socket.create_connection(("127.0.0.1", service.port), timeout=10))
        time.sleep(0.3)
        with service.client(timeout=5.0) as c:
            r = c.post("/api/estop", headers=AUTH)
        assert r.status_code == 200 and r.json()["state"] == "ESTOP", r.text
        closed = 0
        for s in idle:
            s.settimeout(0.01)
            try:
                closed += s.recv(1) == b""
            except TimeoutError:
                pass
        assert closed >= 40 - 16, closed  # the oldest were dropped, silently
    finally:
        for s in idle:
            s.close()
        service.close()


def test_requests_served_here_are_stops_and_known_renewals_only() -> None:
    assert served_here(b"POST /api/estop HTTP/1.1")
    assert served_here(b"POST /api/stop?why=x HTTP/1.1")
    assert served_here(b"POST /api/lease/ab12/renew HTTP/1.1", lambda i: i == "ab12")
    assert not served_here(b"POST /api/lease/ab12/renew HTTP/1.1")
    assert not served_here(b"POST /api/lease/cd34/renew HTTP/1.1", lambda i: i == "ab12")
    assert not served_here(b"POST /api/lease/AB12/renew HTTP/1.1", lambda i: True)
    for line in (b"GET /api/estop HTTP/1.1", b"POST /api/estop/reset HTTP/1.1",
                 b"POST /api/estopx HTTP/1.1", b"POST /api/stop", b"post /api/stop HTTP/1.1",
                 b"POST  /api/stop HTTP/1.1", b""):
        assert not served_here(line), line


# -- the front door alone: its service gone ---------------------------------------------------

def _fake_control(conn) -> None:  # type: ignore[no-untyped-def]
    """Answers the front door's tagged requests as the control process would."""
    while True:
        try:
            tag, op, *args = conn.recv()
        except (EOFError, OSError):
            return
        reply = (("ok", (False, 0)) if op in ("stop", "estop") else
                 ("ok", time.monotonic() + 0.6) if op == "renew" and args == [7] else
                 ("err", "LeaseUnknown", "no lease") if op == "renew" else
                 ("err", "KeyError", op))
        conn.send((tag, reply))


def test_without_a_service_the_front_door_still_stops_and_answers_503(tmp_path: Path) -> None:
    ours, theirs = handoff.channel_pair()
    ours.close()  # no service: every hand-off is refused
    near, far = Pipe()
    threading.Thread(target=_fake_control, args=(far,), daemon=True).start()
    port = free_port()
    settings = Settings(port=port, data_dir=tmp_path)
    audit = AuditLog(tmp_path / "audit.sqlite3")
    desk = FrontDoorDesk(near, audit, lambda n: handoff.send_notice(theirs, n),
                         journal_path(tmp_path))
    desk.note_lease({"kind": "lease_open", "lease_id": "ab12", "execution_id": 7,
                     "plan_id": "p1", "arm": "middle", "client": "pytest",
                     "owner": token_identity(TOKEN), "timeout": 0.6})
    app = create_front_door_app(settings, TOKEN, {BOB: "bob"}, desk)
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                            http=front_door_protocol(settings.limits(), theirs,
                                                     desk.knows_lease), ws="none")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive()
            time.sleep(0.02)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as c:
            r = c.get("/api/state")
            assert r.status_code == 503 and r.json()["error"] == "service_busy", r.text
            assert r.headers["retry-after"] == "1"
            r = c.post("/api/estop", headers=AUTH)
            assert r.status_code == 200 and r.json()["state"] == "ESTOP", r.text
            assert c.post("/api/stop").status_code == 401  # the token, as at the service
            r = c.post("/api/stop", headers={**AUTH, "Host": "evil.example"})
            assert r.status_code == 403
            # The running lease is renewed here, by its owner only.
            r = c.post("/api/lease/ab12/renew", headers=AUTH)
            assert r.status_code == 200, r.text
            assert r.json()["renewals"] == 1 and 0.3 < r.json()["expires_in_s"] <= 0.6
            r = c.post("/api/lease/ab12/renew", headers={"Authorization": f"Bearer {BOB}"})
            assert r.status_code == 403 and r.json()["error"] == "lease_not_yours", r.text
            # Another lease id is not the front door's: handed off (no service: 503).
            assert c.post("/api/lease/cd34/renew", headers=AUTH).status_code == 503
            desk.note_lease({"kind": "lease_close", "lease_id": "ab12"})
            assert c.post("/api/lease/ab12/renew", headers=AUTH).status_code == 503
        desk.close()  # the copier is done with what it was given
        records = list(audit.page(limit=10))
        assert [r.kind for r in records] == ["refused", "estop"]  # newest first
        assert records[0].client == "bob" and records[0].detail["error"] == "lease_not_yours"
    finally:
        server.should_exit = True
        thread.join(10)
        near.close()
        theirs.close()


def test_an_estop_never_waits_for_the_audit_log_and_a_later_read_finds_it(
        service: Service) -> None:
    """Another connection holds the audit log's write lock (as the service does through the
    fsync of each of its records): the e-stop is still answered, its record durable in the
    front door's stop journal, and a log read sent after the answer is served only once the
    record is in the log, so it finds it. Before the journal the e-stop's answer waited for
    the lock; without the hold-back the read came back without the e-stop."""
    blocker = sqlite3.connect(service.data / "audit.sqlite3", isolation_level=None,
                              timeout=5.0)
    blocker.execute("BEGIN IMMEDIATE")  # the write lock, until we let go
    held = True
    try:
        with service.client(timeout=10.0) as c:
            r = c.post("/api/estop", headers=AUTH)  # answered with the lock still held
            assert r.status_code == 200, r.text
            assert [e.kind for e in read_entries(journal_path(service.data))] == ["estop"]
            page: dict = {}

            def read_log() -> None:
                with service.client(timeout=10.0) as c2:
                    page["body"] = c2.get("/api/log", params={"limit": 5},
                                          headers=AUTH).json()

            reader = threading.Thread(target=read_log)
            reader.start()
            time.sleep(0.3)  # the read has (most likely) reached the service by now
            blocker.execute("ROLLBACK")
            held = False
            reader.join(15)
        kinds = [rec["kind"] for rec in page["body"]["records"]]
        assert "estop" in kinds, kinds
    finally:
        if held:
            blocker.execute("ROLLBACK")
        blocker.close()


def test_every_process_on_the_stop_path_froze_its_startup_heap(service: Service) -> None:
    """The service, the control process and the front door each freeze their start-up heap
    (app.core.gc_pauses), and GET /api/control shows each one's collector figures. Before, a
    full collector pass walked the whole heap: bench_safety measured 51-223 ms passes in the
    service and 73-126 ms in a child, during which that process's every thread stood still
    (the e-stop answer in the front door, telemetry in the service)."""
    with service.client() as c:
        deadline = time.monotonic() + 30
        while True:  # the front door's figures come with its first answer to a ping
            gc = c.get("/api/control").json().get("gc")
            if (gc and gc.get("front_door") is not None) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    assert gc is not None, "GET /api/control has no collector figures"
    for proc in ("service", "control", "front_door"):
        figures = gc[proc]
        assert figures is not None, f"no collector figures of the {proc} process"
        # A real start-up heap (the web stack, the robot model) is frozen: no pass walks it.
        assert figures["frozen_objects"] > 20_000, (proc, figures)
        assert len(figures["passes"]) == 3 and len(figures["longest_pause_ms"]) == 3
