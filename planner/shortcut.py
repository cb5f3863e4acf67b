"""Path post-processing: certified shortcuts and vertex relaxation.

The grid path is a staircase through cell centres. Two passes make it short and smooth, and
every segment they keep is proven free (:mod:`planner.certify`):

1. Greedy shortcut: from each kept waypoint, jump to the farthest later waypoint that a
   straight segment reaches (a bisection over the index; the direct jump to the goal first).
2. Relaxation: move each interior vertex towards the straight line between its neighbours
   (full step, then halves) while both of its segments stay proven free, then drop vertices
   that have become unnecessary. This pulls the path from the grid's cell centres onto the
   true obstacle boundaries, which the grid alone cannot reach.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

SegmentTest = Callable[[np.ndarray, np.ndarray], bool]


def path_length(path: np.ndarray) -> float:
    """Sum of Euclidean joint-space segment lengths of a (N, 2) path [rad]."""
    if len(path) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))


def greedy_shortcut(
    path: np.ndarray, free: SegmentTest, free_ends: SegmentTest | None = None
) -> np.ndarray:
    """Keep the fewest waypoints such that consecutive kept ones are joined by free segments.

    Args:
        path: (N, 2) waypoints [rad]; consecutive waypoints must already be joined freely.
        free: Certified test of a straight segment (a cheap one: it runs O(N log N) times).
        free_ends: Certified test for segments that touch the first or last waypoint (which
            may lie where the cheap test cannot prove anything); defaults to ``free``.

    Returns:
        (K, 2) subsequence of ``path`` with the same first and last waypoint.
    """
    n = len(path)
    if n <= 2:
        return path.copy()
    ends = free_ends or free

    def test(i: int, j: int) -> bool:
        return (ends if i == 0 or j == n - 1 else free)(path[i], path[j])

    keep = [0]
    i = 0
    while i < n - 1:
        if test(i, n - 1):
            j = n - 1
        else:
            # Largest j in (i, n-1) reachable from i; j = i + 1 is reachable by assumption.
            lo, hi = i + 1, n - 2
            while lo < hi:
                mid = (lo + hi + 1) // 2
                if test(i, mid):
                    lo = mid
                else:
                    hi = mid - 1
            j = lo
        keep.append(j)
        i = j
    return path[keep]


def relax(path: np.ndarray, free: SegmentTest, passes: int = 4, tol: float = 1e-5) -> np.ndarray:
    """Tighten a path by moving interior vertices towards their neighbours' chord.

    Args:
        path: (K, 2) waypoints [rad] joined by free segments; the ends never move.
        free: Certified test of a straight segment.
        passes: Upper bound on sweeps over the vertices.
        tol: Stop when a sweep shortens the path by less than this [rad].

    Returns:
        (K', 2) path, K' <= K, no longer than the input and joined by free segments.
    """
    path = np.array(path, dtype=float)
    for _ in range(passes):
        before = path_length(path)
        for k in range(1, len(path) - 1):
            a, v, b = path[k - 1], path[k], path[k + 1]
            ab = b - a
            denom = float(ab @ ab)
            if denom == 0.0:
                target = a
            else:
                t = float(np.clip((v - a) @ ab / denom, 0.0, 1.0))
                target = a + t * ab
            step = target - v
            for alpha in (1.0, 0.5, 0.25):
                cand = v + alpha * step
                if free(a, cand) and free(cand, b):
                    path[k] = cand
                    break
        path = _drop_redundant(path, free)
        if before - path_length(path) < tol:
            break
    return path


def _drop_redundant(path: np.ndarray, free: SegmentTest) -> np.ndarray:
    """Remove interior vertices whose neighbours see each other directly."""
    out = [path[0]]
    k = 1
    while k < len(path) - 1:
        if free(out[-1], path[k + 1]):
            k += 1
            continue
        out.append(path[k])
        k += 1
    out.append(path[-1])
    return np.array(out)
