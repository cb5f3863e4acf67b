"""The CANopen bridge's controlled stop: the path-preserving trajectory-clock step of one period.

See :func:`stop_step`, and the stop in the module docstring of app.bridge.canopen.bridge.
"""

from __future__ import annotations

import numpy as np


def stop_step(times: np.ndarray, positions: np.ndarray, tau: float, c1: np.ndarray,
              c2: np.ndarray, last_step: float, soft: np.ndarray, hard: np.ndarray) -> float:
    """One period of the path-preserving controlled stop: the trajectory-clock step [s].

    The next command is ``c = path(tau + step)``, the linear interpolation of the samples
    (``times`` (K,), ``positions`` (K, n)), so it stays on the planned path. ``c1`` and ``c2``
    are the last two commands; the second difference ``c - 2 c1 + c2`` is the commanded
    acceleration times T**2 (T: the period). Keeping the clock rate (``step = last_step``)
    gives the path's own second difference ``e``; braking adds to it. Returned is the smallest
    step in [0, last_step] (never past the trajectory's end) with, for every joint,
    ``|c - 2 c1 + c2| <= min(hard, |e| + soft)``: braking adds at most ``soft`` (e.g. half the
    acceleration limit times T**2, as SimulatedBridge's stop) to the path's own acceleration,
    and the sum stays within ``hard`` (the limit times T**2). Else the smallest step within
    ``hard``; else ``last_step`` (the path's own acceleration at this rate already exceeds the
    limit, which a feasible trajectory's does not: keep the rate for this period).

    The stop is at rest when the step is 0.0, which happens exactly when ``|c1 - c2|`` is
    within the bound: the last period's velocity can be taken out in one period.

    The path is piecewise linear in the step between the sample times, so each piece gives an
    exact interval of feasible steps; the first non-empty one is taken.
    """
    hi = min(last_step, float(times[-1]) - tau)
    if hi <= 0.0:
        return 0.0
    k0 = int(np.searchsorted(times, tau, side="right"))
    k1 = int(np.searchsorted(times, tau + hi, side="left"))
    knots = np.concatenate(([tau], times[k0:k1], [tau + hi]))
    pts = np.column_stack([np.interp(knots, times, positions[:, j])
                           for j in range(positions.shape[1])])
    g = pts - (2.0 * c1 - c2)  # (m, n): acceleration * T**2 if the next command were there
    own = np.abs(g[-1])  # the path's own, at the current clock rate
    for bound in (np.minimum(hard, own + soft), hard):
        for p in range(len(knots) - 1):
            a, d = g[p], g[p + 1] - g[p]  # g(s) = a + s d on this piece, s in [0, 1]
            lo, up = 0.0, 1.0
            moving = d != 0.0
            if np.any(~moving & (np.abs(a) > bound)):
                continue
            if moving.any():
                s1 = (-bound[moving] - a[moving]) / d[moving]
                s2 = (bound[moving] - a[moving]) / d[moving]
                lo = max(lo, float(np.max(np.minimum(s1, s2))))
                up = min(up, float(np.min(np.maximum(s1, s2))))
            if lo <= up:
                if p == 0 and lo == 0.0:
                    return 0.0
                return min(float(knots[p] - tau) + lo * float(knots[p + 1] - knots[p]), hi)
    return hi
