"""Reference shortest paths: the yardstick for the planner's path lengths.

Independent of the planner's internals (only its public grid is used): a Dijkstra search over
the grid (:mod:`scipy.sparse.csgraph`), then greedy shortcutting and repeated
subdivide-and-relax, every segment certified by dense clearance samples. Each result is a
collision-free path, so its length is an upper bound on the true shortest length.

Units: radians for configurations and path lengths, metres for clearances.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from bench.baseline import CHUNK, path_length
from bench.scenes import Scene
from planner.arm import PlanarArm
from planner.distance import clearance
from planner.obstacles import Obstacle, obstacle_arrays
from planner.shortcut import relax as planner_relax

#: Certification tolerance of the reference's segments [m]: every sample must have more
#: clearance than this, and no arm point is farther than this from a sample.
TOL = 5e-4


class SegmentBatch:
    """Certified checks of many straight joint-space segments at once.

    A segment p -> q is free when every sample has clearance > ``tol``, with samples spaced
    so that no arm point is more than ``tol`` [m] from where it is at the nearest sample
    (the displacement bound ``R1 |d theta1| + R2 |d theta2|`` of :mod:`bench.baseline`).
    """

    def __init__(self, arm: PlanarArm, obstacles: Sequence[Obstacle], tol: float = TOL):
        self.arm = arm
        self.tol = tol
        self.a, self.b, self.r = obstacle_arrays(obstacles)

    def free(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(K,) bool for segments p[k] -> q[k]; p, q of shape (K, 2) [rad]."""
        p = np.atleast_2d(np.asarray(p, dtype=float))
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if len(self.a) == 0 or len(p) == 0:
            return np.ones(len(p), dtype=bool)
        d = q - p
        bound = self.arm.reach * np.abs(d[:, 0]) + self.arm.forearm_reach * np.abs(d[:, 1])
        n = np.maximum(2, np.ceil(bound / (2.0 * self.tol)).astype(np.int64) + 1)
        owner = np.repeat(np.arange(len(p)), n)
        first = np.concatenate([[0], np.cumsum(n)[:-1]])
        s = (np.arange(int(n.sum())) - first[owner]) / (n[owner] - 1)
        ok = np.ones(len(p), dtype=bool)
        for c0 in range(0, len(s), CHUNK):
            sl = slice(c0, c0 + CHUNK)
            pts = p[owner[sl]] + s[sl, None] * d[owner[sl]]
            bad = clearance(self.arm, self.a, self.b, self.r, pts) <= self.tol
            ok[np.unique(owner[sl][bad])] = False
        return ok


def dijkstra_cells(
    occupied: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> np.ndarray | None:
    """Shortest 8-connected chain of free cells (cell units), or None when unreachable.

    Args:
        occupied: (n1, n2) bool grid.
        start, goal: Cell indices (i, j), both free.

    Returns:
        (K, 2) int cell indices from start to goal.
    """
    free = ~occupied
    n1, n2 = free.shape
    index = np.arange(n1 * n2).reshape(n1, n2)
    src, dst, cost = [], [], []
    for di, dj, c in ((1, 0, 1.0), (0, 1, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0))):
        j0, j1 = max(0, -dj), n2 - max(0, dj)
        here = (slice(0, n1 - di), slice(j0, j1))
        there = (slice(di, n1), slice(j0 + dj, j1 + dj))
        ok = free[here] & free[there]
        src.append(index[here][ok])
        dst.append(index[there][ok])
        cost.append(np.full(int(ok.sum()), c))
    graph = csr_matrix(
        (np.concatenate(cost), (np.concatenate(src), np.concatenate(dst))), shape=(n1 * n2,) * 2
    )
    s_idx, g_idx = int(index[start]), int(index[goal])
    dist, pred = dijkstra(graph, directed=False, indices=s_idx, return_predecessors=True)
    if not np.isfinite(dist[g_idx]):
        return None
    chain = [g_idx]
    while chain[-1] != s_idx:
        chain.append(int(pred[chain[-1]]))
    return np.array(np.unravel_index(np.array(chain[::-1]), (n1, n2))).T


def grid_path(scene: Scene, occupied: np.ndarray, lo: np.ndarray, res: float) -> np.ndarray | None:
    """Dijkstra path over a grid as waypoints [rad]: exact start, cell centres, exact goal.

    Args:
        occupied: (n1, n2) bool grid; lo: (2,) its lower corner [rad]; res: cell size [rad].

    Returns:
        (K, 2) waypoints, or None when the ends' cells are blocked, cannot be joined to the
        exact ends, or are not connected.
    """
    top = np.array(occupied.shape) - 1
    ends = np.stack([scene.start, scene.goal])
    cells = np.clip(np.floor((ends - lo) / res).astype(int), 0, top)
    centres = lo + (cells + 0.5) * res
    checks = SegmentBatch(scene.arm, scene.obstacles)
    if occupied[tuple(cells[0])] or occupied[tuple(cells[1])]:
        return None
    if not np.all(checks.free(ends, centres)):
        return None
    chain = dijkstra_cells(occupied, tuple(cells[0]), tuple(cells[1]))
    if chain is None:
        return None
    return np.vstack([scene.start, lo + (chain + 0.5) * res, scene.goal])


def shortcut(path: np.ndarray, checks: SegmentBatch) -> np.ndarray:
    """Greedy farthest-reachable-waypoint shortcutting (batched: one check per waypoint)."""
    out = [0]
    i = 0
    while i < len(path) - 1:
        later = np.arange(i + 1, len(path))
        ok = checks.free(np.repeat(path[i : i + 1], len(later), axis=0), path[later])
        ok[0] = True  # consecutive waypoints are joined already
        i = int(later[ok].max())
        out.append(i)
    return path[out]


def relax(path: np.ndarray, checks: SegmentBatch, passes: int = 30) -> np.ndarray:
    """The planner's relaxation (planner.shortcut.relax), run longer and with finer steps.

    Odd and even vertices move in turn towards their neighbours' chord; each tries the full
    step and its halves down to 1/16; vertices whose neighbours see each other are dropped.
    Checks are the reference's own (certified to its finer tolerance).
    """
    return planner_relax(
        path, checks.free, passes=passes, tol=1e-7, alphas=(1.0, 0.5, 0.25, 0.125, 0.0625)
    )


def tighten(path: np.ndarray, checks: SegmentBatch, rounds: int = 4) -> np.ndarray:
    """Shortcut, relax, then ``rounds`` times: subdivide every segment and relax again."""
    path = relax(shortcut(path, checks), checks)
    for _ in range(rounds):
        dense = np.empty((2 * len(path) - 1, 2))
        dense[0::2] = path
        dense[1::2] = 0.5 * (path[:-1] + path[1:])
        better = relax(dense, checks)
        if path_length(better) >= path_length(path) - 1e-9:
            break
        path = better
    return path
