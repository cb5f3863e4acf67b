"""Who may open the console: a login token, a session cookie, Host and Origin checks.

Jupyter Server's model for a local web application. ``python -m app`` prints the console's
address with a login token (``http://127.0.0.1:8080/?token=...``). Opening it creates a
session: an HttpOnly, SameSite=Strict cookie, and a 303 to the page without the token. The
page and its WebSocket (at the page's own address, where viser's client connects) need that
cookie; a missing, wrong or expired one gets a plain login page instead. Named operators
(``--tokens-file``) log in with their own token; the console then commands the service with
that token, so the service's audit log records the person (and the browser, in the label).

Every request first passes the Host check (app.core.access: 127.0.0.1, localhost, [::1] or a
configured name, with the console's port), and every WebSocket handshake the Origin check
(the console's own origins or configured ones; a handshake without an Origin is refused
too). Cookies are not port-bound, so a page on another local port is "same-site" and its
browser sends the cookie along: the Origin check is what refuses it. The check runs inside
viser's own server (app.console.viser_guard), where no client can go around it.
"""

from __future__ import annotations

import hashlib
import html
import logging
import secrets
import threading
import time
import weakref
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from urllib.parse import parse_qsl, urlencode

import viser
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from app.console.viser_guard import ProcessRequest, guarded_viser_server, live_connection
from app.core.access import HostPolicy, LogThrottle

log = logging.getLogger(__name__)

ANONYMOUS = "operator"
"""The name of whoever logged in with the console's own token (not a named one)."""

_MAX_SESSIONS = 256
_FRAME_HEADERS = (("X-Frame-Options", "DENY"),
                  ("Content-Security-Policy", "frame-ancestors 'none'"),
                  ("Referrer-Policy", "no-referrer"),
                  ("X-Content-Type-Options", "nosniff"),
                  ("Cache-Control", "no-store"))


@dataclass(frozen=True)
class AccessConfig:
    """Who may log in to the console, and from where (picklable: it crosses to the console's
    process).

    Attributes:
        login_token: The console's own login token (None: only named tokens log in).
        named_tokens: Token -> operator name (app.core.tokens); each logs that person in.
        allowed_hosts: Host names besides the loopback ones (``name`` or ``name:port``).
        allowed_origins: Origins besides the console's own (``http(s)://host[:port]``).
        session_max_age_s: A session is refused this long after its login [s].
    """

    login_token: str | None = field(default=None, repr=False)
    named_tokens: Mapping[str, str] = field(default_factory=dict, repr=False)
    allowed_hosts: tuple[str, ...] = ()
    allowed_origins: tuple[str, ...] = ()
    session_max_age_s: float = 12 * 3600.0

    def __post_init__(self) -> None:
        if self.login_token is None and not self.named_tokens:
            raise ValueError("the console needs a login token or named tokens")
        if self.login_token is not None and len(self.login_token) < 16:
            raise ValueError("the console's login token is shorter than 16 characters")


@dataclass(frozen=True)
class Operator:
    """Who a browser's session belongs to.

    Attributes:
        name: The operator's name from the tokens file, or ``ANONYMOUS``.
        named: True for a named token.
        token: That person's own bearer token for the service (None: the console's).
        session: A short number of the login (tells two browsers of one person apart).
    """

    name: str
    named: bool
    token: str | None = field(repr=False)
    session: int


@dataclass
class _Session:
    operator: Operator
    created: float


def login_url(base_url: str, token: str | None) -> str:
    """The address to open: ``base_url`` with the login token (unchanged without one)."""
    return f"{base_url}?{urlencode({'token': token})}" if token else base_url


def _cookie_values(headers: Headers, name: str) -> list[str]:
    values = []
    for line in headers.get_all("Cookie"):
        for part in line.split(";"):
            key, sep, value = part.strip().partition("=")
            if sep and key == name:
                values.append(value.strip().strip('"'))
    return values


def _single(headers: Headers, name: str) -> str | None:
    values = headers.get_all(name)
    return values[0] if len(values) == 1 else None


def _is_upgrade(headers: Headers) -> bool:
    """Anything that looks like a WebSocket handshake (whatever viser would make of it)."""
    if headers.get_all("Sec-WebSocket-Key") or headers.get_all("Sec-WebSocket-Version"):
        return True
    return any("websocket" in v.lower() for v in headers.get_all("Upgrade"))


