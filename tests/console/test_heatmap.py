"""Tests for app/console/heatmap.py: layers agree with the planner's grid, the image shows them."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracle import collides

from app.console.heatmap import (
    CURRENT_COLOUR,
    EXPANDED_COLOUR,
    GOAL_COLOURS,
    LEVEL_COLOURS,
    MARGINS_M,
    PATH_COLOUR,
    SOURCE_COLOURS,
    CSpaceLayers,
    HeatmapCache,
    compute_layers,
    from_pixel,
    goal_label_boxes,
    layers_for_state,
    plot_layout,
    render,
    render_base,
    source_of,
    to_pixel,
)
from planner.arm import PlanarArm
from planner.distance import clearance
from planner.grid import build_grid
from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle, obstacle_arrays
from robot_description.colours import ARM_COLOURS, rgb8
from robot_description.extraction import moving_arm_model
from robot_description.kinematics import cspace_frame
from robot_description.parameters import RobotParams, load_parameters
from robot_description.planning_scene import planning_scene
from robot_description.presets import PAPER_TARGET_DEG, preset_state
from robot_description.zones import CylinderZone, Zone
from tests.planner.scenes import arms, obstacle_lists

RES = math.radians(1.0)
TIE_M = 1e-12  # [m] a distance this close to the margin is a tie (float rounding)
TAGS = ("left upper arm", "right forearm", "middle implant", "zone 1234abcd head", "", "tray")


@pytest.fixture(scope="module")
def params() -> RobotParams:
    return load_parameters()


@pytest.fixture(scope="module")
def paper_state(params: RobotParams) -> dict[str, float]:
    return preset_state(params, "paper_v_a")


@pytest.fixture(scope="module")
def paper(
    params: RobotParams, paper_state: dict[str, float]
) -> tuple[CSpaceLayers, PlanarArm, tuple[Obstacle, ...]]:
    """(layers, arm, obstacles) of the middle arm in the paper scene at 1 deg."""
    return layers_for_state(params, paper_state, "middle", resolution=RES)


def _zone_at(
    params: RobotParams, state: dict[str, float], planar_xy: tuple[float, float], radius: float,
    zid: str,
) -> Zone:
    """A vertical cylinder zone whose axis passes through planar_xy [m] of the middle arm."""
    _, band = moving_arm_model(params, state, "middle")
    C = cspace_frame(params, "middle", state["middle_j1_lift"])
    z = 0.5 * (band[0] + band[1])
    centre = C @ np.array([planar_xy[0], planar_xy[1], z, 1.0])
    spec = CylinderZone(center_m=tuple(float(v) for v in centre[:3]), radius_m=radius,
                        height_m=0.3)
    return Zone(id=zid, created_at="2026-12-13T00:00:00.000+00:00", zone=spec)


def _check_against_build_grid(layers: CSpaceLayers, arm, obstacles, res, margins) -> None:
    """Every claim the layers make, checked with planner.grid.build_grid directly."""
    raw = [build_grid(arm, obstacles, res, m).occupied for m in margins]
    assert layers.shape == raw[0].shape
    np.testing.assert_allclose(layers.lo, build_grid(arm, obstacles, res).lo)
    for k in range(len(margins) - 1):  # a bigger margin never frees a cell
        assert not np.any(raw[k] & ~raw[k + 1]), k
    for k in range(len(margins)):
        np.testing.assert_array_equal(layers.level >= k, ~raw[k], err_msg=f"margin {k}")
    # Occupied at the first margin <=> a cause; the union of the sources is the whole grid.
    np.testing.assert_array_equal(layers.cause > 0, raw[0])
    np.testing.assert_array_equal(layers.level < 0, raw[0])
    seen = np.zeros(layers.shape, dtype=bool)
    for code, name in enumerate(layers.sources, start=1):
        group = [o for o in obstacles if source_of(o.tag) == name]
        alone = build_grid(arm, group, res, margins[0]).occupied
        assert alone[layers.cause == code].all(), name  # that source alone blocks it
        assert not np.any((layers.cause == code) & seen), name  # the first source wins
        bit = (layers.blockers >> (code - 1)) & 1
        np.testing.assert_array_equal(bit.astype(bool), alone, err_msg=name)
        seen |= alone
    np.testing.assert_array_equal(seen, raw[0])


# --------------------------------------------------------------------------- layers


def test_source_of_reads_the_arm_word_and_zones() -> None:
    assert source_of("left forearm") == "left"
    assert source_of("right bone clamp") == "right"
    assert source_of("middle implant") == "middle"
    assert source_of("zone 3fa2c1d0 head") == "zone"
    assert source_of("zone 3fa2c1d0") == "zone"
    assert source_of("") == "other"
    assert source_of("leftover tray") == "other"


def test_paper_scene_layers_match_build_grid(paper) -> None:
    layers, arm, obstacles = paper
    assert layers.sources == ("left", "right", "zone")
    assert layers.margins == MARGINS_M
    assert layers.level.dtype == np.int8 and layers.cause.dtype == np.int8
    _check_against_build_grid(layers, arm, obstacles, RES, MARGINS_M)
    # Both side arms block something, there is no zone, every band is present.
    counts = np.bincount(layers.cause.ravel(), minlength=4)
    assert counts[1] > 1000 and counts[2] > 1000 and counts[3] == 0
    assert set(np.unique(layers.level)) == {-1, 0, 1, 2, 3}
    # The start (0, 0) is free; the paper's straight path crosses the left arm's region.
    assert layers.level[layers.cell_of((0.0, 0.0))] >= 0
    goal = np.radians(PAPER_TARGET_DEG)
    line = np.linspace((0.0, 0.0), goal, 200)
    assert any(layers.cause[layers.cell_of(q)] == layers.code("left") for q in line)


def test_paper_layers_at_half_degree_match_build_grid(params, paper_state) -> None:
    res = math.radians(0.5)
    layers, arm, obstacles = layers_for_state(params, paper_state, "middle", resolution=res)
    assert layers.shape == (680, 680)
    _check_against_build_grid(layers, arm, obstacles, res, MARGINS_M)


@st.composite
def tagged_scenes(draw: st.DrawFn):
    arm = draw(arms())
    obstacles = []
    for obs in draw(obstacle_lists(arm, max_size=5)):
        tag = draw(st.sampled_from(TAGS))
        if isinstance(obs, PointObstacle):
            obstacles.append(PointObstacle(obs.p, obs.radius, tag))
        else:
            obstacles.append(SegmentObstacle(obs.a, obs.b, obs.radius, tag))
    return arm, obstacles


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    scene=tagged_scenes(),
    res_deg=st.sampled_from([2.0, 3.0, 5.0]),
    margins=st.sampled_from([MARGINS_M, (0.0, 0.03), (0.002, 0.004, 0.05), (0.0,)]),
    fixed=st.booleans(),
)
def test_random_scenes_layers_match_build_grid(scene, res_deg, margins, fixed) -> None:
    arm, obstacles = scene
    res = math.radians(res_deg)
    sources = ("right", "left", "zone") if fixed else None
    layers = compute_layers(arm, obstacles, res, margins, sources=sources)
    present = {source_of(o.tag) for o in obstacles}
    assert present <= set(layers.sources)
    if fixed:
        assert layers.sources[:3] == ("right", "left", "zone")
    _check_against_build_grid(layers, arm, obstacles, res, margins)


def test_no_obstacles_is_free_at_every_margin(paper) -> None:
    _, arm, _ = paper
    layers = compute_layers(arm, (), RES)
    assert layers.sources == ()
    assert np.all(layers.level == len(MARGINS_M) - 1) and not layers.cause.any()


def test_bad_inputs_raise(paper) -> None:
    _, arm, obstacles = paper
    with pytest.raises(ValueError, match="ascending"):
        compute_layers(arm, obstacles, RES, (0.0, 0.01, 0.005))
    with pytest.raises(ValueError, match="exactly where"):
        CSpaceLayers(RES, (0.0, 0.0), np.zeros((3, 3), np.int8), np.ones((3, 3), np.int8),
                     ("left",))
    with pytest.raises(ValueError, match="equal"):
        CSpaceLayers(RES, (0.0, 0.0), np.zeros((3, 3), np.int8), np.zeros((3, 2), np.int8), ())


def _band_edge_cells(layers: CSpaceLayers, k: int) -> np.ndarray:
    """(m, 2) cells at level exactly k with a 4-neighbour at a lower level (errors show first)."""
    lev = layers.level
    pad = np.pad(lev, 1, constant_values=127)
    lower = np.zeros(lev.shape, dtype=bool)
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        lower |= pad[1 + di : 1 + di + lev.shape[0], 1 + dj : 1 + dj + lev.shape[1]] < k
    return np.argwhere((lev == k) & lower)


def _assert_clear_inside(layers, arm, obstacles, cells, margin, rng) -> int:
    """Sample every closed cell (corners, edge midpoints, random points); return points tried."""
    a, b, r = obstacle_arrays(obstacles)
    offsets = [(0, 0), (0, 1), (1, 0), (1, 1), (0.5, 0), (0, 0.5), (1, 0.5), (0.5, 1)]
    offsets += [tuple(rng.random(2)) for _ in range(4)]
    res = layers.resolution
    tried = 0
    for i, j in cells:
        q = np.array([[layers.lo[0] + (i + u) * res, layers.lo[1] + (j + v) * res]
                      for u, v in offsets])
        # The planner's exact distance and the independent workspace oracle.
        assert np.all(clearance(arm, a, b, r, q, margin) > -TIE_M), (i, j, margin)
        for t1, t2 in q:
            # A clear cell's clearance is at least the margin; the oracle counts touching as
            # a collision, so an exact tie (e.g. an obstacle behind the J2 axis, at the margin
            # from the upper arm for every theta1) is held to the same tolerance.
            assert not collides(arm, obstacles, t1, t2, margin - TIE_M), (i, j, t1, t2, margin)
        tried += len(q)
    return tried


def test_paper_levels_are_clear_by_the_oracle(paper) -> None:
    layers, arm, obstacles = paper
    rng = np.random.default_rng(5)
    tried = 0
    for k, margin in enumerate(MARGINS_M):
        cells = _band_edge_cells(layers, k)
        assert len(cells) > 0, k
        picks = cells[rng.choice(len(cells), size=min(12, len(cells)), replace=False)]
        tried += _assert_clear_inside(layers, arm, obstacles, picks, margin, rng)
    assert tried == 4 * 12 * 12


def test_oracle_finds_collisions_in_deep_occupied_cells(paper) -> None:
    """The other direction (loosely): deep inside a source's region the arm does collide."""
    layers, arm, obstacles = paper
    for name in ("left", "right"):
        mask = layers.cause == layers.code(name)
        deep = mask.copy()
        for s in (-3, 3):
            deep &= np.roll(mask, s, axis=0) & np.roll(mask, s, axis=1)
        cells = np.argwhere(deep)
        assert len(cells) > 20
        group = [o for o in obstacles if source_of(o.tag) == name]
        for i, j in cells[:: max(1, len(cells) // 20)]:
            t1, t2 = layers.centre(i, j)
            assert collides(arm, group, t1, t2), (name, i, j)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene=tagged_scenes(), seed=st.integers(0, 2**31))
def test_random_levels_are_clear_by_the_oracle(scene, seed) -> None:
    arm, obstacles = scene
    layers = compute_layers(arm, obstacles, math.radians(4.0))
    rng = np.random.default_rng(seed)
    for k, margin in enumerate(MARGINS_M):
        cells = _band_edge_cells(layers, k)
        if len(cells):
            picks = cells[rng.choice(len(cells), size=min(4, len(cells)), replace=False)]
            _assert_clear_inside(layers, arm, obstacles, picks, margin, rng)


def test_zones_follow_the_service_projection(params, paper_state) -> None:
    zone = _zone_at(params, paper_state, (0.42, -0.25), 0.04, "a" * 32)
    layers, arm, obstacles = layers_for_state(params, paper_state, "middle", (zone,), RES)
    assert layers.sources == ("left", "right", "zone")
    # Exactly the obstacles the service plans with (robot_description.planning_scene, whose
    # own test builds them independently).
    scene = planning_scene(params, paper_state, "middle", (zone,))
    assert len(scene.obstacles) == scene.n_arm_obstacles + 1
    assert obstacles == scene.obstacles and arm == scene.arm
    _check_against_build_grid(layers, arm, obstacles, RES, MARGINS_M)
    assert np.count_nonzero(layers.cause == layers.code("zone")) > 100


# --------------------------------------------------------------------------- render


def _dark(img: np.ndarray) -> np.ndarray:
    return img.astype(int).sum(axis=-1) < 300


def _px(layers: CSpaceLayers, q, size_px: int = 360) -> tuple[int, int]:
    x, y = np.round(to_pixel(layers, q, size_px)).astype(int)
    return int(x), int(y)


def test_render_shape_dtype(paper) -> None:
    layers = paper[0]
    img = render(layers)
    assert img.shape == (360, 360, 3) and img.dtype == np.uint8
    assert render(layers, size_px=480).shape == (480, 480, 3)
    with pytest.raises(ValueError, match="size_px"):
        render(layers, size_px=100)


def test_current_marker_is_a_white_ringed_black_dot(paper) -> None:
    layers = paper[0]
    q = np.radians((40.0, 20.0))  # inside the left arm's (blue) region
    assert layers.cause[layers.cell_of(q)] == layers.code("left")
    img = render(layers, current=q)
    x, y = _px(layers, q)
    assert tuple(img[y, x]) == CURRENT_COLOUR
    assert tuple(img[y, x + 2]) == CURRENT_COLOUR
    assert tuple(img[y, x + 6]) == (255, 255, 255) and tuple(img[y - 6, x]) == (255, 255, 255)
    assert tuple(render(layers)[y, x + 6]) == SOURCE_COLOURS["left"]


def test_goals_are_distinguishable_labelled_and_coloured_by_validity(paper) -> None:
    layers = paper[0]
    up, down = np.radians((-100.0, 140.0)), np.radians((-140.0, -130.0))
    base = render(layers)
    img = render(layers, goals={"elbow_up": up, "elbow_down": down},
                 goal_valid={"elbow_up": True, "elbow_down": False})
    (xu, yu), (xd, yd) = _px(layers, up), _px(layers, down)
    assert tuple(img[yu, xu]) == GOAL_COLOURS[True]
    assert tuple(img[yd, xd]) == GOAL_COLOURS[False]
    # Different shapes: the up branch is an X (diagonals), the down branch an asterisk (+ too).
    same = render(layers, goals={"elbow_up": up, "elbow_down": down},
                  goal_valid={"elbow_up": True, "elbow_down": True})
    green = np.array(GOAL_COLOURS[True])
    assert np.array_equal(same[yu + 3, xu + 3], green) and np.array_equal(same[yd + 3, xd + 3],
                                                                          green)
    assert not np.array_equal(same[yu, xu + 5], green)
    assert np.array_equal(same[yd, xd + 5], green)
    # A label to the right of each marker (text pixels where the base had none).
    for x, y in ((xu, yu), (xd, yd)):
        box = (slice(y - 18, y), slice(x + 8, x + 70))
        changed = np.any(img[box] != base[box], axis=-1)
        assert changed.sum() > 40, (x, y)
    # Without validity the goal is drawn in the "unknown" colour.
    plain = render(layers, goals={"elbow_up": up})
    assert tuple(plain[yu, xu]) == GOAL_COLOURS[None]


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> int:
    return (max(0, min(a[2], b[2]) - max(a[0], b[0]))
            * max(0, min(a[3], b[3]) - max(a[1], b[1])))


@pytest.mark.parametrize("dq_deg", [(0.5, 4.0, 4.0, -4.0), (1.0, 1.0, -1.0, -1.0),
                                    (0.0, 0.0, 0.0, 0.0), (-2.0, 0.5, 2.0, 0.5)])
def test_goal_labels_cover_neither_each_other_nor_the_current_dot(paper, dq_deg) -> None:
    """Issue 13 defect 10: with both goals beside the current configuration (a target a few
    degrees away, as at start), "up ok", "down ok" and the dot lay on one another (fec167e's
    placement: the labels' boxes overlapped by 261 px^2 in the console's start scene). Each
    label is drawn where its box says (text pixels inside it)."""
    layers = paper[0]
    here = np.radians((-40.0, 60.0))
    up = here + np.radians(dq_deg[:2])
    down = here + np.radians(dq_deg[2:])
    goals = {"elbow_up": up, "elbow_down": down}
    valid = {"elbow_up": True, "elbow_down": True}
    labels, dot = goal_label_boxes(layers, here, goals, valid)
    assert dot is not None and set(labels) == set(goals)
    (a, b) = labels.values()
    assert _overlap(a, b) == 0, labels
    assert _overlap(a, dot) == 0 and _overlap(b, dot) == 0, (labels, dot)
    base = render(layers, current=here)
    img = render(layers, current=here, goals=goals, goal_valid=valid)
    for box in labels.values():
        assert 0 <= box[0] < box[2] <= 360 and 0 <= box[1] < box[3] <= 360, box
        inside = img[box[1]:box[3], box[0]:box[2]] != base[box[1]:box[3], box[0]:box[2]]
        assert np.any(inside, axis=-1).sum() > 40, box


def test_path_executed_and_expanded_are_drawn(paper) -> None:
    layers = paper[0]
    path = np.radians([[-150.0, -150.0], [-100.0, -150.0], [-100.0, -130.0]])
    executed = np.radians([[-150.0, 150.0], [-120.0, 150.0]])
    cells = np.radians([[150.0, -150.0], [160.0, -160.0]])
    base = render(layers)
    img = render(layers, path=path, executed=executed, expanded=cells)
    for q in (np.radians((-125.0, -150.0)), np.radians((-100.0, -140.0))):
        x, y = _px(layers, q)
        assert tuple(img[y, x]) == PATH_COLOUR
        assert tuple(img[y - 1, x]) == PATH_COLOUR or tuple(img[y, x - 1]) == PATH_COLOUR
    x, y = _px(layers, np.radians((-135.0, 150.0)))
    assert _dark(img[y : y + 1, x : x + 1]).all() and not _dark(base[y : y + 1, x : x + 1]).all()
    for q in cells:
        x, y = _px(layers, q)
        before, after = base[y, x].astype(int), img[y, x].astype(int)
        np.testing.assert_allclose(after, (before + EXPANDED_COLOUR) // 2, atol=1)
    # A point outside the plot area draws nothing outside it (lines are clipped).
    lay = plot_layout(layers)
    far = render(layers, path=np.radians([[0.0, 0.0], [0.0, 400.0]]))
    assert np.array_equal(far[: lay.y0 - 2], base[: lay.y0 - 2])


def test_obstacle_pixels_carry_the_arm_colour(paper) -> None:
    layers = paper[0]
    img = render_base(layers)
    lay = plot_layout(layers)
    # Issue 13, defect 8: each arm's cells in its 3D colour (left orange, right green).
    for arm, rgb in ARM_COLOURS.items():
        assert SOURCE_COLOURS[arm] == rgb8(rgb)
    for name, check in (("left", lambda p: p[0] > p[2] + 80 and p[0] > p[1] + 40),
                        ("right", lambda p: p[1] > p[0] + 60 and p[1] > p[2] + 60)):
        mask = layers.cause == layers.code(name)
        deep = mask.copy()
        for s in (-2, 2):
            deep &= np.roll(mask, s, axis=0) & np.roll(mask, s, axis=1)
        cells = np.argwhere(deep)[::37]
        assert len(cells) > 20
        xy = np.round(lay.to_pixel(layers.centre(cells[:, 0], cells[:, 1]))).astype(int)
        pix = img[xy[:, 1], xy[:, 0]].astype(int)
        exact = np.all(pix == SOURCE_COLOURS[name], axis=1)
        assert exact.mean() > 0.9, name  # the rest sit on the faint grid lines
        assert all(check(p) for p in pix), name
    # Roomy free space is near white, the tightest band is the saturated amber.
    for k, colour in ((3, LEVEL_COLOURS[3]), (0, LEVEL_COLOURS[0])):
        mask = layers.level == k
        deep = mask & np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) \
            & np.roll(mask, -1, 1)
        cells = np.argwhere(deep)
        if k == 0 and len(cells) == 0:
            continue
        xy = np.round(lay.to_pixel(layers.centre(cells[:, 0], cells[:, 1]))).astype(int)
        pix = img[xy[:, 1], xy[:, 0]]
        assert np.all(pix == colour, axis=1).mean() > 0.8, k


def test_image_rows_run_theta2_up_and_thin_regions_survive() -> None:
    res = math.radians(0.25)
    n = 1360  # 340 deg / 0.25 deg; more cells than plot pixels, so the image shrinks them
    t = -math.radians(170.0) + (np.arange(n) + 0.5) * res
    level = np.full((n, n), 3, dtype=np.int8)
    cause = np.zeros((n, n), dtype=np.int8)
    top = t[None, :] > math.radians(100.0)  # theta2 > 100 deg: "left"
    cause[np.broadcast_to(top, (n, n))] = 1
    cause[t < math.radians(-120.0), :] = 2  # theta1 < -120 deg: "right"
    cause[900, 300] = 1  # a single cell
    level[cause > 0] = -1
    layers = CSpaceLayers(res, (-math.radians(170.0),) * 2, level, cause, ("left", "right"))
    img = render_base(layers)
    lay = plot_layout(layers)
    x_mid = lay.x0 + lay.width // 2 + 7
    assert tuple(img[lay.y0 + 2, x_mid]) == SOURCE_COLOURS["left"]  # top = large theta2
    assert tuple(img[lay.y0 + lay.height - 3, x_mid]) == LEVEL_COLOURS[3]
    assert tuple(img[lay.y0 + lay.height - 3, lay.x0 + 2]) == SOURCE_COLOURS["right"]
    x, y = _px(layers, layers.centre(900, 300))
    assert tuple(img[y, x]) == SOURCE_COLOURS["left"]  # one cell of 1360 is still drawn
    region = img[y - 3 : y + 4, x - 3 : x + 4].reshape(-1, 3)
    assert np.all(region == SOURCE_COLOURS["left"], axis=1).sum() == 1


def test_axis_labels_and_legend_are_drawn(paper) -> None:
    layers = paper[0]
    img = render(layers)
    lay = plot_layout(layers)
    x0, y0, w, h = lay.x0, lay.y0, lay.width, lay.height
    left = img[y0 : y0 + h, : x0 - 4]
    bottom = img[y0 + h + 4 :, x0 : x0 + w]
    assert _dark(left).sum() > 150 and _dark(bottom).sum() > 150
    # Tick labels sit at their ticks: "0" under theta1 = 0 and left of theta2 = 0.
    x, y = _px(layers, (0.0, 0.0))
    assert _dark(img[y0 + h + 4 : y0 + h + 16, x - 4 : x + 5]).sum() > 5
    assert _dark(img[y - 4 : y + 5, x0 - 16 : x0 - 4]).sum() > 5
    assert not _dark(img[y0 + h + 4 : y0 + h + 16, x + 12 : x + 20]).any()  # between ticks
    # The legend shows the arm colours and every free band.
    legend = img[: y0 - 2].reshape(-1, 3)
    for colour in (SOURCE_COLOURS["left"], SOURCE_COLOURS["right"], *LEVEL_COLOURS,
                   PATH_COLOUR):
        assert np.all(legend == colour, axis=1).sum() >= 10, colour


def test_base_is_cached_read_only_and_not_mutated(paper) -> None:
    layers = paper[0]
    base = render_base(layers)
    assert render_base(layers) is base and not base.flags.writeable
    snapshot = base.copy()
    img = render(layers, current=(0.0, 0.0), goals={"elbow_up": (1.0, 1.0)},
                 path=np.array([[0.0, 0.0], [1.0, 1.0]]), expanded=np.zeros((5, 2)))
    assert not np.array_equal(img, base)
    np.testing.assert_array_equal(render_base(layers), snapshot)
    np.testing.assert_array_equal(render(layers), snapshot)
    other = compute_layers(paper[1], paper[2], RES)
    assert render_base(other) is not base


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), size=st.sampled_from([160, 360, 523, 720]),
    res_deg=st.sampled_from([0.5, 1.0, 3.0]),
)
def test_to_pixel_from_pixel_round_trip(paper, u, v, size, res_deg) -> None:
    arm = paper[1]
    layers = compute_layers(arm, (), math.radians(res_deg))
    lo1, hi1, lo2, hi2 = layers.extent
    q = np.array([lo1 + u * (hi1 - lo1), lo2 + v * (hi2 - lo2)])
    xy = to_pixel(layers, q, size)
    np.testing.assert_allclose(from_pixel(layers, xy, size), q, atol=1e-9)
    lay = plot_layout(layers, size)
    assert lay.x0 - 0.5 - 1e-9 <= xy[0] <= lay.x0 + lay.width - 0.5 + 1e-9
    assert lay.y0 - 0.5 - 1e-9 <= xy[1] <= lay.y0 + lay.height - 0.5 + 1e-9
    # Pixels back and forth, and the orientation: larger theta2 is higher up (smaller y).
    p = np.array([lay.x0 + u * (lay.width - 1), lay.y0 + v * (lay.height - 1)])
    np.testing.assert_allclose(to_pixel(layers, from_pixel(layers, p, size), size), p,
                               atol=1e-9)
    assert to_pixel(layers, (0.0, 0.1), size)[1] < to_pixel(layers, (0.0, -0.1), size)[1]
    np.testing.assert_allclose(to_pixel(layers, (lo1, hi2), size), (lay.x0 - 0.5, lay.y0 - 0.5))


