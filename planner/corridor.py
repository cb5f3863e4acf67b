"""A coarse optimal corridor that keeps weighted A* in the shortest homotopy class.

Weighted A* follows its heuristic greedily, so with w > 0.5 it can settle for a detour that goes
round an obstacle the long way (measured: up to 36 % longer at w = 0.7 in the benchmark's scenes;
shortcutting cannot fix a path that went round the wrong side). Before the fine search we
therefore run an exact Dijkstra (scipy's compiled csgraph) on a coarse copy of the grid, about
4 deg a cell, and let the fine weighted A* expand only cells near that coarse optimum.

The coarse copy is optimistic: a coarse cell is free when any of its fine cells is free, so no
passage is lost, but it may show passages that do not exist at the fine level. The corridor
only restricts the search; if the fine search finds nothing inside it, the planner searches the
whole grid again, so completeness and the path's certification are unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

COARSE_CELL = math.radians(4.0)  # rad: coarse cell size the factor aims at
_DIRECTIONS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))


def coarse_factor(resolution: float) -> int:
    """Fine cells per coarse cell along each axis for a fine cell size [rad]."""
    return max(2, round(COARSE_CELL / resolution))


def corridor_mask(
    free: np.ndarray,
    sources: Iterable[tuple[int, int]],
    targets: Iterable[tuple[int, int]],
    factor: int,
    width: int = 1,
) -> np.ndarray | None:
    """Fine cells within ``width`` coarse cells of a shortest coarse path.

    Args:
        free: (n1, n2) bool fine grid, True where free.
        sources, targets: Fine cells (i, j) the search starts from and may end in.
        factor: Fine cells per coarse cell along each axis.
        width: Corridor half-width in coarse cells.

    Returns:
        (n1, n2) bool mask, or None when the coarse grid does not connect them.
    """
    n1, n2 = free.shape
    c1, c2 = -(-n1 // factor), -(-n2 // factor)
    padded = np.zeros((c1 * factor, c2 * factor), dtype=bool)
    padded[:n1, :n2] = free
    coarse = padded.reshape(c1, factor, c2, factor).any(axis=(1, 3))
    index = np.arange(c1 * c2).reshape(c1, c2)
    rows, cols, costs = [], [], []
    for di, dj, cost in _DIRECTIONS:
        i0, i1 = max(0, -di), c1 - max(0, di)
        j0, j1 = max(0, -dj), c2 - max(0, dj)
        both = coarse[i0:i1, j0:j1] & coarse[i0 + di : i1 + di, j0 + dj : j1 + dj]
        rows.append(index[i0:i1, j0:j1][both])
        cols.append(index[i0 + di : i1 + di, j0 + dj : j1 + dj][both])
        costs.append(np.full(int(both.sum()), cost))
    graph = coo_matrix(
        (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
        shape=(c1 * c2, c1 * c2),
    ).tocsr()
    src = sorted({int(index[i // factor, j // factor]) for i, j in sources})
    dst = sorted({int(index[i // factor, j // factor]) for i, j in targets})
    dist, pred, _ = dijkstra(
        graph, directed=False, indices=src, min_only=True, return_predecessors=True
    )
    best = min(dst, key=lambda k: dist[k])
    if not np.isfinite(dist[best]):
        return None
    on_path = np.zeros(c1 * c2, dtype=bool)
    k = best
    while k >= 0:
        on_path[k] = True
        k = int(pred[k])
    band = ndimage.binary_dilation(
        on_path.reshape(c1, c2), structure=np.ones((3, 3), dtype=bool), iterations=width
    )
    return np.repeat(np.repeat(band, factor, axis=0), factor, axis=1)[:n1, :n2]
