"""Server limits against the real server (uvicorn on 127.0.0.1): body size, request receipt
deadline, keep-alive, connection cap, WebSocket limits, JSON error bodies.

Clients are raw sockets where the point is what a misbehaving client does (huge or chunked
bodies, trickled bytes, idle connections). Timing bounds are generous (the header timeout is
1 s; closing is asserted within 5 s): these machines are loaded.
"""

from __future__ import annotations

import json
import select
import socket
import time
import tomllib
from collections.abc import Iterator
from importlib.metadata import version
from pathlib import Path

import httpx
import pytest
from live_server import Server
from packaging.requirements import Requirement
from pydantic import ValidationError
from websockets.exceptions import ConnectionClosed

from app.core.config import Settings
from app.server import ServerLimits, check_uvicorn

TOKEN = "limits-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest-limits"}
RAW_AUTH = f"Authorization: Bearer {TOKEN}\r\nX-Client: pytest-limits\r\n".encode()
LIMIT = 65536  # [bytes] the default body limit
HEAD_TIMEOUT_S = 1.0
BOUND_S = 5.0  # [s] generous bound for "closed after the 1 s deadline"
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # The raw requests below say "Host: t" (port 80 implied): an allowed host name for them,
    # or the service's Host check (app/api/access.py) would answer 403 before any limit.
    s = Server(tmp_path_factory.mktemp("limits"), TOKEN, header_timeout_s=HEAD_TIMEOUT_S,
               keep_alive_timeout_s=HEAD_TIMEOUT_S, max_connections=20, allowed_hosts=("t:80",))
    yield s
    s.stop()


def _client(s: Server) -> httpx.Client:
    """A fresh client (the deadlines here close idle pooled connections within 1 s)."""
    return httpx.Client(base_url=s.url, timeout=10)


def _connect(s: Server, timeout: float = BOUND_S) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", s.port), timeout=timeout)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _read_response(sock: socket.socket) -> tuple[int, dict[str, str], bytes] | None:
    """One HTTP response read from ``sock`` (status, lower-case headers, body), or None when
    the server closed without answering. Raises TimeoutError after the socket's timeout."""
    data = b""
    while b"\r\n\r\n" not in data:
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            chunk = b""
        if not chunk:
            if not data:
                return None
            raise AssertionError(f"connection closed inside a response head: {data!r}")
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
    length = int(headers.get("content-length", "0"))
    while len(body) < length:
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:  # after a close with our unread bytes: data came first
            chunk = b""
        if not chunk:
            break
        body += chunk
    return status, headers, body


