"""Live C-space heatmap of the moving arm for the operator console.

Pure functions plus one small cache; no viser import. The console calls::

    layers = cache.get(params, joint_state, "middle", zones)     # ~25 ms when a map input moved
    img = render(layers, current=q, path=path,                    # (1 deg), else < 0.1 ms;
                 goals={"elbow_up": qu, "elbow_down": qd},        # ~0.5 ms: base copy + markers
                 goal_valid={"elbow_up": True, "elbow_down": False})
    handle.image = img                                            # viser JPEG-encodes it (~0.4 ms)

(Figures from one run of ``bench/bench_heatmap.py`` on the 2-core machine.)

What the map shows (:class:`CSpaceLayers`). The moving arm's C-space (theta1, theta2) = (J2, J3)
over its joint limits, gridded at ``resolution`` [rad] exactly like the planner
(:func:`planner.grid.build_grid`: conservative, a free cell is free as a closed set):

- ``level``: for each cell, the index into ``margins`` of the largest margin at which the cell
  is free (and free at every smaller margin too), -1 when it is occupied even at ``margins[0]``.
  With :data:`MARGINS_M` a cell at level 3 keeps at least 20 mm from every obstacle everywhere
  inside it, level 0 at least 0 mm (it does not touch).
- ``cause``: for each cell occupied at ``margins[0]``, the code ``k >= 1`` of the first source
  (``sources[k - 1]``) whose obstacles alone occupy it; 0 for a free cell. Sources are the
  other arms (``"left"``, ``"middle"``, ``"right"``), keep-out zones (``"zone"``) and untagged or
  unknown obstacles (``"other"``), read from each obstacle's ``tag`` (:func:`source_of`).
- ``blockers``: the same as a bitmask: bit ``k - 1`` set when source ``k`` alone occupies it.

Cost. The occupied set at ``margins[0]`` is the union of the per-source grids (built once each,
needed for ``cause``), so it is not built again; each larger margin is one grid of all
obstacles. For the middle arm in the paper scene that is 2 + 3 grids, ~7 ms at 1 deg and
~14 ms at 0.5 deg.

The image (:func:`render`). theta1 (J2) runs to the right, theta2 (J3) upwards: row 0 of the
image is the largest theta2. Axis ticks and labels are in degrees (the only place degrees
appear); everything passed in is in radians. Obstacle cells carry their source's colour, free
cells a light tone graded by margin level (near white: >= 20 mm free; pale yellow; yellow;
saturated amber: free, but < 5 mm). The static part (cells, axes, legend) is drawn once per
``(layers, size_px)`` and cached (:func:`render_base`), so a new target only copies it and
draws the markers. When the grid has more cells than the plot has pixels, each pixel shows
the worst cell it covers (an occupied cell never disappears from the picture).

Known limit: a box keep-out zone reaches the planner as its four edges only, so the set of
configurations that lie wholly inside a box's footprint shows as free (an island enclosed by
the zone's colour). The motion service refuses such a start (see :mod:`robot_description.zones`).
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from planner.arm import PlanarArm
from planner.grid import build_grid
from planner.obstacles import Obstacle
from robot_description.colours import ARM_COLOURS, rgb8
from robot_description.parameters import PRISMATIC_SUFFIXES, RobotParams
from robot_description.planning_scene import planning_scene
from robot_description.zones import Zone

__all__ = [
    "BACKGROUND",
    "CURRENT_COLOUR",
    "EXECUTED_COLOUR",
    "EXPANDED_COLOUR",
    "GOAL_COLOURS",
    "LEVEL_COLOURS",
    "MARGINS_M",
    "PATH_COLOUR",
    "SOURCE_COLOURS",
    "SOURCE_ORDER",
    "CSpaceLayers",
    "HeatmapCache",
    "PlotLayout",
    "compute_layers",
    "from_pixel",
    "layers_for_state",
    "plot_layout",
    "render",
    "render_base",
    "source_of",
    "to_pixel",
]

MARGINS_M: tuple[float, ...] = (0.0, 0.005, 0.010, 0.020)
"""Clearance margins [m] of the bands, ascending; the first one decides occupied/free."""

SOURCE_ORDER: tuple[str, ...] = ("left", "middle", "right", "zone", "other")
"""Every source name :func:`source_of` can return, in display order."""

_ARMS = ("left", "middle", "right")

# --------------------------------------------------------------------------- colours (RGB)

SOURCE_COLOURS: Mapping[str, tuple[int, int, int]] = {
    **{arm: rgb8(ARM_COLOURS[arm]) for arm in _ARMS},  # the 3D view's arm colours
    "zone": (110, 110, 110),  # grey
    "other": (95, 65, 40),  # brown
}
"""Colour of the cells each source occupies: an arm's is its colour in the 3D view
(robot_description.colours, one palette for both)."""

LEVEL_COLOURS: tuple[tuple[int, int, int], ...] = (
    (245, 200, 40),  # free, < margins[1] (5 mm): saturated amber
    (250, 230, 120),  # free at 5 mm: yellow
    (248, 244, 200),  # free at 10 mm: pale yellow
    (252, 252, 248),  # free at 20 mm: near white
)
"""Free-cell colours by level, from the tightest (index 0) to the roomiest (last)."""

PATH_COLOUR = (225, 0, 200)  # magenta
EXECUTED_COLOUR = (35, 35, 35)  # near black, thin
EXPANDED_COLOUR = (0, 175, 205)  # cyan tint
CURRENT_COLOUR = (0, 0, 0)  # black dot in a white ring
GOAL_COLOURS: Mapping[bool | None, tuple[int, int, int]] = {
    True: (0, 150, 50),  # reachable goal: green
    False: (215, 20, 20),  # blocked goal: red
    None: (20, 20, 20),  # validity unknown
}
BACKGROUND = (255, 255, 255)
_TEXT = (40, 40, 40)
_FRAME = (90, 90, 90)
_HALO = (255, 255, 255)
_UNKNOWN_SOURCE = (60, 60, 60)
_FONT = cv2.FONT_HERSHEY_SIMPLEX

_TICK_STEP_DEG = 60.0
_MAX_SOURCES = 8  # blockers is a uint8 bitmask
_CODE_STRIDE = 16  # image code of a cell: cause (1..8) if occupied, else (level + 1) * 16


def source_of(tag: str) -> str:
    """The source of an obstacle from its tag: the arm name before the first space, or zone.

    ``"left forearm"`` -> ``"left"``; ``"zone 3fa2c1d0 head"`` (what
    :func:`robot_description.zones.planar_zone_obstacles` gives) -> ``"zone"``; anything else,
    including ``""``, -> ``"other"``.
    """
    word = tag.strip().split(" ", 1)[0].lower() if tag else ""
    if word in _ARMS or word == "zone":
        return word
    return "other"


# --------------------------------------------------------------------------- layers


def _frozen(a: np.ndarray, dtype: type) -> np.ndarray:
    out: np.ndarray = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class CSpaceLayers:
    """The heatmap's data: margin level and cause of every C-space cell.

    Compared and hashed by identity (it holds arrays), which is what the render cache keys on.
    All arrays are read-only.

    Attributes:
        resolution: Cell size [rad].
        lo: (2,) grid corner (theta1_lo, theta2_lo) [rad]; cell (i, j) covers
            ``[lo1 + i res, lo1 + (i+1) res) x [lo2 + j res, lo2 + (j+1) res)``.
        level: (n1, n2) int8, theta1 index first: index into ``margins`` of the largest margin
            at which the cell is free (free at every smaller one too); -1 when occupied at
            ``margins[0]``.
        cause: (n1, n2) int8: 0 for a free cell, else k >= 1: ``sources[k - 1]`` is the first
            source whose obstacles alone occupy the cell at ``margins[0]``.
        sources: Names of the cause codes 1, 2, ... (at most 8).
        margins: Ascending margins [m] the levels index.
        blockers: (n1, n2) uint8: bit k - 1 set when source k alone occupies the cell at
            ``margins[0]``; derived from ``cause`` when not given.
    """

    resolution: float
    lo: np.ndarray
    level: np.ndarray
    cause: np.ndarray
    sources: tuple[str, ...]
    margins: tuple[float, ...] = MARGINS_M
    blockers: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be > 0 rad, got {self.resolution!r}")
        _check_margins(self.margins)
        if len(self.sources) > _MAX_SOURCES:
            raise ValueError(f"at most {_MAX_SOURCES} sources, got {self.sources}")
        level = np.asarray(self.level)
        cause = np.asarray(self.cause)
        if level.ndim != 2 or level.shape != cause.shape:
            raise ValueError(f"level {level.shape} and cause {cause.shape} must be equal (n1, n2)")
        if level.size and (level.min() < -1 or level.max() >= len(self.margins)):
            raise ValueError(f"level must lie in [-1, {len(self.margins) - 1}]")
        if cause.size and (cause.min() < 0 or cause.max() > len(self.sources)):
            raise ValueError(f"cause must lie in [0, {len(self.sources)}] (the sources)")
        if np.any((level < 0) != (cause > 0)):
            raise ValueError("cause must be > 0 exactly where level is -1 (occupied)")
        blockers = self.blockers
        if blockers is None:
            blockers = np.where(cause > 0, np.left_shift(1, np.maximum(cause, 1) - 1), 0)
        elif np.shape(blockers) != level.shape:
            raise ValueError(f"blockers {np.shape(blockers)} must have shape {level.shape}")
        object.__setattr__(self, "lo", _frozen(np.asarray(self.lo, float).reshape(2), float))
        object.__setattr__(self, "level", _frozen(level, np.int8))
        object.__setattr__(self, "cause", _frozen(cause, np.int8))
        object.__setattr__(self, "blockers", _frozen(blockers, np.uint8))
        object.__setattr__(self, "margins", tuple(float(m) for m in self.margins))
        object.__setattr__(self, "sources", tuple(self.sources))

    @property
    def shape(self) -> tuple[int, int]:
        """(n1, n2) cells along theta1 and theta2."""
        n1, n2 = self.level.shape
        return n1, n2

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(theta1_lo, theta1_hi, theta2_lo, theta2_hi) [rad] covered by the cells."""
        n1, n2 = self.shape
        lo1, lo2 = float(self.lo[0]), float(self.lo[1])
        return (lo1, lo1 + n1 * self.resolution, lo2, lo2 + n2 * self.resolution)

    @property
    def extent_deg(self) -> tuple[float, float, float, float]:
        """:attr:`extent` in degrees, for axes."""
        return tuple(math.degrees(v) for v in self.extent)  # type: ignore[return-value]

    @property
    def occupied(self) -> np.ndarray:
        """(n1, n2) bool: occupied at ``margins[0]``."""
        return self.level < 0

    def free_at(self, k: int) -> np.ndarray:
        """(n1, n2) bool: free at ``margins[k]`` (and every smaller margin)."""
        return self.level >= k

    def code(self, source: str) -> int:
        """Cause code of a source name (ValueError when it is not one of :attr:`sources`)."""
        return self.sources.index(source) + 1

    def cell_of(self, q: Sequence[float] | np.ndarray) -> tuple[int, int]:
        """Cell (i, j) containing configuration q (2,) [rad], clipped to the grid."""
        n1, n2 = self.shape
        i = int(np.clip(math.floor((q[0] - self.lo[0]) / self.resolution), 0, n1 - 1))
        j = int(np.clip(math.floor((q[1] - self.lo[1]) / self.resolution), 0, n2 - 1))
        return i, j

    def centre(self, i: np.ndarray | int, j: np.ndarray | int) -> np.ndarray:
        """Centre(s) of cell(s) (i, j) [rad], shape (..., 2)."""
        r = self.resolution
        return np.stack(
            [self.lo[0] + (np.asarray(i) + 0.5) * r, self.lo[1] + (np.asarray(j) + 0.5) * r],
            axis=-1,
        )


