"""Certified collision checks of straight joint-space motions.

Between two configurations on a segment q(s) = q0 + s (q1 - q0), s in [0, 1], no point of the
arm moves farther than ``K |s' - s|`` with ``K = R1 |dtheta1| + R2 |dtheta2|``: turning theta1
moves every point about the shoulder (R1 = the arm's reach), turning theta2 moves forearm
points about the elbow (R2 = the forearm's reach). The clearance c(s) is therefore
K-Lipschitz, so a sample with clearance c proves the open stretch of length c / K on either
side free. Samples are added only where two neighbours do not prove the gap between them:
such a gap is split into m equal parts, m (2 to 16) being what its ends' mean clearance would
need, so most segments are settled in two or three rounds of one batched clearance evaluation
each. A segment is accepted only when the whole of [0, 1] is proven, by gaps whose shared end
points are the very samples evaluated. Nothing between samples can be missed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.arm import PlanarArm
from planner.distance import clearance
from planner.grid import OccupancyGrid
from planner.obstacles import Obstacle, obstacle_arrays

_MAX_ROUNDS = 40  # rounds of splitting: a segment still unproven after them is refused
_MAX_SAMPLES = 2048  # per segment: one that needs more (a gap under ~K/4096, e.g. 0.3 mm for a
# 1.2 m sweep) is refused, not assumed; it also bounds the work of grazing segments
_FIRST_SAMPLES = 9  # coarse first pass: a colliding segment is usually refused right there
_SPLIT_MAX = 16  # parts an unproven gap is split into per round (bisection would be 2)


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
        # First pass: _FIRST_SAMPLES evenly spaced samples per segment.
        s = np.linspace(0.0, 1.0, _FIRST_SAMPLES)
        seg = np.repeat(np.arange(count), _FIRST_SAMPLES)
        c = self.clearance(q0[seg] + np.tile(s, count)[:, None] * dq[seg])
        c = c.reshape(count, _FIRST_SAMPLES)
        refused = np.any(c <= 0.0, axis=1)
        used = np.full(count, _FIRST_SAMPLES)
        # The gaps between neighbouring samples still to prove: owner, ends and clearances.
        owner = np.repeat(np.arange(count), _FIRST_SAMPLES - 1)
        s0 = np.tile(s[:-1], count)
        s1 = np.tile(s[1:], count)
        c0 = c[:, :-1].ravel()
        c1 = c[:, 1:].ravel()
        for _ in range(_MAX_ROUNDS):
            # A gap is proven when its ends' clearances cover it (c0 + c1 > K (s1 - s0)).
            open_gap = ~refused[owner] & ~(c0 + c1 > k[owner] * (s1 - s0))
            if not np.any(open_gap):
                return ~refused
            owner, s0, s1, c0, c1 = (x[open_gap] for x in (owner, s0, s1, c0, c1))
            # Split each open gap into m equal parts, m from its ends' mean clearance (what a
            # gap of that clearance would need), 2 <= m <= _SPLIT_MAX. Soundness does not
            # depend on m: a gap counts only once its own ends prove it.
            need = k[owner] * (s1 - s0) / (c0 + c1)
            m = np.minimum(np.maximum(np.ceil(need), 2.0), _SPLIT_MAX).astype(np.int64)
            # New sample at part boundary l = 1 .. m-1 of each gap.
            first = np.cumsum(m - 1) - (m - 1)
            gap = np.repeat(np.arange(len(m)), m - 1)
            part = np.arange(len(gap)) - first[gap] + 1
            s_new = s0[gap] + (s1 - s0)[gap] * (part / m[gap])
            who = owner[gap]
            c_new = self.clearance(q0[who] + s_new[:, None] * dq[who])
            refused |= np.bincount(who[c_new <= 0.0], minlength=count) > 0
            used += np.bincount(who, minlength=count)
            refused |= used > _MAX_SAMPLES  # needs too many samples: refused, not assumed
            # Each gap becomes m sub-gaps; its old ends stay exact (no gap can open by
            # round-off): node l of a gap is s0 (l = 0), the new samples, s1 (l = m).
            n_nodes = m + 1
            start = np.cumsum(n_nodes) - n_nodes
            node_gap = np.repeat(np.arange(len(m)), n_nodes)
            level = np.arange(len(node_gap)) - start[node_gap]
            node_s = np.empty(len(node_gap))
            node_c = np.empty(len(node_gap))
            inner = (level > 0) & (level < m[node_gap])
            node_s[inner] = s_new
            node_c[inner] = c_new
            node_s[start] = s0
            node_c[start] = c0
            node_s[start + m] = s1
            node_c[start + m] = c1
            keep = np.ones(len(node_gap), dtype=bool)
            keep[start + m] = False  # a gap's last node starts no sub-gap
            owner = owner[node_gap[keep]]
            s0, c0 = node_s[keep], node_c[keep]
            idx = np.flatnonzero(keep) + 1
            s1, c1 = node_s[idx], node_c[idx]
        # Segments with gaps still unproven after the last round are refused, never assumed.
        open_gap = ~refused[owner] & ~(c0 + c1 > k[owner] * (s1 - s0))
        return ~refused & ~(np.bincount(owner[open_gap], minlength=count) > 0)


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


def grid_segments_free(grid: OccupancyGrid, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """:func:`grid_segment_free` for many segments at once.

    Args:
        grid: The conservative grid.
        q0, q1: (S, 2) segment end configurations [rad].

    Returns:
        (S,) bool, True where every cell the segment passes through is free (the same cells
        as :func:`grid_segment_free` finds: the segment is cut where it crosses grid lines and
        the cell of each piece's midpoint is tested).
    """
    r = grid.resolution
    u0 = (np.asarray(q0, dtype=float).reshape(-1, 2) - grid.lo) / r  # (S, 2) in cell units
    u1 = (np.asarray(q1, dtype=float).reshape(-1, 2) - grid.lo) / r
    count = len(u0)
    n1, n2 = grid.shape
    top = np.array([n1, n2], dtype=float)
    inside = np.all((np.minimum(u0, u1) >= 0.0) & (np.maximum(u0, u1) <= top), axis=1)
    if count == 0:
        return inside
    # Cut parameters: 0 and 1, and t = (line - a) / (b - a) at every grid line crossed.
    ts = [np.zeros(count), np.ones(count)]
    owners = [np.arange(count), np.arange(count)]
    for axis in (0, 1):
        a, b = u0[:, axis], u1[:, axis]
        first = np.ceil(np.minimum(a, b))
        lines = np.where(inside & (a != b), np.floor(np.maximum(a, b)) - first + 1, 0)
        lines = np.maximum(lines, 0).astype(np.int64)
        who = np.repeat(np.arange(count), lines)
        start = np.cumsum(lines) - lines
        line = first[who] + (np.arange(len(who)) - start[who])
        ts.append(np.clip((line - a[who]) / (b[who] - a[who]), 0.0, 1.0))
        owners.append(who)
    t = np.concatenate(ts)
    who = np.concatenate(owners)
    order = np.lexsort((t, who))
    t, who = t[order], who[order]
    same = (who[:-1] == who[1:]) & (t[1:] > t[:-1])  # equal cuts (a lattice point) are one
    mid = 0.5 * (t[:-1] + t[1:])[same]
    seg = who[:-1][same]
    pts = u0[seg] + mid[:, None] * (u1[seg] - u0[seg])
    i = np.clip(np.floor(pts[:, 0]).astype(np.int64), 0, n1 - 1)
    j = np.clip(np.floor(pts[:, 1]).astype(np.int64), 0, n2 - 1)
    blocked = np.bincount(seg[grid.occupied[i, j]], minlength=count) > 0
    # A segment of zero length has no pieces: its one point's cell decides, as in the scalar test.
    point = np.all(u0 == u1, axis=1)
    if np.any(point & inside):
        k = np.flatnonzero(point & inside)
        pi = np.clip(np.floor(u0[k, 0]).astype(np.int64), 0, n1 - 1)
        pj = np.clip(np.floor(u0[k, 1]).astype(np.int64), 0, n2 - 1)
        blocked[k] |= grid.occupied[pi, pj]
    return inside & ~blocked
