"""The application's exception root.

Every error class of ``app`` derives from :class:`AppError`, which derives from the project's
root, ``planner.errors.MandibleError`` (the planner is the lowest layer, so the root lives
there). Each package keeps its own exceptions (``app.service.errors``, ``app.bridge.errors``,
``app.control.errors``, ...). None of them carries an HTTP status: ``app.api.errors`` maps
exception classes to HTTP answers, in one table.
"""

from __future__ import annotations

from planner.errors import MandibleError


class AppError(MandibleError):
    """Root of every error raised by the app package."""
