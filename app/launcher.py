"""Run the motion service and, unless told not to, the operator console (in its own process).

The service is uvicorn serving :func:`app.main.create_app` (in a thread; its lifespan starts
the control process and the planning workers); the console runs in a process of its own
(app.console.process) and is a client of the service over HTTP and its telemetry WebSocket on
loopback, exactly as a console on another machine would be, with the token the service
resolved at start-up. The console's address is printed with its login token
(app.console.access); the service then also accepts WebSockets from the console's origins.
Ctrl-C or SIGTERM
stop both: the console first (it stops any motion it leads by no longer renewing the lease),
then the service, which halts the robot in its lifespan.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from app.api.access import allow_console
from app.console.access import AccessConfig, login_url
from app.console.console import ConsoleOptions
from app.core.config import Settings, resolve_console_token
from app.core.logs import configure_logging
from app.errors import AppError
from app.main import create_app
from app.server import build_server


class StartupFailed(AppError, RuntimeError):
    """The service did not come up (bad settings, busy port, bridge refused)."""


def _loopback(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "", "::") else host


def run(settings: Settings, console: ConsoleOptions | None,
        ready: threading.Event | None = None, stop: threading.Event | None = None) -> None:
    """Serve until interrupted (or until ``stop`` is set).

    Args:
        settings: Service settings.
        console: Console options, or None for the service alone.
        ready: Set once everything is up (tests).
        stop: Set it to shut down (tests); SIGINT/SIGTERM also do when run in the main thread.

    Raises:
        StartupFailed: the service did not start.
    """
    configure_logging("service", settings.log_level)
    login_token: str | None = None
    if console is not None:
        try:  # before anything starts: a bad console token file fails fast
            login_token, _ = resolve_console_token(settings, settings.tokens_file is not None)
        except ValueError as exc:
            raise StartupFailed(str(exc)) from None
    app = create_app(settings)
    server = build_server(app, settings.host, settings.port, settings.limits(),
                          log_level=settings.log_level,
                          front_door=settings.front_door)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60.0
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise StartupFailed("the motion service did not start (see the log above)")
        time.sleep(0.02)
    url = f"http://{_loopback(settings.host)}:{settings.port}"
    print(f"mandible motion service: {url}  (API docs {url}/docs)", flush=True)
    print(f"mandible data directory (audit log, keep-out zones): "
          f"{settings.data_dir.resolve()}", flush=True)
    operator = None
    igtl = None
    try:
        if settings.igtl_port is not None:
            from app.igtl.bridge import IgtlOptions
            from app.igtl.process import IgtlProcess

            try:
                igtl = IgtlProcess(url, app.state.token, IgtlOptions(
                    host=settings.igtl_host, port=settings.igtl_port,
                    rate_hz=settings.igtl_rate_hz))
            except RuntimeError as exc:
                raise StartupFailed(str(exc)) from None
            print(f"mandible OpenIGTLink server: {settings.igtl_host}:{igtl.port}", flush=True)
        if console is not None:
            from app.console.process import ConsoleProcess

            try:
                access = AccessConfig(login_token, dict(app.state.named_tokens),
                                      settings.allowed_hosts, settings.allowed_origins)
                operator = ConsoleProcess(url, app.state.token, console, access)
            except (RuntimeError, ValueError) as exc:
                raise StartupFailed(str(exc)) from None
            allow_console(app, operator.url, console.host)
            how = "" if login_token else "  (log in with your own token from the tokens file)"
            print(f"mandible operator console: {login_url(operator.url, login_token)}{how}",
                  flush=True)
        if ready is not None:
            ready.set()
        while not stop.wait(0.2):
            if not thread.is_alive():
                print("mandible motion service stopped unexpectedly", file=sys.stderr)
                break
    finally:
        if operator is not None:
            operator.close()
        if igtl is not None:
            igtl.close()
        server.should_exit = True
        thread.join(timeout=15.0)
