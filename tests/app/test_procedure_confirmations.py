"""POST /api/procedure/confirmations: the surgical team's confirmations in the audit log (a
command: the token, durable before the answer, refused input changes nothing)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from live_server import Server

TOKEN = "confirm-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest-nurse"}
URL = "/api/procedure/confirmations"
GOOD = {"procedure": "Mandible plan 7", "step": 3,
        "text": "Left end effector fixed to the left bone segment"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("confirm"), TOKEN)
    yield s
    s.stop()


def _confirmations(srv: Server) -> list[dict]:
    recs = srv.client.get("/api/log", params={"limit": 200}).json()["records"]
    return [r for r in recs if r["kind"] == "confirmation"]


def test_a_confirmation_is_in_the_audit_log_with_who_confirmed_it(srv: Server) -> None:
    before = len(_confirmations(srv))
    r = srv.client.post(URL, json=GOOD, headers=AUTH)
    assert r.status_code == 201, r.text
    body = r.json()
    assert (body["procedure"], body["step"], body["text"]) == (
        GOOD["procedure"], GOOD["step"], GOOD["text"])
    assert body["client"] == "pytest-nurse"
    recs = _confirmations(srv)
    assert len(recs) == before + 1
    newest = recs[0]
    assert newest["id"] == body["id"] and newest["client"] == "pytest-nurse"
    assert newest["detail"] == GOOD
    # It moves nothing and changes no state.
    assert srv.client.get("/api/state").json()["state"] in ("IDLE", "DONE", "STOPPED")


@pytest.mark.parametrize("body", [
    {**GOOD, "step": 0},
    {**GOOD, "step": 1000},
    {**GOOD, "text": ""},
    {**GOOD, "text": "x" * 201},
    {**GOOD, "text": "fixed\nDROP TABLE audit"},
    {**GOOD, "procedure": "p\x1b[31m"},
    {**GOOD, "extra": 1},
    {k: v for k, v in GOOD.items() if k != "text"},
    {**GOOD, "step": "3; rm"},
], ids=["step0", "step1000", "empty", "long", "newline", "escape", "extra", "missing",
        "step-text"])
def test_bad_confirmations_are_refused_and_record_nothing(srv: Server, body: dict) -> None:
    before = len(_confirmations(srv))
    r = srv.client.post(URL, json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "invalid_input"
    assert len(_confirmations(srv)) == before


def test_a_confirmation_without_the_token_is_refused(srv: Server) -> None:
    before = len(_confirmations(srv))
    r = srv.client.post(URL, json=GOOD, headers={"X-Client": "a-page"})
    assert r.status_code == 401
    r = srv.client.post(URL, content=b"{not json", headers={**AUTH,
                                                            "Content-Type": "application/json"})
    assert r.status_code == 422
    assert len(_confirmations(srv)) == before
