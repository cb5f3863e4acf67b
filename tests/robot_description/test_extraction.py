"""Tests for extraction.py: hand cases, errors, and a brute-force 3D check of soundness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.cspace import colliding_theta2
from planner.distance import clearance
from planner.obstacles import PointObstacle, SegmentObstacle, obstacle_arrays
from robot_description import extraction
from robot_description.errors import InvalidPose, UnknownName
from robot_description.extraction import (
    MissingJoint,
    enclosing_circle,
    extract_obstacles,
    height_band,
    moving_arm_model,
    planar_scene,
)
from robot_description.kinematics import forward_kinematics, planar_arm
from robot_description.meshes import arm_link_meshes
from robot_description.parameters import ARM_NAMES, load_parameters

PARAMS = load_parameters()
MESHES = {n: arm_link_meshes(PARAMS.arm(n)) for n in ARM_NAMES}
TOL = 1e-9  # [m] penetration below this counts as touching, not colliding


def _state(poses: dict[str, tuple[float, float, float]]) -> dict[str, float]:
    """Full joint state: arm -> (lift [m], J2 [deg], J3 [deg]); every other joint 0."""
    q = {j.name: 0.0 for arm in PARAMS.arms.values() for j in arm.joints}
    for arm, (lift, j2, j3) in poses.items():
        q |= {f"{arm}_j1_lift": lift, f"{arm}_j2_shoulder": math.radians(j2),
              f"{arm}_j3_elbow": math.radians(j3)}
    return q


def _tags(obstacles: tuple) -> set[str]:
    return {o.tag for o in obstacles}


# ------------------------------------------------------------------------------------------
# Hand cases
# ------------------------------------------------------------------------------------------

def test_side_arm_at_the_same_height_gives_its_links() -> None:
    q = _state({"middle": (0.1, 0, 0), "left": (0.1, -10, 45), "right": (0.1, 0, 0)})
    tags = _tags(extract_obstacles(PARAMS, q, "middle"))
    for arm in ("left", "right"):
        assert {f"{arm} upper arm", f"{arm} forearm", f"{arm} carriage",
                f"{arm} wrist housing"} <= tags
    assert not any(t.startswith("middle") for t in tags)  # own parts never count


def test_side_arms_far_below_or_above_give_nothing() -> None:
    """Middle band at lift 0.3 m: [1.15, 1.285] m; side arms at lift 0 top out at 0.985 m."""
    q = _state({"middle": (0.3, 0, 0), "left": (0.0, -10, 45), "right": (0.0, 10, -45)})
    assert extract_obstacles(PARAMS, q, "middle") == ()


def test_higher_arms_give_only_their_columns() -> None:
    """Left band at lift 0: [0.85, 0.985] m. The other arms at lift 0.3 with the tool axis
    pointing up (J5 = -90 deg): their links and wrists are above, only the telescoping
    carriages (lift columns) reach down through the band."""
    q = _state({"middle": (0.3, 0, 0), "left": (0.0, 0, 0), "right": (0.3, 0, 0)})
    q["middle_j5_wrist_pitch"] = q["right_j5_wrist_pitch"] = -math.pi / 2
    assert _tags(extract_obstacles(PARAMS, q, "left")) == {"middle carriage", "right carriage"}


def test_only_the_wrist_and_end_reach_down_into_a_lower_band() -> None:
    """A side arm 0.2 m higher: its links are above the band, its hanging wrist is not."""
    q = _state({"middle": (0.0, 0, 0), "left": (0.2, -10, 45), "right": (0.3, 0, 0)})
    q["right_j5_wrist_pitch"] = -math.pi / 2
    tags = _tags(extract_obstacles(PARAMS, q, "middle"))
    assert "left upper arm" not in tags and "left forearm" not in tags
    assert {"left wrist pitch", "left wrist roll", "left bone clamp"} <= tags
    assert tags & {t for t in tags if t.startswith("right")} == {"right carriage"}


@pytest.mark.parametrize("moving", ARM_NAMES)
def test_any_arm_can_move(moving: str) -> None:
    q = _state({n: (0.1, 0, 30) for n in ARM_NAMES})
    arm, obstacles, start = planar_scene(PARAMS, q, moving)
    base = planar_arm(PARAMS, moving)
    # Same upper arm and limits; the forearm grown to carry the wrist and end.
    assert (arm.l1, arm.w1, arm.limits) == (base.l1, base.w1, base.limits)
    assert arm.l2 >= base.l2 and arm.w2 >= base.w2
    np.testing.assert_allclose(start, [0.0, math.radians(30)])
    others = [n for n in ARM_NAMES if n != moving]
    assert {t.split(" ", 1)[0] for t in _tags(obstacles)} == set(others)
    for o in obstacles:
        assert isinstance(o, (PointObstacle, SegmentObstacle))
        assert o.tag.split(" ", 1)[0] in others


def test_segments_are_the_links_in_the_moving_frame() -> None:
    """Middle arm frame = robot frame turned by 0: the left upper arm starts at its mount."""
    q = _state({"middle": (0.1, 0, 0), "left": (0.1, 0, 0), "right": (0.1, 0, 0)})
    obs = {o.tag: o for o in extract_obstacles(PARAMS, q, "middle")}
    left = PARAMS.arm("left")
    ua, fa = obs["left upper arm"], obs["left forearm"]
    assert ua.a == pytest.approx((left.mount.x, left.mount.y), abs=1e-12)
    d = np.array([math.cos(left.mount.yaw), math.sin(left.mount.yaw)])
    np.testing.assert_allclose(ua.b, np.array(ua.a) + left.upper_arm.length * d, atol=1e-12)
    np.testing.assert_allclose(fa.b, np.array(fa.a) + left.forearm.length * d, atol=1e-12)
    assert ua.radius == left.upper_arm.width / 2 and fa.radius == left.forearm.width / 2
    # The left arm moving: the middle upper arm, seen from the left arm's frame.
    obs = {o.tag: o for o in extract_obstacles(PARAMS, q, "left")}
    c, s = math.cos(-left.mount.yaw), math.sin(-left.mount.yaw)
    x, y = -left.mount.x, -left.mount.y
    assert obs["middle upper arm"].a == pytest.approx((c * x - s * y, s * x + c * y), abs=1e-12)
    assert "middle carriage" in obs


def test_band_and_enclosing_circle() -> None:
    arm = PARAMS.arm("middle")
    lo, hi = height_band(PARAMS, "middle", 0.01)
    assert lo == -0.01
    assert hi == pytest.approx(arm.upper_arm.thickness + arm.forearm.elbow_gap
                               + arm.forearm.thickness + 0.01)
    (cx, cy), r = enclosing_circle(np.array([[0, 0], [2, 0], [1, 0.2], [1, -0.1]]))
    assert (cx, cy, r) == pytest.approx((1.0, 0.0, 1.0), abs=1e-8)
    (cx, cy), r = enclosing_circle(np.array([[1, 0], [-0.5, 0.8660254], [-0.5, -0.8660254]]))
    assert (cx, cy, r) == pytest.approx((0.0, 0.0, 1.0), abs=1e-6)


def test_errors_are_clear() -> None:
    q = _state({})
    with pytest.raises(UnknownName, match=r"unknown moving arm 'top'.*valid"):
        extract_obstacles(PARAMS, q, "top")
    with pytest.raises(UnknownName, match="unknown joint 'left_j9'"):
        extract_obstacles(PARAMS, q | {"left_j9": 0.0}, "middle")
    partial = {k: v for k, v in q.items() if k != "right_j4_wrist_yaw"}
    with pytest.raises(MissingJoint, match="right_j4_wrist_yaw"):
        extract_obstacles(PARAMS, partial, "middle")
    # The moving arm's wrist is not needed.
    partial = {k: v for k, v in q.items() if not k.startswith("middle_j4")}
    extract_obstacles(PARAMS, partial, "middle")
    with pytest.raises(InvalidPose, match="outside its limits"):
        extract_obstacles(PARAMS, q | {"left_j1_lift": 0.5}, "middle")
    with pytest.raises(InvalidPose, match="finite"):
        extract_obstacles(PARAMS, q | {"left_j2_shoulder": math.nan}, "middle")
    assert issubclass(MissingJoint, InvalidPose)


def test_paper_scene_left_arm_stands_in_the_middle_arms_way() -> None:
    """The section V.A preset: the straight joint path (0, 0) -> (-32.13, 130.18) deg of the
    middle arm hits the left arm's obstacles, while start and goal are free."""
    from robot_description.presets import preset_state

    q = preset_state(PARAMS, "paper_v_a")
    arm, obstacles, start = planar_scene(PARAMS, q, "middle")
    left = [o for o in obstacles if o.tag.startswith("left")]
    assert {"left upper arm", "left forearm"} <= _tags(tuple(left))
    goal = np.radians([-32.13, 130.18])
    path = start + np.linspace(0.0, 1.0, 101)[:, None] * (goal - start)
    a, b, r = obstacle_arrays(left)
    c = clearance(arm, a, b, r, path)
    assert c[0] > 0 and c[-1] > 0 and np.any(c <= 0)


