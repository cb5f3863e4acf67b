"""The arms' colours: one palette for the URDF (the 3D view) and the console's C-space map.

RGB in [0, 1]. Left orange, middle blue, right green: the colours the 3D view has always shown.
The console's map colours each arm's obstacle cells with the same colour (issue 13 defect 8:
the map had left blue and right orange while the 3D view showed left orange).
"""

from __future__ import annotations

from collections.abc import Mapping

ARM_COLOURS: Mapping[str, tuple[float, float, float]] = {
    "middle": (0.20, 0.45, 0.80),  # blue
    "left": (0.85, 0.45, 0.15),  # orange
    "right": (0.25, 0.65, 0.30),  # green
}
"""Arm name -> RGB in [0, 1]."""


def rgb8(colour: tuple[float, float, float]) -> tuple[int, int, int]:
    """An RGB colour in [0, 1] as 0-255 integers (rounded, clamped)."""
    r, g, b = (round(min(max(float(c), 0.0), 1.0) * 255.0) for c in colour)
    return (r, g, b)
