"""The other arms as planar obstacles of the moving arm (the planner's input for one arm).

Frames and units. Every obstacle is given in the moving arm's planar C-space frame
(:func:`robot_description.kinematics.cspace_frame` at the moving arm's current lift J1): origin
on its J2 axis, +X its zero direction (J2 = J3 = 0), +Y 90 deg counter-clockwise from it,
metres. Heights below are measured along +Z of that frame, from the bottom face of the moving
arm's upper arm.

Height band. The moving arm's upper arm and forearm sweep the heights
``[0, upper_arm.thickness + forearm.elbow_gap + forearm.thickness]`` (bottom of the upper arm to
the top of the forearm), whatever J2 and J3 are. A part of another arm is an obstacle exactly
when its vertical extent ``[z_bottom, z_top]`` meets that band (closed intervals: touching
counts), grown by ``band_margin`` at both ends.

What becomes what:

- The other arms' upper arm and forearm: a :class:`~planner.obstacles.SegmentObstacle` along the
  link's centre line, from its joint axis to ``length`` along the link, with radius ``width / 2``.
  For the upper arm (a stadium) that capsule is the link's planar shape exactly. For the
  forearm (rectangle ``length x width`` plus a semicircle at the elbow, a "D") it is the
  smallest capsule that contains it: every capsule containing the D has radius >= width / 2 (the
  D contains the elbow disk of radius width / 2, and a capsule's largest inscribed disk has its
  own radius), and with radius width / 2 the segment must run along the centre line and reach
  the far corners, i.e. all the way to ``length``. It over-covers only a half-disk of radius
  width / 2 beyond the forearm's square far end.
- Vertical members, as a :class:`~planner.obstacles.PointObstacle` at the centre of the smallest
  circle that contains the part's horizontal footprint: the fixed lift column and the carriage
  (telescoping inner column + shoulder housing), the J4 wrist housing (vertical cylinders:
  exact discs), the J5 pitch link and J6 roll link (cylinders, possibly tilted), the end
  effector and, on the middle arm, the implant.

Conservative: the whole band counts for both links (the upper arm also "sees" what is only at
the forearm's height, and vice versa); the forearm capsule's far cap; tilted parts use the
footprint of the whole part, not only of the slice inside the band; the pitch and roll
cylinders are bounded by circumscribed polygons, 64 sides per circle (never smaller than the
exact cylinder). Exact to the model, not beyond it: the end effector and implant are taken as
their collision meshes (robot_description.meshes), the model the URDF uses.

The moving arm's wrist and end (:func:`planar_scene`). They hang below the forearm and turn with
it (J4-J6 and the passive joints are held during a planar motion), so they are part of the
moving body: the planar forearm is widened and lengthened to the smallest rectangle-plus-elbow-
disk that contains their footprint in the forearm frame, and the band is stretched down (or up)
to their full height. Then a planar configuration the obstacles call free keeps every part of the
moving arm that J2 and J3 move clear of the other arms, in 3D (tested against the full 3D model).

Not modelled: the moving arm's own parts are never obstacles (self-collision is not modelled by
the planar planner), nor its lift column and carriage, which J2 and J3 do not move. Nothing
outside the band counts, so a part just above or below it gives no obstacle however close it
is. The other arms are frozen at the given joint state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache

import numpy as np
import trimesh

from planner.arm import PlanarArm
from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle
from robot_description.errors import InvalidPose, MissingJoint, UnknownName
from robot_description.kinematics import cspace_frame, forward_kinematics, planar_arm
from robot_description.meshes import arm_link_meshes
from robot_description.parameters import ArmParams, RobotParams

_RIM_SIDES = 64
"""Sides of the circumscribed polygon that bounds a cylinder's end circles."""

_LIMIT_TOL = 1e-9
"""Tolerance on joint limits [m or rad]."""

_MEC_EPS = 1e-9
"""Added to every enclosing-circle radius [m] against round-off."""


