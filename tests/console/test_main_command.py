"""The README's main command: ``python -m app`` starts the service and the console, prints the
console's address with a generated login token, serves both on loopback, and stops cleanly on
SIGTERM."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
from live_server import free_port

REPO = Path(__file__).resolve().parents[2]


def _reader(stream: object, lines: queue.Queue[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        lines.put(line)


def test_python_m_app_starts_service_and_console_and_stops_on_sigterm(tmp_path: Path) -> None:
    api, ui = free_port(), free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": "main-command-token", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "--port", str(api), "--console-port", str(ui),
         "--data-dir", str(tmp_path)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True).start()
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 90
        console_url = None
        while console_url is None:
            assert time.monotonic() < deadline, "no console address printed:\n" + "".join(seen)
            assert proc.poll() is None, "python -m app exited:\n" + "".join(seen)
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            seen.append(line)
            if "operator console:" in line:
                console_url = line.split("operator console:")[1].strip()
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
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, "".join(seen)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
