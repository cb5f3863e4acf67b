"""Named tokens: the audit log records who commanded from the token, not from a label."""

from __future__ import annotations

from pathlib import Path

import pytest
from live_server import Server

from app.core.tokens import TokenFileError, load_named_tokens

MAIN = "main-token-0123456789"
ALICE = "alice-token-0123456789abcdef"
ROBOT = "or-console-token-0123456789ab"


def test_named_token_is_the_identity_in_the_audit_log(tmp_path: Path) -> None:
    tokens = tmp_path / "tokens.txt"
    tokens.write_text(f"# who may command\nalice {ALICE}\n\nor-console {ROBOT}\n")
    srv = Server(tmp_path / "data", MAIN, tokens_file=tokens)
    try:
        c = srv.client
        for token, label in ((ALICE, None), (ALICE, "bed-2"), (ROBOT, "x"), (MAIN, "pytest")):
            headers = {"Authorization": f"Bearer {token}"}
            if label is not None:
                headers["X-Client"] = label
            assert c.post("/api/stop", headers=headers).status_code == 200
        r = c.post("/api/stop", headers={"Authorization": "Bearer not-a-token-at-all-xx",
                                         "X-Client": "alice"})
        assert r.status_code == 403
        clients = [e["client"] for e in c.get("/api/log").json()["records"]
                   if e["kind"] == "stop"]
        assert clients[:4] == ["pytest", "or-console/x", "alice/bed-2", "alice"]
    finally:
        srv.stop()


@pytest.mark.parametrize(("text", "needle"), [
    ("alice\n", "expected"), ("al ice tok\n", "expected"), ("bad! " + ALICE, "name"),
    ("alice short\n", "shorter"), (f"alice {ALICE}\nalice {ROBOT}\n", "twice"),
    (f"alice {ALICE}\nbob {ALICE}\n", "reuses")])
def test_malformed_tokens_files_are_refused_with_the_line(
        tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "t.txt"
    f.write_text(text)
    with pytest.raises(TokenFileError, match=needle) as exc:
        load_named_tokens(f)
    assert str(f) in str(exc.value)
    with pytest.raises(TokenFileError, match="cannot read"):
        load_named_tokens(tmp_path / "missing.txt")