def _check_margins(margins: Sequence[float]) -> None:
    m = list(margins)
    if not m or any(not math.isfinite(v) or v < 0 for v in m):
        raise ValueError(f"margins must be finite, >= 0 m and not empty, got {margins!r}")
    if any(b <= a for a, b in itertools.pairwise(m)):
        raise ValueError(f"margins must be strictly ascending, got {margins!r}")


def compute_layers(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    resolution: float,
    margins: Sequence[float] = MARGINS_M,
    *,
    sources: Sequence[str] | None = None,
) -> CSpaceLayers:
    """The conservative analytic grid at each margin, with cause attribution per source.

    Args:
        arm: The moving arm's planar model.
        obstacles: Obstacles in its planar frame [m]; grouped by :func:`source_of` of their tag.
        resolution: Cell size [rad], > 0.
        margins: Strictly ascending clearance margins [m], >= 0.
        sources: Source names for codes 1, 2, ... in this order (stable codes, e.g. the other
            two arms and ``"zone"`` even when a group is empty). Sources present in the
            obstacles but not listed are appended in :data:`SOURCE_ORDER` order. Default: the
            present sources in that order.

    Returns:
        CSpaceLayers with the grid's resolution, corner and shape (:func:`planner.grid.build_grid`).

    Raises:
        ValueError: bad margins or more than 8 sources; planner.errors.InvalidInput: bad
        resolution.
    """
    _check_margins(margins)
    groups: dict[str, list[Obstacle]] = {}
    for obs in obstacles:
        groups.setdefault(source_of(obs.tag), []).append(obs)
    order = list(dict.fromkeys(sources or ()))
    order += [s for s in SOURCE_ORDER if s in groups and s not in order]
    if len(order) > _MAX_SOURCES:
        raise ValueError(f"at most {_MAX_SOURCES} sources, got {order}")

    empty = build_grid(arm, (), resolution)  # validates the resolution, gives shape and corner
    shape = empty.occupied.shape
    cause = np.zeros(shape, dtype=np.int8)
    blockers = np.zeros(shape, dtype=np.uint8)
    occupied = np.zeros(shape, dtype=bool)
    for code, name in enumerate(order, start=1):
        group = groups.get(name)
        if not group:
            continue
        occ = build_grid(arm, group, resolution, margins[0]).occupied
        blockers[occ] |= np.uint8(1 << (code - 1))
        cause[occ & ~occupied] = code
        occupied |= occ
    # The union of the per-source grids is build_grid of all obstacles (rows and arcs are
    # per obstacle, then OR-ed), so the 0-margin grid of everything is not built again.
    level = np.where(occupied, -1, 0).astype(np.int8)
    still = ~occupied
    for k in range(1, len(margins)):
        if obstacles:
            if not still.any():
                break
            still &= ~build_grid(arm, obstacles, resolution, margins[k]).occupied
        level[still] = k
    return CSpaceLayers(
        resolution=float(resolution),
        lo=empty.lo,
        level=level,
        cause=cause,
        sources=tuple(order),
        margins=tuple(margins),
        blockers=blockers,
    )