def height_band(params: RobotParams, moving_arm: str, margin: float = 0.0) -> tuple[float, float]:
    """Heights [m] swept by the moving arm's upper arm and forearm, in its C-space frame.

    Returns:
        (z_bottom, z_top) [m] above the bottom face of the upper arm: ``(-margin,
        upper_arm.thickness + forearm.elbow_gap + forearm.thickness + margin)``.
    """
    arm = params.arm(moving_arm)
    top = arm.upper_arm.thickness + arm.forearm.elbow_gap + arm.forearm.thickness
    return (-margin, top + margin)


def _required_joints(params: RobotParams, moving_arm: str) -> list[str]:
    """Joints that must be given: J1-J3 of the moving arm, every joint of the other arms."""
    names = [f"{moving_arm}_{s}" for s in ("j1_lift", "j2_shoulder", "j3_elbow")]
    for arm in params.arms.values():
        if arm.name != moving_arm:
            names += list(arm.joint_names)
    return names


def _validate(params: RobotParams, joint_state: Mapping[str, float], moving_arm: str) -> None:
    """Raise UnknownName / MissingJoint / InvalidPose for a bad arm or joint state."""
    if moving_arm not in params.arms:
        raise UnknownName(f"unknown moving arm {moving_arm!r}; valid: {tuple(params.arms)}")
    valid = {j.name: j for arm in params.arms.values() for j in arm.joints}
    for name, value in joint_state.items():
        if name not in valid:
            raise UnknownName(f"unknown joint {name!r}; valid: {sorted(valid)}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                              np.integer)):
            raise InvalidPose(f"joint {name} value must be a number, got {value!r}")
        if not math.isfinite(value):
            raise InvalidPose(f"joint {name} value must be finite, got {value!r}")
        lim = valid[name]
        if not lim.contains(float(value), _LIMIT_TOL):
            raise InvalidPose(
                f"joint {name} = {float(value):.6g} outside its limits: "
                f"{lim.lower:.6g} <= value <= {lim.upper:.6g} "
                f"[{'m' if lim.kind == 'prismatic' else 'rad'}]"
            )
    missing = [n for n in _required_joints(params, moving_arm) if n not in joint_state]
    if missing:
        raise MissingJoint(
            f"joint state lacks {missing}; extraction for moving arm {moving_arm!r} needs J1-J3 "
            "of the moving arm and every joint (active and passive) of the other arms"
        )


@lru_cache(maxsize=8)
def _meshes(arm: ArmParams) -> dict[str, trimesh.Trimesh]:
    """The link meshes of one arm (cached; read only)."""
    return arm_link_meshes(arm)


def _transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    return np.asarray(points, dtype=float) @ T[:3, :3].T + T[:3, 3]


def _rims(axis: str, radius: float, a0: float, a1: float) -> np.ndarray:
    """(2 * _RIM_SIDES, 3) vertices of the circumscribed prism of a cylinder, in its own frame.

    The cylinder has ``radius`` [m] about the frame's ``axis`` ("x", "y" or "z"), from a0 to a1 [m]
    along it; the polygon's vertices lie at radius / cos(pi / _RIM_SIDES), so their convex hull
    contains the cylinder.
    """
    t = np.linspace(0.0, 2.0 * math.pi, _RIM_SIDES, endpoint=False)
    rho = radius / math.cos(math.pi / _RIM_SIDES)
    u, v = rho * np.cos(t), rho * np.sin(t)
    rings = []
    for a in (a0, a1):
        along = np.full_like(t, a)
        if axis == "x":
            rings.append(np.column_stack([along, u, v]))
        elif axis == "y":
            rings.append(np.column_stack([u, along, v]))
        else:
            rings.append(np.column_stack([u, v, along]))
    return np.vstack(rings)


def _circle_two(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    c = (a + b) / 2.0
    return c, float(np.hypot(*(a - c)))


def _circle_three(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, float]:
    """Circumcircle of a, b, c; for (near-)collinear points the circle on the farthest pair."""
    bx, by = b - a
    cx, cy = c - a
    d = 2.0 * (bx * cy - by * cx)
    if abs(d) < 1e-18:
        pairs = [(a, b), (a, c), (b, c)]
        return max((_circle_two(p, q) for p, q in pairs), key=lambda cr: cr[1])
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux, uy = (cy * b2 - by * c2) / d, (bx * c2 - cx * b2) / d
    return a + np.array([ux, uy]), float(math.hypot(ux, uy))


def enclosing_circle(points: np.ndarray) -> tuple[tuple[float, float], float]:
    """Smallest circle containing 2D points (N, 2) [m] (randomised incremental, fixed seed).

    Returns:
        ((cx, cy), radius) [m]; the radius is padded by 1e-9 m against round-off.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("enclosing_circle needs at least one point")
    pts = pts[np.random.default_rng(0).permutation(len(pts))]

    def inside(c: np.ndarray, r: float, p: np.ndarray) -> bool:
        return math.hypot(*(p - c)) <= r * (1.0 + 1e-12) + 1e-15

    c, r = pts[0].copy(), 0.0
    for i in range(1, len(pts)):
        if inside(c, r, pts[i]):
            continue
        c, r = pts[i].copy(), 0.0
        for j in range(i):
            if inside(c, r, pts[j]):
                continue
            c, r = _circle_two(pts[i], pts[j])
            for k in range(j):
                if not inside(c, r, pts[k]):
                    c, r = _circle_three(pts[i], pts[j], pts[k])
    # Round-off: make sure every point is inside.
    r = max(r, float(np.max(np.hypot(*(pts - c).T))))
    return (float(c[0]), float(c[1])), r + _MEC_EPS


def _overlaps(lo: float, hi: float, band: tuple[float, float]) -> bool:
    return lo <= band[1] and band[0] <= hi


def _arm_obstacles(
    arm: ArmParams, frames: Mapping[str, np.ndarray], Cinv: np.ndarray,
    band: tuple[float, float],
) -> list[Obstacle]:
    """The obstacles from one other arm; frames are robot frame <- link, Cinv planar <- robot."""
    n, u, f, w = arm.name, arm.upper_arm, arm.forearm, arm.wrist
    local = {k: Cinv @ T for k, T in frames.items() if k.startswith(f"{n}_")}
    meshes = _meshes(arm)
    out: list[Obstacle] = []

    # The two planar links: vertical prisms, their frames are z-up.
    for link, length, width, thick, label in (
        (f"{n}_upper_arm", u.length, u.width, u.thickness, "upper arm"),
        (f"{n}_forearm", f.length, f.width, f.thickness, "forearm"),
    ):
        T = local[link]
        z0 = float(T[2, 3])
        if _overlaps(z0, z0 + thick, band):
            a, b = _transform(T, np.array([[0.0, 0.0, 0.0], [length, 0.0, 0.0]]))
            out.append(SegmentObstacle((a[0], a[1]), (b[0], b[1]), width / 2.0, f"{n} {label}"))

    # Vertical cylinders: exact discs about the link frame's z axis; heights from the meshes.
    for link, radius, label in (
        (f"{n}_base", arm.column.radius, "lift column"),
        (f"{n}_carriage", arm.column.carriage_radius, "carriage"),
        (f"{n}_wrist_yaw_link", w.housing_radius, "wrist housing"),
    ):
        T = local[link]
        zb = np.asarray(meshes[link].bounds)[:, 2]
        z0, z1 = float(T[2, 3] + zb[0]), float(T[2, 3] + zb[1])
        if _overlaps(z0, z1, band):
            out.append(PointObstacle((float(T[0, 3]), float(T[1, 3])), radius, f"{n} {label}"))

    # Possibly tilted parts: smallest circle around the footprint of a bounding point set.
    parts = [
        (f"{n}_wrist_pitch_link", _rims("y", w.pitch_radius, -w.pitch_length / 2,
                                        w.pitch_length / 2), "wrist pitch"),
        (f"{n}_wrist_roll_link", _rims("x", w.roll_radius, 0.0, w.roll_length), "wrist roll"),
        (f"{n}_end_effector", np.asarray(meshes[f"{n}_end_effector"].vertices),
         arm.end_effector.kind.replace("_", " ")),
    ]
    if f"{n}_implant" in meshes:
        parts.append((f"{n}_implant", np.asarray(meshes[f"{n}_implant"].vertices), "implant"))
    for link, pts, label in parts:
        p = _transform(local[link], pts)
        if _overlaps(float(p[:, 2].min()), float(p[:, 2].max()), band):
            centre, radius = enclosing_circle(p[:, :2])
            out.append(PointObstacle(centre, radius, f"{n} {label}"))
    return out


def extract_obstacles(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    *,
    band_margin: float = 0.0,
    band: tuple[float, float] | None = None,
) -> tuple[Obstacle, ...]:
    """The other two arms' parts that meet the moving arm's height band, as planar obstacles.

    See the module docstring for the frame, the band, the shapes and what is conservative.

    Args:
        params: The robot.
        joint_state: Full joint name -> value [m or rad], inside the joint limits. Needs J1-J3
            of the moving arm (J1 fixes the band and the frame) and every joint, active and
            passive, of the two other arms.
        moving_arm: ``"left"``, ``"middle"`` or ``"right"``.
        band_margin: Extra height [m], >= 0, added below and above the band.
        band: (z_bottom, z_top) [m] in the moving arm's planar frame, instead of
            :func:`height_band` (``band_margin`` is then ignored).

    Returns:
        Obstacles in the moving arm's planar frame [m], tagged ``"<arm> <part>"`` (e.g.
        ``"left forearm"``), arm by arm in ``params.arms`` order; empty when nothing meets the
        band.

    Raises:
        UnknownName: unknown arm or joint name (the message lists the valid names).
        MissingJoint: a needed joint is not in ``joint_state`` (an InvalidPose).
        InvalidPose: a value that is not a finite number, is outside its limits, or a bad
            ``band_margin``.
    """
    if not (math.isfinite(band_margin) and band_margin >= 0.0):
        raise InvalidPose(f"band_margin must be finite and >= 0 [m], got {band_margin!r}")
    _validate(params, joint_state, moving_arm)
    values = {k: float(v) for k, v in joint_state.items()}
    frames = forward_kinematics(params, values)
    Cinv = np.linalg.inv(cspace_frame(params, moving_arm, values[f"{moving_arm}_j1_lift"]))
    if band is None:
        band = height_band(params, moving_arm, band_margin)
    out: list[Obstacle] = []
    for arm in params.arms.values():
        if arm.name != moving_arm:
            out += _arm_obstacles(arm, frames, Cinv, band)
    return tuple(out)


_DISTAL = ("wrist_yaw_link", "wrist_pitch_link", "wrist_roll_link", "end_effector", "implant")
"""Links after the forearm: J2 and J3 carry them along, J4-J6 and the passive joints are held."""


def distal_points(
    params: RobotParams, joint_state: Mapping[str, float], moving_arm: str
) -> np.ndarray:
    """Vertices of the moving arm's wrist and end, (N, 3) [m], in its forearm frame.

    The forearm frame has its origin on the elbow axis, +X along the forearm, z measured like
    the planar frame's (from the bottom face of the upper arm). The points depend only on J4-J6
    and the passive joints, which a planar motion holds. Cylinders use circumscribed polygons.
    """
    arm = params.arm(moving_arm)
    values = {k: float(v) for k, v in joint_state.items() if k.startswith(f"{moving_arm}_")}
    values[f"{moving_arm}_j1_lift"] = 0.0
    values[f"{moving_arm}_j2_shoulder"] = 0.0
    values[f"{moving_arm}_j3_elbow"] = 0.0
    frames = forward_kinematics(params, values)
    base = cspace_frame(params, moving_arm, 0.0)
    to_fore = np.linalg.inv(base)
    to_fore[0, 3] -= arm.upper_arm.length  # the elbow is at (l1, 0) when J2 = J3 = 0
    w = arm.wrist
    meshes = _meshes(arm)
    yaw_z = np.asarray(meshes[f"{moving_arm}_wrist_yaw_link"].bounds)[:, 2]
    shapes = {  # cylinders as circumscribed prisms, the rest as their mesh vertices
        "wrist_yaw_link": _rims("z", w.housing_radius, float(yaw_z[0]), float(yaw_z[1])),
        "wrist_pitch_link": _rims("y", w.pitch_radius, -w.pitch_length / 2, w.pitch_length / 2),
        "wrist_roll_link": _rims("x", w.roll_radius, 0.0, w.roll_length),
    }
    pts = []
    for suffix in _DISTAL:
        link = f"{moving_arm}_{suffix}"
        if link in meshes:
            local = shapes.get(suffix, np.asarray(meshes[link].vertices))
            pts.append(_transform(to_fore @ frames[link], local))
    return np.vstack(pts)


def moving_arm_model(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    band_margin: float = 0.0,
) -> tuple[PlanarArm, tuple[float, float]]:
    """The moving arm's planar model with its wrist and end folded into the forearm.

    Returns:
        arm: PlanarArm whose forearm (rectangle ``l2 x w2`` from the elbow plus the elbow disk)
            contains both the forearm and the footprint of :func:`distal_points`.
        band: (z_bottom, z_top) [m]: the links' band stretched to the wrist and end's heights,
            grown by ``band_margin``.
    """
    base = planar_arm(params, moving_arm)
    pts = distal_points(params, joint_state, moving_arm)
    x, y = pts[:, 0], pts[:, 1]
    half = max(base.w2 / 2.0, float(np.abs(y).max()))
    behind = x < 0.0
    if np.any(behind):  # only the elbow disk covers what lies behind the elbow axis
        half = max(half, float(np.hypot(x[behind], y[behind]).max()))
    length = max(base.l2, float(x.max()), half)
    lo, hi = height_band(params, moving_arm, band_margin)
    band = (
        min(lo, float(pts[:, 2].min()) - band_margin),
        max(hi, float(pts[:, 2].max()) + band_margin),
    )
    arm = PlanarArm(base.l1, base.w1, length + _MEC_EPS, 2.0 * (half + _MEC_EPS), base.limits)
    return arm, band


def planar_scene(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    *,
    band_margin: float = 0.0,
) -> tuple[PlanarArm, tuple[Obstacle, ...], np.ndarray]:
    """The planner's inputs for the moving arm at the given joint state.

    The moving arm's wrist and end are folded into its planar forearm and its band
    (:func:`moving_arm_model`), so every joint of the moving arm must be given too.

    Returns:
        arm: The moving arm's PlanarArm (l1, w1 [m]; l2, w2 [m] grown to cover the wrist and
            end; J2/J3 limits [rad]).
        obstacles: :func:`extract_obstacles` of the other arms over that band [m, planar frame].
        start: (2,) current (theta1, theta2) = (J2, J3) of the moving arm [rad].

    Raises:
        The errors of :func:`extract_obstacles`; MissingJoint for a missing moving-arm joint.
    """
    _validate(params, joint_state, moving_arm)
    missing = [n for n in params.arm(moving_arm).joint_names if n not in joint_state]
    if missing:
        raise MissingJoint(
            f"joint state lacks {missing}: planning the {moving_arm} arm needs its wrist and "
            "passive joints too (they fix the shape of what J2 and J3 carry)"
        )
    arm, band = moving_arm_model(params, joint_state, moving_arm, band_margin)
    obstacles = extract_obstacles(params, joint_state, moving_arm, band=band)
    start = np.array([float(joint_state[f"{moving_arm}_j2_shoulder"]),
                      float(joint_state[f"{moving_arm}_j3_elbow"])])
    return arm, obstacles, start
