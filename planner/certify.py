"""Certified collision checks of straight joint-space motions.

Between two configurations on a segment q(s) = q0 + s (q1 - q0), s in [0, 1], no point of the
arm moves farther than ``K |s' - s|`` with ``K = R1 |dtheta1| + R2 |dtheta2|``: turning theta1
moves every point about the shoulder (R1 = the arm's reach), turning theta2 moves forearm
points about the elbow (R2 = the forearm's reach). The clearance c(s) is therefore
K-Lipschitz, so a sample with clearance c proves the open stretch of length c / K on either
side free. Samples are added by bisection only where two neighbours do not prove the gap
between them; a segment is accepted only when the whole of [0, 1] is proven. Nothing between
samples can be missed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.arm import PlanarArm
from planner.distance import clearance
from planner.grid import OccupancyGrid
from planner.obstacles import Obstacle, obstacle_arrays

_MAX_ROUNDS = 40  # bisection depth: gaps below 2^-40 of the segment are refused, not assumed
_MAX_SAMPLES = 2048  # per segment: one that needs more (a gap under ~K/4096, e.g. 0.3 mm for a
# 1.2 m sweep) is refused, not assumed; it also bounds the work of grazing segments
_FIRST_SAMPLES = 9  # coarse first pass: a colliding segment is usually refused right there


class SegmentChecker:
    """Exact clearance and certified segment checks for one arm and obstacle set.

    Args:
        arm: The planar arm.
        obstacles: Points and segments in the arm frame.
        margin: Global clearance margin [m] (added to every obstacle radius).
    """

    def __init__(self, arm: PlanarArm, obstacles: Sequence[Obstacle], margin: float = 0.0):
        self.arm = arm
        self.margin = float(margin)
        self._a, self._b, self._r = obstacle_arrays(obstacles)
        self._k1 = arm.reach
        self._k2 = arm.forearm_reach
        self.checks = 0  # number of segment checks run, for statistics

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Signed clearance [m] of configurations q (N, 2) [rad]; collides where <= 0."""
        return clearance(self.arm, self._a, self._b, self._r, q, self.margin)

    def point_free(self, q: np.ndarray) -> bool:
        """True when configuration q (2,) [rad] is collision-free."""
        return bool(self.clearance(np.asarray(q, dtype=float)[None])[0] > 0)

    def segment_free(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """True only when every configuration on the straight segment q0 -> q1 is free.

        Args:
            q0, q1: (2,) configurations [rad].
        """
        return bool(self.segments_free(np.reshape(q0, (1, 2)), np.reshape(q1, (1, 2)))[0])

    def segments_free(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Certify many straight segments at once (one clearance evaluation per round).

        Args:
            q0, q1: (S, 2) segment end configurations [rad].

        Returns:
            (S,) bool, True where every configuration on the segment is proven free.
        """
        q0 = np.asarray(q0, dtype=float).reshape(-1, 2)
        dq = np.asarray(q1, dtype=float).reshape(-1, 2) - q0
        count = len(q0)
        self.checks += count
        if len(self._a) == 0 or count == 0:
            return np.ones(count, dtype=bool)
        k = self._k1 * np.abs(dq[:, 0]) + self._k2 * np.abs(dq[:, 1])  # m per unit of s
        seg = np.repeat(np.arange(count), _FIRST_SAMPLES)
        s = np.tile(np.linspace(0.0, 1.0, _FIRST_SAMPLES), count)
        c = self.clearance(q0[seg] + s[:, None] * dq[seg])
        for _ in range(_MAX_ROUNDS):
            # Refused: a sample collides, or the segment needs too many samples to prove.
            refused = (np.bincount(seg[c <= 0.0], minlength=count) > 0) | (
                np.bincount(seg, minlength=count) > _MAX_SAMPLES
            )
            same = seg[:-1] == seg[1:]
            proven = c[:-1] + c[1:] > k[seg[:-1]] * (s[1:] - s[:-1])
            open_gap = same & ~proven & ~refused[seg[:-1]]
            if not np.any(open_gap):
                return ~refused
            gaps = np.flatnonzero(open_gap)
            mid = 0.5 * (s[gaps] + s[gaps + 1])
            owner = seg[gaps]
            cm = self.clearance(q0[owner] + mid[:, None] * dq[owner])
            s = np.insert(s, gaps + 1, mid)
            c = np.insert(c, gaps + 1, cm)
            seg = np.insert(seg, gaps + 1, owner)
        # Segments still unproven after the last round are refused, never assumed free.
        hit = np.bincount(seg[c <= 0.0], minlength=count) > 0
        same = seg[:-1] == seg[1:]
        proven = c[:-1] + c[1:] > k[seg[:-1]] * (s[1:] - s[:-1])
        unproven = np.bincount(seg[:-1][same & ~proven], minlength=count) > 0
        return ~hit & ~unproven


def grid_segment_free(grid: OccupancyGrid, q0: np.ndarray, q1: np.ndarray) -> bool:
    """True when every grid cell that the segment q0 -> q1 [rad] passes through is free.

    Free cells of the conservative grid are collision-free as closed sets, so this certifies the
    segment too, at the cost of the grid's inflation. The cells are found exactly: the segment is
    cut where it crosses grid lines, and the cell of each piece's midpoint is tested.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    r = grid.resolution
    u0 = (q0 - grid.lo) / r  # in cell units
    u1 = (q1 - grid.lo) / r
    n1, n2 = grid.shape
    if min(u0[0], u1[0]) < 0 or min(u0[1], u1[1]) < 0:
        return False
    if max(u0[0], u1[0]) > n1 or max(u0[1], u1[1]) > n2:
        return False
    ts = [np.array([0.0, 1.0])]
    for axis in (0, 1):
        a, b = u0[axis], u1[axis]
        if a != b:
            lines = np.arange(np.ceil(min(a, b)), np.floor(max(a, b)) + 1)
            ts.append((lines - a) / (b - a))
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    mid = 0.5 * (t[:-1] + t[1:]) if t.size > 1 else t
    pts = u0 + mid[:, None] * (u1 - u0)
    i = np.clip(np.floor(pts[:, 0]).astype(np.int64), 0, n1 - 1)
    j = np.clip(np.floor(pts[:, 1]).astype(np.int64), 0, n2 - 1)
    return not bool(np.any(grid.occupied[i, j]))
