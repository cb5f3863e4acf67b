"""The safety core over HTTP: the STOP/EXECUTE race, the control process killed, leases bound
to their owner, refused renewals rate-limited in the audit log, planning never queued.

All against the real server (uvicorn on a free port) with the control process as it ships.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from live_server import Server

TOKEN = "test-token-safety-core-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
GOALS = ({"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0},
         {"kind": "joints", "j2_deg": -2.0, "j3_deg": 2.0})
END = {"DONE", "STOPPED", "FAULT", "ESTOP"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("safety"), TOKEN, lease_timeout_s=60.0)
    yield s
    s.stop()


def _state(c: httpx.Client) -> dict[str, Any]:
    return c.get("/api/state").json()


def _at_rest(c: httpx.Client, timeout: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        st = _state(c)
        if (st["state"] != "EXECUTING" and not st["moving"]) or time.monotonic() > deadline:
            return st
        time.sleep(0.02)


def _approved_plan(c: httpx.Client, goal: dict[str, Any]) -> dict[str, Any]:
    # Slow (10 % speed) so that no motion can finish inside the race window; a fixed margin
    # (above the tracking envelope) skips the clearance ladder to keep each trial short.
    r = c.post("/api/plans", json={"arm": "middle", "goal": goal, "velocity_scale": 0.1,
                                   "clearance_mm": 12.0}, headers=AUTH)
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["trajectory"]["duration_s"] > 1.0
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    return plan


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _race(url: str, plan_id: str, first: str, delay_s: float) -> dict[str, httpx.Response]:
    """POST ``first`` (execute or stop), then the other ``delay_s`` later, on two clients."""
    paths = {"execute": f"/api/plans/{plan_id}/execute", "stop": "/api/stop"}
    second = "stop" if first == "execute" else "execute"
    out: dict[str, httpx.Response] = {}
    clients = {k: httpx.Client(base_url=url, timeout=30) for k in paths}
    try:
        for c in clients.values():  # connections open before the race starts
            c.get("/api/state")
        go = threading.Barrier(2)

        def send(kind: str, wait: float) -> None:
            go.wait()
            _spin(wait)
            out[kind] = clients[kind].post(paths[kind], headers=AUTH)

        threads = [threading.Thread(target=send, args=(first, 0.0)),
                   threading.Thread(target=send, args=(second, delay_s))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    finally:
        for c in clients.values():
            c.close()
    return out


def _end_of(c: httpx.Client, plan_id: str) -> dict[str, Any] | None:
    for rec in c.get("/api/log", params={"limit": 50}).json()["records"]:
        if rec["kind"] == "execute_end" and rec["plan_id"] == plan_id:
            return rec
    return None


@pytest.mark.parametrize("first", ["execute", "stop"])
def test_a_stop_racing_execute_is_never_lost(srv: Server, first: str) -> None:
    """Hundreds of trials, the stop sent 0-10 ms after the execute (and the reverse order):
    the motion never runs to its end. A stop that reaches the robot after the execute stops
    the motion that started; one that reaches it first (after the approval) cancels the
    execute. Sent order is not arrival order, so both outcomes occur in both orders."""
    c = srv.client
    trials = 120 if first == "execute" else 80
    outcomes: dict[str, int] = {}
    for k in range(trials):
        assert _at_rest(c)["state"] in {"IDLE", "DONE", "STOPPED", "PLANNED"}
        plan = _approved_plan(c, GOALS[k % 2])
        delay = 0.010 * k / (trials - 1)
        res = _race(srv.url, plan["id"], first, delay)
        assert res["stop"].status_code == 200, res["stop"].text
        ex = res["execute"]
        st = _at_rest(c)
        assert not st["moving"] and st["state"] != "EXECUTING", (k, delay, st)
        assert st["state"] != "DONE", f"trial {k}: the motion ran to its end after a stop"
        if ex.status_code == 202:
            end = _end_of(c, plan["id"])
            assert end is not None and end["detail"]["outcome"] == "stopped", (k, end)
            outcomes["stopped"] = outcomes.get("stopped", 0) + 1
        else:
            assert ex.status_code == 409, ex.text
            assert ex.json()["error"] in {"stop_requested", "not_approved",
                                          "illegal_transition"}, ex.text
            outcomes[ex.json()["error"]] = outcomes.get(ex.json()["error"], 0) + 1
    print(f"\n{first} first, {trials} trials: {outcomes}")


def test_the_lease_watchdog_stays_armed_through_an_operator_stop(srv: Server) -> None:
    """Today's defect: an operator stop switched the lease watchdog off for the motion."""
    c = srv.client
    _at_rest(c)
    plan = _approved_plan(c, GOALS[0])
    ex = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert ex.status_code == 202
    assert c.post("/api/stop", headers=AUTH).status_code == 200
    ctl = c.get("/api/control").json()
    # Still armed (or already retired because the arm is at rest), never disarmed mid-motion.
    st = _state(c)
    if st["moving"]:
        assert ctl["lease_execution_id"] == ex.json()["execution_id"], ctl
    assert _at_rest(c)["state"] == "STOPPED"
    assert c.get("/api/control").json()["lease_execution_id"] is None


