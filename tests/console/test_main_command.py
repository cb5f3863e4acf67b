"""The README's main command: ``python -m app`` starts the service and the console, prints the
console's address with a generated login token, serves both on loopback, and stops cleanly on
SIGTERM."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
from app_process import start_app, wait_console_url
from live_server import free_port


def test_python_m_app_starts_service_and_console_and_stops_on_sigterm(tmp_path: Path) -> None:
    api, ui = free_port(), free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": "main-command-token", "PYTHONUNBUFFERED": "1"}
    env.pop("MANDIBLE_LOG_LEVEL", None)  # the default level, whatever the caller's shell has
    proc, seen = start_app(["--port", str(api), "--console-port", str(ui),
                            "--data-dir", str(tmp_path)], env)
    try:
        console_url = wait_console_url(proc, seen, 90)
        base, _, token = console_url.partition("?token=")
        assert base == f"http://127.0.0.1:{ui}/" and len(token) >= 32  # generated, printed
        assert "".join(seen).count(token) == 1  # once
        assert httpx.get(base, timeout=10).status_code == 401  # the login page
        login = httpx.get(console_url, timeout=10)
        assert login.status_code == 303 and login.headers["location"] == "/"
        cookie = login.headers["set-cookie"].split(";")[0]
        page = httpx.get(base, headers={"Cookie": cookie}, timeout=10)
        assert page.status_code == 200 and "<html" in page.text.lower()
        st = httpx.get(f"http://127.0.0.1:{api}/api/state", timeout=10).json()
        assert st["state"] == "IDLE" and len(st["positions"]) == 18
        out = "".join(seen)
        # Where the audit log goes is said at start; every process logs at the default level
        # (before app.core.logs, the app's info lines under uvicorn were dropped).
        assert f"mandible data directory (audit log, keep-out zones): {tmp_path}" in out, out
        for role in ("service", "control", "console"):
            assert f" {role} INFO " in out, (role, out)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, "".join(seen)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_log_level_flag_reaches_every_process(tmp_path: Path) -> None:
    api = free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": "main-command-token", "PYTHONUNBUFFERED": "1"}
    proc, seen = start_app(["--no-console", "--port", str(api), "--data-dir", str(tmp_path),
                            "--log-level", "warning"], env)
    try:
        deadline = time.monotonic() + 90
        while "mandible data directory" not in "".join(seen):
            assert time.monotonic() < deadline and proc.poll() is None, "".join(seen)
            time.sleep(0.1)
        assert httpx.get(f"http://127.0.0.1:{api}/api/state", timeout=10).status_code == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, "".join(seen)
        assert " INFO " not in "".join(seen), "".join(seen)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
