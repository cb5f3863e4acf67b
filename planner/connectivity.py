"""Free-space connectivity of the grid: answers "no path" before any search.

Two cells are neighbours exactly when the search can step between them: the 8-connected moves
of :func:`planner.astar.weighted_astar`, diagonals included even between two occupied side
cells (a free cell is free as a closed set, so the shared corner is free). The grid does not
wrap: it spans the joint limits, which lie inside [-pi, pi], so the first and last cell of an
axis are not neighbours (the arm cannot turn through the limit between them).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy import ndimage

_EIGHT = np.ones((3, 3), dtype=bool)  # the search's moves: every cell of the 3x3 block


def connected_ends(
    free: np.ndarray,
    sources: Mapping[tuple[int, int], float],
    targets: Mapping[tuple[int, int], float],
) -> tuple[dict[tuple[int, int], float], dict[tuple[int, int], float]]:
    """The sources and targets that share a free component with one of the other kind.

    Args:
        free: (n1, n2) bool grid, True where a cell may be entered.
        sources, targets: Free cells (i, j) -> cost [rad], as the search takes them.

    Returns:
        (sources, targets) restricted to the components holding both kinds; both empty when
        no target is reachable from any source (the search would exhaust the free space).
    """
    labels, _ = ndimage.label(free, structure=_EIGHT)
    src_labels = {int(labels[c]) for c in sources} - {0}
    kept_targets = {c: v for c, v in targets.items() if labels[c] in src_labels}
    if not kept_targets:
        return {}, {}
    dst_labels = {int(labels[c]) for c in kept_targets}
    kept_sources = {c: v for c, v in sources.items() if labels[c] in dst_labels}
    return kept_sources, kept_targets
