"""Fixtures of the console tests: the real motion service, the console, Debian's chromium."""

from __future__ import annotations

import sys
from pathlib import Path

_APP_TESTS = Path(__file__).resolve().parents[1] / "app"
if str(_APP_TESTS) not in sys.path:  # live_server.py: uvicorn serving the app on a free port
    sys.path.insert(0, str(_APP_TESTS))
