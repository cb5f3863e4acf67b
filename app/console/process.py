"""ConsoleProcess: the operator console in a process of its own.

The console is a client of the motion service over HTTP and WebSocket like any other; in its
own process its viser server, GUI callbacks and heatmap computations never compete with the
service for an interpreter, so no amount of console work delays a stop. The process exits when
told to, or when its parent's pipe closes (the launcher died).
"""

from __future__ import annotations

import logging
import os
from multiprocessing.connection import Connection

from app.console.access import AccessConfig
from app.console.console import ConsoleOptions
from app.core.logs import configure_logging

log = logging.getLogger(__name__)


def _console_main(service_url: str, token: str, options: ConsoleOptions,
                  access: AccessConfig, conn: Connection) -> None:
    configure_logging("console")
    try:  # an ordinary process: the fork server inherited the service's raised priority
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass
    from app.console.launch import start_console

    try:
        console = start_console(service_url, token, options, access)
    except Exception as exc:  # e.g. the service is unreachable, the port is taken
        conn.send(("err", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", console.url))
    try:
        conn.recv()  # "close", or EOFError when the launcher is gone
    except (EOFError, OSError):
        pass
    finally:
        console.close()


class ConsoleProcess:
    """Start the console (``app.console.launch.start_console``) in a child process.

    Args:
        service_url: The motion service, ``http://host:port``.
        token: Its bearer token.
        options: Console options.
        access: Who may log in (tokens, extra hosts and origins).
        timeout_s: Longest wait for the console to come up [s].

    Raises:
        RuntimeError: the console did not start (the message says why).
    """

    def __init__(self, service_url: str, token: str, options: ConsoleOptions,
                 access: AccessConfig, timeout_s: float = 90.0) -> None:
        from app.core.processes import PROCESS_CONTEXT  # the shared fork server

        self._conn, far = PROCESS_CONTEXT.Pipe()
        self._proc = PROCESS_CONTEXT.Process(target=_console_main, name="mandible-console",
                                      args=(service_url, token, options, access, far))
        self._proc.start()
        far.close()
        if not self._conn.poll(timeout_s):
            self.close()
            raise RuntimeError(f"the console did not start within {timeout_s:g} s")
        try:
            status, value = self._conn.recv()
        except EOFError:
            self.close()
            raise RuntimeError("the console process exited while starting") from None
        if status != "ok":
            self.close()
            raise RuntimeError(f"the console did not start: {value}")
        self.url: str = value  # without the login token

    def close(self) -> None:
        """Stop the console and wait for its process."""
        try:
            self._conn.send("close")
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._conn.close()
