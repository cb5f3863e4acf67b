"""Integration tests of the operator-presence lease and the telemetry WebSocket.

The real server (uvicorn on a free port, in a thread of this process, like
test_service_http.py) with the default-like lease timeout of 0.6 s, driven over HTTP with httpx
and over the WebSocket with the ``websockets`` sync client.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from live_server import Server as LiveServer
from service_bridges import BRIDGES, service_settings
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from app.api.access import allow_console
from robot_description.presets import PAPER_TARGET_DEG

TOKEN = "test-token-lease-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
TARGET = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
LEASE_TIMEOUT = 0.6
RENEW_EVERY = 0.2
N_JOINTS = 18


class Server(LiveServer):
    """The live server with this module's token and the default-like lease timeout."""

    def __init__(self, data_dir: Path, bridge: str = "sim") -> None:
        super().__init__(data_dir, TOKEN, LEASE_TIMEOUT, **service_settings(bridge, data_dir))


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("lease"))
    yield s
    s.stop()


@pytest.fixture
def idle(srv: Server) -> Server:
    """The module's server, brought back to a state in which it can plan."""
    c = srv.client
    st = c.get("/api/state").json()
    if st["state"] == "ESTOP":
        assert c.post("/api/estop/reset", headers=AUTH).status_code == 200
    assert c.get("/api/state").json()["state"] in {"IDLE", "DONE", "STOPPED"}
    return srv


@pytest.fixture(params=BRIDGES)
def any_idle(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Server]:
    """A fresh server on either bridge: the simulator, or the CANopen bridge in front of its
    simulated drives (service_bridges.py)."""
    s = Server(tmp_path, bridge=request.param)
    yield s
    s.stop()


def _state(c: httpx.Client) -> dict:
    r = c.get("/api/state")
    assert r.status_code == 200
    return r.json()


def _start(c: httpx.Client, goal: dict, scale: float = 1.0) -> tuple[dict, dict]:
    """Plan, approve and execute; returns (plan, execute answer)."""
    r = c.post("/api/plans", json={"arm": "middle", "goal": goal, "velocity_scale": scale},
               headers=AUTH)
    assert r.status_code == 201, r.text
    plan = r.json()
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    return plan, r.json()


def _goal_from_here(c: httpx.Client) -> dict:
    """The paper target, or back to the start when the middle arm is already there."""
    q = _state(c)["positions"]
    at_target = abs(math.degrees(q["middle_j2_shoulder"]) - PAPER_TARGET_DEG[0]) < 1.0
    return {"kind": "joints", "j2_deg": 0.0, "j3_deg": 0.0} if at_target else TARGET


def _recv(ws: ClientConnection, timeout: float) -> dict:
    return json.loads(ws.recv(timeout=timeout))


# -- lease -----------------------------------------------------------------------------------
def test_a_client_that_keeps_renewing_sees_the_motion_finish_done(idle: Server) -> None:
    c = idle.client
    plan, ex = _start(c, _goal_from_here(c))
    assert ex["lease_timeout_s"] == LEASE_TIMEOUT
    assert ex["lease_renew_interval_s"] == pytest.approx(RENEW_EVERY)
    duration = plan["trajectory"]["duration_s"]
    assert duration > 3 * LEASE_TIMEOUT  # the lease must be renewed several times
    lease = ex["lease_id"]
    progress: list[dict] = []
    with idle.ws() as ws:
        t_end = time.monotonic() + duration + 5
        next_renew = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= next_renew:
                r = c.post(f"/api/lease/{lease}/renew", headers=AUTH)
                if r.status_code == 409:  # the execution has ended
                    break
                assert r.status_code == 200, r.text
                assert r.json()["lease_id"] == lease and r.json()["plan_id"] == plan["id"]
                next_renew = time.monotonic() + RENEW_EVERY
            msg = _recv(ws, 1.0)
            if msg["type"] == "progress":
                progress.append(msg)
            if msg["type"] == "joints" and msg["state"] == "DONE":
                break
    st = _state(c)
    assert st["state"] == "DONE", st
    assert not st["moving"]
    assert progress, "no progress message during the motion"
    assert {p["plan_id"] for p in progress} == {plan["id"]}
    assert all(0 <= p["t"] <= p["duration"] for p in progress)
    assert progress[0]["duration"] == pytest.approx(duration, abs=0.02)
    assert progress[-1]["t"] > progress[0]["t"]
    recs = c.get("/api/log", params={"limit": 20}).json()["records"]
    end = next(x for x in recs if x["kind"] == "execute_end")
    assert end["plan_id"] == plan["id"] and end["detail"]["outcome"] == "done"
    # After the end the lease is gone: renewing it is refused with 409.
    r = c.post(f"/api/lease/{lease}/renew", headers=AUTH)
    assert r.status_code == 409 and r.json()["error"] == "lease_ended"


