"""The OpenIGTLink server in a process of its own (started by app.launcher with
``--igtl-port``), so that its FK and its clients never load the service's process."""

from __future__ import annotations

import contextlib
import logging
import os
from multiprocessing.connection import Connection

from app.core.logs import configure_logging
from app.igtl.bridge import IgtlOptions

log = logging.getLogger(__name__)


def _igtl_main(service_url: str, token: str, options: IgtlOptions, conn: Connection) -> None:
    configure_logging("igtl")
    with contextlib.suppress(OSError):  # an ordinary process (the fork server's is raised)
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    from app.igtl.bridge import IgtlBridge

    bridge = IgtlBridge(service_url, token, options)
    try:
        bridge.start()
    except Exception as exc:
        conn.send(("err", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", bridge.port))
    try:
        conn.recv()  # "close", or EOFError when the launcher is gone
    except (EOFError, OSError):
        pass
    finally:
        bridge.stop()


class IgtlProcess:
    """Start the OpenIGTLink server in a child process.

    Raises:
        RuntimeError: it did not start (the message says why).
    """

    def __init__(self, service_url: str, token: str, options: IgtlOptions,
                 timeout_s: float = 60.0) -> None:
        from app.core.processes import PROCESS_CONTEXT

        self._conn, far = PROCESS_CONTEXT.Pipe()
        self._proc = PROCESS_CONTEXT.Process(target=_igtl_main, name="mandible-igtl",
                                             args=(service_url, token, options, far))
        self._proc.start()
        far.close()
        if not self._conn.poll(timeout_s):
            self.close()
            raise RuntimeError(f"the OpenIGTLink server did not start within {timeout_s:g} s")
        try:
            status, value = self._conn.recv()
        except EOFError:
            self.close()
            raise RuntimeError("the OpenIGTLink process exited while starting") from None
        if status != "ok":
            self.close()
            raise RuntimeError(f"the OpenIGTLink server did not start: {value}")
        self.port: int = int(value)

    def close(self) -> None:
        """Stop the server and wait for its process."""
        with contextlib.suppress(OSError, ValueError):
            self._conn.send("close")
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._conn.close()