def layers_for_state(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    zones: Sequence[Zone] = (),
    resolution: float = math.radians(1.0),
    margins: Sequence[float] = MARGINS_M,
) -> tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]]:
    """The moving arm's layers at a joint state, with the same obstacles the service plans with.

    Obstacles: :func:`robot_description.planning_scene.planning_scene`, which the service
    plans with (the other arms, then the keep-out zones over the moving arm's band).

    Args:
        params: The robot.
        joint_state: Every joint [m or rad] (the moving arm's J2/J3 do not change the map).
        moving_arm: ``"left"``, ``"middle"`` or ``"right"``.
        zones: Keep-out zones (robot frame).
        resolution: Cell size [rad].
        margins: Margins [m] of the bands.

    Returns:
        (layers, arm, obstacles): sources are the two other arms then ``"zone"`` (codes stable
        whether or not zones exist), then ``"other"`` if some obstacle is untagged.
    """
    scene = planning_scene(params, joint_state, moving_arm, zones)
    arm, obstacles = scene.arm, scene.obstacles
    names = [a for a in _ARMS if a in params.arms and a != moving_arm] + ["zone"]
    layers = compute_layers(arm, obstacles, resolution, margins, sources=names)
    return layers, arm, tuple(obstacles)


# --------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class PlotLayout:
    """Where the C-space plot sits in the image, and the pixel <-> configuration map.

    Pixel coordinates: x to the right, y downwards, integer values at pixel centres (what cv2
    and numpy indexing use: ``img[round(y), round(x)]``).

    Attributes:
        size_px: Image side [px] (the image is size_px x size_px).
        x0, y0: Top-left pixel of the plot area.
        width, height: Plot area [px].
        extent: (theta1_lo, theta1_hi, theta2_lo, theta2_hi) [rad] shown, edge to edge.
        font_scale: cv2 font scale of the labels.
        legend_rows: y of the centre line of the two legend rows [px].
    """

    size_px: int
    x0: int
    y0: int
    width: int
    height: int
    extent: tuple[float, float, float, float]
    font_scale: float
    legend_rows: tuple[int, int]

    def to_pixel(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """Pixel position(s) (x, y), float, of configuration(s) q (..., 2) [rad]."""
        q = np.asarray(q, dtype=float)
        lo1, hi1, lo2, hi2 = self.extent
        x = self.x0 - 0.5 + (q[..., 0] - lo1) / (hi1 - lo1) * self.width
        y = self.y0 - 0.5 + (hi2 - q[..., 1]) / (hi2 - lo2) * self.height
        return np.stack([x, y], axis=-1)

    def from_pixel(self, xy: Sequence[float] | np.ndarray) -> np.ndarray:
        """Configuration(s) (theta1, theta2) [rad] at pixel position(s) xy (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        lo1, hi1, lo2, hi2 = self.extent
        t1 = lo1 + (xy[..., 0] - self.x0 + 0.5) / self.width * (hi1 - lo1)
        t2 = hi2 - (xy[..., 1] - self.y0 + 0.5) / self.height * (hi2 - lo2)
        return np.stack([t1, t2], axis=-1)

    def inside(self, xy: Sequence[float] | np.ndarray) -> np.ndarray:
        """bool (...): pixel position(s) inside the plot area."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        return (
            (x >= self.x0 - 0.5)
            & (x < self.x0 + self.width - 0.5)
            & (y >= self.y0 - 0.5)
            & (y < self.y0 + self.height - 0.5)
        )


