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

Motions that also move the lift and the wrist (:func:`planar_scene` with ``goal``). J2 and J3
are planned in the plane while J1 and J4-J6 interpolate linearly from start to goal (in the arc
length of the planned (J2, J3) polyline), so over the motion:

- J1 takes every value between the start and goal lift, and the moving links' band, which moves
  rigidly with J1, sweeps the band at the start lift stretched by ``min(0, dJ1)`` below and
  ``max(0, dJ1)`` above (the planar frame stays the one at the start lift: J1 is vertical, so
  a lift changes heights only, not the planar x, y). Every part of another arm that meets this
  swept band at any lift of the motion is an obstacle, so parts entering or leaving the band
  during the lift count.
- each of J4, J5, J6 stays in the interval between its start and goal values, so the wrist
  angles stay in the box ``B = [J4] x [J5] x [J6]``. The wrist and end are taken at the nodes of
  a grid over B with spacing ``h_k <= WRIST_GRID_RAD`` (``h_k`` = 0 for a joint that does not
  move) and grown by ``delta = (R4 h4 + R5 h5 + R6 h6) / 2``: every angle triple in B is within
  ``h_k / 2`` of a node in each coordinate, and along the straight joint segment between them a
  point J4 carries moves by at most ``sum_k R_k |dq_k|`` (the displacement bound of
  robot_description.path_check), with, in the forearm frame and for *every* J4-J6 value
  (``o5 = o6`` the wrist centre, on the J5 and J6 axes; the J4 axis passes through it):
  ``R6`` = largest distance of a roll-carried point (roll link, end, implant) from the J6 axis;
  ``R5`` = the larger of the pitch link's distance from the J5 axis and ``D5`` =
  ``max |p - o5|`` over the J5-carried points (``dist(p, axis5) <= dist(o5, axis5) + |p - o5|``
  and ``o5`` is on axis 5; ``|p - o5|`` does not change with J5, J6); ``R4`` = the larger of the
  wrist housing's distance from the J4 axis and ``D5`` (``o5`` is on the J4 axis). So the nodes'
  points grown by ``delta`` in every direction contain the wrist and end at every angle of B;
  the planar forearm and the band are fitted to them as above (a point whose grown disk reaches
  behind the elbow axis must lie inside the elbow disk with its whole disk).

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
from robot_description.structure import arm_joints

_RIM_SIDES = 64
"""Sides of the circumscribed polygon that bounds a cylinder's end circles."""

_LIMIT_TOL = 1e-9
"""Tolerance on joint limits [m or rad]."""

_MEC_EPS = 1e-9
"""Added to every enclosing-circle radius [m] against round-off."""

WRIST_GRID_RAD = math.radians(1.0)
"""Largest grid spacing [rad] over the wrist angles a motion passes through."""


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


