"""Setting a viser input's value from the console's own code, type-checked.

viser 1.1.1 defines the ``value`` setter of ``_GuiInputHandle`` after another method, so mypy
does not join it to the property and reports every ``handle.value = ...`` as an assignment to
a read-only property; at run time it is the ordinary setter (which also coerces numpy arrays).
:func:`set_value` is that assignment, checked for the handle's value type, with the one
``type: ignore`` the console needs for it.
"""

from __future__ import annotations

from typing import TypeVar

# The base of every input handle, the progress bar's included (viser.GuiInputHandle is not
# the progress bar's base); viser is pinned to one release (pyproject.toml), whose base this is.
from viser._gui_handles import _GuiInputHandle

T = TypeVar("T")


def set_value(handle: _GuiInputHandle[T], value: T) -> None:
    """``handle.value = value`` (the browsers see it at once)."""
    handle.value = value  # type: ignore[misc]
