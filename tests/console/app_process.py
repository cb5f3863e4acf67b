"""``python -m app`` in a subprocess for the console tests: start it, read its output on a
thread, and wait for the console address it prints."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _reader(stream: object, seen: list[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        seen.append(line)  # one appending thread; readers copy the list


def start_app(args: Sequence[str], env: dict[str, str]
              ) -> tuple[subprocess.Popen[str], list[str]]:
    """Start ``python -m app ARGS``; (the process, the output lines read so far)."""
    proc = subprocess.Popen([sys.executable, "-m", "app", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    threading.Thread(target=_reader, args=(proc.stdout, seen), daemon=True).start()
    return proc, seen


def wait_console_url(proc: subprocess.Popen[str], seen: list[str], timeout: float) -> str:
    """The address after ``operator console:`` once printed (asserting the process lives)."""
    deadline = time.monotonic() + timeout
    while True:
        for line in list(seen):
            if "operator console:" in line:
                return line.split("operator console:")[1].strip()
        assert time.monotonic() < deadline, "no console address printed:\n" + "".join(seen)
        assert proc.poll() is None, "python -m app exited:\n" + "".join(seen)
        time.sleep(0.1)
