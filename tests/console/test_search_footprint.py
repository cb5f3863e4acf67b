"""app.console.search_footprint without a browser: decoding the API's body, drawing it."""

from __future__ import annotations

import base64
import math

import numpy as np
import pytest

from app.console.heatmap import CSpaceLayers, plot_layout, render
from app.console.search_footprint import CORRIDOR_COLOUR, EXPANDED_COLOUR, MapFootprint


def _body(mask: np.ndarray, path: list[list[int]], poly: list[list[int]]) -> dict:
    n1, n2 = mask.shape
    return {"plan_id": "ab12", "arm": "middle", "clearance_mm": 5.0, "resolution_deg": 10.0,
            "theta1_range_deg": [-90.0, -90.0 + 10 * n1],
            "theta2_range_deg": [-90.0, -90.0 + 10 * n2], "shape": [n1, n2],
            "encoding": "packbits-msb-row-major-base64",
            "expanded": base64.b64encode(np.packbits(mask).tobytes()).decode(),
            "expanded_count": int(mask.sum()), "expanded_total": int(mask.sum()),
            "path_cells": path, "path_count": len(path), "polyline_cells": poly,
            "polyline_count": len(poly)}


def _layers(n: int = 18) -> CSpaceLayers:
    z = np.zeros((n, n))
    return CSpaceLayers(resolution=math.radians(10.0), lo=np.radians([-90.0, -90.0]),
                        margins=(0.0,), level=z.astype(np.int8), cause=z.astype(np.uint8),
                        blockers=z.astype(np.uint8), sources=())


def test_decode_caption_and_draw() -> None:
    mask = np.zeros((18, 18), dtype=bool)
    mask[2:6, 3:9] = True
    fp = MapFootprint.from_api(_body(mask, [[2, 3], [3, 4], [4, 5]], [[2, 3], [4, 5]]))
    assert np.array_equal(fp.expanded, mask) and fp.corridor.tolist()[0] == [2, 3]
    assert fp.caption() == ("Search footprint: **24** cells expanded (cyan), corridor **3** "
                            "cells (dark teal), polyline 2 cells")
    layers = _layers()
    img = render(layers, underlay=fp.draw)
    filled = np.all(img == EXPANDED_COLOUR, axis=-1)
    assert np.all(img == CORRIDOR_COLOUR, axis=-1).any()
    # Every filled pixel lies over an expanded cell, and the fill covers about its share.
    lay = plot_layout(layers)
    ys, xs = np.nonzero(filled)
    q = np.degrees(lay.from_pixel(np.stack([xs, ys], axis=-1)))
    i = np.floor((q[:, 0] + 90) / 10).astype(int)
    j = np.floor((q[:, 1] + 90) / 10).astype(int)
    assert mask[i, j].all()
    share = filled.sum() / (lay.width * lay.height)
    assert share == pytest.approx(24 / 18**2, rel=0.35)  # the corridor line covers some
    assert not np.all(render(layers) == EXPANDED_COLOUR, axis=-1).any()


def test_a_plan_without_a_search_shows_its_polyline() -> None:
    fp = MapFootprint.from_api(_body(np.zeros((4, 4), bool), [], [[0, 0], [1, 1]]))
    assert fp.path_count == 0 and fp.corridor.tolist() == [[0, 0], [1, 1]]
    assert "no search ran" in fp.caption()


@pytest.mark.parametrize("change", [{"encoding": "rle"}, {"expanded": "!!"},
                                    {"expanded": base64.b64encode(b"\0").decode()},
                                    {"shape": None}])
def test_malformed_bodies_are_refused(change: dict) -> None:
    body = {**_body(np.ones((5, 5), bool), [], []), **change}
    with pytest.raises(ValueError):
        MapFootprint.from_api(body)