def _closed_by_server(sock: socket.socket, wait_s: float) -> bool:
    """True when the server closes ``sock`` (EOF or reset, after any answer) within ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while (left := deadline - time.monotonic()) > 0:
        if select.select([sock], [], [], left)[0]:
            try:
                if not sock.recv(65536):
                    return True
            except (ConnectionResetError, BrokenPipeError):
                return True
    return False


def _error(response: tuple[int, dict[str, str], bytes] | None) -> tuple[int, str]:
    """(status, error code) of a JSON error answer."""
    assert response is not None, "the server closed without answering"
    status, headers, body = response
    assert headers.get("content-type") == "application/json", headers
    payload = json.loads(body)
    assert set(payload) == {"error", "detail"} and payload["detail"], payload
    return status, payload["error"]


def _stop_answers(s: Server) -> None:
    with _client(s) as c:
        assert c.get("/api/state").status_code == 200
        r = c.post("/api/stop", headers=AUTH)
    assert r.status_code == 200, r.text


def _refusals(s: Server) -> list[dict]:
    return [r.detail for r in s.app.state.audit.page(limit=500)
            if r.kind == "refused" and r.detail.get("error") == "payload_too_large"]


# -- body limit ---------------------------------------------------------------------------------


def test_a_huge_declared_body_is_refused_at_once_without_being_read(srv: Server) -> None:
    before = len(_refusals(srv))
    with _connect(srv) as sock:  # unauthenticated, 200 MB announced, 1 KB sent
        sock.sendall(b"POST /api/plans HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 200000000\r\n\r\n" + b"x" * 1024)
        answer = _read_response(sock)  # the old server waited for the 200 MB: timeout
        assert _error(answer) == (413, "payload_too_large")
        assert answer is not None and answer[1].get("connection") == "close"
        assert _closed_by_server(sock, BOUND_S)  # the rest is never read
    assert len(_refusals(srv)) == before  # unauthenticated: not in the audit log

    with _connect(srv) as sock:  # with the token: refused too, and audit-logged
        sock.sendall(b"POST /api/plans HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
                     + RAW_AUTH + b"Content-Length: 200000000\r\n\r\n" + b"{")
        assert _error(_read_response(sock)) == (413, "payload_too_large")
    assert _refusals(srv)[0]["command"] == "POST /api/plans"
    _stop_answers(srv)


def test_a_chunked_body_over_the_limit_is_refused(srv: Server) -> None:
    chunks = (b"8000\r\n" + b" " * 0x8000 + b"\r\n") * 3  # 96 KB, no end chunk
    with _connect(srv) as sock:
        sock.sendall(b"POST /api/plans HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n" + chunks)
        assert _error(_read_response(sock)) == (413, "payload_too_large")
        assert _closed_by_server(sock, BOUND_S)
    # A route that reads no body (stop) answers, and closes rather than read the rest.
    with _connect(srv) as sock:
        sock.sendall(b"POST /api/stop HTTP/1.1\r\nHost: t\r\n" + RAW_AUTH
                     + b"Transfer-Encoding: chunked\r\n\r\n" + chunks)
        answer = _read_response(sock)
        assert answer is not None and answer[0] == 200
        assert answer[1].get("connection") == "close"
    _stop_answers(srv)


def test_commands_within_the_limit_work_as_before(srv: Server) -> None:
    body = json.dumps({"hash": "0" * 64}).encode()
    at_limit = body + b" " * (LIMIT - len(body))
    headers = {**AUTH, "Content-Type": "application/json"}
    with _client(srv) as c:
        # Exactly at the limit: read and parsed (the plan is unknown: 404).
        r = c.post("/api/plans/abc123/approve", content=at_limit, headers=headers)
        assert r.status_code == 404, r.text
        r = c.post("/api/plans/abc123/approve", content=at_limit + b" ", headers=headers)
        assert (r.status_code, r.json()["error"]) == (413, "payload_too_large")
        r = c.post("/api/stop", headers=AUTH)
        assert r.status_code == 200, r.text
        r = c.post("/api/plans", content=b"{", headers=headers)  # malformed: 422
        assert (r.status_code, r.json()["error"]) == (422, "invalid_input")
        r = c.post("/api/plans", content=b"{", headers={"Content-Type": "application/json"})
        assert (r.status_code, r.json()["error"]) == (401, "unauthorized")


# -- request receipt deadline -------------------------------------------------------------------


def _trickle(sock: socket.socket, data: bytes, every_s: float = 0.5) -> float | None:
    """Send ``data`` one byte every ``every_s`` [s]; the time [s] until the server closed the
    connection (an answer, EOF or reset), or None if it was still open after ``BOUND_S``."""
    start = time.monotonic()
    for byte in data:
        try:
            sock.sendall(bytes([byte]))
        except (BrokenPipeError, ConnectionResetError):
            return time.monotonic() - start
        if select.select([sock], [], [], every_s)[0]:
            return time.monotonic() - start
        if time.monotonic() - start > BOUND_S:
            return None
    raise AssertionError("the whole trickled request was sent")


def test_a_slowloris_head_is_cut_off_after_the_header_timeout(srv: Server) -> None:
    head = b"GET /api/state HTTP/1.1\r\nHost: t\r\nX-Slow: " + b"a" * 100
    with _connect(srv) as sock:
        assert _trickle(sock, head) is not None  # the old server kept it open
        assert _error(_read_response(sock)) == (408, "request_timeout")
    _stop_answers(srv)


def test_a_connection_that_never_sends_a_byte_is_closed(srv: Server) -> None:
    with _connect(srv) as sock:
        assert _closed_by_server(sock, BOUND_S)


def test_the_next_head_on_a_keep_alive_connection_has_a_deadline_too(srv: Server) -> None:
    request = b"GET /api/state HTTP/1.1\r\nHost: t\r\n\r\n"
    with _connect(srv) as sock:
        sock.sendall(request)
        answer = _read_response(sock)
        assert answer is not None and answer[0] == 200
        # Every byte reset uvicorn's keep-alive timer: a trickled next head was never cut.
        assert _trickle(sock, request[:-2] + b"X-Slow: " + b"a" * 100) is not None


def test_a_slow_body_is_cut_off(srv: Server) -> None:
    with _connect(srv) as sock:
        sock.sendall(b"POST /api/plans HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
                     + RAW_AUTH + b"Content-Length: 200\r\n\r\n")
        assert _trickle(sock, b" " * 200) is not None
    _stop_answers(srv)


# -- malformed HTTP -----------------------------------------------------------------------------


def test_malformed_http_gets_the_json_error_body(srv: Server) -> None:
    for request in (b"GET /api/state HTTP/1.1\r\nHost: t\r\nContent-Length: 5\r\n"
                    b"Content-Length: 6\r\n\r\n",
                    # an unfinished head over h11's 16 KiB (h11 checks incomplete heads only)
                    b"GET /api/state HTTP/1.1\r\nHost: t\r\nX-Big: " + b"a" * 20000):
        with _connect(srv) as sock:
            sock.sendall(request)
            assert _error(_read_response(sock)) == (400, "bad_request")


# -- WebSocket ----------------------------------------------------------------------------------


def test_the_websocket_outlives_the_header_deadline_and_refuses_big_messages(srv: Server) -> None:
    with srv.ws() as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        end = time.monotonic() + 2.5 * HEAD_TIMEOUT_S  # past the head deadline of the upgrade
        while time.monotonic() < end:
            ws.recv(timeout=10)
        ws.send(json.dumps({"renew": "nope"}))  # the socket still carries client messages
        end = time.monotonic() + BOUND_S
        while (msg := json.loads(ws.recv(timeout=10)))["type"] != "lease":
            assert time.monotonic() < end, "no answer to the renewal"
        assert msg["ok"] is False
        ws.send(json.dumps({"renew": "x" * 100_000}))  # over the 64 KB message limit
        end = time.monotonic() + BOUND_S
        with pytest.raises(ConnectionClosed) as closed:
            while time.monotonic() < end:  # telemetry keeps coming until the close
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009


# -- connection cap -----------------------------------------------------------------------------


def test_connections_beyond_the_cap_are_closed_and_stops_are_still_served(
        tmp_path: Path) -> None:
    cap = 20
    s = Server(tmp_path, TOKEN, header_timeout_s=3.0, keep_alive_timeout_s=3.0,
               max_connections=cap)
    idle: list[socket.socket] = []
    try:
        console = _client(s)  # an established keep-alive connection, and a WebSocket
        assert console.get("/api/state").status_code == 200
        ws = s.ws()
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        idle = [_connect(s) for _ in range(2 * cap)]  # never send a byte
        closed_at_once = sum(_closed_by_server(sock, 0.5) for sock in idle)
        assert closed_at_once >= 2 * cap - (cap - 2)  # the old server kept all 40
        assert len(s.server.server_state.connections) <= cap
        # The established connection is still served; so is the WebSocket.
        r = console.post("/api/stop", headers=AUTH)
        assert r.status_code == 200, r.text
        ws.recv(timeout=10)
        # The idle ones go at the header deadline; then new connections are served again.
        assert all(_closed_by_server(sock, 3.0 + BOUND_S) for sock in idle)
        _stop_answers(s)
        ws.close()
        console.close()
    finally:
        for sock in idle:
            sock.close()
        s.stop()


# -- configuration ------------------------------------------------------------------------------


def test_uvicorn_is_pinned_to_the_checked_release() -> None:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [Requirement(d).specifier for d in deps if Requirement(d).name == "uvicorn"]
    assert any(s.operator == "<" for s in spec), "app/server.py needs an upper bound"
    assert spec.contains(version("uvicorn")), (
        f"uvicorn {version('uvicorn')} is outside {spec}: re-read uvicorn's h11_impl.py "
        f"against app/server.py's LimitedH11Protocol, then move the pin")
    check_uvicorn()


def test_settings_validate_and_build_the_limits(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MANDIBLE_MAX_BODY_BYTES", "4096")
    monkeypatch.setenv("MANDIBLE_HEADER_TIMEOUT_S", "2.5")
    monkeypatch.setenv("MANDIBLE_KEEP_ALIVE_TIMEOUT_S", "2")
    monkeypatch.setenv("MANDIBLE_MAX_CONNECTIONS", "50")
    assert Settings().limits() == ServerLimits(max_body_bytes=4096, header_timeout_s=2.5,
                                               keep_alive_timeout_s=2.0, max_connections=50)
    for bad in ({"max_body_bytes": 10}, {"header_timeout_s": 0}, {"max_connections": 1},
                {"header_timeout_s": 2.0, "keep_alive_timeout_s": 3.0}):
        with pytest.raises(ValidationError):
            Settings(**bad)
    with pytest.raises(ValueError):
        ServerLimits(keep_alive_timeout_s=10.0, header_timeout_s=5.0)
