"""Path post-processing: certified shortcuts and vertex relaxation.

The grid path is a staircase through cell centres. Two passes make it short and smooth, and
every segment they keep is proven free (:mod:`planner.certify`):

1. Greedy shortcut: from each kept waypoint, jump to a far later waypoint that a straight
   segment reaches (batches of the cheap grid test: a spread of candidates, then the
   waypoints up to the next candidate; from the exact start and to the exact goal, one batch
   of exact tests each).
2. Relaxation: move each interior vertex towards the straight line between its neighbours
   (full step, then halves) while both of its segments stay proven free, or drop it where its
   neighbours see each other (tested in the same batch). This pulls the path from the grid's
   cell centres onto the true obstacle boundaries, which the grid alone cannot reach.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

BatchTest = Callable[[np.ndarray, np.ndarray], np.ndarray]

_START_FAN = 48  # later waypoints tried at once from the exact start (earlier ones to the goal)
_SPREAD = 32  # waypoints tried at once in the first round of each grid jump
_EXACT_FAN = 12  # of the start's (goal's) candidates beyond the grid's best, tried exactly


def path_length(path: np.ndarray) -> float:
    """Sum of Euclidean joint-space segment lengths of a (N, 2) path [rad]."""
    if len(path) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))


def greedy_shortcut(path: np.ndarray, free: BatchTest, free_many: BatchTest) -> np.ndarray:
    """Keep few waypoints such that consecutive kept ones are joined by free segments.

    Args:
        path: (N, 2) waypoints [rad]; consecutive waypoints must already be joined freely.
        free: Cheap batched certified test (the grid's): may refuse segments that are free,
            never accepts one that is not.
        free_many: Exact batched certified test, for the jumps from the first waypoint and to
            the last (which may lie where the cheap test proves nothing).

    Returns:
        (K, 2) subsequence of ``path`` with the same first and last waypoint.
    """
    n = len(path)
    if n <= 2:
        return path.copy()
    # From the exact start: a spread of later waypoints, the cheap test for all of them and the
    # exact one for a few beyond the farthest that passed; keep the farthest. To the exact
    # goal: the same from a spread of earlier waypoints, keep the earliest.
    cand = np.unique(np.linspace(1, n - 1, min(n - 1, _START_FAN)).round().astype(np.int64))
    i = _fan(path[0], path[cand], cand, free, free_many, farthest=True)
    i = max(i, 1)
    keep = [0, i]
    if i == n - 1:
        return path[keep]
    back = np.unique(np.linspace(i, n - 2, min(n - 1 - i, _START_FAN)).round().astype(np.int64))
    end = _fan(path[-1], path[back], back, free, free_many, farthest=False)
    end = n - 2 if end < 0 else end
    while i < end:
        keep.append(_farthest(path, i, end, free))
        i = keep[-1]
    keep.append(n - 1)
    return path[keep]


def _fan(
    q: np.ndarray, others: np.ndarray, index: np.ndarray, free: BatchTest, free_many: BatchTest,
    farthest: bool,
) -> int:
    """The farthest (or earliest) index whose waypoint a certified segment joins to q; -1 if none.

    The cheap test runs on every candidate; the exact test on up to _EXACT_FAN candidates
    beyond the best the cheap one found (the exact test is what proves jumps near the exact
    start or goal, where the grid's inflation refuses them).
    """
    ends = np.repeat(q[None], len(index), axis=0)
    # Segments run along the path: from q to the later waypoints, from the earlier ones to q.
    a, b = (ends, others) if farthest else (others, ends)
    ok = free(a, b)
    if farthest:
        best = int(index[ok].max()) if np.any(ok) else -1
        rest = np.flatnonzero(index > best)
    else:
        best = int(index[ok].min()) if np.any(ok) else -1
        rest = np.flatnonzero((index < best) | (best < 0))
    if rest.size:
        pick = rest[np.unique(np.linspace(0, rest.size - 1, min(rest.size, _EXACT_FAN)).round()
                              .astype(np.int64))]
        ok_exact = free_many(a[pick], b[pick])
        if np.any(ok_exact):
            found = index[pick][ok_exact]
            best = int(found.max()) if farthest else int(found.min())
    return best


def _farthest(path: np.ndarray, i: int, end: int, free: BatchTest) -> int:
    """A far waypoint j in (i, end] that ``free`` joins to waypoint i (i + 1 at least).

    Two batched rounds: a spread of up to _SPREAD candidates over (i, end], then every
    waypoint between the farthest that passed and the next candidate.
    """
    cand = np.unique(np.linspace(i + 1, end, min(end - i, _SPREAD)).round().astype(np.int64))
    ok = free(np.repeat(path[i : i + 1], len(cand), axis=0), path[cand])
    best = int(cand[ok].max()) if np.any(ok) else i + 1
    later = cand[cand > best]
    if later.size == 0 or later[0] - best <= 1:
        return best
    fill = np.arange(best + 1, int(later[0]))
    ok = free(np.repeat(path[i : i + 1], len(fill), axis=0), path[fill])
    return int(fill[ok].max()) if np.any(ok) else best


def relax(
    path: np.ndarray,
    free_many: BatchTest,
    passes: int = 2,
    tol: float = 1e-5,
    alphas: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125),
) -> np.ndarray:
    """Tighten a path by moving interior vertices towards their neighbours' chord.

    Alternate vertices move together (odd, then even), so each move is checked against
    neighbours that stay put; every vertex tries the full step, its halves and its removal
    (the chord between its neighbours) in one batch, and removal wins.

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
            t = np.minimum(np.maximum(np.sum((v - a) * ab, axis=1) / denom, 0.0), 1.0)
            step = a + t[:, None] * ab - v
            cand = v[None] + steps[:, None, None] * step[None]  # (alphas, K, 2)
            na = len(steps)
            flat = cand.reshape(-1, 2)
            a_rep = np.tile(a, (na, 1))
            b_rep = np.tile(b, (na, 1))
            # One batch: both segments of every candidate, and the chord a -> b itself (the
            # vertex can go when its neighbours see each other).
            ok = free_many(np.vstack([a_rep, flat, a]), np.vstack([flat, b_rep, b]))
            chord = ok[2 * len(flat) :]
            ok = (ok[: len(flat)] & ok[len(flat) : 2 * len(flat)]).reshape(na, len(ks))
            best = np.argmax(ok, axis=0)
            moved = ok[best, np.arange(len(ks))] & ~chord
            path[ks[moved]] = cand[best[moved], np.flatnonzero(moved)]
            # Alternate vertices: removing several leaves every kept chord's ends in place.
            path = np.delete(path, ks[chord], axis=0)
        if before - path_length(path) < tol:
            break
    return drop_redundant(path, free_many)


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
