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
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

COARSE_CELL = math.radians(4.0)  # rad: coarse cell size the factor aims at
_MOVES = tuple(
    (di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)
)  # the 8-connected moves of the fine search, each with its length in cells


def _grid_graph(coarse: np.ndarray) -> csr_matrix:
    """8-connected graph of the free cells of a (c1, c2) bool grid, both directions per edge.

    Node i * c2 + j is cell (i, j); an edge joins two free neighbours, weighted by the move's
    length in cells. Built directly in CSR form (rows in order, no sort or conversion).

    Returns:
        (c1 c2, c1 c2) CSR matrix of edge lengths.
    """
    c1, c2 = coarse.shape
    pad = np.zeros((c1 + 2, c2 + 2), dtype=bool)
    pad[1:-1, 1:-1] = coarse
    index = np.arange(c1 * c2).reshape(c1, c2)
    valid = np.empty((c1, c2, len(_MOVES)), dtype=bool)
    for k, (di, dj, _) in enumerate(_MOVES):
        valid[:, :, k] = coarse & pad[1 + di : 1 + di + c1, 1 + dj : 1 + dj + c2]
    moves = valid.reshape(c1 * c2, len(_MOVES))  # (c1 c2, moves): node -> valid moves
    step = np.array([di * c2 + dj for di, dj, _ in _MOVES])
    cost = np.array([c for _, _, c in _MOVES])
    indptr = np.zeros(c1 * c2 + 1, dtype=np.int64)
    np.cumsum(np.count_nonzero(moves, axis=1), out=indptr[1:])
    indices = (index.reshape(-1, 1) + step)[moves]
    data = np.broadcast_to(cost, moves.shape)[moves]
    return csr_matrix((data, indices, indptr), shape=(c1 * c2, c1 * c2))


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
    # Two single-axis reductions: numpy's two-axis any() is several times slower here.
    blocks = padded.reshape(c1, factor, c2, factor)
    coarse = np.logical_or.reduce(np.logical_or.reduce(blocks, axis=3), axis=1)
    graph = _grid_graph(coarse)
    src = sorted({(i // factor) * c2 + j // factor for i, j in sources})
    dst = sorted({(i // factor) * c2 + j // factor for i, j in targets})
    # The graph holds both directions of every edge, so the directed search is the undirected
    # one without scipy symmetrising the matrix first (most of its cost here).
    dist, pred, _ = dijkstra(
        graph, directed=True, indices=src, min_only=True, return_predecessors=True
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
