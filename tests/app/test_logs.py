"""app.core.logs and the default data directory (app.core.config)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from app.core import logs
from app.core.config import Settings, default_data_dir

_REPO = Path(__file__).resolve().parents[2]


def test_configure_logging_sets_the_level_and_exports_it(monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    # setenv first: monkeypatch then restores the variable (configure_logging writes
    # os.environ itself, and a "warning" left there silenced every later `python -m app`).
    monkeypatch.setenv(logs.ENV, "info")
    try:
        logs.configure_logging("test", "warning")
        assert logging.getLogger().level == logging.WARNING
        assert logs.level_from_env() == "warning"  # what child processes will read
        logs.configure_logging("child")  # a child: the level from the environment
        assert logging.getLogger().level == logging.WARNING
    finally:
        logging.basicConfig(level=logging.WARNING, force=True)


@pytest.mark.parametrize("value", ["", "verbose", "DEBUGGING"])
def test_an_unknown_level_in_the_environment_falls_back(monkeypatch: pytest.MonkeyPatch,
                                                        value: str) -> None:
    monkeypatch.setenv(logs.ENV, value)
    assert logs.level_from_env() == "info"


def test_settings_refuse_an_unknown_level() -> None:
    with pytest.raises(ValueError, match="log_level"):
        Settings(log_level="loud")  # type: ignore[arg-type]


def test_default_data_dir_is_outside_the_source_tree(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path) -> None:
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.chdir(_REPO)  # started from the clone, as the README does
    d = Settings().data_dir.resolve()
    assert _REPO not in d.parents and d != _REPO
    assert d == Path.home().resolve() / ".local" / "share" / "mandible-robot"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_data_dir() == tmp_path / "mandible-robot"
