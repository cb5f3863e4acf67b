"""The console's exception root.

:class:`ConsoleError` derives from ``app.errors.AppError``, so the console's errors sit in the
project's one tree (``planner.errors.MandibleError``). Each module keeps its own subclasses:
``service_client`` (the service refused or is unreachable), ``control`` (not the controlling
browser), ``surgical_procedure`` (a bad procedure file), ``viser_guard`` (viser's hook point
moved). None is answered over HTTP: the console shows them in the browser.
"""

from __future__ import annotations

from app.errors import AppError


class ConsoleError(AppError):
    """Root of every error raised by the operator console (app.console)."""
