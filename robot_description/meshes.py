"""Trimesh builders for the link geometry, and the mesh of every link of the robot.

All shapes are convex prisms built here (fan-triangulated caps), so the output is exactly
reproducible. Curved outlines are polygons with their vertices on the exact curve (inscribed),
``CIRCLE_SEGMENTS`` per full circle: a stadium of radius 35 mm deviates by < 0.1 mm.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from robot_description.parameters import ArmParams, RobotParams

CIRCLE_SEGMENTS = 64
"""Polygon segments per full circle (semicircles get half)."""


def _arc(cx: float, cy: float, r: float, a0: float, a1: float, n: int) -> np.ndarray:
    """(n + 1, 2) points [m] on the circle (cx, cy, r) from angle a0 to a1 [rad], inclusive."""
    t = np.linspace(a0, a1, n + 1)
    return np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])


def stadium_outline(length: float, width: float) -> np.ndarray:
    """(N, 2) CCW outline [m]: all points within width/2 of the segment (0, 0) -> (length, 0)."""
    r, n = width / 2.0, CIRCLE_SEGMENTS // 2
    right = _arc(length, 0.0, r, -math.pi / 2, math.pi / 2, n)
    left = _arc(0.0, 0.0, r, math.pi / 2, 3 * math.pi / 2, n)
    return np.vstack([right, left])


def d_outline(length: float, width: float) -> np.ndarray:
    """(N, 2) CCW outline [m]: rectangle [0, length] x [-w/2, w/2] + semicircle at x = 0."""
    r, n = width / 2.0, CIRCLE_SEGMENTS // 2
    left = _arc(0.0, 0.0, r, math.pi / 2, 3 * math.pi / 2, n)
    return np.vstack([[[length, -r], [length, r]], left])


def circle_outline(radius: float) -> np.ndarray:
    """(CIRCLE_SEGMENTS, 2) CCW outline [m] of a circle centred at the origin."""
    return _arc(0.0, 0.0, radius, 0.0, 2 * math.pi, CIRCLE_SEGMENTS)[:-1]


def rect_outline(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """(4, 2) CCW outline [m] of an axis-aligned rectangle."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def extrude_convex(outline: np.ndarray, z0: float, z1: float) -> trimesh.Trimesh:
    """Closed prism from a convex CCW outline (N, 2) [m] between heights z0 < z1 [m]."""
    pts = np.asarray(outline, dtype=float)
    n = len(pts)
    verts = np.vstack([np.column_stack([pts, np.full(n, z0)]),
                       np.column_stack([pts, np.full(n, z1)])])
    faces = []
    for i in range(1, n - 1):
        faces.append((0, i + 1, i))  # bottom cap, normal -Z
        faces.append((n, n + i, n + i + 1))  # top cap, normal +Z
    for i in range(n):
        j = (i + 1) % n
        faces.append((i, j, n + j))
        faces.append((i, n + j, n + i))
    return trimesh.Trimesh(verts, np.array(faces, dtype=np.int64), process=False)


def box(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> trimesh.Trimesh:
    """Axis-aligned box spanning the given (lo, hi) ranges [m]."""
    return extrude_convex(rect_outline(x[0], x[1], y[0], y[1]), z[0], z[1])


def cylinder(radius: float, z0: float, z1: float, axis: str = "z") -> trimesh.Trimesh:
    """Cylinder of ``radius`` [m] along ``axis`` ("x", "y" or "z") from z0 to z1 [m]."""
    mesh = extrude_convex(circle_outline(radius), z0, z1)
    if axis == "x":  # z -> x
        mesh.apply_transform(np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1.0]]))
    elif axis == "y":  # z -> y
        mesh.apply_transform(np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]]))
    return mesh


def _concat(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    verts, faces, offset = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices))
        faces.append(np.asarray(m.faces) + offset)
        offset += len(m.vertices)
    return trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)


def arm_link_meshes(arm: ArmParams) -> dict[str, trimesh.Trimesh]:
    """Mesh of every link of one arm that has geometry, in the link's own frame [m]."""
    n, c, u, f, w, e = arm.name, arm.column, arm.upper_arm, arm.forearm, arm.wrist, arm.end_effector
    stroke = arm.joint("j1_lift").upper
    meshes = {
        f"{n}_base": cylinder(c.radius, 0.0, c.height),
        # Inner telescoping column (hidden in the outer one) plus the shoulder housing on top.
        f"{n}_carriage": cylinder(c.carriage_radius, -max(stroke, 0.0) - 0.05, c.carriage_height),
        f"{n}_upper_arm": extrude_convex(stadium_outline(u.length, u.width), 0.0, u.thickness),
        f"{n}_forearm": extrude_convex(d_outline(f.length, f.width), 0.0, f.thickness),
        f"{n}_wrist_yaw_link": cylinder(w.housing_radius, -w.drop, 0.0),
        f"{n}_wrist_pitch_link": cylinder(w.pitch_radius, -w.pitch_length / 2, w.pitch_length / 2,
                                          "y"),
        f"{n}_wrist_roll_link": cylinder(w.roll_radius, 0.0, w.roll_length, "x"),
    }
    hw, hh = e.width / 2, e.height / 2
    if e.kind == "implant_holder":
        ee = _concat(cylinder(w.roll_radius * 0.8, 0.0, e.length * 0.6, "x"),
                     box((e.length * 0.6, e.length), (-hw, hw), (-hh, hh)))
    else:  # bone clamp: ball of the spherical joint, body and two jaws
        ball = trimesh.creation.icosphere(subdivisions=2, radius=w.roll_radius * 1.1)
        ee = _concat(ball, box((0.0, e.length * 0.7), (-hw * 0.6, hw * 0.6), (-hh, hh)),
                     box((e.length * 0.7, e.length), (hw * 0.4, hw), (-hh, hh)),
                     box((e.length * 0.7, e.length), (-hw, -hw * 0.4), (-hh, hh)))
    meshes[f"{n}_end_effector"] = ee
    if e.kind == "implant_holder":
        il, iw, ih = e.implant_length, e.implant_width, e.implant_height
        meshes[f"{n}_implant"] = box((0.0, iw), (-il / 2, il / 2), (-ih / 2, ih / 2))
    return meshes


def robot_link_meshes(params: RobotParams) -> dict[str, trimesh.Trimesh]:
    """Mesh of every link with geometry, keyed by link name, arm by arm."""
    out: dict[str, trimesh.Trimesh] = {}
    for arm in params.arms.values():
        out.update(arm_link_meshes(arm))
    return out