def _distal_local(params: RobotParams, joint_state: Mapping[str, float], moving_arm: str
                  ) -> tuple[np.ndarray, list[tuple[str, np.ndarray]], np.ndarray]:
    """The wrist and end's points by the frame that carries them (forearm frame, J4-J6 = 0).

    Returns:
        base: (4, 4) forearm frame <- J4's child frame at J4 = 0 (the J4 joint origin).
        parts: (joint suffix, (M, 3) points [m]) in the frame of the child of J4, J5 or J6:
            the wrist housing (J4), the pitch link (J5), the roll link, end effector and
            implant (J6; the passive joints at ``joint_state``).
        (3,): origins of J5 and J6 in their parents' frames (J6 at the J5 child's origin).
    """
    arm = params.arm(moving_arm)
    n = moving_arm
    js = {j.name: j for j in arm_joints(arm)}
    for suffix, axis in (("j4_wrist_yaw", (0.0, 0.0, 1.0)), ("j5_wrist_pitch", (0.0, 1.0, 0.0)),
                         ("j6_wrist_roll", (1.0, 0.0, 0.0))):
        j = js[f"{n}_{suffix}"]  # the sweep below composes Rz, Ry, Rx with these origins
        if tuple(j.axis) != axis or any(j.rpy) or (suffix == "j6_wrist_roll" and any(j.xyz)):
            raise InvalidPose(f"{j.name}: the wrist sweep assumes a z-y-x wrist with J6 at the "
                              "J5 origin")
    values = {k: float(v) for k, v in joint_state.items() if k.startswith(f"{n}_")}
    for s in ("j1_lift", "j2_shoulder", "j3_elbow", "j4_wrist_yaw", "j5_wrist_pitch",
              "j6_wrist_roll"):
        values[f"{n}_{s}"] = 0.0
    frames = forward_kinematics(params, values)
    to_fore = np.linalg.inv(cspace_frame(params, n, 0.0))
    to_fore[0, 3] -= arm.upper_arm.length  # the elbow is at (l1, 0) when J2 = J3 = 0
    w = arm.wrist
    meshes = _meshes(arm)
    yaw_z = np.asarray(meshes[f"{n}_wrist_yaw_link"].bounds)[:, 2]
    shapes = {  # cylinders as circumscribed prisms, the rest as their mesh vertices
        "wrist_yaw_link": _rims("z", w.housing_radius, float(yaw_z[0]), float(yaw_z[1])),
        "wrist_pitch_link": _rims("y", w.pitch_radius, -w.pitch_length / 2, w.pitch_length / 2),
        "wrist_roll_link": _rims("x", w.roll_radius, 0.0, w.roll_length),
    }
    carrier = {"wrist_yaw_link": "wrist_yaw_link", "wrist_pitch_link": "wrist_pitch_link"}
    parts: list[tuple[str, np.ndarray]] = []
    for suffix in _DISTAL:
        link = f"{n}_{suffix}"
        if link not in meshes:
            continue
        local = shapes.get(suffix, np.asarray(meshes[link].vertices))
        frame = f"{n}_{carrier.get(suffix, 'wrist_roll_link')}"
        joint = {"wrist_yaw_link": "j4", "wrist_pitch_link": "j5"}.get(suffix, "j6")
        parts.append((joint, _transform(np.linalg.inv(frames[frame]) @ frames[link], local)))
    base = to_fore @ frames[f"{n}_wrist_yaw_link"]
    o5 = (np.linalg.inv(frames[f"{n}_wrist_yaw_link"]) @ frames[f"{n}_wrist_pitch_link"])[:3, 3]
    return base, parts, o5


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 2, 0], R[:, 2, 2], R[:, 1, 1] = c, s, -s, c, 1.0
    return R


def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2], R[:, 0, 0] = c, -s, s, c, 1.0
    return R


def _grid(a: float, b: float) -> tuple[np.ndarray, float]:
    """Nodes over [min(a, b), max(a, b)] [rad] with spacing <= WRIST_GRID_RAD, and the spacing."""
    lo, hi = min(a, b), max(a, b)
    if hi == lo:
        return np.array([lo]), 0.0
    n = math.ceil((hi - lo) / WRIST_GRID_RAD)
    return np.linspace(lo, hi, n + 1), (hi - lo) / n


