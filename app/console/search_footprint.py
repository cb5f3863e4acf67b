"""The planner's search footprint on the C-space map (issue 13): which cells the search
expanded and the corridor it used, so the operator sees why a path goes where it goes.

The console fetches it over HTTP for the plan on screen (``GET /api/plans/{id}/search``,
:meth:`app.console.service_client.ServiceClient.search_footprint`), decodes it here
(:meth:`MapFootprint.from_api`) and draws it under the map's path line
(:meth:`MapFootprint.draw`, given to :func:`app.console.heatmap.render` as its ``underlay``):

- expanded cells: filled light cyan (:data:`EXPANDED_COLOUR`; the search often runs along an
  obstacle's edge, in the amber and yellow bands, where a half tint would hardly show);
- the corridor: the search's path before shortcutting, cell centre to cell centre, a dark teal
  line (:data:`CORRIDOR_COLOUR`); without a search (the straight motion was free) the cells the
  plan's polyline passes.

Angles: the API gives the grid in degrees (``theta1_range_deg``, ``resolution_deg``); they are
radians here, as everywhere on the map. theta1 = J2, theta2 = J3.
"""

from __future__ import annotations

import base64
import binascii
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from app.console.heatmap import PlotLayout

__all__ = ["CORRIDOR_COLOUR", "EXPANDED_COLOUR", "MapFootprint"]

EXPANDED_COLOUR = (110, 215, 235)
"""The expanded cells' fill on the map (RGB): light cyan, apart from every colour of the map
(the free-cell tones, the arms', the zones', the goals')."""

CORRIDOR_COLOUR = (0, 90, 110)
"""The corridor's line on the map (RGB): dark teal, apart from the arms', the zones', the
path's magenta and the executed trace's near black."""

_ENCODING = "packbits-msb-row-major-base64"


@dataclass(frozen=True, eq=False)
class MapFootprint:
    """A plan's search footprint, ready to draw.

    Attributes:
        plan_id: The plan.
        arm: Its arm.
        lo: (theta1, theta2) of the grid's corner [rad].
        resolution: Cell size [rad].
        expanded: (n1, n2) bool, the cells the search expanded (i along theta1 = J2).
        corridor: (K, 2) int cells (i, j) drawn as the corridor: the search's path cells, or
            the polyline's cells when no search ran.
        expanded_count: Expanded cells (each once).
        path_count: Cells of the search's path.
        polyline_count: Cells the plan's polyline passes.
    """

    plan_id: str
    arm: str
    lo: tuple[float, float]
    resolution: float
    expanded: np.ndarray
    corridor: np.ndarray
    expanded_count: int
    path_count: int
    polyline_count: int

    @classmethod
    def from_api(cls, body: Mapping[str, Any]) -> MapFootprint:
        """From the body of ``GET /api/plans/{id}/search``.

        Raises:
            ValueError: the body is not a footprint this console can read.
        """
        try:
            if body["encoding"] != _ENCODING:
                raise ValueError(f"unknown footprint encoding {body['encoding']!r}")
            n1, n2 = (int(v) for v in body["shape"])
            raw = np.frombuffer(base64.b64decode(body["expanded"], validate=True),
                                dtype=np.uint8)
            if raw.size != (n1 * n2 + 7) // 8:
                raise ValueError(f"expanded holds {raw.size} bytes, not the "
                                 f"{(n1 * n2 + 7) // 8} of a {n1} x {n2} grid")
            expanded = np.unpackbits(raw, count=n1 * n2).reshape(n1, n2).astype(bool)
            path = np.array(body["path_cells"], dtype=np.int64).reshape(-1, 2)
            poly = np.array(body["polyline_cells"], dtype=np.int64).reshape(-1, 2)
            lo = (math.radians(float(body["theta1_range_deg"][0])),
                  math.radians(float(body["theta2_range_deg"][0])))
            return cls(plan_id=str(body["plan_id"]), arm=str(body["arm"]), lo=lo,
                       resolution=math.radians(float(body["resolution_deg"])),
                       expanded=expanded, corridor=path if len(path) else poly,
                       expanded_count=int(body["expanded_count"]), path_count=len(path),
                       polyline_count=len(poly))
        except (KeyError, TypeError, binascii.Error) as exc:
            raise ValueError(f"not a search footprint: {exc!r}") from None

    def caption(self) -> str:
        """One line for under the map: the counts and which colour is which."""
        if self.path_count == 0:
            return (f"Search footprint: **0** cells expanded (the straight motion was free, "
                    f"no search ran); polyline **{self.polyline_count}** cells (dark teal)")
        return (f"Search footprint: **{self.expanded_count}** cells expanded (cyan), corridor "
                f"**{self.path_count}** cells (dark teal), polyline {self.polyline_count} "
                f"cells")

    def draw(self, img: np.ndarray, lay: PlotLayout) -> None:
        """Fill the expanded cells and draw the corridor into ``img``'s plot area (in place).

        Each plot pixel shows the cell under its centre, so the fill covers exactly the
        expanded region (a cell smaller than a pixel may be skipped; the region is not).
        """
        n1, n2 = self.expanded.shape
        x0, y0, w, h = lay.x0, lay.y0, lay.width, lay.height
        xs = np.arange(x0, x0 + w, dtype=float)
        ys = np.arange(y0, y0 + h, dtype=float)
        t1 = lay.from_pixel(np.stack([xs, np.full_like(xs, y0)], axis=-1))[:, 0]
        t2 = lay.from_pixel(np.stack([np.full_like(ys, x0), ys], axis=-1))[:, 1]
        i = np.floor((t1 - self.lo[0]) / self.resolution).astype(np.int64)
        j = np.floor((t2 - self.lo[1]) / self.resolution).astype(np.int64)
        ok_i = (i >= 0) & (i < n1)
        ok_j = (j >= 0) & (j < n2)
        hit = self.expanded[np.clip(i, 0, n1 - 1)[None, :], np.clip(j, 0, n2 - 1)[:, None]]
        hit &= ok_i[None, :] & ok_j[:, None]
        plot = img[y0 : y0 + h, x0 : x0 + w]
        plot[hit] = EXPANDED_COLOUR
        if len(self.corridor) == 0:
            return
        centres = np.asarray(self.lo) + (self.corridor + 0.5) * self.resolution
        p = np.round(lay.to_pixel(centres)).astype(np.int32) - (x0, y0)
        sub = np.ascontiguousarray(plot)
        thickness = max(2, round(2 * lay.size_px / 360))
        if len(p) == 1:
            cv2.circle(sub, (int(p[0, 0]), int(p[0, 1])), thickness, CORRIDOR_COLOUR, -1)
        else:
            cv2.polylines(sub, [p.reshape(-1, 1, 2)], False, CORRIDOR_COLOUR, thickness,
                          cv2.LINE_8)
        plot[:] = sub