class ConsoleAccess:
    """Sessions and the guard of one console server (thread-safe).

    Args:
        config: Tokens, extra hosts and origins, session lifetime.
        bind_host: The interface the console binds (a specific address is accepted as Host).
    """

    def __init__(self, config: AccessConfig, bind_host: str = "127.0.0.1") -> None:
        self.config = config
        self._bind_host = bind_host
        self.policy = HostPolicy.build(bind_host, config.allowed_hosts, config.allowed_origins)
        self._lock = threading.Lock()
        self._sessions: dict[str, _Session] = {}  # sha256(cookie value) -> session
        self._by_connection: weakref.WeakKeyDictionary[ServerConnection, Operator] = (
            weakref.WeakKeyDictionary())
        self._logins = 0
        self._throttle = LogThrottle()
        self._extra_hosts: set[str] = set()
        self._extra_origins: set[str] = set()

    # -- configuration -------------------------------------------------------------------------
    def allow(self, hosts: Iterable[str] = (), origins: Iterable[str] = ()) -> None:
        """Also accept these Host names and origins from now on (e.g. a proxy in a test)."""
        with self._lock:
            self._extra_hosts.update(hosts)
            self._extra_origins.update(origins)
            self.policy = HostPolicy.build(
                self._bind_host, (*self.config.allowed_hosts, *self._extra_hosts),
                (*self.config.allowed_origins, *self._extra_origins))

    def server(self, **viser_kwargs: object) -> viser.ViserServer:
        """A viser server with this guard in front of everything it answers.

        Raises:
            app.console.viser_guard.ViserHookMissing: the guard cannot be installed.
        """
        return guarded_viser_server(self.check, **viser_kwargs)

    @staticmethod
    def cookie_name(port: int) -> str:
        """The session cookie's name (per port: cookies are shared between the ports of a
        host, and two consoles must not overwrite each other's)."""
        return f"mandible-console-{port}"

    # -- identities ----------------------------------------------------------------------------
    def operator_of(self, connection: ServerConnection | None) -> Operator | None:
        """The operator whose session opened this WebSocket connection."""
        if connection is None:
            return None
        with self._lock:
            return self._by_connection.get(connection)

    def operator_of_client(self, server: viser.ViserServer, client_id: int) -> Operator | None:
        """The operator of a viser client (by its WebSocket connection)."""
        return self.operator_of(live_connection(server, client_id))

    def login(self, token: str) -> Operator | None:
        """A new session's operator for a valid login token, else None (constant time over
        every token)."""
        given = token.encode("utf-8", "surrogateescape")
        name: str | None = None
        own: str | None = None
        if self.config.login_token is not None and secrets.compare_digest(
                given, self.config.login_token.encode()):
            name = ANONYMOUS
        for candidate, person in self.config.named_tokens.items():
            if secrets.compare_digest(given, candidate.encode()):
                name, own = person, candidate
        if name is None:
            return None
        with self._lock:
            self._logins += 1
            return Operator(name, own is not None, own, self._logins)

    def _new_session(self, operator: Operator) -> str:
        value = secrets.token_urlsafe(32)
        key = hashlib.sha256(value.encode()).hexdigest()
        with self._lock:
            if len(self._sessions) >= _MAX_SESSIONS:  # the oldest login goes first
                oldest = min(self._sessions, key=lambda k: self._sessions[k].created)
                del self._sessions[oldest]
            self._sessions[key] = _Session(operator, time.monotonic())
        return value

    def _session(self, headers: Headers, port: int) -> Operator | None:
        now = time.monotonic()
        for value in _cookie_values(headers, self.cookie_name(port)):
            key = hashlib.sha256(value.encode("utf-8", "surrogateescape")).hexdigest()
            with self._lock:
                s = self._sessions.get(key)
                if s is not None and now - s.created > self.config.session_max_age_s:
                    del self._sessions[key]
                    s = None
            if s is not None:
                return s.operator
        return None

    # -- the guard -----------------------------------------------------------------------------
    def check(self, connection: ServerConnection, request: Request,
              viser_http: ProcessRequest | None) -> Response | None:
        """Answer ``request`` (login page, redirect, refusal, viser's file) or return None to
        let an authorised WebSocket handshake go on. Never raises."""
        try:
            return self._check(connection, request, viser_http)
        except Exception as exc:  # bad input must never become a 500 or a traceback
            self._refused(connection, f"bad request ({type(exc).__name__}: {exc})")
            return _text(400, "Bad request.\n")

    def _check(self, connection: ServerConnection, request: Request,
               viser_http: ProcessRequest | None) -> Response | None:
        port = int(connection.local_address[1])
        headers = request.headers
        host = _single(headers, "Host")
        policy = self.policy
        if not policy.host_allowed(host, port):
            self._refused(connection, f"Host {host!r}")
            return _text(403, f"Host {host!r} is not served here: open the address "
                              f"python -m app printed (http://127.0.0.1:{port}/...).\n")
        operator = self._session(headers, port)
        path, _, query = request.path.partition("?")
        if _is_upgrade(headers):
            origin = _single(headers, "Origin")
            if origin is None or not policy.origin_allowed(origin, port):
                self._refused(connection, f"WebSocket from origin {origin!r}")
                return _text(403, f"WebSocket from origin {origin!r} refused.\n")
            if operator is None:
                self._refused(connection, "WebSocket without a session")
                return _text(401, "Log in first: open the console's address with its token.\n")
            with self._lock:
                self._by_connection[connection] = operator
            answer = viser_http(connection, request) if viser_http is not None else None
            if answer is not None:  # viser serves a file after all (e.g. "Upgrade: WebSocket")
                for key, value in _FRAME_HEADERS:
                    answer.headers[key] = value
            return answer
        params = parse_qsl(query, keep_blank_values=True)
        tokens = [v for k, v in params if k == "token"]
        if tokens:
            fresh = self.login(tokens[0]) if len(tokens) == 1 else None
            if fresh is None:
                self._refused(connection, "a login with a wrong token")
                return self._login_page(403, "That token is not valid.")
            log.info("console login: %s (session %d) from %s", fresh.name, fresh.session,
                     _peer(connection))
            rest = urlencode([(k, v) for k, v in params if k != "token"])
            return self._redirect("/" + (f"?{rest}" if rest else ""),
                                  self.cookie_name(port), self._new_session(fresh))
        if operator is None:
            return self._login_page(401, None)
        response = viser_http(connection, request) if viser_http is not None else None
        if response is None:  # viser would upgrade what did not look like a WebSocket
            self._refused(connection, f"an unrecognised upgrade to {path!r}")
            return _text(400, "Bad request.\n")
        for key, value in _FRAME_HEADERS:
            response.headers[key] = value
        return response

    def _refused(self, connection: ServerConnection, what: str) -> None:
        skipped = self._throttle.ready(time.monotonic())
        if skipped is not None:
            log.warning("console refused %s from %s%s", what, _peer(connection),
                        f" ({skipped} more refusals since the last line)" if skipped else "")

    def _redirect(self, location: str, cookie: str, value: str) -> Response:
        headers = Headers([("Location", location),
                           ("Set-Cookie", f"{cookie}={value}; Path=/; HttpOnly; "
                                          "SameSite=Strict"),
                           ("Content-Length", "0"), ("Connection", "close"), *_FRAME_HEADERS])
        return Response(303, "See Other", headers, b"")

    def _login_page(self, status: int, problem: str | None) -> Response:
        who = ("your own token (from the operators' tokens file)" if self.config.named_tokens
               else "the console's token")
        if self.config.named_tokens and self.config.login_token is not None:
            who = "your own token (tokens file) or the console's token"
        problem_html = f'<p class="bad">{html.escape(problem)}</p>' if problem else ""
        body = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Mandible robot console: log in</title>