def test_the_lease_clock_restarts_when_the_execute_answer_is_sent(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # A 2 s lease, and an answer carrying the lease id that leaves 1.2 s after the motion
    # (and its lease) started, as on a loaded service. A client renewing 1 s after receiving
    # it is within its lease. Before the fix the lease had at most 0.8 s left when the client
    # could first know of it: this renewal was refused as expired, and the motion stopped.
    srv = LiveServer(tmp_path, TOKEN, 2.0)
    try:
        c = srv.client
        book = srv.app.state.service._leases
        issue = book.issue

        def slow_issue(*args: object, **kwargs: object) -> object:
            time.sleep(1.2)  # after control.execute: the lease is armed, the answer not sent
            return issue(*args, **kwargs)

        monkeypatch.setattr(book, "issue", slow_issue)
        plan, ex = _start(c, TARGET, scale=0.25)
        monkeypatch.setattr(book, "issue", issue)
        assert plan["trajectory"]["duration_s"] > 3.0
        time.sleep(1.0)
        r = c.post(f"/api/lease/{ex['lease_id']}/renew", headers=AUTH)
        assert r.status_code == 200, r.text
        assert _state(c)["state"] == "EXECUTING"
    finally:
        srv.stop()


def test_a_client_that_stops_renewing_sees_a_controlled_stop(any_idle: Server) -> None:
    idle = any_idle
    c = idle.client
    # At the default 25 % speed the controlled stop decelerates in a fraction of a second.
    plan, ex = _start(c, _goal_from_here(c), scale=0.25)
    lease = ex["lease_id"]
    events: list[dict] = []
    last_renewal = time.monotonic()
    with idle.ws(TOKEN) as ws:
        # Renew over the WebSocket for a while: the motion keeps running.
        t_stop_renewing = time.monotonic() + 3 * LEASE_TIMEOUT
        next_renew = 0.0
        acks = 0
        while time.monotonic() < t_stop_renewing:
            if time.monotonic() >= next_renew:
                ws.send(json.dumps({"renew": lease}))
                last_renewal = time.monotonic()
                next_renew = last_renewal + RENEW_EVERY
            msg = _recv(ws, 1.0)
            if msg["type"] == "lease":
                assert msg["ok"], msg
                acks += 1
            elif msg["type"] == "event":
                events.append(msg)
        assert acks >= 5
        assert _state(c)["state"] == "EXECUTING"
        # Now the client "hangs": no more renewals. It keeps watching the stream.
        stopped_after = expired_after = None
        while time.monotonic() < last_renewal + 5:
            msg = _recv(ws, 1.0)
            if msg["type"] == "event":
                events.append(msg)
                if msg["kind"] == "lease_expired":
                    expired_after = time.monotonic() - last_renewal
                if msg["kind"] == "state_change" and msg["state"] == "STOPPED":
                    stopped_after = time.monotonic() - last_renewal
                    break
        assert stopped_after is not None, events
        # The watchdog (50 Hz) trips just after the 0.6 s timeout; then the arm decelerates.
        assert expired_after is not None and LEASE_TIMEOUT <= expired_after < 0.8, expired_after
        assert stopped_after < 1.2, stopped_after
        print(f"\nlease: expired {expired_after:.3f} s, STOPPED {stopped_after:.3f} s after "
              "the last renewal")
        ws.send(json.dumps({"renew": lease}))
        late = next(m for m in iter(lambda: _recv(ws, 1.0), None) if m["type"] == "lease")
        assert late["ok"] is False and late["error"] == "lease_ended"
    kinds = [e["kind"] for e in events]
    assert "lease_expired" in kinds and "stopping" in kinds
    st = _state(c)
    assert st["state"] == "STOPPED" and st["reason"] == "operator lease expired"
    assert not st["moving"] and all(v == 0.0 for v in st["velocities"].values())
    time.sleep(0.1)
    assert _state(c)["positions"] == st["positions"]  # at rest
    recs = c.get("/api/log", params={"limit": 20}).json()["records"]
    stop = next(x for x in recs if x["kind"] == "stop")
    assert stop["client"] == "system" and stop["plan_id"] == plan["id"]
    assert stop["detail"]["cause"] == "lease_expired"
    assert stop["detail"]["since_last_renewal_s"] >= LEASE_TIMEOUT
    end = next(x for x in recs if x["kind"] == "execute_end")
    assert end["detail"] == {"outcome": "stopped", "reason": "operator lease expired"}
    r = c.post(f"/api/lease/{lease}/renew", headers=AUTH)
    assert r.status_code == 409 and r.json()["error"] == "lease_ended"


def test_renew_refusals(idle: Server) -> None:
    c = idle.client
    r = c.post(f"/api/lease/{'0' * 32}/renew", headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "lease_not_found"
    r = c.post(f"/api/lease/{'0' * 32}/renew")
    assert r.status_code == 401 and r.json()["error"] == "unauthorized"
    r = c.post(f"/api/lease/{'0' * 32}/renew", headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    r = c.post("/api/lease/not-a-lease!/renew", headers=AUTH)
    assert r.status_code == 422
    with idle.ws() as ws:  # no token: a renewal is refused before any lease is looked up
        assert _recv(ws, 5)["type"] == "hello"
        ws.send(json.dumps({"renew": "f" * 32}))
        ws.send(json.dumps({"renew": "f" * 32, "token": TOKEN}))
        ws.send("not json")
        got = []
        while len(got) < 3:
            msg = _recv(ws, 2)
            if msg["type"] in ("lease", "error"):
                got.append(msg)
    assert got[0]["ok"] is False and got[0]["error"] == "unauthorized"
    assert got[1]["ok"] is False and got[1]["error"] == "lease_not_found"
    assert got[2]["type"] == "error"


# -- telemetry -------------------------------------------------------------------------------
def test_telemetry_rate_joints_and_estop_event(idle: Server,
                                               record_property: pytest.RecordProperty) -> None:
    c = idle.client
    with idle.ws() as ws:
        hello = _recv(ws, 5)
        assert hello["type"] == "hello" and len(hello["joint_names"]) == N_JOINTS
        while _recv(ws, 2)["type"] != "joints":  # wait for the stream to flow
            pass
        n, seqs, t0 = 0, [], time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < 1.0:
            msg = _recv(ws, 1.0)
            if msg["type"] != "joints":
                continue
            n += 1
            seqs.append(msg["seq"])
            assert len(msg["positions"]) == N_JOINTS == len(msg["velocities"])
            assert set(msg["positions"]) == set(hello["joint_names"])
        rate = n / elapsed
        record_property("telemetry_rate_hz", round(rate, 1))
        print(f"\ntelemetry: {n} joint-state messages in {elapsed:.3f} s = {rate:.1f} /s, "
              f"{len(set(seqs))} distinct samples")
        assert rate >= 40.0, rate
        assert len(set(seqs)) >= 0.9 * n  # fresh samples, not one repeated
        # A state-change event arrives when the e-stop is pressed.
        before = _state(c)["state"]
        assert c.post("/api/estop", headers=AUTH).status_code == 200
        t_press = time.monotonic()
        seen: dict | None = None
        while time.monotonic() < t_press + 2 and seen is None:
            msg = _recv(ws, 1.0)
            if msg["type"] == "event" and msg["kind"] == "state_change":
                seen = msg
        assert seen is not None, "no state-change event after the e-stop"
        assert seen["state"] == "ESTOP" and seen["previous"] == before
        assert "e-stop" in seen["reason"]
    assert c.post("/api/estop/reset", headers=AUTH).status_code == 200


def test_many_telemetry_clients_do_not_slow_the_control_loop(idle: Server) -> None:
    bridge = idle.app.state.bridge
    with contextlib.ExitStack() as stack:
        clients = [stack.enter_context(idle.ws()) for _ in range(4)]
        t0 = time.monotonic()
        counts = [0] * len(clients)
        while time.monotonic() - t0 < 0.5:
            for i, ws in enumerate(clients):
                _recv(ws, 1.0)
                counts[i] += 1
        stats = bridge.loop_stats()
    assert min(counts) > 10
    # Liveness only (the loop keeps ticking while four clients stream); its period and jitter
    # are measured in bench/ (bench_canopen.py runs the simulated loop as its baseline), not
    # asserted here, since a shared CI machine makes any tight timing bound flaky.
    assert stats.rate_hz >= 50.0, stats


def _telemetry(srv: Server, headers: dict[str, str], host: str | None = None) -> dict:
    """The first message of a telemetry WebSocket opened with these headers (``host``: the
    Host header, on a socket to loopback)."""
    sock = socket.create_connection(("127.0.0.1", srv.port), timeout=10) if host else None
    url = f"ws://{host}/api/telemetry" if host else srv.ws_url
    with connect(url, sock=sock, additional_headers=headers, open_timeout=10) as ws:
        return json.loads(ws.recv(timeout=10))


def _telemetry_refused(srv: Server, headers: dict[str, str], host: str | None = None) -> dict:
    """The JSON answer of a refused telemetry handshake (status 403)."""
    with pytest.raises(InvalidStatus) as info:
        _telemetry(srv, headers, host)
    assert info.value.response.status_code == 403
    return json.loads(info.value.response.body)


def test_telemetry_refuses_foreign_origins_and_accepts_scripts_and_the_console(
        srv: Server) -> None:
    """A page of another origin cannot open the telemetry (which carries lease renewals); a
    script without an Origin header and the console's own pages can."""
    port = srv.port
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{port + 1}",
                   f"https://127.0.0.1:{port}", "http://localhost:9"):
        body = _telemetry_refused(srv, {"Origin": origin, **AUTH})
        assert body["error"] == "forbidden_origin", origin
    assert _telemetry(srv, {})["type"] == "hello"  # no Origin: not a browser
    assert _telemetry(srv, {"Origin": f"http://127.0.0.1:{port}"})["type"] == "hello"
    allow_console(srv.app, "http://127.0.0.1:9/?token=x", "127.0.0.1")  # as the launcher does
    for origin in ("http://localhost:9", "http://127.0.0.1:9", "http://[::1]:9"):
        assert _telemetry(srv, {"Origin": origin})["type"] == "hello", origin
    assert _telemetry_refused(srv, {}, host="evil.example")["error"] == "forbidden_host"
    assert _telemetry_refused(srv, {"Origin": "http://localhost:9"},
                              host=f"evil.example:{port}")["error"] == "forbidden_host"
