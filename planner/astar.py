"""Weighted A* over the 8-connected C-space grid (the paper's eqs. 22-24).

``f(n) = (1 - w) g(n) + w h(n)``, with g the joint-space path length so far and h the
Euclidean joint-space distance from the cell centre to the exact goal (eq. 23). w = 0.5 is
plain A* (f scaled by 1/2). The paper states that any w in (0.5, 0.9) keeps A* admissible;
that is not true in general: the returned cost is only bounded by w / (1 - w) times the
optimum (2.33x at w = 0.7). The benchmark measures what w really costs.

Diagonal moves may pass between two occupied side cells: a free cell of the conservative grid
is free as a closed set, so the shared corner point is free too.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInput


@dataclass(frozen=True)
class SearchResult:
    """Outcome of a grid search.

    Attributes:
        cells: (K, 2) int cell indices (i, j) from the chosen source to the reached target;
            empty when no target was reached.
        cost: g of the reached target plus its exit cost [rad]; inf when none was reached.
        expanded: Number of cells taken off the open list and expanded.
        closed: (n1, n2) bool, True for each expanded cell; only when the search was asked
            to record it (``record=True``), else None.
    """

    cells: np.ndarray
    cost: float
    expanded: int
    closed: np.ndarray | None = None

    @property
    def found(self) -> bool:
        """True when a target was reached."""
        return len(self.cells) > 0


def weighted_astar(
    free: np.ndarray,
    sources: Mapping[tuple[int, int], float],
    targets: Mapping[tuple[int, int], float],
    goal: tuple[float, float],
    lo: tuple[float, float],
    resolution: float,
    weight: float = 0.7,
    record: bool = False,
) -> SearchResult:
    """Weighted A* from several source cells to several target cells.

    Args:
        free: (n1, n2) bool, True where a cell may be entered.
        sources: Start cells (i, j) -> initial cost g [rad] (the exact start's connection).
        targets: Goal cells (i, j) -> exit cost [rad] (the connection to the exact goal).
        goal: Exact goal configuration [rad], for the heuristic.
        lo: Grid corner (theta1, theta2) [rad]; cell (i, j) has its centre at
            lo + (index + 0.5) * resolution.
        resolution: Cell size [rad].
        weight: w in [0.5, 0.9].
        record: Also return the closed set (``SearchResult.closed``). It costs nothing during
            the search: the closed cells are read off the search's own open/closed bytes
            afterwards (one pass over the grid).

    Returns:
        SearchResult; ``found`` is False when no target is reachable (never loops forever:
        every cell is expanded at most once).
    """
    if not 0.5 <= weight <= 0.9:
        raise InvalidInput(f"weight must be in [0.5, 0.9], got {weight}")
    n1, n2 = free.shape
    width = n2 + 2
    # Pad with a ring of blocked cells so neighbour indices never leave the grid.
    padded = np.zeros((n1 + 2, width), dtype=np.uint8)
    padded[1:-1, 1:-1] = free
    open_cell = bytearray(padded.data.cast("B"))  # one copy, no bytes in between
    del padded
    # Only the cells the search touches get entries: no O(grid) set-up beyond the free mask.
    g: dict[int, float] = {}
    parent: dict[int, int] = {}
    inf = math.inf
    exit_cost = {(i + 1) * width + j + 1: c for (i, j), c in targets.items()}
    wg = 1.0 - weight
    wh = weight
    r = resolution
    gx = (goal[0] - lo[0]) / r - 0.5 + 1.0  # goal in padded cell coordinates
    gy = (goal[1] - lo[1]) / r - 0.5 + 1.0
    diag = r * math.sqrt(2.0)
    steps = (
        (-width - 1, diag),
        (-width, r),
        (-width + 1, diag),
        (-1, r),
        (1, r),
        (width - 1, diag),
        (width, r),
        (width + 1, diag),
    )
    hypot = math.hypot
    push = heapq.heappush
    pop = heapq.heappop
    g_get = g.get
    whr = wh * r  # the heuristic's factor: w times the cell size [rad]
    heap: list[tuple[float, int]] = []
    for (i, j), c in sources.items():
        k = (i + 1) * width + j + 1
        if open_cell[k] and c < g_get(k, inf):
            g[k] = c
            push(heap, (wg * c + whr * hypot(i + 1 - gx, j + 1 - gy), k))
    expanded = 0
    reached = -1
    while heap:
        _, k = pop(heap)
        if not open_cell[k]:
            continue
        open_cell[k] = 0  # closed: each cell is expanded once
        expanded += 1
        gk = g[k]
        if k in exit_cost:
            reached = k
            break
        for off, cost in steps:
            nb = k + off
            if open_cell[nb]:
                ng = gk + cost
                if ng < g_get(nb, inf):
                    g[nb] = ng
                    parent[nb] = k
                    ci, cj = divmod(nb, width)
                    push(heap, (wg * ng + whr * hypot(ci - gx, cj - gy), nb))
    closed = None
    if record:
        # A cell is closed when it was free to begin with and its byte was cleared.
        after = np.frombuffer(open_cell, dtype=np.uint8).reshape(n1 + 2, width)[1:-1, 1:-1]
        closed = np.asarray(free, dtype=bool) & (after == 0)
    if reached < 0:
        return SearchResult(np.empty((0, 2), dtype=np.int64), math.inf, expanded, closed)
    chain = []
    k = reached
    while k >= 0:
        chain.append(divmod(k, width))
        k = parent.get(k, -1)
    cells = np.array(chain[::-1], dtype=np.int64) - 1
    return SearchResult(cells, g[reached] + exit_cost[reached], expanded, closed)
