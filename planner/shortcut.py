"""Path post-processing: certified shortcuts and vertex relaxation.

The grid path is a staircase through cell centres. Two passes make it short and smooth, and
every segment they keep is proven free (:mod:`planner.certify`):

1. Greedy shortcut: from each kept waypoint, jump to the farthest later waypoint that a
   straight segment reaches (the direct jump to the goal first, then a bisection over the
   index with the cheap grid test; from the exact start, a batch of exact tests).
2. Relaxation: move each interior vertex towards the straight line between its neighbours
   (full step, then halves) while both of its segments stay proven free, then drop vertices
   that have become unnecessary. This pulls the path from the grid's cell centres onto the
   true obstacle boundaries, which the grid alone cannot reach.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

SegmentTest = Callable[[np.ndarray, np.ndarray], bool]
BatchTest = Callable[[np.ndarray, np.ndarray], np.ndarray]

_START_FAN = 48  # later waypoints tried at once from the exact start


def path_length(path: np.ndarray) -> float:
    """Sum of Euclidean joint-space segment lengths of a (N, 2) path [rad]."""
    if len(path) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))


def greedy_shortcut(path: np.ndarray, free: SegmentTest, free_many: BatchTest) -> np.ndarray:
    """Keep few waypoints such that consecutive kept ones are joined by free segments.

    Args:
        path: (N, 2) waypoints [rad]; consecutive waypoints must already be joined freely.
        free: Cheap certified test of one segment (runs O(K log N) times): may refuse segments
            that are free, never accepts one that is not.
        free_many: Exact batched certified test, used for the jumps from the first waypoint
            (which may lie where the cheap test proves nothing) and for jumps to the last.

    Returns:
        (K, 2) subsequence of ``path`` with the same first and last waypoint.
    """
    n = len(path)
    if n <= 2:
        return path.copy()
    # From the exact start: try a spread of later waypoints at once, keep the farthest.
    cand = np.unique(np.linspace(1, n - 1, min(n - 1, _START_FAN)).round().astype(np.int64))
    ok = free_many(np.repeat(path[:1], len(cand), axis=0), path[cand])
    i = int(cand[ok].max()) if np.any(ok) else 1
    keep = [0, i]
    while i < n - 1:
        last = path[n - 1]
        if free(path[i], last) or bool(free_many(path[i : i + 1], last[None])[0]):
            j = n - 1
        else:
            # Largest j in (i, n-1) reachable from i; j = i + 1 is reachable by assumption.
            lo, hi = i + 1, n - 2
            while lo < hi:
                mid = (lo + hi + 1) // 2
                if free(path[i], path[mid]):
                    lo = mid
                else:
                    hi = mid - 1
            j = lo
        keep.append(j)
        i = j
    return path[keep]


def relax(
    path: np.ndarray,
    free_many: BatchTest,
    passes: int = 2,
    tol: float = 1e-5,
    alphas: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125),
) -> np.ndarray:
    """Tighten a path by moving interior vertices towards their neighbours' chord.

    Alternate vertices move together (odd, then even), so each move is checked against
    neighbours that stay put; every vertex tries the full step and its halves in one batch.

    Args:
        path: (K, 2) waypoints [rad] joined by free segments; the ends never move.
        free_many: Exact batched certified segment test.
        passes: Upper bound on sweeps over the vertices.
        tol: Stop when a sweep shortens the path by less than this [rad].
        alphas: Fractions of the step to the chord that each vertex tries, largest first.

    Returns:
        (K', 2) path, K' <= K, no longer than the input and joined by free segments.
    """
    path = np.array(path, dtype=float)
    steps = np.asarray(alphas, dtype=float)
    for _ in range(passes):
        before = path_length(path)
        for parity in (1, 2):
            ks = np.arange(parity, len(path) - 1, 2)
            if ks.size == 0:
                continue
            a, v, b = path[ks - 1], path[ks], path[ks + 1]
            ab = b - a
            denom = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
            t = np.clip(np.sum((v - a) * ab, axis=1) / denom, 0.0, 1.0)
            step = a + t[:, None] * ab - v
            cand = v[None] + steps[:, None, None] * step[None]  # (alphas, K, 2)
            na = len(steps)
            flat = cand.reshape(-1, 2)
            a_rep = np.tile(a, (na, 1))
            b_rep = np.tile(b, (na, 1))
            ok = free_many(np.vstack([a_rep, flat]), np.vstack([flat, b_rep]))
            ok = (ok[: len(flat)] & ok[len(flat) :]).reshape(na, len(ks))
            best = np.argmax(ok, axis=0)
            moved = ok[best, np.arange(len(ks))]
            path[ks[moved]] = cand[best[moved], np.flatnonzero(moved)]
        path = drop_redundant(path, free_many)
        if before - path_length(path) < tol:
            break
    return path


def drop_redundant(path: np.ndarray, free_many: BatchTest) -> np.ndarray:
    """Remove interior vertices whose two neighbours are joined by a free segment."""
    path = np.array(path, dtype=float)
    while len(path) > 2:
        ks = np.arange(1, len(path) - 1)
        ok = free_many(path[ks - 1], path[ks + 1])
        chosen: list[int] = []
        for k in ks[ok]:
            if not chosen or k - chosen[-1] > 1:  # non-adjacent removals stay independent
                chosen.append(int(k))
        if not chosen:
            break
        path = np.delete(path, chosen, axis=0)
    return path
