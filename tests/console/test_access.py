"""Tests for app/console/access.py and app/console/viser_guard.py: the login, the session
cookie, the Host and Origin checks inside viser's own server, and the private viser 1.1.1
hooks they rely on (an upgrade that moves them fails here)."""

from __future__ import annotations

import contextlib
import io
import logging
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
import viser
import viser.infra._infra as viser_infra
import websockets
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from app.console import viser_guard
from app.console.access import ANONYMOUS, AccessConfig, ConsoleAccess, login_url
from app.console.viser_guard import ViserHookMissing, live_connection

LOGIN = "console-login-token-0123456789"
ALICE = "alice-token-0123456789abcdef"
BOB = "bob-token-0123456789abcdefgh"
SUBPROTOCOL = f"viser-v{viser.__version__}"


@dataclass
class Guarded:
    """A guarded viser server (no service behind it) and its addresses."""

    access: ConsoleAccess
    server: viser.ViserServer
    port: int

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"

    def login(self, token: str = LOGIN) -> str:
        """Log in; the ``Cookie`` header value of the session."""
        r = httpx.get(f"{self.base}/?token={token}")
        assert r.status_code == 303, r.text
        return r.headers["set-cookie"].split(";")[0]

    def open_ws(self, headers: dict[str, str], host: str | None = None) -> ClientConnection:
        """A WebSocket to the console (``host``: the Host header, on a socket to loopback)."""
        if host is None:
            return connect(self.ws, additional_headers=headers, subprotocols=[SUBPROTOCOL],
                           open_timeout=10)
        sock = socket.create_connection(("127.0.0.1", self.port), timeout=10)
        return connect(f"ws://{host}/", sock=sock, additional_headers=headers,
                       subprotocols=[SUBPROTOCOL], open_timeout=10)


@pytest.fixture(scope="module")
def guarded() -> Iterator[Guarded]:
    access = ConsoleAccess(AccessConfig(login_token=LOGIN,
                                        named_tokens={ALICE: "alice", BOB: "bob_smith"},
                                        allowed_hosts=("or-station.local",)))
    with contextlib.redirect_stdout(io.StringIO()):
        server = access.server(host="127.0.0.1", port=0, verbose=False)
    yield Guarded(access, server, server.get_port())
    server.stop()


def _refused(g: Guarded, headers: dict[str, str], host: str | None = None) -> int:
    """The HTTP status of a refused console WebSocket handshake."""
    with pytest.raises(InvalidStatus) as info:
        g.open_ws(headers, host).close()
    return info.value.response.status_code


# ------------------------------------------------------------------------------- the login


def test_printed_address_logs_in_with_a_strict_http_only_cookie_and_drops_the_token(
        guarded: Guarded) -> None:
    r = httpx.get(login_url(f"{guarded.base}/", LOGIN) + "&websocket=x")
    assert r.status_code == 303
    assert r.headers["location"] == "/?websocket=x"  # the token is gone, the rest stays
    cookie = r.headers["set-cookie"]
    name, _, rest = cookie.partition("=")
    assert name == f"mandible-console-{guarded.port}"
    flags = {f.strip().lower() for f in rest.split(";")[1:]}
    assert flags == {"path=/", "httponly", "samesite=strict"}
    page = httpx.get(f"{guarded.base}/", headers={"Cookie": cookie.split(";")[0]})
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert page.headers["x-frame-options"] == "DENY"
    assert "frame-ancestors 'none'" in page.headers["content-security-policy"]


@pytest.mark.parametrize("query", ["", "?token=wrong-token", f"?token={LOGIN}x",
                                   f"?token={LOGIN}&token={LOGIN}", "?token=", "?token=%ff%fe"])
def test_a_missing_or_wrong_token_gets_the_plain_login_page(guarded: Guarded,
                                                            query: str) -> None:
    r = httpx.get(f"{guarded.base}/{query}")
    assert r.status_code == (401 if not query else 403)
    assert r.headers["content-type"].startswith("text/html")
    assert "set-cookie" not in r.headers
    assert "needs a login" in r.text and "?token=" in r.text
    assert ("not valid" in r.text) == bool(query)
    assert "viser" not in r.text.lower()  # not the console's page


def test_a_forged_or_foreign_cookie_is_no_session(guarded: Guarded) -> None:
    name = f"mandible-console-{guarded.port}"
    for cookie in (f"{name}=forged", f"mandible-console-1={guarded.login().split('=', 1)[1]}",
                   "", f"{name}", f"{name}=\xff".encode("latin-1")):
        r = httpx.get(f"{guarded.base}/", headers={"Cookie": cookie})
        assert r.status_code == 401, cookie


