"""The controlled stop (STOP, IEC 60204-1 category 2 at the bridge): one algorithm for every
streaming bridge, SimulatedBridge and CanopenBridge alike.

The planned path was collision-checked; a per-joint stop trajectory was not. So a controlled
stop keeps the command on the path and only slows the trajectory clock down (time-scaling):
each control period :class:`PathStop` advances the clock by the step :func:`stop_step` picks,
and the command is the path at the new clock. It comes to rest when the step is 0.0 (the
command equals the last one: zero commanded velocity).

Why this algorithm (and not the simulator's former one). The simulator used to ramp the clock
rate r from 1 to 0 at a constant rate rho = min_j(f a_j / peak remaining path speed of j): the
braking term |q_j'| rho stays within f a_j, but the path's own acceleration (scaled by r**2)
comes on top, unbounded, so the sum could exceed a joint's limit; and it was a continuous-time
rule the sampled command only approximates. :func:`stop_step` works on what is actually
commanded: it bounds, every period and for every joint, the second difference of the last
three commands, ``|c[k] - 2 c[k-1] + c[k-2]| / T**2``, by the path's own acceleration plus at
most ``f`` of the limit for the braking, and never more than the limit itself. That is exact
for the piecewise-linear command both bridges interpolate (corners included), it is the
acceleration a CSP drive is given, and it brakes as hard as that allows, so it comes to rest
in about v / (f a) (within the former rule's bound 1 / rho when the path's own acceleration
leaves room for the braking). The CANopen bridge has shipped it; the simulator now uses it
too, so a service test on the simulator exercises the stop the drives get.

Units as in :mod:`app.bridge.base`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.bridge.streaming import TrajectoryCursor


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
    acceleration limit times T**2) to the path's own acceleration,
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


@dataclass
class PathStop:
    """One controlled stop of a running trajectory, period by period (mutated only under the
    bridge lock).

    Attributes:
        soft: (n,) the braking's share of the second difference per period [m or rad]
            (``stop_accel_fraction * acceleration limit * T**2``).
        hard: (n,) the whole second difference's bound per period [m or rad] (the limit
            times T**2).
        c1: (n,) the last command [m or rad].
        c2: (n,) the command before it.
        step: The trajectory-clock step [s] that led to c1.
        at_rest: The last command equalled the one before (zero commanded velocity).
    """

    soft: np.ndarray
    hard: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    step: float
    at_rest: bool = False

    @classmethod
    def begin(cls, cursor: TrajectoryCursor, accel: np.ndarray, fraction: float,
              period: float, last: tuple[np.ndarray, np.ndarray, float] | None = None
              ) -> PathStop:
        """The stop of ``cursor`` from now on.

        Args:
            cursor: The running trajectory (its clock ``tau`` is where the stop begins).
            accel: (n,) acceleration limits of its joints [m/s**2 or rad/s**2].
            fraction: Share (0, 1] of the limit the braking may add.
            period: The control period T [s].
            last: (c1, c2, step) as commanded: the last two commands and the clock step that
                led to the last one (the CANopen bridge's CSP stream). None: the cursor ran at
                the nominal clock rate up to ``tau`` (the simulator, whose ticks are not all
                one period apart): c1 at tau, c2 one period (or back to the start) earlier.
                A step over one period (a catch-up after a stall) is not a velocity: it is
                taken as one period, from c1 back along the path.
        """
        bound = np.asarray(accel, dtype=float) * period ** 2
        t0 = float(cursor.times[0])
        if last is None:
            step = min(period, cursor.tau - t0)
            c1 = cursor.command()
            c2 = cursor.command(cursor.tau - step)
        else:
            c1, c2, step = last[0].copy(), last[1].copy(), float(last[2])
            if step > period:
                step = period
                c2 = cursor.command(max(cursor.tau - step, t0))
        return cls(bound * fraction, bound, c1, c2, step)

    def advance(self, cursor: TrajectoryCursor) -> np.ndarray:
        """One control period of the stop: moves ``cursor.tau`` on by the step of
        :func:`stop_step` and returns the command there, (n,) [m or rad], on the path."""
        step = stop_step(cursor.times, cursor.positions, cursor.tau, self.c1, self.c2,
                         self.step, self.soft, self.hard)
        cursor.tau = min(cursor.tau + step, cursor.end)
        cmd = cursor.command()
        self.c2, self.c1 = self.c1, cmd.copy()
        self.step = step
        self.at_rest = step == 0.0
        return cmd
