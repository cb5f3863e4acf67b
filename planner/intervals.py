"""Sets of angles as sorted, disjoint, closed intervals inside [-pi, pi]."""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi
MERGE_TOL = 1e-12  # rad: gaps this small are round-off between arcs that touch, not free space
SEAM_TOL = 1e-9  # rad: ends this close to +-pi are the wrap split (snapped outwards, blocking more)
SLIVER = 1e-9  # rad: narrower results are tangent contacts (0.6 nm of arm motion): dropped
EMPTY = np.empty((0, 2))
FULL = np.array([[-math.pi, math.pi]])


def wrap_angle(x: np.ndarray | float) -> np.ndarray:
    """Wrap angles [rad] into [-pi, pi)."""
    return (np.asarray(x, dtype=float) + math.pi) % TWO_PI - math.pi


def union(intervals: np.ndarray) -> np.ndarray:
    """Merge overlapping or touching closed intervals.

    Args:
        intervals: (k, 2) array of [lo, hi] with lo <= hi, in any order.

    Returns:
        (k', 2) sorted disjoint intervals.
    """
    iv = np.asarray(intervals, dtype=float).reshape(-1, 2)
    if len(iv) == 0:
        return EMPTY.copy()
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    out = [list(iv[0])]
    for lo, hi in iv[1:]:
        if lo <= out[-1][1] + MERGE_TOL:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return np.array(out)


def wrapped_union(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Union of circular arcs [lo, hi] (unwrapped, hi - lo may be up to any size), in [-pi, pi].

    Args:
        lo, hi: (k,) arc bounds [rad] with lo <= hi.

    Returns:
        (k', 2) sorted disjoint intervals inside [-pi, pi]; [[-pi, pi]] for the full circle.
        Arcs with hi < lo, and results narrower than SLIVER (tangent contacts), are dropped.
    """
    lo = np.asarray(lo, dtype=float).ravel()
    hi = np.asarray(hi, dtype=float).ravel()
    keep = hi >= lo
    lo, hi = lo[keep], hi[keep]
    if lo.size == 0:
        return EMPTY.copy()
    if np.any(hi - lo >= TWO_PI):
        return FULL.copy()
    start = wrap_angle(lo)
    end = start + (hi - lo)
    pieces = [np.stack([start, np.minimum(end, math.pi)], axis=1)]
    over = end > math.pi
    if np.any(over):
        pieces.append(np.stack([np.full(over.sum(), -math.pi), end[over] - TWO_PI], axis=1))
    merged = union(np.concatenate(pieces))
    # An arc that ends at the seam must end exactly there, or theta = +-pi would look free.
    merged[merged[:, 0] <= -math.pi + SEAM_TOL, 0] = -math.pi
    merged[merged[:, 1] >= math.pi - SEAM_TOL, 1] = math.pi
    # Isolated tangent contacts (zero width up to round-off) carry no volume: drop them.
    merged = merged[merged[:, 1] - merged[:, 0] > SLIVER]
    if len(merged) == 0:
        return EMPTY.copy()
    if len(merged) == 1 and merged[0, 0] <= -math.pi and merged[0, 1] >= math.pi:
        return FULL.copy()
    return merged


def contains(intervals: np.ndarray, x: np.ndarray | float) -> np.ndarray:
    """True where x [rad] lies in one of the closed intervals (no wrapping)."""
    iv = np.asarray(intervals, dtype=float).reshape(-1, 2)
    x = np.asarray(x, dtype=float)
    if len(iv) == 0:
        return np.zeros(x.shape, dtype=bool)
    return np.any((x[..., None] >= iv[:, 0]) & (x[..., None] <= iv[:, 1]), axis=-1)