<style>body{{font-family:sans-serif;max-width:36em;margin:4em auto;line-height:1.5}}
.bad{{color:#b00;font-weight:bold}}input{{width:24em}}</style></head>
<body><h1>Mandible robot console</h1>{problem_html}
<p>This console needs a login. Open the address that <code>python -m app</code> printed
(<code>operator console: http://...:port/?token=...</code>), or enter {who}:</p>
<form method="get" action="/"><input name="token" type="password" autocomplete="off"
 aria-label="Token" autofocus> <button type="submit">Log in</button></form>
</body></html>
""".encode()
        headers = Headers([("Content-Type", "text/html; charset=utf-8"),
                           ("Content-Length", str(len(body))), ("Connection", "close"),
                           ("Content-Security-Policy", "default-src 'none'; style-src "
                            "'unsafe-inline'; form-action 'self'; frame-ancestors 'none'"),
                           *(h for h in _FRAME_HEADERS if h[0] != "Content-Security-Policy")])
        reason = "Unauthorized" if status == 401 else "Forbidden"
        return Response(status, reason, headers, body)


def _text(status: int, text: str) -> Response:
    body = text.encode()
    reason = {400: "Bad Request", 401: "Unauthorized", 403: "Forbidden"}[status]
    headers = Headers([("Content-Type", "text/plain; charset=utf-8"),
                       ("Content-Length", str(len(body))), ("Connection", "close"),
                       *_FRAME_HEADERS])
    return Response(status, reason, headers, body)


def _peer(connection: ServerConnection) -> str:
    try:
        return str(connection.remote_address[0])
    except Exception:
        return "unknown"
