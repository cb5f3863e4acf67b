"""The search's footprint on the C-space grid: what A* expanded and the corridor it used.

Recorded only when asked (``PlannerOptions(footprint=True)``): a normal plan keeps none of it.
It is compact so that it can cross a process boundary cheaply: the expanded cells are a
packed bit grid (one bit per cell, ``n1 * n2 / 8`` bytes), the corridor two short lists of
cell indices.

Grid index -> angle: cell (i, j) covers theta1 in [lo1 + i res, lo1 + (i + 1) res) and theta2
in [lo2 + j res, lo2 + (j + 1) res) [rad], centre at + res / 2 (planner.grid).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class SearchFootprint:
    """Where the search went.

    Attributes:
        shape: (n1, n2) cells along theta1 and theta2.
        lo: (theta1, theta2) of the grid's corner [rad].
        resolution: Cell size [rad].
        expanded_bits: ``np.packbits`` of the (n1, n2) bool grid of expanded cells, row-major
            (cell (i, j) is bit i * n2 + j, most significant bit of each byte first), padded
            with zero bits to whole bytes. The union over every search the plan ran (the coarse
            corridor's search and, when that found nothing, the whole grid's).
        expanded_count: Cells set in ``expanded_bits``.
        path_cells: (K, 2) int64, the cells (i, j) of the search's path before shortcutting,
            from the start's cell to the goal's; (0, 2) when no search ran (the direct
            segment was free) or none found a path.
        polyline_cells: (M, 2) int64, the cells the returned polyline passes through (each
            segment's crossings with the grid lines, in path order, no repeats); (0, 2)
            without a path. Cells of the polyline outside the grid (the strip beyond the last
            whole cell) are left out. These are free in the true geometry (the polyline is
            certified) but may be occupied in the conservative grid.
    """

    shape: tuple[int, int]
    lo: tuple[float, float]
    resolution: float
    expanded_bits: bytes
    expanded_count: int
    path_cells: np.ndarray
    polyline_cells: np.ndarray

    @classmethod
    def build(cls, shape: tuple[int, int], lo: tuple[float, float], resolution: float,
              expanded: np.ndarray | None, path_cells: np.ndarray,
              polyline: np.ndarray) -> SearchFootprint:
        """From the (n1, n2) bool ``expanded`` mask (None: nothing expanded), the search's
        (K, 2) ``path_cells`` and the (N, 2) ``polyline`` [rad]."""
        if expanded is None:
            count = 0
            bits = bytes((shape[0] * shape[1] + 7) // 8)
        else:
            count = int(np.count_nonzero(expanded))
            bits = np.packbits(expanded, axis=None).tobytes()
        cells = np.asarray(path_cells, dtype=np.int64).reshape(-1, 2)
        return cls(shape, lo, resolution, bits, count, cells,
                   polyline_cells(polyline, shape, lo, resolution))

    def expanded(self) -> np.ndarray:
        """The (n1, n2) bool grid of expanded cells."""
        n1, n2 = self.shape
        flat = np.unpackbits(np.frombuffer(self.expanded_bits, dtype=np.uint8),
                             count=n1 * n2)
        return flat.reshape(n1, n2).astype(bool)


def polyline_cells(polyline: np.ndarray, shape: tuple[int, int], lo: tuple[float, float],
                   resolution: float) -> np.ndarray:
    """The grid cells (i, j) a polyline passes through, in order, without repeats.

    Args:
        polyline: (N, 2) waypoints [rad].
        shape: (n1, n2) of the grid.
        lo: The grid's corner [rad].
        resolution: Cell size [rad].

    Returns:
        (M, 2) int64. Each waypoint's cell (half-open cells, as ``OccupancyGrid.cell_of``),
        and, with each segment cut where it crosses a grid line, the cell of each piece's
        midpoint: every cell that a segment passes through for a positive length is listed
        (a segment exactly along a grid line lists the cells on its upper side). Cells
        outside the grid are left out.
    """
    pts = np.asarray(polyline, dtype=float).reshape(-1, 2)
    n1, n2 = shape
    if len(pts) == 0:
        return np.empty((0, 2), dtype=np.int64)
    # Grid coordinates: cell (i, j) is [i, i + 1) x [j, j + 1).
    uv = (pts - np.asarray(lo, dtype=float)) / resolution
    out: list[np.ndarray] = []
    for a, b in itertools.pairwise(uv):
        ts = [np.array([0.0, 1.0])]
        for axis in (0, 1):
            d = b[axis] - a[axis]
            if d != 0.0:
                lo_k, hi_k = sorted((a[axis], b[axis]))
                k = np.arange(math.ceil(lo_k), math.floor(hi_k) + 1, dtype=float)
                ts.append((k - a[axis]) / d)
        t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
        mid = (t[:-1] + t[1:]) / 2 if len(t) > 1 else t
        out.append(np.floor(a[None, :]).astype(np.int64))  # the waypoint's own cell
        out.append(np.floor(a + mid[:, None] * (b - a)).astype(np.int64))
    out.append(np.floor(uv[-1:]).astype(np.int64))
    cells = np.concatenate(out)
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < n1) & (cells[:, 1] >= 0) & (cells[:, 1] < n2)
    cells = cells[inside]
    if len(cells) == 0:
        return np.empty((0, 2), dtype=np.int64)
    keep = np.ones(len(cells), dtype=bool)
    keep[1:] = np.any(cells[1:] != cells[:-1], axis=1)  # consecutive repeats
    cells = cells[keep]
    _, first = np.unique(cells, axis=0, return_index=True)  # a later revisit
    return cells[np.sort(first)]