def _text_size(text: str, scale: float, thickness: int = 1) -> tuple[int, int]:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    return w, h


@lru_cache(maxsize=32)
def _layout(size_px: int, extent: tuple[float, float, float, float]) -> PlotLayout:
    if size_px < 160:
        raise ValueError(f"size_px must be >= 160, got {size_px}")
    s = size_px / 360.0
    fs = max(0.3, 0.36 * s)  # Hershey text below ~0.3 is not legible
    _, th = _text_size("0123456789", fs)
    row = max(11, round(14 * s))
    pad = max(2, round(3 * s))
    legend_h = pad + 2 * row + pad
    tick = max(2, round(3 * s))
    label_w, _ = _text_size("-120", fs)
    left = pad + th + 2 * pad + label_w + pad + tick
    bottom = tick + pad + th + 2 * pad + th + pad
    right = max(6, round(10 * s))
    side = min(size_px - left - right, size_px - legend_h - bottom)
    rows = (pad + row // 2, pad + row + row // 2)
    return PlotLayout(size_px, left, legend_h, side, side, extent, fs, rows)


def plot_layout(layers: CSpaceLayers, size_px: int = 360) -> PlotLayout:
    """The layout :func:`render` uses for these layers at this image size."""
    return _layout(int(size_px), layers.extent)


def to_pixel(
    layers: CSpaceLayers, q: Sequence[float] | np.ndarray, size_px: int = 360
) -> np.ndarray:
    """Pixel (x, y) [px, float] of configuration(s) q (..., 2) [rad] in :func:`render`'s image."""
    return plot_layout(layers, size_px).to_pixel(q)


def from_pixel(
    layers: CSpaceLayers, xy: Sequence[float] | np.ndarray, size_px: int = 360
) -> np.ndarray:
    """Configuration(s) (..., 2) [rad] at pixel position(s) xy in :func:`render`'s image."""
    return plot_layout(layers, size_px).from_pixel(xy)


# --------------------------------------------------------------------------- base image


def _resample(a: np.ndarray, n_px: int, axis: int) -> np.ndarray:
    """Cells -> pixels along one axis: nearest when enlarging, minimum per pixel when shrinking.

    Pixel c covers cells [floor(c n / n_px), floor((c + 1) n / n_px)) when shrinking, so every
    cell lands in exactly one pixel; enlarging takes the cell under the pixel's centre.
    """
    n = a.shape[axis]
    if n <= n_px:
        idx = ((np.arange(n_px) + 0.5) * n / n_px).astype(np.int64)
        return np.take(a, np.minimum(idx, n - 1), axis=axis)
    starts = (np.arange(n_px) * n) // n_px
    stops = np.append(starts[1:], n)
    out = np.take(a, starts, axis=axis)
    for off in range(1, int((stops - starts).max())):  # a few passes: ceil(n / n_px) cells
        idx = starts + off
        inside = idx < stops
        more = np.take(a, np.minimum(idx, n - 1), axis=axis)
        shape = [1] * a.ndim
        shape[axis] = n_px
        np.minimum(out, more, out=out, where=inside.reshape(shape))
    return out


def _palette(sources: tuple[str, ...], n_levels: int) -> np.ndarray:
    lut = np.zeros((256, 3), dtype=np.uint8)
    for k, name in enumerate(sources, start=1):
        lut[k] = SOURCE_COLOURS.get(name, _UNKNOWN_SOURCE)
    tones = _level_tones(n_levels)
    for lev in range(n_levels):
        lut[(lev + 1) * _CODE_STRIDE] = tones[lev]
    return lut


def _level_tones(n_levels: int) -> list[tuple[int, int, int]]:
    """Free-cell colours for n levels: LEVEL_COLOURS, spread when there are fewer or more."""
    if n_levels == len(LEVEL_COLOURS):
        return list(LEVEL_COLOURS)
    src = np.array(LEVEL_COLOURS, dtype=float)
    pos = np.linspace(0, len(src) - 1, n_levels) if n_levels > 1 else np.array([len(src) - 1.0])
    out = []
    for p in pos:
        k = min(int(p), len(src) - 2)
        t = p - k
        out.append(tuple(round(v) for v in (1 - t) * src[k] + t * src[k + 1]))
    return out


def _put_text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int],
    halo: bool = False,
) -> None:
    """Text with its baseline-left corner at org [px]; optional white halo for readability."""
    if halo:
        cv2.putText(img, text, org, _FONT, scale, _HALO, 3, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, colour, 1, cv2.LINE_AA)