def wrist_sweep(
    params: RobotParams, joint_state: Mapping[str, float], moving_arm: str,
    wrist_goal: tuple[float, float, float] | None = None,
) -> tuple[np.ndarray, float]:
    """Points covering the wrist and end over every wrist angle between start and goal.

    Args:
        joint_state: The start (J4-J6 and the passive joints of the moving arm) [rad, m].
        wrist_goal: (J4, J5, J6) at the goal [rad]; None: the start's (the wrist is held).

    Returns:
        points: (N, 3) [m] in the forearm frame (see :func:`distal_points`): the wrist and end at
            the grid nodes over the box of wrist angles (module docstring).
        delta: The pad [m]: every point of the wrist and end, at every wrist angle in the box,
            lies within ``delta`` of ``points`` (0 when the wrist is held).
    """
    n = moving_arm
    q0 = tuple(float(joint_state.get(f"{n}_{s}", 0.0))
               for s in ("j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll"))
    q1 = q0 if wrist_goal is None else tuple(float(v) for v in wrist_goal)
    base, parts, o5 = _distal_local(params, joint_state, n)
    (g4, h4), (g5, h5), (g6, h6) = (_grid(a, b) for a, b in zip(q0, q1, strict=True))
    by = {k: np.vstack([p for j, p in parts if j == k] or [np.zeros((0, 3))])
          for k in ("j4", "j5", "j6")}
    # Radii (module docstring): roll-carried points about the J6 axis (its x axis through o6),
    # J5-carried ones from o5, the pitch link about the J5 axis (its y axis through o5).
    r6 = float(np.hypot(by["j6"][:, 1], by["j6"][:, 2]).max(initial=0.0))
    d5 = float(np.linalg.norm(np.vstack([by["j5"], by["j6"]]), axis=1).max(initial=0.0))
    r5 = max(float(np.hypot(by["j5"][:, 0], by["j5"][:, 2]).max(initial=0.0)), d5)
    r4 = max(float(np.hypot(by["j4"][:, 0], by["j4"][:, 1]).max(initial=0.0)), d5)
    delta = (r4 * h4 + r5 * h5 + r6 * h6) / 2.0
    delta = delta * (1 + 1e-9) + (_MEC_EPS if delta > 0 else 0.0)
    R4, R5, R6 = _rz(g4), _ry(g5), _rx(g6)
    B, t = base[:3, :3], base[:3, 3]
    out = []
    for R in R4:  # frame of J4's child in the forearm frame: (B R, t)
        A = B @ R
        out.append(by["j4"] @ A.T + t)
        P = A[None] @ R5  # (n5, 3, 3): J5's child (J5 origin o5 in J4's child frame)
        tp = A @ o5 + t
        out.append((by["j5"] @ P.transpose(0, 2, 1) + tp).reshape(-1, 3))
        Q = P[:, None] @ R6[None]  # (n5, n6, 3, 3): J6's child, at o6 = o5
        out.append((by["j6"][None, None] @ Q.transpose(0, 1, 3, 2) + tp).reshape(-1, 3))
    return np.vstack(out), float(delta)


def distal_points(
    params: RobotParams, joint_state: Mapping[str, float], moving_arm: str
) -> np.ndarray:
    """Vertices of the moving arm's wrist and end, (N, 3) [m], in its forearm frame.

    The forearm frame has its origin on the elbow axis, +X along the forearm, z measured like
    the planar frame's (from the bottom face of the upper arm). The points depend only on J4-J6
    and the passive joints, which a planar motion holds. Cylinders use circumscribed polygons.
    """
    return wrist_sweep(params, joint_state, moving_arm)[0]