# --------------------------------------------------------------------------- cache


class _Counting:
    """layers_for_state, counting its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return layers_for_state(*args, **kwargs)


def test_cache_skips_the_moving_arms_j2_j3_and_noise(params, paper_state) -> None:
    compute = _Counting()
    cache = HeatmapCache(compute=compute)
    first = cache.get(params, paper_state, "middle")
    assert compute.calls == 1 and cache.recomputes == 1
    state = dict(paper_state)
    state["middle_j2_shoulder"] = 1.2
    state["middle_j3_elbow"] = -0.7
    assert cache.get(params, state, "middle") is first
    rng = np.random.default_rng(1)
    for _ in range(5):
        noisy = {k: v + (rng.uniform(-9e-7, 9e-7) if "lift" in k or "slide" in k
                         else rng.uniform(-9e-6, 9e-6)) for k, v in paper_state.items()}
        noisy = {k: (v if k != "middle_passive_slide" else max(v, 0.0)) for k, v in noisy.items()}
        assert cache.get(params, noisy, "middle") is first
    assert compute.calls == 1
    assert cache.last is not None and cache.last[0] is first
    layers, arm, obstacles = cache.get_scene(params, state, "middle")
    assert layers is first and (arm, obstacles) == cache.last[1:] and compute.calls == 1


@pytest.mark.parametrize(
    ("joint", "delta"),
    [
        ("left_j2_shoulder", 0.2),  # another arm moves
        ("right_j3_elbow", 2e-5),  # just above the tolerance
        ("left_j1_lift", 0.01),
        ("left_passive_rx", 0.05),
        ("middle_j1_lift", 0.01),  # the moving arm's lift moves its frame and band
        ("middle_j4_wrist_yaw", 0.3),  # its wrist changes its planar shape
    ],
)
def test_cache_recomputes_when_a_map_input_moves(params, paper_state, joint, delta) -> None:
    compute = _Counting()
    cache = HeatmapCache(compute=compute)
    first = cache.get(params, paper_state, "middle")
    state = dict(paper_state)
    state[joint] += delta
    second = cache.get(params, state, "middle")
    assert compute.calls == 2 and second is not first
    assert cache.get(params, state, "middle") is second and compute.calls == 2
    if joint == "left_j2_shoulder":
        assert not np.array_equal(first.cause, second.cause)


def test_cache_recomputes_on_zones_resolution_arm_and_drift(params, paper_state) -> None:
    compute = _Counting()
    cache = HeatmapCache(compute=compute)
    cache.get(params, paper_state, "middle")
    zone = _zone_at(params, paper_state, (0.42, -0.25), 0.04, "b" * 32)
    with_zone = cache.get(params, paper_state, "middle", (zone,))
    assert compute.calls == 2 and np.any(with_zone.cause == with_zone.code("zone"))
    assert cache.get(params, paper_state, "middle", [zone]) is with_zone
    moved = _zone_at(params, paper_state, (0.42, -0.20), 0.04, "b" * 32)
    cache.get(params, paper_state, "middle", (moved,))
    assert compute.calls == 3
    cache.get(params, paper_state, "middle", ())
    assert compute.calls == 4
    cache.get(params, paper_state, "middle", (), math.radians(2.0))
    assert compute.calls == 5
    cache.get(params, paper_state, "left", (), math.radians(2.0))
    assert compute.calls == 6
    # A slow drift below the tolerance per step recomputes once it adds up.
    state = dict(paper_state)
    for _ in range(2):
        state["right_j2_shoulder"] += 0.6e-5
        cache.get(params, state, "left", (), math.radians(2.0))
    assert compute.calls == 7
    cache.invalidate()
    cache.get(params, state, "left", (), math.radians(2.0))
    assert compute.calls == 8


def test_cache_is_thread_safe(params, paper_state) -> None:
    compute = _Counting()
    cache = HeatmapCache(compute=compute)
    state = dict(paper_state)
    state["left_j2_shoulder"] += 0.1
    results: list[CSpaceLayers] = []
    barrier = threading.Barrier(4)

    def worker() -> None:
        barrier.wait()
        results.append(cache.get(params, state, "middle"))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert compute.calls == 1 and len(results) == 4
    assert all(r is results[0] for r in results)