def test_every_path_needs_the_session(guarded: Guarded) -> None:
    for path in ("/index.html", "/assets/x.js", "/../etc/passwd", "//evil.example/"):
        assert httpx.get(f"{guarded.base}{path}").status_code == 401, path


def test_named_tokens_log_in_their_person(guarded: Guarded) -> None:
    for token, name in ((ALICE, "alice"), (BOB, "bob_smith"), (LOGIN, ANONYMOUS)):
        op = guarded.access.login(token)
        assert op is not None and op.name == name
        assert op.named == (token != LOGIN)
        assert op.token == (token if token != LOGIN else None)
    assert guarded.access.login("nobody-0123456789") is None


def test_the_redirect_never_leaves_the_console(guarded: Guarded) -> None:
    r = httpx.get(f"{guarded.base}//evil.example/?token={LOGIN}")
    assert r.status_code == 303 and r.headers["location"] == "/"


def test_an_expired_session_is_refused() -> None:
    access = ConsoleAccess(AccessConfig(login_token=LOGIN, session_max_age_s=0.2))
    with contextlib.redirect_stdout(io.StringIO()):
        server = access.server(host="127.0.0.1", port=0, verbose=False)
    try:
        g = Guarded(access, server, server.get_port())
        cookie = g.login()
        assert httpx.get(f"{g.base}/", headers={"Cookie": cookie}).status_code == 200
        time.sleep(0.4)
        assert httpx.get(f"{g.base}/", headers={"Cookie": cookie}).status_code == 401
    finally:
        server.stop()


def test_access_config_needs_a_usable_token() -> None:
    with pytest.raises(ValueError, match="login token or named tokens"):
        AccessConfig()
    with pytest.raises(ValueError, match="shorter than 16"):
        AccessConfig(login_token="short")
    assert "0123" not in repr(AccessConfig(login_token=LOGIN, named_tokens={ALICE: "a"}))


# ---------------------------------------------------------------------- Host and Origin


@pytest.mark.parametrize("host", ["evil.example", "evil.example:{port}", "127.0.0.1",
                                  "127.0.0.1:1", "localhost:{port}0", "", "[::1",
                                  "or-station.local:1"])
def test_a_foreign_host_header_is_refused_before_anything_else(guarded: Guarded,
                                                               host: str) -> None:
    cookie = guarded.login()
    r = httpx.get(f"{guarded.base}/?token={LOGIN}",
                  headers={"Host": host.format(port=guarded.port), "Cookie": cookie})
    assert r.status_code == 403 and "set-cookie" not in r.headers
    assert "not served here" in r.text


@pytest.mark.parametrize("name", ["127.0.0.1", "localhost", "[::1]", "or-station.local",
                                  "LOCALHOST"])
def test_loopback_and_configured_host_names_with_the_port_are_served(guarded: Guarded,
                                                                     name: str) -> None:
    r = httpx.get(f"{guarded.base}/", headers={"Host": f"{name}:{guarded.port}"})
    assert r.status_code == 401  # served: the login page


def test_console_websocket_needs_session_and_own_origin(guarded: Guarded) -> None:
    cookie = guarded.login()
    own = guarded.base
    assert _refused(guarded, {"Origin": own}) == 401
    for origin in ("http://evil.example", f"http://127.0.0.1:{guarded.port + 1}", "null",
                   f"https://127.0.0.1:{guarded.port}", f"{own}/x"):
        assert _refused(guarded, {"Origin": origin, "Cookie": cookie}) == 403, origin
    assert _refused(guarded, {"Cookie": cookie}) == 403  # no Origin: not a browser
    assert _refused(guarded, {"Origin": own, "Cookie": cookie}, host="evil.example") == 403
    assert _refused(guarded, {"Origin": "http://evil.example", "Cookie": cookie},
                    host="evil.example") == 403
    for origin in (own, f"http://localhost:{guarded.port}", f"http://[::1]:{guarded.port}",
                   f"http://or-station.local:{guarded.port}"):
        with guarded.open_ws({"Origin": origin, "Cookie": cookie}) as ws:
            assert ws.recv(timeout=10)  # viser's GUI state arrives


