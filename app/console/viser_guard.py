"""A check in front of everything viser's server answers: every HTTP request and every
WebSocket handshake of the console.

viser 1.1.1 serves its client page and its WebSocket on one ``websockets`` server, started in
``viser/infra/_infra.py`` as ``websockets.asyncio.server.serve(ws_handler, host, port, ...,
process_request=viser_http_server, ...)``. ``process_request`` sees every request (the page,
any file, the upgrade) with its headers before viser does, and may answer it itself. viser
offers no way to pass one in, so this module gives ``viser.infra._infra`` (that module only:
the real ``websockets`` package is untouched) a stand-in for its ``websockets`` name whose
``asyncio.server.serve`` wraps viser's ``process_request`` in a guard, while a server is being
built through :func:`guarded_viser_server`.

What this relies on (viser pinned to 1.1.1 in pyproject; tests/console/test_access.py fails if
any of it moves):

* ``viser.infra._infra`` looks ``websockets.asyncio.server.serve`` up through its module
  global ``websockets`` when the server starts (in ``ViserServer.__init__``, which waits until
  the port is bound), and passes ``process_request`` as a keyword.
* That ``process_request`` returns None for a WebSocket upgrade (the handshake goes on) and a
  ``Response`` otherwise.

If the serve call does not come through the stand-in, :func:`guarded_viser_server` stops the
server and raises :class:`ViserHookMissing`: the console never runs unguarded.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import viser
import viser.infra._infra as _infra
import websockets
import websockets.asyncio.server as _ws_server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from app.console.errors import ConsoleError

log = logging.getLogger(__name__)

ProcessRequest = Callable[[ServerConnection, Request], Any]
Guard = Callable[[ServerConnection, Request, ProcessRequest | None], Response | None]
"""guard(connection, request, viser's process_request) -> a response, or None to let the
WebSocket handshake go on."""


class ViserHookMissing(ConsoleError, RuntimeError):
    """viser no longer starts its server the way the guard hooks into (an upgrade moved it)."""


class _Pending:
    """The guard of the server being built, and whether viser's serve call picked it up."""

    def __init__(self, guard: Guard) -> None:
        self.guard = guard
        self.hooked = 0


_build_lock = threading.Lock()
_pending: list[_Pending] = []


def _serve(handler: Any, *args: Any, **kwargs: Any) -> Any:
    """``websockets.asyncio.server.serve`` as viser sees it: with the pending guard in front
    of viser's ``process_request``."""
    state = _pending[0] if _pending else None
    if state is None:  # a server not built through guarded_viser_server
        return _ws_server.serve(handler, *args, **kwargs)
    inner: ProcessRequest | None = kwargs.get("process_request")
    guard = state.guard

    def process_request(connection: ServerConnection, request: Request) -> Response | None:
        return guard(connection, request, inner)

    kwargs["process_request"] = process_request
    state.hooked += 1  # once per port viser tries (it moves up when one is busy)
    return _ws_server.serve(handler, *args, **kwargs)


class _Delegate:
    """A read-through view of a module with some attributes replaced."""

    def __init__(self, real: Any, **replaced: Any) -> None:
        self._real = real
        self.__dict__.update(replaced)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


_facade = _Delegate(websockets, asyncio=_Delegate(websockets.asyncio,
                                                  server=_Delegate(_ws_server, serve=_serve)))


def _install() -> None:
    current = getattr(_infra, "websockets", None)
    if current is _facade:
        return
    if current is not websockets:
        raise ViserHookMissing("viser.infra._infra no longer refers to the websockets package "
                               f"as 'websockets' (viser {viser.__version__}); the console's "
                               "access check cannot be installed")
    _infra.websockets = _facade  # type: ignore[assignment]


class _HandshakeLogFilter(logging.Filter):
    """A request websockets cannot parse (a POST, a HEAD, garbage) is one log line, not a
    traceback: it never reaches the guard, and the client gets no answer."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() == "opening handshake failed" and record.exc_info:
            exc = record.exc_info[1]
            cause = exc.__cause__ if exc is not None and exc.__cause__ is not None else exc
            record.msg, record.args = "console refused an unparsable request: %s", (cause,)
            record.exc_info, record.exc_text = None, None
            record.levelno, record.levelname = logging.INFO, "INFO"
        return True


_log_filter = _HandshakeLogFilter()


def guarded_viser_server(guard: Guard, **kwargs: Any) -> viser.ViserServer:
    """``viser.ViserServer(**kwargs)`` with ``guard`` in front of every request it answers.

    Raises:
        ViserHookMissing: the guard could not be put in place (the server is stopped).
    """
    _install()
    logging.getLogger("websockets.server").addFilter(_log_filter)
    state = _Pending(guard)
    with _build_lock:
        _pending[:] = [state]
        try:
            server = viser.ViserServer(**kwargs)
        finally:
            _pending.clear()
    if state.hooked == 0:
        server.stop()
        raise ViserHookMissing(f"viser {viser.__version__} did not start its server through "
                               "websockets.asyncio.server.serve; the console's access check "
                               "cannot be installed, so the console does not start")
    return server


def live_connection(server: viser.ViserServer, client_id: int) -> ServerConnection | None:
    """The WebSocket connection of a viser client (private to viser 1.1.x: the infra server's
    ``_live_connections``, which the tests pin), or None."""
    infra = getattr(server, "_websock_server", None)
    conns = getattr(infra, "_live_connections", None)
    if not isinstance(conns, dict):
        return None
    return conns.get(client_id)