def test_renewal_by_another_identity_is_refused(tmp_path: Path) -> None:
    alice, bob = "alice-token-0123456789abcdef", "bob-token-0123456789abcdefgh"
    tokens = tmp_path / "tokens.txt"
    tokens.write_text(f"alice {alice}\nbob {bob}\n")
    s = Server(tmp_path / "data", TOKEN, lease_timeout_s=60.0, tokens_file=tokens)
    try:
        c = s.client
        a = {"Authorization": f"Bearer {alice}"}
        b = {"Authorization": f"Bearer {bob}"}
        r = c.post("/api/plans", json={"arm": "middle", "goal": GOALS[0]}, headers=a)
        plan = r.json()
        c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=a)
        ex = c.post(f"/api/plans/{plan['id']}/execute", headers=a).json()
        lease = ex["lease_id"]
        r = c.post(f"/api/lease/{lease}/renew", headers=b)
        assert r.status_code == 403 and r.json()["error"] == "lease_not_yours", r.text
        r = c.post(f"/api/lease/{lease}/renew", headers=AUTH)  # the main token is not alice
        assert r.status_code == 403 and r.json()["error"] == "lease_not_yours"
        with s.ws(bob) as ws:  # nor over the telemetry socket
            ws.send(f'{{"renew": "{lease}"}}')
            msg = _first_lease_reply(ws)
            assert msg["ok"] is False and msg["error"] == "lease_not_yours", msg
        with s.ws(alice) as ws:
            ws.send(f'{{"renew": "{lease}"}}')
            assert _first_lease_reply(ws)["ok"] is True
        r = c.post(f"/api/lease/{lease}/renew", headers=a)
        assert r.status_code == 200 and r.json()["renewals"] == 2
        refused = [x for x in c.get("/api/log").json()["records"] if x["kind"] == "refused"]
        assert refused and all(x["detail"]["command"] == "renew" for x in refused)
        c.post("/api/stop", headers=a)
        _at_rest(c)
    finally:
        s.stop()


def _first_lease_reply(ws: Any) -> dict[str, Any]:
    import json

    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        msg = json.loads(ws.recv(timeout=5))
        if msg["type"] == "lease":
            return msg
    raise AssertionError("no lease reply")


def test_refused_renewals_are_rate_limited_in_the_audit_log(srv: Server) -> None:
    """At most one record per client and second, with the count; the counts add up to the
    refusals answered (the last second's repeats come as a summary record)."""
    c = srv.client
    before = c.get("/api/log", params={"limit": 1}).json()["records"][0]["id"]
    n = 200
    t0 = time.monotonic()
    for k in range(n):  # bogus ids, each one different
        r = c.post(f"/api/lease/{k:032x}/renew", headers=AUTH)
        assert r.status_code == 404
    elapsed = time.monotonic() - t0
    time.sleep(1.6)  # the summary of the last second's repeats
    recs = [x for x in c.get("/api/log", params={"limit": 500}).json()["records"]
            if x["id"] > before and x["kind"] == "refused"]
    assert 1 <= len(recs) <= 2 * (int(elapsed) + 2), (len(recs), elapsed)
    assert recs[-1]["detail"]["count"] == 1  # the first refusal is logged at once
    assert sum(x["detail"]["count"] for x in recs) == n


def test_plan_requests_beyond_the_workers_get_503_at_once(tmp_path: Path) -> None:
    s = Server(tmp_path, TOKEN, lease_timeout_s=60.0, plan_workers=1)
    try:
        results: list[httpx.Response] = []
        lock = threading.Lock()

        def plan() -> None:
            with httpx.Client(base_url=s.url, timeout=60) as cl:
                r = cl.post("/api/plans", json={"arm": "middle", "goal": {
                    "kind": "joints", "j2_deg": -32.13, "j3_deg": 130.18}}, headers=AUTH)
            with lock:
                results.append(r)

        threads = [threading.Thread(target=plan) for _ in range(8)]
        for t in threads:
            t.start()
        stop = s.client.post("/api/stop", headers=AUTH)  # served meanwhile
        for t in threads:
            t.join(60)
        assert stop.status_code == 200
        codes = sorted(r.status_code for r in results)
        assert codes.count(201) >= 1 and 503 in codes, codes
        busy = next(r for r in results if r.status_code == 503)
        assert busy.json()["error"] == "planner_busy" and busy.headers["retry-after"] == "1"
        # 503 is no refusal of the command: not audit-logged, and nothing changed.
        kinds = [x["kind"] for x in s.client.get("/api/log").json()["records"]]
        assert "refused" not in kinds
    finally:
        s.stop()


def test_control_process_killed_is_a_fault_and_commands_are_refused(tmp_path: Path) -> None:
    s = Server(tmp_path, TOKEN, lease_timeout_s=60.0)
    try:
        c = s.client
        ctl = c.get("/api/control").json()
        assert ctl["alive"] and ctl["mode"] == "process" and ctl["pid"] != os.getpid()
        plan = _approved_plan(c, GOALS[0])
        assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
        os.kill(ctl["pid"], signal.SIGKILL)
        deadline = time.monotonic() + 10
        while (st := _state(c))["state"] != "FAULT" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert st["state"] == "FAULT", st
        assert "control process lost" in (st["fault"] or ""), st
        assert not st["moving"]
        ctl = c.get("/api/control").json()
        assert ctl["alive"] is False and "control process lost" in ctl["lost_reason"]
        r = c.post("/api/plans", json={"arm": "middle", "goal": GOALS[1]}, headers=AUTH)
        assert r.status_code in (409, 503) and r.json()["error"] in (
            "illegal_transition", "control_unavailable"), r.text
        r = c.post("/api/fault/reset", headers=AUTH)
        assert r.status_code == 409 and "restart the service" in r.json()["detail"], r.text
        r = c.post("/api/estop", headers=AUTH)  # answered, and honest: nothing to reach
        assert r.status_code == 503 and r.json()["error"] == "control_unavailable", r.text
        end = _end_of(c, plan["id"])
        assert end is not None and end["detail"]["outcome"] == "fault"
        assert _state(c)["state"] == "FAULT"
    finally:
        s.stop()