def moving_arm_model(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    band_margin: float = 0.0,
    goal: Mapping[str, float] | None = None,
) -> tuple[PlanarArm, tuple[float, float]]:
    """The moving arm's planar model with its wrist and end folded into the forearm.

    Args:
        goal: The moving arm's goal J1 [m] and J4-J6 [rad] by full name (a missing one: held
            at ``joint_state``); the model then covers the whole lift and wrist motion
            (module docstring). None: J1 and J4-J6 are held.

    Returns:
        arm: PlanarArm whose forearm (rectangle ``l2 x w2`` from the elbow plus the elbow disk)
            contains both the forearm and the footprint of the wrist and end (at every wrist
            angle of the motion).
        band: (z_bottom, z_top) [m] in the planar frame at the start lift: the links' band
            stretched to the wrist and end's heights, swept over the lift range of the motion
            and grown by ``band_margin``.
    """
    n = moving_arm
    goal = dict(goal or {})
    w4, w5, w6 = (float(goal.get(f"{n}_{s}", joint_state.get(f"{n}_{s}", 0.0)))
                  for s in ("j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll"))
    wrist = (w4, w5, w6)
    base = planar_arm(params, moving_arm)
    pts, pad = wrist_sweep(params, joint_state, moving_arm, wrist)
    x, y = pts[:, 0], pts[:, 1]
    half = max(base.w2 / 2.0, float(np.abs(y).max()) + pad)
    behind = x < pad
    if np.any(behind):  # only the elbow disk covers what lies behind the elbow axis
        half = max(half, float(np.hypot(x[behind], y[behind]).max()) + pad)
    length = max(base.l2, float(x.max()) + pad, half)
    lo, hi = height_band(params, moving_arm, band_margin)
    lift0 = float(joint_state.get(f"{n}_j1_lift", 0.0))
    dz = float(goal.get(f"{n}_j1_lift", lift0)) - lift0
    band = (
        min(lo, float(pts[:, 2].min()) - pad - band_margin) + min(0.0, dz),
        max(hi, float(pts[:, 2].max()) + pad + band_margin) + max(0.0, dz),
    )
    arm = PlanarArm(base.l1, base.w1, length + _MEC_EPS, 2.0 * (half + _MEC_EPS), base.limits)
    return arm, band


def planar_scene_and_band(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    *,
    band_margin: float = 0.0,
    goal: Mapping[str, float] | None = None,
) -> tuple[PlanarArm, tuple[Obstacle, ...], np.ndarray, tuple[float, float]]:
    """The planner's inputs for the moving arm at the given joint state, and its height band
    (z_bottom, z_top) [m] over the motion (:func:`moving_arm_model`'s, computed once).

    The moving arm's wrist and end are folded into its planar forearm and its band
    (:func:`moving_arm_model`), so every joint of the moving arm must be given too. With
    ``goal`` (the goal's J1 [m], J4-J6 [rad] by full name) the model and the band cover the
    lift and wrist motion from the start to it (module docstring); the planar frame is the one
    at the start lift.

    Returns:
        arm: The moving arm's PlanarArm (l1, w1 [m]; l2, w2 [m] grown to cover the wrist and
            end; J2/J3 limits [rad]).
        obstacles: :func:`extract_obstacles` of the other arms over that band [m, planar frame].
        start: (2,) current (theta1, theta2) = (J2, J3) of the moving arm [rad].
        band: (z_bottom, z_top) [m] of the moving arm in its planar frame.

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
    if goal is not None:
        arm_p = params.arm(moving_arm)
        for name, v in goal.items():
            lim = next((j for j in arm_p.joints if j.name == name and not j.passive), None)
            if lim is None or name.endswith(("_j2_shoulder", "_j3_elbow")):
                raise UnknownName(f"goal joint {name!r} is not J1 or J4-J6 of the {moving_arm} "
                                  "arm")
            if not (math.isfinite(v) and lim.contains(float(v), _LIMIT_TOL)):
                raise InvalidPose(f"goal {name} = {v!r} outside its limits "
                                  f"[{lim.lower:.6g}, {lim.upper:.6g}]")
    arm, band = moving_arm_model(params, joint_state, moving_arm, band_margin, goal)
    obstacles = extract_obstacles(params, joint_state, moving_arm, band=band)
    start = np.array([float(joint_state[f"{moving_arm}_j2_shoulder"]),
                      float(joint_state[f"{moving_arm}_j3_elbow"])])
    return arm, obstacles, start, band


def planar_scene(
    params: RobotParams,
    joint_state: Mapping[str, float],
    moving_arm: str,
    *,
    band_margin: float = 0.0,
    goal: Mapping[str, float] | None = None,
) -> tuple[PlanarArm, tuple[Obstacle, ...], np.ndarray]:
    """(arm, obstacles, start) of :func:`planar_scene_and_band`."""
    arm, obstacles, start, _ = planar_scene_and_band(params, joint_state, moving_arm,
                                                     band_margin=band_margin, goal=goal)
    return arm, obstacles, start