def test_the_websocket_connection_carries_its_operator(guarded: Guarded) -> None:
    """The console names the browser's operator from its viser connection (viser's private
    ``_live_connections``, as app.console.viser_guard.live_connection reads it)."""
    cookie = guarded.login(BOB)
    with guarded.open_ws({"Origin": guarded.base, "Cookie": cookie}) as ws:
        ws.recv(timeout=10)
        live = guarded.server._websock_server._live_connections
        assert isinstance(live, dict)
        names = {cid: getattr(guarded.access.operator_of(conn), "name", None)
                 for cid, conn in dict(live).items()}
        cid = next(c for c, n in names.items() if n == "bob_smith")
        conn = live_connection(guarded.server, cid)
        assert conn is live[cid] and conn.request is not None
        assert cookie.split("=", 1)[1] in conn.request.headers["Cookie"]


def test_a_runtime_allowance_admits_a_proxy_address(guarded: Guarded) -> None:
    cookie = guarded.login()
    via = "127.0.0.1:1"
    headers = {"Origin": f"http://{via}", "Cookie": cookie}
    assert _refused(guarded, headers, host=via) == 403
    guarded.access.allow(hosts=[via], origins=[f"http://{via}"])
    with guarded.open_ws(headers, host=via) as ws:
        assert ws.recv(timeout=10)


# ------------------------------------------------------------- bad input, never a traceback


def _raw(port: int, data: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(data)
        chunks = []
        with contextlib.suppress(OSError):
            while chunk := s.recv(65536):
                chunks.append(chunk)
    return b"".join(chunks)


def test_garbage_requests_get_no_500_and_log_no_traceback(
        guarded: Guarded, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    p = guarded.port
    answers = [
        _raw(p, b"POST / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Length: 1\r\n\r\nx" % p),
        _raw(p, b"HEAD / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % p),
        _raw(p, b"\x16\x03\x01garbage\r\n\r\n"),
        _raw(p, b"GET /?token=%%C3%%28%%ff HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % p),
        _raw(p, b"GET / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nHost: evil.example\r\n\r\n" % p),
        _raw(p, b"GET / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
             b"Connection: Upgrade\r\nSec-WebSocket-Key: x\r\nOrigin: http://a\r\n"
             b"Origin: http://b\r\n\r\n" % p),
    ]
    for a in answers:
        assert not a.startswith(b"HTTP/1.1 5"), a[:80]
    assert answers[3].startswith(b"HTTP/1.1 403") and b"not valid" in answers[3]
    assert answers[4].startswith(b"HTTP/1.1 403")  # two Host headers
    assert answers[5].startswith(b"HTTP/1.1 403")  # two Origin headers
    dropped = _raw(p, b"GET / HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nCookie: \xff\xfe=\x00\r\n\r\n" % p)
    assert dropped == b"" or dropped.startswith(b"HTTP/1.1 4")  # websockets drops it unparsed
    time.sleep(0.2)  # the server logs on its own thread
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records]


# ------------------------------------------------------------ the pinned viser internals


def test_the_hook_replaces_websockets_in_viser_infra_only(guarded: Guarded) -> None:
    """What viser_guard relies on: viser.infra._infra starts its server through its module
    global ``websockets`` (now the stand-in); the real package is untouched."""
    assert viser.__version__ == "1.1.1", "viser changed: re-check app/console/viser_guard.py"
    assert viser_infra.websockets is viser_guard._facade
    assert websockets.asyncio.server.serve is not viser_guard._serve
    assert viser_infra.websockets.asyncio.server.serve is viser_guard._serve
    assert viser_infra.websockets.exceptions is websockets.exceptions


def test_an_unguarded_viser_server_in_the_same_process_stays_as_it_was(
        guarded: Guarded) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        plain = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        assert httpx.get(f"http://127.0.0.1:{plain.get_port()}/").status_code == 200
    finally:
        plain.stop()


def test_the_console_does_not_start_when_viser_bypasses_the_hook(
        monkeypatch: pytest.MonkeyPatch) -> None:
    stopped: list[bool] = []

    class NoServe:  # a viser whose server start no longer goes through serve()
        def __init__(self, **kwargs: object) -> None:
            pass

        def stop(self) -> None:
            stopped.append(True)

    monkeypatch.setattr(viser, "ViserServer", NoServe)
    access = ConsoleAccess(AccessConfig(login_token=LOGIN))
    with pytest.raises(ViserHookMissing, match="does not start"):
        access.server(host="127.0.0.1", port=0)
    assert stopped == [True]


def test_the_console_does_not_start_when_viser_renames_its_websockets(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(viser_infra, "websockets", object())
    with pytest.raises(ViserHookMissing, match="no longer refers"):
        ConsoleAccess(AccessConfig(login_token=LOGIN)).server(host="127.0.0.1", port=0)
