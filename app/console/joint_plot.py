"""The joint plot's look: planned against executed J2 and J3 [deg] over time [s] (the paper's
Fig. 14), a uPlot chart in the map panel.

Its legend names each series with numbers (issue 13 defect 10: the legend's values always
read "--"): uPlot's live legend shows the values under the mouse and "--" without one, so the
legend is not live, and each label carries its series' own figures instead (the planned
series from -> to, the executed one where it is now). A fixed top padding leaves room for the
top tick's label (uPlot's default in viser is no top padding: the label was cut in half).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from viser.uplot import Legend, Scale, Series

PLOT_PADDING_PX = (14, 24, 0, 0)
"""uPlot padding (top, right, bottom, left) [CSS px]: the top leaves room for half a tick
label (12 px font)."""
PLOT_LEGEND: Legend = {"live": False}
"""uPlot legend options: labels only (with numbers), no "--" value cells."""
PLOT_SCALES_EMPTY: dict[str, Scale] = {"x": {"time": False}}

_STYLE: dict[str, dict[str, Any]] = {
    "J2 planned": {"stroke": "#1f77b4", "dash": [6, 4]},
    "J3 planned": {"stroke": "#ff7f0e", "dash": [6, 4]},
    "J2 executed": {"stroke": "#1f77b4", "width": 2},
    "J3 executed": {"stroke": "#ff7f0e", "width": 2},
}


def _planned(name: str, q_deg: np.ndarray | None) -> str:
    if q_deg is None or not np.isfinite(q_deg).any():
        return f"{name}: no plan"
    q = q_deg[np.isfinite(q_deg)]
    return f"{name} {q[0]:.1f} -> {q[-1]:.1f} deg"


def _executed(name: str, q_deg: np.ndarray | None) -> str:
    if q_deg is None or not np.isfinite(q_deg).any():
        return f"{name}: not yet"
    return f"{name} {q_deg[np.isfinite(q_deg)][-1]:.1f} deg"


def plot_series(j2: np.ndarray | None = None, j3: np.ndarray | None = None,
                e2: np.ndarray | None = None, e3: np.ndarray | None = None
                ) -> tuple[Series, ...]:
    """The chart's series (x first), each label with its figures [deg]: planned J2, J3 and
    executed J2, J3 (NaN where not reached yet; None: no such series on screen)."""
    labels = (_planned("J2 planned", j2), _planned("J3 planned", j3),
              _executed("J2 executed", e2), _executed("J3 executed", e3))
    return (Series(label="t [s]"),
            *(cast(Series, {"label": text, **style})
              for text, style in zip(labels, _STYLE.values(), strict=True)))


def plot_frame(times: np.ndarray, q: np.ndarray, executed: np.ndarray
               ) -> tuple[dict[str, Scale], tuple[Series, ...], tuple[np.ndarray, ...]]:
    """The chart's (scales, series, data) for a plan and what has run of it.

    Args:
        times: (K,) the plan's sample times [s].
        q: (K, 2) its J2, J3 [rad].
        executed: (M, 3) rows (t [s], J2 [rad], J3 [rad]) of the motion so far (M may be 0).

    The executed series are the executed joints at the plan's times reached so far (NaN
    after); uPlot cannot auto-range over NaN, so the y range is fixed around all four.
    """
    t = np.asarray(times, dtype=float)
    j2, j3 = np.degrees(q[:, 0]), np.degrees(q[:, 1])
    e2 = np.full_like(t, np.nan)
    e3 = np.full_like(t, np.nan)
    ex = np.asarray(executed, dtype=float).reshape(-1, 3)
    if len(ex) >= 2:
        reached = t <= ex[-1, 0]
        e2[reached] = np.degrees(np.interp(t[reached], ex[:, 0], ex[:, 1]))
        e3[reached] = np.degrees(np.interp(t[reached], ex[:, 0], ex[:, 2]))
    shown = np.concatenate([j2, j3, e2[np.isfinite(e2)], e3[np.isfinite(e3)]])
    lo, hi = float(shown.min()), float(shown.max())
    pad = max(5.0, 0.05 * (hi - lo))
    scales: dict[str, Scale] = {"x": {"time": False, "range": (0.0, float(t[-1]))},
                                "y": {"range": (lo - pad, hi + pad)}}
    return scales, plot_series(j2, j3, e2, e3), (t, j2, j3, e2, e3)
