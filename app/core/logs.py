"""Logging set-up for every process of the service (service, control, front door, console).

One format with the process's role, one level for all of them: ``--log-level`` (or
``MANDIBLE_LOG_LEVEL``) at start; the service puts the level in the environment, so the
processes it starts (control, front door, console, planning workers) log at the same level.
Without this, uvicorn configured only its own loggers and the app's info lines (drive
identities, commissioning, front door restarts) were dropped.
"""

from __future__ import annotations

import logging
import os
from typing import Final, Literal

LogLevel = Literal["debug", "info", "warning", "error"]

LEVELS: Final[tuple[LogLevel, ...]] = ("debug", "info", "warning", "error")
"""The accepted levels, lowest first."""

ENV: Final = "MANDIBLE_LOG_LEVEL"
"""The environment variable that carries the level to child processes."""


def level_from_env(default: LogLevel = "info") -> LogLevel:
    """The level in :data:`ENV`, or ``default`` when unset or not one of :data:`LEVELS`."""
    value = os.environ.get(ENV, "").strip().lower()
    return value if value in LEVELS else default


def configure_logging(role: str, level: LogLevel | None = None) -> None:
    """Log to stderr as ``<time> <role> <LEVEL> <logger>: <message>`` at ``level`` (default:
    :func:`level_from_env`), replacing any earlier set-up of the root logger, and export the
    level for the processes started after this."""
    chosen = level or level_from_env()
    os.environ[ENV] = chosen
    logging.basicConfig(level=chosen.upper(), force=True,
                        format=f"%(asctime)s {role} %(levelname)s %(name)s: %(message)s")