# ------------------------------------------------------------------------------------------
# Brute-force 3D check, written independently of the extraction (robot frame, exact shapes)
# ------------------------------------------------------------------------------------------

def _seg_seg(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> float:
    """Distance [m] between 2D segments p1p2 and q1q2."""
    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0

    def pt_seg(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        den = float(ab @ ab)
        t = 0.0 if den == 0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
        return float(np.hypot(*(p - a - t * ab)))

    return min(pt_seg(p1, q1, q2), pt_seg(p2, q1, q2), pt_seg(q1, p1, p2), pt_seg(q2, p1, p2))


def _in_poly(p: np.ndarray, poly: np.ndarray) -> bool:
    """p inside (or on) the convex CCW polygon (K, 2)."""
    e = np.roll(poly, -1, axis=0) - poly
    w = p - poly
    return bool(np.all(e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0] >= 0))


def _seg_poly(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> float:
    """Distance [m] from segment ab to the convex polygon (0 when they meet)."""
    if _in_poly(a, poly) or _in_poly(b, poly):
        return 0.0
    k = len(poly)
    return min(_seg_seg(a, b, poly[i], poly[(i + 1) % k]) for i in range(k))


def _poly_depth(p: np.ndarray, q: np.ndarray) -> float:
    """SAT overlap depth [m] of two convex polygons (< 0: separated)."""
    depth = math.inf
    for poly in (p, q):
        e = np.roll(poly, -1, axis=0) - poly
        for n in np.column_stack([-e[:, 1], e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]:
            pp, qq = p @ n, q @ n
            depth = min(depth, min(pp.max(), qq.max()) - max(pp.min(), qq.min()))
    return depth


def _parts_collide(s: tuple, t: tuple) -> bool:
    """Do two convex primitives penetrate by more than TOL? ("cap", a, b, r) / ("poly", P)."""
    if s[0] == "poly" and t[0] == "poly":
        return _poly_depth(s[1], t[1]) > TOL
    if s[0] == "poly":
        s, t = t, s
    if t[0] == "cap":
        return _seg_seg(s[1], s[2], t[1], t[2]) < s[3] + t[3] - TOL
    return _seg_poly(s[1], s[2], t[1]) < s[3] - TOL


def _rect(origin: np.ndarray, d: np.ndarray, length: float, half: float) -> np.ndarray:
    """(4, 2) CCW rectangle from origin along unit d, length x (2 half)."""
    n = np.array([-d[1], d[0]])
    return np.array([origin - half * n, origin + length * d - half * n,
                     origin + length * d + half * n, origin + half * n])


def _link_shapes(arm: str, frames: dict) -> list[tuple[list[tuple], float, float]]:
    """Upper arm and forearm of an arm: (convex 2D primitives, z_bottom, z_top) [m, robot]."""
    p = PARAMS.arm(arm)
    out = []
    T = frames[f"{arm}_upper_arm"]
    o, d = T[:2, 3], T[:2, 0]
    out.append(([("cap", o, o + p.upper_arm.length * d, p.upper_arm.width / 2)],
                T[2, 3], T[2, 3] + p.upper_arm.thickness))
    T = frames[f"{arm}_forearm"]
    o, d, h = T[:2, 3], T[:2, 0], p.forearm.width / 2
    out.append(([("cap", o, o, h), ("poly", _rect(o, d, p.forearm.length, h))],
                T[2, 3], T[2, 3] + p.forearm.thickness))
    return out


def _vertical_discs(arm: str, frames: dict) -> list[tuple[list[tuple], float, float]]:
    """Lift column, carriage and J4 housing: discs with their z extent [m, robot]."""
    p = PARAMS.arm(arm)
    out = []
    for link, r in ((f"{arm}_base", p.column.radius),
                    (f"{arm}_carriage", p.column.carriage_radius),
                    (f"{arm}_wrist_yaw_link", p.wrist.housing_radius)):
        T = frames[link]
        zb = MESHES[arm][link].bounds[:, 2]
        out.append(([("cap", T[:2, 3], T[:2, 3], r)], T[2, 3] + zb[0], T[2, 3] + zb[1]))
    return out


def _cylinder_points(radius: float, a0: float, a1: float, axis: int) -> np.ndarray:
    """Points of a solid cylinder about local axis 0 (x) or 1 (y): rims, rings and the axis."""
    t = np.linspace(0, 2 * math.pi, 48, endpoint=False)
    pts = []
    for a in np.linspace(a0, a1, 7):
        for rho in (radius, radius / 2, 0.0):
            ring = np.zeros((len(t), 3))
            ring[:, axis] = a
            ring[:, 1 - axis] = rho * np.cos(t)
            ring[:, 2] = rho * np.sin(t)
            pts.append(ring)
    return np.vstack(pts)


def _tilted_points(arm: str, frames: dict) -> np.ndarray:
    """(N, 3) points inside the wrist pitch/roll links, end effector, implant [m, robot]."""
    p = PARAMS.arm(arm)
    w = p.wrist
    local = {
        f"{arm}_wrist_pitch_link": _cylinder_points(w.pitch_radius, -w.pitch_length / 2,
                                                    w.pitch_length / 2, 1),
        f"{arm}_wrist_roll_link": _cylinder_points(w.roll_radius, 0.0, w.roll_length, 0),
    }
    for link in (f"{arm}_end_effector", f"{arm}_implant"):
        if link in MESHES[arm]:
            m = MESHES[arm][link]
            local[link] = np.vstack([m.vertices, m.triangles_center])
    out = [pts @ frames[k][:3, :3].T + frames[k][:3, 3] for k, pts in local.items()]
    return np.vstack(out)


def _points_in_link(points: np.ndarray, prims: list[tuple], z0: float, z1: float) -> bool:
    """Is any point strictly (by > TOL) inside the vertical prism (union of prims) x [z0, z1]?"""
    pts = points[(points[:, 2] > z0 + TOL) & (points[:, 2] < z1 - TOL)][:, :2]
    for s in prims:
        if s[0] == "cap":
            ab = s[2] - s[1]
            den = max(float(ab @ ab), 1e-300)
            t = np.clip((pts - s[1]) @ ab / den, 0.0, 1.0)
            if np.any(np.hypot(*(pts - s[1] - t[:, None] * ab).T) < s[3] - TOL):
                return True
        else:  # convex CCW polygon: inside when left of every edge by more than TOL
            e = np.roll(s[1], -1, axis=0) - s[1]
            n = np.column_stack([-e[:, 1], e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]
            inside = np.einsum("kd,nkd->nk", n, pts[:, None, :] - s[1][None, :, :]) > TOL
            if np.any(np.all(inside, axis=1)):
                return True
    return False


def _collides_3d(moving: str, q: dict[str, float]) -> bool:
    """Brute force: do the moving arm's upper arm / forearm meet any other arm's solid?"""
    frames = forward_kinematics(PARAMS, q)
    mine = _link_shapes(moving, frames)
    for other in ARM_NAMES:
        if other == moving:
            continue
        solids = _link_shapes(other, frames) + _vertical_discs(other, frames)
        points = _tilted_points(other, frames)
        for prims, z0, z1 in mine:
            if _points_in_link(points, prims, z0, z1):
                return True
            for oprims, oz0, oz1 in solids:
                if min(z1, oz1) - max(z0, oz0) <= TOL:
                    continue
                if any(_parts_collide(s, t) for s in prims for t in oprims):
                    return True
    return False


def test_brute_force_finds_a_hand_made_collision() -> None:
    """The checker is not vacuous: both arms straight ahead at the same height collide."""
    q = _state({"middle": (0.1, 0, 0), "left": (0.1, 0, 0), "right": (0.0, 0, 0)})
    q["middle_j2_shoulder"] = math.radians(40.0)  # upper arm crosses the left arm's links
    assert _collides_3d("middle", q)
    arm, obstacles, _ = planar_scene(PARAMS, q, "middle")
    a, b, r = obstacle_arrays(obstacles)
    assert clearance(arm, a, b, r, np.radians([[40.0, 0.0]]))[0] <= 0


_JOINT_LIMITS = [j for arm in PARAMS.arms.values() for j in arm.joints]


@st.composite
def _scenes(draw: st.DrawFn) -> tuple[str, dict[str, float], int]:
    """(moving arm, full joint state within limits, seed for the planar samples)."""
    moving = draw(st.sampled_from(ARM_NAMES))
    q = {j.name: draw(st.floats(j.lower, j.upper)) for j in _JOINT_LIMITS}
    # Often put an other arm at (nearly) the moving arm's lift, so the bands overlap.
    for arm in ARM_NAMES:
        if arm != moving and draw(st.booleans()):
            lift = q[f"{moving}_j1_lift"] + draw(st.floats(-0.05, 0.05))
            q[f"{arm}_j1_lift"] = min(max(lift, 0.0), PARAMS.arm(arm).joint("j1_lift").upper)
    return moving, q, draw(st.integers(0, 2**31 - 1))


@pytest.mark.slow  # heavy: the fast loop skips it
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_scenes())
def test_free_in_the_plane_is_free_in_3d(scene: tuple[str, dict[str, float], int]) -> None:
    """Configurations the extracted obstacles call free (clearance > 0, or theta2 outside
    colliding_theta2) have no 3D contact between the moving arm's links and the other arms."""
    moving, q, seed = scene
    arm, obstacles, _ = planar_scene(PARAMS, q, moving)
    (lo1, hi1), (lo2, hi2) = arm.limits
    rng = np.random.default_rng(seed)
    cand = np.column_stack([rng.uniform(lo1, hi1, 400), rng.uniform(lo2, hi2, 400)])
    a, b, r = obstacle_arrays(obstacles)
    c = clearance(arm, a, b, r, cand)
    free = cand[c > 0]
    # The near misses matter most: the 24 free ones with least clearance, plus 8 random ones.
    order = np.argsort(c[c > 0])
    picks = list(free[order[:24]]) + list(free[rng.permutation(len(free))[:8]])
    # And theta2 values between the colliding intervals of colliding_theta2 at one theta1.
    t1 = float(cand[0, 0])
    bad = colliding_theta2(arm, obstacles, t1)
    for t2 in np.linspace(lo2, hi2, 25):
        if not np.any((bad[:, 0] <= t2) & (t2 <= bad[:, 1])) if len(bad) else True:
            picks.append(np.array([t1, t2]))
    for t in picks[:48]:
        qq = q | {f"{moving}_j2_shoulder": float(t[0]), f"{moving}_j3_elbow": float(t[1])}
        assert not _collides_3d(moving, qq), (moving, np.degrees(t))


# -- motions that move the lift and the wrist -----------------------------------------------------
_W = ("j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll")


def _fore_points(state: dict[str, float], arm: str) -> np.ndarray:
    """Oracle: the wrist and end's mesh vertices in the forearm frame [m], by full forward
    kinematics at J1 = J2 = J3 = 0 (the planar frame shifted by l1 along x)."""
    q = {**state, f"{arm}_j1_lift": 0.0, f"{arm}_j2_shoulder": 0.0, f"{arm}_j3_elbow": 0.0}
    frames = forward_kinematics(PARAMS, q)
    C = np.linalg.inv(frames[f"{arm}_upper_arm"])
    pts = []
    for suffix in ("wrist_yaw_link", "wrist_pitch_link", "wrist_roll_link", "end_effector",
                   "implant"):
        link = f"{arm}_{suffix}"
        if link in MESHES[arm]:
            T = C @ frames[link]
            pts.append(np.asarray(MESHES[arm][link].vertices) @ T[:3, :3].T + T[:3, 3])
    p = np.vstack(pts)
    p[:, 0] -= PARAMS.arm(arm).upper_arm.length
    return p


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.tuples(*(st.floats(-1.5, 1.5) for _ in range(3))),
       st.tuples(*(st.floats(-0.4, 0.4) for _ in range(3))),
       st.tuples(*(st.floats(0.0, 1.0) for _ in range(3))), st.floats(-0.1, 0.1),
       st.sampled_from([extraction.WRIST_GRID_RAD, math.radians(15.0)]))
def test_swept_model_covers_the_wrist_at_every_angle_of_the_motion(
        q0: tuple[float, ...], dq: tuple[float, ...], f: tuple[float, ...], dlift: float,
        grid: float) -> None:
    with pytest.MonkeyPatch.context() as mp:  # a coarse grid: the pad must cover the gaps
        mp.setattr(extraction, "WRIST_GRID_RAD", grid)
        _check_swept(q0, dq, f, dlift)


def _check_swept(q0: tuple[float, ...], dq: tuple[float, ...], f: tuple[float, ...],
                 dlift: float) -> None:
    arm = "middle"
    state = {j.name: 0.0 for a in PARAMS.arms.values() for j in a.joints}
    state[f"{arm}_j1_lift"] = 0.15
    state |= {f"{arm}_{s}": v for s, v in zip(_W, q0, strict=True)}
    goal = {f"{arm}_{s}": v + d for s, v, d in zip(_W, q0, dq, strict=True)}
    goal[f"{arm}_j1_lift"] = 0.15 + dlift
    model, band = moving_arm_model(PARAMS, state, arm, goal=goal)
    # A wrist angle inside the box the motion passes through (any point between start, goal).
    mid = {**state, **{f"{arm}_{s}": v + t * d
                       for s, v, d, t in zip(_W, q0, dq, f, strict=True)}}
    p = _fore_points(mid, arm)
    half = model.w2 / 2
    assert np.all(np.abs(p[:, 1]) <= half + 1e-12)
    assert np.all(p[:, 0] <= model.l2 + 1e-12)
    behind = p[:, 0] < 0
    assert np.all(np.hypot(p[behind, 0], p[behind, 1]) <= half + 1e-12)
    # Heights: at every lift between start and goal (the band is in the start-lift frame).
    for s in (0.0, 0.5, 1.0):
        z = p[:, 2] + s * dlift
        assert band[0] - 1e-12 <= z.min() and z.max() <= band[1] + 1e-12
    # The held wrist gives the model of today (pad 0), and a moving wrist a wider one.
    held, held_band = moving_arm_model(PARAMS, state, arm)
    assert model.w2 >= held.w2 and model.l2 >= held.l2
    assert band[0] <= held_band[0] + min(0.0, dlift) + 1e-12
    assert band[1] >= held_band[1] + max(0.0, dlift) - 1e-12


def test_lift_range_band_takes_in_an_arm_that_enters_it_during_the_lift() -> None:
    # The left arm 0.2 m higher than the middle arm: outside the middle band at the start
    # lift; a motion lifting the middle arm by 0.2 m meets its links.
    state = _state({"middle": (0.0, 0.0, 0.0), "left": (0.2, 36.3, -92.8),
                    "right": (0.0, -100.0, 0.0)})
    _, still, _ = planar_scene(PARAMS, state, "middle")
    _, lifted, _ = planar_scene(PARAMS, state, "middle", goal={"middle_j1_lift": 0.2})
    tags = {o.tag for o in lifted} - {o.tag for o in still}
    assert "left forearm" in tags and "left upper arm" in tags
    with pytest.raises(UnknownName):
        planar_scene(PARAMS, state, "middle", goal={"middle_j2_shoulder": 0.1})
    with pytest.raises(InvalidPose):
        planar_scene(PARAMS, state, "middle", goal={"middle_j1_lift": 0.5})


def test_the_pad_covers_the_wrist_between_grid_nodes() -> None:
    # J6 from 10 to 25 deg on a 15 deg grid: the only nodes are the ends, and the implant's
    # corners (0.07 m across the tool axis, 0.025 m high) reach their widest footprint near
    # J6 = 17.5 deg, between them (found by scanning); only the pad delta covers it there.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(extraction, "WRIST_GRID_RAD", math.radians(15.0))
        _check_swept((0.0, 0.0, math.radians(10.0)), (0.0, 0.0, math.radians(15.0)),
                     (0.0, 0.0, 0.5), 0.0)
