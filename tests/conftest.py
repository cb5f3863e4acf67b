"""Test-session setup: make the repository root and tests/ importable under plain ``pytest``."""

from __future__ import annotations

import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parent
for _path in (_TESTS.parent, _TESTS):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

import pytest  # noqa: E402

_MARK_RULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    # (marker, what in a test module's source puts its tests under that marker)
    ("browser", ("playwright", "from browser import", "import browser")),
    ("canopen", ("app.bridge.canopen", "canopen_")),
    ("slow", ("live_server", "app_process", "subprocess", "uvicorn", "LiveServer",
              "multiprocessing", "bench_", "import httpx", "websockets", "create_app")),
)
"""Markers by module, so a test is marked from what it uses, not by hand: ``browser`` drives
chromium, ``canopen`` runs the CANopen stack on the virtual bus, ``slow`` starts servers or
processes or drives a server over HTTP; a heavy property test carries ``slow`` itself.
``pytest -m "not slow and not browser and not canopen"`` is the fast loop (the
README's development command); ``bash tools/test.sh`` runs everything."""

_module_marks: dict[str, tuple[str, ...]] = {}


def _marks_of(path: Path) -> tuple[str, ...]:
    key = str(path)
    if key not in _module_marks:
        try:
            text = path.read_text()
        except OSError:
            text = ""
        marks = [m for m, needles in _MARK_RULES if any(n in text for n in needles)]
        if "/canopen/" in key.replace("\\", "/"):
            marks.append("canopen")
        _module_marks[key] = tuple(dict.fromkeys(marks))
    return _module_marks[key]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        for mark in _marks_of(Path(str(item.fspath))):
            item.add_marker(getattr(pytest.mark, mark))
