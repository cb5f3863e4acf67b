"""What the benchmarks print about the machine they ran on."""

from __future__ import annotations

import os


def load_average() -> str:
    """The 1/5/15-minute load averages, or '?' where unavailable (timings on a shared machine
    are only comparable at similar load)."""
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "?"