def _label_box(
    img: np.ndarray, text: str, org: tuple[int, int], scale: float, colour: tuple[int, int, int]
) -> None:
    """Text at org (baseline-left) [px] on a mostly opaque white box, so it reads on any cell."""
    tw, th = _text_size(text, scale)
    hgt, wid = img.shape[:2]
    xa, ya = max(0, org[0] - 2), max(0, org[1] - th - 2)
    xb, yb = min(wid, org[0] + tw + 2), min(hgt, org[1] + 3)
    if xb > xa and yb > ya:
        box = img[ya:yb, xa:xb].astype(np.uint16)
        img[ya:yb, xa:xb] = ((box + 3 * np.array(_HALO, np.uint16)) // 4).astype(np.uint8)
    _put_text(img, text, org, scale, colour)


def _ticks_deg(lo: float, hi: float) -> list[float]:
    """Multiples of the tick step [deg] strictly inside (lo, hi) [deg]."""
    first = math.ceil(lo / _TICK_STEP_DEG + 1e-9)
    last = math.floor(hi / _TICK_STEP_DEG - 1e-9)
    return [k * _TICK_STEP_DEG for k in range(first, last + 1)]


def _build_base(layers: CSpaceLayers, size_px: int) -> np.ndarray:
    """The static image (cells, grid lines, axes, legend), (size_px, size_px, 3) uint8 RGB."""
    lay = plot_layout(layers, size_px)
    img = np.empty((size_px, size_px, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    # Cells -> image codes (occupied: cause; free: (level + 1) * stride); theta2 up.
    code = np.where(
        layers.level < 0, layers.cause, (layers.level.astype(np.int16) + 1) * _CODE_STRIDE
    ).astype(np.uint8)
    code = np.ascontiguousarray(code.T[::-1])  # (n2, n1): row 0 = largest theta2
    code = _resample(_resample(code, lay.height, 0), lay.width, 1)
    lut = _palette(layers.sources, len(layers.margins)).reshape(256, 1, 3)
    plot = cv2.LUT(cv2.merge([code, code, code]), lut)  # (h, w, 3) uint8; numpy take is 10x slower
    # Faint grid lines at the ticks.
    lo1, hi1, lo2, hi2 = layers.extent_deg
    xt = [(t, round(float(lay.to_pixel((math.radians(t), 0.0))[0]))) for t in
          _ticks_deg(lo1, hi1)]
    yt = [(t, round(float(lay.to_pixel((0.0, math.radians(t)))[1]))) for t in
          _ticks_deg(lo2, hi2)]
    for _, x in xt:
        c = x - lay.x0
        plot[:, c] = (plot[:, c].astype(np.uint16) * 3 // 4).astype(np.uint8)
    for _, y in yt:
        r = y - lay.y0
        plot[r, :] = (plot[r, :].astype(np.uint16) * 3 // 4).astype(np.uint8)
    x0, y0, w, h = lay.x0, lay.y0, lay.width, lay.height
    img[y0 : y0 + h, x0 : x0 + w] = plot
    cv2.rectangle(img, (x0 - 1, y0 - 1), (x0 + w, y0 + h), _FRAME, 1)

    fs = lay.font_scale
    s = size_px / 360.0
    tick = max(2, round(3 * s))
    pad = max(2, round(3 * s))
    _, th = _text_size("0", fs)
    # x axis: ticks, labels, title.
    for t, x in xt:
        cv2.line(img, (x, y0 + h), (x, y0 + h + tick), _FRAME, 1)
        label = f"{t:.0f}"
        tw, _ = _text_size(label, fs)
        _put_text(img, label, (x - tw // 2, y0 + h + tick + pad + th), fs, _TEXT)
    title = "J2 shoulder [deg]"
    tw, _ = _text_size(title, fs)
    _put_text(img, title, (x0 + (w - tw) // 2, y0 + h + tick + 3 * pad + 2 * th), fs, _TEXT)
    # y axis: ticks, labels, title (turned 90 deg counter-clockwise).
    for t, y in yt:
        cv2.line(img, (x0 - 1 - tick, y), (x0 - 1, y), _FRAME, 1)
        label = f"{t:.0f}"
        tw, _ = _text_size(label, fs)
        _put_text(img, label, (x0 - 1 - tick - pad - tw, y + th // 2), fs, _TEXT)
    title = "J3 elbow [deg]"
    tw, _ = _text_size(title, fs)
    strip = np.empty((th + 2 * pad, tw + 2), dtype=np.uint8)
    strip[:] = 255
    cv2.putText(strip, title, (1, th + pad - 1), _FONT, fs, 0, 1, cv2.LINE_AA)
    turned = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)  # (tw + 2, th + 2 pad)
    ty = y0 + max(0, (h - turned.shape[0]) // 2)
    turned = turned[: size_px - ty, :]
    alpha = (255 - turned.astype(np.float32))[..., None] / 255.0
    region = img[ty : ty + turned.shape[0], pad : pad + turned.shape[1]]
    region[:] = (region * (1 - alpha) + np.array(_TEXT) * alpha).astype(np.uint8)
    _draw_legend(img, lay, layers)
    img.setflags(write=False)
    return img


def _draw_legend(img: np.ndarray, lay: PlotLayout, layers: CSpaceLayers) -> None:
    """Two rows above the plot: source colours and the path; free-space bands by margin."""
    fs = lay.font_scale
    s = lay.size_px / 360.0
    sw = max(7, round(10 * s))
    gap = max(4, round(7 * s))
    _, th = _text_size("0", fs)
    limit = lay.size_px - 2

    def item(x: int, yc: int, colour: tuple[int, int, int] | None, text: str) -> int:
        tw, _ = _text_size(text, fs)
        need = (sw + 3 if colour is not None else 0) + tw
        if x + need > limit:
            return x
        if colour is not None:
            cv2.rectangle(img, (x, yc - sw // 2), (x + sw - 1, yc + sw // 2), colour, -1)
            cv2.rectangle(img, (x, yc - sw // 2), (x + sw - 1, yc + sw // 2), _FRAME, 1)
            x += sw + 3
        _put_text(img, text, (x, yc + th // 2), fs, _TEXT)
        return x + tw + gap

    r1, r2 = lay.legend_rows
    x = lay.x0
    x = item(x, r1, None, "blocked by:")
    for name in layers.sources:
        x = item(x, r1, SOURCE_COLOURS.get(name, _UNKNOWN_SOURCE), name)
    tw, _ = _text_size("path", fs)
    if x + sw + 3 + tw <= limit:
        cv2.line(img, (x, r1), (x + sw, r1), PATH_COLOUR, max(2, round(3 * s)))
        _put_text(img, "path", (x + sw + 3, r1 + th // 2), fs, _TEXT)
    x = lay.x0
    x = item(x, r2, None, "free at [mm]:")
    tones = _level_tones(len(layers.margins))
    for k in range(len(layers.margins) - 1, -1, -1):
        x = item(x, r2, tones[k], f">={layers.margins[k] * 1e3:g}")


@lru_cache(maxsize=8)
def _cached_base(layers: CSpaceLayers, size_px: int) -> np.ndarray:
    return _build_base(layers, size_px)


def render_base(layers: CSpaceLayers, size_px: int = 360) -> np.ndarray:
    """The static part of :func:`render`'s image, cached per (layers, size_px); read-only."""
    return _cached_base(layers, int(size_px))


# --------------------------------------------------------------------------- overlays


def _pix(lay: PlotLayout, q: np.ndarray) -> np.ndarray:
    """Rounded pixel positions (..., 2) int32 of configurations (..., 2) [rad]."""
    lim = 4 * lay.size_px  # far-off points stay far off, but never overflow int32
    return np.round(np.clip(lay.to_pixel(q), -lim, lim)).astype(np.int32)


def _polyline(
    img: np.ndarray, lay: PlotLayout, q: np.ndarray | None, colour: tuple[int, int, int],
    thickness: int,
) -> None:
    if q is None:
        return
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    q = q[np.all(np.isfinite(q), axis=1)]
    if len(q) == 0:
        return
    p = _pix(lay, q)
    if len(p) == 1:
        cv2.circle(img, tuple(int(v) for v in p[0]), max(1, thickness // 2), colour, -1)
        return
    cv2.polylines(img, [p.reshape(-1, 1, 2)], False, colour, thickness, cv2.LINE_AA)


_GOAL_MARKERS = (cv2.MARKER_TILTED_CROSS, cv2.MARKER_STAR, cv2.MARKER_DIAMOND,
                 cv2.MARKER_TRIANGLE_UP, cv2.MARKER_SQUARE)
_GOAL_MARKER_BY_NAME = {"elbow_up": cv2.MARKER_TILTED_CROSS, "elbow_down": cv2.MARKER_STAR}


def _goal_label(name: str, valid: bool | None) -> str:
    short = name.removeprefix("elbow_")
    if valid is None:
        return short
    return f"{short} {'ok' if valid else 'blocked'}"


Box = tuple[int, int, int, int]
"""A pixel rectangle (x0, y0, x1, y1), x1 and y1 exclusive."""


@dataclass(frozen=True)
class PlacedGoal:
    """A goal marker and its label as drawn: marker centre, shape and size [px], the label's
    text, baseline-left origin and box [px], its colour."""

    name: str
    at: tuple[int, int]
    marker: int
    size: int
    label: str
    org: tuple[int, int]
    box: Box
    colour: tuple[int, int, int]


def _overlap(a: Box, b: Box) -> int:
    """Shared area of two boxes [px^2]."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0, w) * max(0, h)


def current_dot_box(lay: PlotLayout, current: np.ndarray | None) -> Box | None:
    """The box of the current-configuration dot and its white ring [px], or None."""
    if current is None:
        return None
    qc = np.asarray(current, dtype=float).reshape(2)
    if not np.all(np.isfinite(qc)):
        return None
    x, y = (int(v) for v in _pix(lay, qc))
    r = max(5, round(7 * lay.size_px / 360.0)) + 1
    return (x - r, y - r, x + r + 1, y + r + 1)


def _place_goals(
    lay: PlotLayout,
    current: np.ndarray | None,
    goals: Mapping[str, np.ndarray] | None,
    goal_valid: Mapping[str, bool] | None,
) -> list[PlacedGoal]:
    """Where each goal's marker and label go: each label at the first of eight places around
    its marker (right-above first) that stays in the image and covers no marker, no other
    label and not the current-configuration dot; the least covering one when none is free
    (issue 13 defect 10: at start "up ok", "down ok" and the dot lay on one another)."""
    s = lay.size_px / 360.0
    fs = lay.font_scale
    size = max(9, round(13 * s))
    m = size // 2  # a marker's half extent [px]
    half = m + 4  # a label's offset from its marker's centre [px]
    _, th = _text_size("0", fs)
    shown = []
    for k, (name, q) in enumerate((goals or {}).items()):
        qa = np.asarray(q, dtype=float).reshape(2)
        if not np.all(np.isfinite(qa)):
            continue
        valid = None if goal_valid is None or name not in goal_valid else bool(goal_valid[name])
        marker = _GOAL_MARKER_BY_NAME.get(name, _GOAL_MARKERS[k % len(_GOAL_MARKERS)])
        x, y = (int(v) for v in _pix(lay, qa))
        shown.append((name, (x, y), marker, _goal_label(name, valid), GOAL_COLOURS[valid]))
    taken: list[Box] = [(x - m, y - m, x + m + 1, y + m + 1) for _, (x, y), _, _, _ in shown]
    dot = current_dot_box(lay, current)
    if dot is not None:
        taken.append(dot)
    placed = []
    for name, (x, y), marker, label, colour in shown:
        tw, _ = _text_size(label, fs)
        candidates = []
        for dy in (-half, half + th, -half - th - 4, half + 2 * th + 4):
            for lx in (x + half, x - half - tw):
                candidates.append((lx, y + dy))
        candidates += [(x - tw // 2, y - half - 2), (x - tw // 2, y + half + th + 2)]
        best: tuple[int, Box, tuple[int, int]] | None = None
        for org in candidates:
            box = (org[0] - 2, org[1] - th - 2, org[0] + tw + 2, org[1] + 3)
            outside = (box[0] < 0 or box[1] < 0 or box[2] > lay.size_px
                       or box[3] > lay.size_px)
            cover = sum(_overlap(box, t) for t in taken) + (10**6 if outside else 0)
            if best is None or cover < best[0]:
                best = (cover, box, org)
            if cover == 0:
                break
        assert best is not None
        _, box, org = best
        taken.append(box)
        placed.append(PlacedGoal(name, (x, y), marker, size, label, org, box, colour))
    return placed


def goal_label_boxes(
    layers: CSpaceLayers,
    current: Sequence[float] | np.ndarray | None,
    goals: Mapping[str, Sequence[float] | np.ndarray] | None,
    goal_valid: Mapping[str, bool] | None = None,
    size_px: int = 360,
) -> tuple[dict[str, Box], Box | None]:
    """(goal name -> its label's box, the current dot's box) [px] as :func:`render` draws
    them with these arguments."""
    lay = plot_layout(layers, size_px)
    cur = None if current is None else np.asarray(current, float)
    gs = {k: np.asarray(v, float) for k, v in (goals or {}).items()}
    return ({g.name: g.box for g in _place_goals(lay, cur, gs, goal_valid)},
            current_dot_box(lay, cur))



def _draw_overlays(
    img: np.ndarray,
    lay: PlotLayout,
    current: np.ndarray | None,
    goals: Mapping[str, np.ndarray] | None,
    goal_valid: Mapping[str, bool] | None,
    path: np.ndarray | None,
    executed: np.ndarray | None,
    expanded: np.ndarray | None,
    underlay: Callable[[np.ndarray, PlotLayout], None] | None = None,
) -> None:
    s = lay.size_px / 360.0
    x0, y0, w, h = lay.x0, lay.y0, lay.width, lay.height
    if underlay is not None:
        underlay(img, lay)
    plot = img[y0 : y0 + h, x0 : x0 + w]
    if expanded is not None and len(expanded):
        p = _pix(lay, np.asarray(expanded, dtype=float).reshape(-1, 2)) - (x0, y0)
        ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
        p = p[ok]
        px = plot[p[:, 1], p[:, 0]].astype(np.uint16)
        plot[p[:, 1], p[:, 0]] = ((px + EXPANDED_COLOUR) // 2).astype(np.uint8)
    # Lines may not leave the plot area.
    sub = np.ascontiguousarray(plot)
    shifted = PlotLayout(lay.size_px, 0, 0, w, h, lay.extent, lay.font_scale, lay.legend_rows)
    _polyline(sub, shifted, executed, EXECUTED_COLOUR, max(1, round(1.5 * s)))
    _polyline(sub, shifted, path, PATH_COLOUR, max(3, round(3 * s)))
    plot[:] = sub

    for g in _place_goals(lay, current, goals, goal_valid):
        cv2.drawMarker(img, g.at, _HALO, g.marker, g.size + 2, max(4, round(4 * s)),
                       cv2.LINE_AA)
        cv2.drawMarker(img, g.at, g.colour, g.marker, g.size, max(2, round(2 * s)), cv2.LINE_AA)
        _label_box(img, g.label, g.org, lay.font_scale, g.colour)
    if current is not None:
        qc = np.asarray(current, dtype=float).reshape(2)
        if np.all(np.isfinite(qc)):
            c = tuple(int(v) for v in _pix(lay, qc))
            cv2.circle(img, c, max(5, round(7 * s)), _HALO, -1, cv2.LINE_AA)
            cv2.circle(img, c, max(3, round(4.5 * s)), CURRENT_COLOUR, -1, cv2.LINE_AA)


def render(
    layers: CSpaceLayers,
    *,
    current: Sequence[float] | np.ndarray | None = None,
    goals: Mapping[str, Sequence[float] | np.ndarray] | None = None,
    goal_valid: Mapping[str, bool] | None = None,
    path: np.ndarray | None = None,
    executed: np.ndarray | None = None,
    expanded: np.ndarray | None = None,
    size_px: int = 360,
    underlay: Callable[[np.ndarray, PlotLayout], None] | None = None,
) -> np.ndarray:
    """The heatmap image with the markers.

    Drawn in this order over the cached base (:func:`render_base`): the ``underlay`` (e.g.
    the search footprint, app.console.search_footprint), expanded cells (cyan
    tint), executed trace (thin dark line), previewed path (thick magenta line), goals (a
    cross per IK branch: ``elbow_up`` an X, ``elbow_down`` an asterisk, other names further
    shapes; labelled "up"/"down" plus "ok"/"blocked" when ``goal_valid`` has the name; green
    when valid, red when blocked, black when unknown), the current configuration (black dot in
    a white ring). Non-finite points are skipped; lines are clipped to the plot area.

    Args:
        layers: From :func:`compute_layers`.
        current: (2,) current (theta1, theta2) [rad].
        goals: Branch name -> (2,) goal configuration [rad].
        goal_valid: Branch name -> whether that goal is reachable/free.
        path: (N, 2) previewed joint path [rad] (no wrap: the limits are inside +-180 deg).
        executed: (M, 2) executed trace [rad].
        expanded: (K, 2) configurations [rad] (e.g. centres of the cells the search expanded).
        size_px: Image side [px], >= 160.
        underlay: Draws into the image (in place) before any line or marker, given the
            plot's layout; it may change only the plot area.

    Returns:
        (size_px, size_px, 3) uint8 RGB, row 0 at the top (largest theta2); a new array.
    """
    lay = plot_layout(layers, size_px)
    img = render_base(layers, size_px).copy()
    goal_points = (None if goals is None
                   else {k: np.asarray(v, dtype=float) for k, v in goals.items()})
    _draw_overlays(img, lay, None if current is None else np.asarray(current, float),
                   goal_points, goal_valid, path, executed, expanded, underlay)
    return img


# --------------------------------------------------------------------------- cache


@dataclass
class _Entry:
    params: RobotParams
    key: tuple
    names: tuple[str, ...]
    values: np.ndarray
    result: tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]]


class HeatmapCache:
    """The last layers, recomputed only when something that shapes the map has moved.

    What shapes the map: every joint of the other arms, the moving arm's J1, J4-J6 and passive
    joints (its J2/J3 only move the current-configuration dot), the zones, the moving arm, the
    resolution and the margins. A joint counts as moved when it differs from the value the
    cached layers were computed with by more than ``angle_tol`` [rad] (revolute) or
    ``length_tol`` [m] (prismatic). Comparing with the computed-at value, not rounding to a
    grid, means noise around a rounding boundary never triggers recomputes, while a slow drift
    does once it adds up to the tolerance.

    Thread-safe: one lock around the check and the computation, so concurrent callers with
    the same state compute once.

    Args:
        angle_tol: Revolute tolerance [rad].
        length_tol: Prismatic tolerance [m].
        margins: Margins [m] of the bands.
        compute: The function that builds the layers (default :func:`layers_for_state`).
    """

    def __init__(
        self,
        *,
        angle_tol: float = 1e-5,
        length_tol: float = 1e-6,
        margins: Sequence[float] = MARGINS_M,
        compute: Callable[..., tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]]] = (
            layers_for_state
        ),
    ) -> None:
        _check_margins(margins)
        self._angle_tol = float(angle_tol)
        self._length_tol = float(length_tol)
        self._margins = tuple(float(m) for m in margins)
        self._compute = compute
        self._lock = threading.Lock()
        self._entry: _Entry | None = None
        self._recomputes = 0

    @property
    def recomputes(self) -> int:
        """How many times the layers were computed."""
        return self._recomputes

    @property
    def last(self) -> tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]] | None:
        """(layers, arm, obstacles) of the last computation, or None."""
        entry = self._entry
        return None if entry is None else entry.result

    def invalidate(self) -> None:
        """Forget the cached layers (the next get recomputes)."""
        with self._lock:
            self._entry = None

    def get(
        self,
        params: RobotParams,
        joint_state: Mapping[str, float],
        moving_arm: str,
        zones: Sequence[Zone] = (),
        resolution: float = math.radians(1.0),
    ) -> CSpaceLayers:
        """The layers for this state: cached unless a map input moved (see the class doc).

        Args:
            params: The robot.
            joint_state: Every joint [m or rad].
            moving_arm: The arm whose C-space is shown.
            zones: Keep-out zones.
            resolution: Cell size [rad].
        """
        return self.get_scene(params, joint_state, moving_arm, zones, resolution)[0]

    def get_scene(
        self,
        params: RobotParams,
        joint_state: Mapping[str, float],
        moving_arm: str,
        zones: Sequence[Zone] = (),
        resolution: float = math.radians(1.0),
    ) -> tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]]:
        """Like :meth:`get`, but (layers, arm, obstacles) of the same computation, atomically.

        Use this rather than :meth:`get` then :attr:`last` when another thread may call the
        cache in between.
        """
        skip = {f"{moving_arm}_j2_shoulder", f"{moving_arm}_j3_elbow"}
        names = tuple(sorted(n for n in joint_state if n not in skip))
        values = np.array([float(joint_state[n]) for n in names])
        zone_key = tuple(sorted(z.model_dump_json() for z in zones))
        key = (moving_arm, float(resolution), zone_key)
        with self._lock:
            e = self._entry
            if (
                e is not None
                and e.params is params
                and e.key == key
                and e.names == names
                and np.all(np.abs(values - e.values) <= self._tolerances(names))
            ):
                return e.result
            result = self._compute(params, joint_state, moving_arm, tuple(zones), resolution,
                                   self._margins)
            self._recomputes += 1
            self._entry = _Entry(params, key, names, values, result)
            return result

    def _tolerances(self, names: tuple[str, ...]) -> np.ndarray:
        return np.array([
            self._length_tol if any(n.endswith(s) for s in PRISMATIC_SUFFIXES)
            else self._angle_tol
            for n in names
        ])
