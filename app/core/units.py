"""Unit conversions for the user-facing boundaries: the HTTP answers (app.api.convert) and the
audit records the service writes.

SI inside (m, rad, s); degrees and millimetres only outside, in names ending ``_deg`` / ``_mm``.
"""

from __future__ import annotations

import math

CHOSEN_DECIMALS = 9
"""Decimals a chosen figure keeps on its way back from SI (1e-9 mm = 1 pm, 1e-9 deg)."""


def mm(metres: float) -> float:
    """A length [m] in millimetres."""
    return float(metres) * 1e3


def deg(radians: float) -> float:
    """An angle [rad] in degrees."""
    return math.degrees(float(radians))


def chosen_mm(metres: float) -> float:
    """A figure that was chosen in millimetres (a clearance rung, the 0.01 mm envelope floor, the
    margin a request asked for), back from metres.

    ``x / 1e3 * 1e3`` is not always ``x`` in floating point (3.97 comes back as
    3.9700000000000006); rounding to :data:`CHOSEN_DECIMALS` gives back every figure with up to
    nine decimals exactly.
    """
    return round(float(metres) * 1e3, CHOSEN_DECIMALS)


def chosen_deg(radians: float) -> float:
    """A figure that was chosen in degrees (the planner's grid resolution), back from radians
    (rounded as :func:`chosen_mm`)."""
    return round(math.degrees(float(radians)), CHOSEN_DECIMALS)
