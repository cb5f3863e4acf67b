"""The real service in a thread of this process: uvicorn serving create_app() on a free port.

For integration tests, benchmarks and examples: the caller can also reach the simulated robot
behind the API (e.g. move an arm "by hand" to make a plan stale). Bound to 127.0.0.1.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from websockets.sync.client import ClientConnection, connect

from app.core.config import Settings
from app.main import create_app
from app.server import build_server
from app.service.options import ServiceOptions


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """uvicorn serving create_app() in a background thread, with an httpx client
    (``service_options``: the motion service's options, the defaults when None)."""

    def __init__(self, data_dir: Path, token: str, lease_timeout_s: float = 60.0,
                 service_options: ServiceOptions | None = None, **settings: Any) -> None:
        self.port = free_port()
        # This service shares the test process's interpreter with the tests' own work (mesh
        # oracles, hypothesis): on a loaded machine its heartbeat thread can miss the product's
        # 0.5 s, and the control process then stops the motion, which is right for a service
        # but not what these tests test. A test of the supervision passes its own value.
        settings.setdefault("service_heartbeat_timeout_s", 3.0)
        self.settings = Settings(data_dir=data_dir, token=token, port=self.port,
                                 lease_timeout_s=lease_timeout_s, **settings)
        self.app = create_app(self.settings, service_options)
        self.server = build_server(self.app, "127.0.0.1", self.port, self.settings.limits(),
                                   log_level="warning")
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 15
        while not self.server.started:
            if time.monotonic() > deadline:
                raise RuntimeError("the service did not start within 15 s")
            if not self.thread.is_alive():
                raise RuntimeError("the service's thread died while starting")
            time.sleep(0.02)
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/api/telemetry"
        self.client = httpx.Client(base_url=self.url, timeout=30)

    def ws(self, token: str | None = None) -> ClientConnection:
        """A telemetry WebSocket connection (with ``token`` on the handshake: lease renewals
        on it are that token's)."""
        headers = {"X-Client": "pytest-ws"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        return connect(self.ws_url, additional_headers=headers, open_timeout=10)

    def stop(self) -> None:
        """Shut the server down and wait for its thread."""
        self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=10)
        if self.thread.is_alive():
            raise RuntimeError("the service's thread did not end within 10 s")
